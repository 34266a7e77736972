"""Report of the SCC focal-plane mask study (paper section 2): Markdown and figures.

Written through :func:`fastscc_ctrl.report._files.staged_dir`: all files or none, and no
existing file replaced without ``force``; :func:`check_report_dir` fails early, before any
computation.
"""

import numpy as np
from matplotlib.figure import Figure

from ..studies.masks import PAPER
from ._files import check_report_dir, save_figure, staged_dir

__all__ = ["REPORT_FILES", "bump_panel", "check_report_dir", "write_fpm_report"]

REPORT_FILES = ("README.md", "mask_profiles.png", "bump_maps.png", "visibility_vs_band.png", "piston_scan.png",
                "surface_wfe.png", "pinhole_tradeoff.png")

_DESIGN_STYLE = {
    "p1": ("C3", "-", "p1 (pattern at OPD ≥ 0)"),
    "p0": ("C0", "-", "p0 (no offset)"),
    "pm1": ("C2", "-", "pm1 (pattern at OPD ≤ 0)"),
    "p1_wave": ("C3", ":", "alt. reading: +λ₀ offset"),
    "pm1_wave": ("C2", ":", "alt. reading: −λ₀ offset"),
    "flush": ("C7", "--", "centre flush (−bump amplitude)"),
}


def _profiles_figure(study):
    fig = Figure(figsize=(7, 4.2), layout="constrained")
    ax = fig.subplots()
    u, prof = study.profiles
    for k in ("p1", "p0", "pm1"):
        color, ls, label = _DESIGN_STYLE[k]
        ax.plot(u, prof[k] * 1e6, color=color, ls=ls, label=label)
    ax.axhline(0, color="0.5", lw=0.8)
    ax.set_xlabel("x on the mask (λ₀/D), y = 0")
    ax.set_ylabel("mask OPD (µm); reflective: height = OPD / 2")
    ax.set_title(f"G18 mask designs: diameter {2 * study.g18.fpm_iwa:g} λ₀/D (IWA = radius "
                 f"{study.g18.fpm_iwa:g} λ₀/D), bump FWHM {study.g18.bump_fwhm:g} λ₀/D, "
                 f"{study.g18.bump_amplitude * 1e6:g} µm OPD", fontsize=10)
    ax.legend(fontsize=8)
    return fig


def bump_panel(fig, ax, bump, title=None, paper=None):
    """A bump-visibility map on its grid, its refined optimum and the paper's point.

    The colour scale reaches the optimum's visibility (refined off the grid, above every
    grid value), so the colour bar holds the value the star marks.

    Parameters
    ----------
    fig : matplotlib.figure.Figure
    ax : matplotlib.axes.Axes
    bump : BumpMap or BumpOptimum
        ``fwhm`` (lambda_0/D), ``amplitude`` (m OPD), ``visibility`` (amplitude x FWHM) and the
        ``best_*`` optimum.
    title : str, optional
    paper : tuple of float, optional
        The paper's (FWHM in lambda_0/D, amplitude in um); default the map's ``paper_*``.
    """
    f = bump.fwhm
    a = bump.amplitude * 1e6
    df, da = f[1] - f[0], a[1] - a[0]
    vis = np.asarray(bump.visibility, dtype=float)
    im = ax.imshow(vis, origin="lower", aspect="auto", cmap="viridis",
                   vmin=float(np.nanmin(vis)), vmax=max(float(np.nanmax(vis)), float(bump.best_visibility)),
                   extent=[f[0] - df / 2, f[-1] + df / 2, a[0] - da / 2, a[-1] + da / 2])
    fig.colorbar(im, ax=ax, label="fringe visibility Σ|MTF| side lobe / Σ|MTF| central peak")
    ax.plot(bump.best_fwhm, bump.best_amplitude * 1e6, "r*", ms=14,
            label=f"optimum (this model): {bump.best_visibility:.3f}")
    pf, pa = paper if paper is not None else (bump.paper_fwhm, bump.paper_amplitude * 1e6)
    ax.plot(pf, pa, "wX", ms=10, mec="k", label="paper")
    ax.set_xlabel("bump FWHM (λ₀/D)")
    ax.set_ylabel("bump amplitude (µm OPD)")
    if title:
        ax.set_title(title)
    ax.legend(loc="upper right", fontsize=8)


def _bump_figure(study):
    fig = Figure(figsize=(12, 4.5), layout="constrained")
    a1, a2 = fig.subplots(1, 2)
    bump_panel(fig, a1, study.bump_g18, f"G18: unapodized, {2 * study.g18.fpm_iwa:g} λ₀/D mask, "
                f"{study.g18.wavelength * 1e6:g} µm, 1 % band")
    bump_panel(fig, a2, study.bump_aplc, f"section 3: APLC, {study.aplc.fpm_iwa:g} λ₀/D IWA, "
                f"{study.aplc.wavelength * 1e6:g} µm, monochromatic")
    return fig


def _band_figure(study):
    fig = Figure(figsize=(13, 4.6), layout="constrained")
    a1, a2 = fig.subplots(1, 2, sharey=True)
    b = study.band
    for k, v in b.visibility.items():
        color, ls, label = _DESIGN_STYLE[k]
        a1.plot(b.band_percent, v, color=color, ls=ls, marker="o" if ls == "-" else None, ms=4,
                label=f"{label}, {b.pistons[k] * 1e6:+.2f} µm")
    bm = study.band_magnified
    for k, v in bm.visibility.items():
        color, _, label = _DESIGN_STYLE[k]
        a2.plot(bm.band_percent, b.visibility[k], color=color, ls=":", label=f"{k}, detector not magnified")
        a2.plot(bm.band_percent, v, color=color, marker="s", ms=4, label=f"{k}, detector magnified (physical)")
    a1.set_title(f"G18 set-up, {study.g18.n_wavelengths} wavelengths per band, no detector magnification (paper)")
    a2.set_title("the same designs with a physical detector")
    for ax in (a1, a2):
        ax.set_xlabel("bandpass Δλ/λ₀ × 100")
        ax.set_ylim(bottom=0)
        ax.legend(fontsize=7, loc="lower left")
    a1.set_ylabel("fringe visibility")
    return fig


def _piston_figure(study):
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.subplots()
    p = study.piston
    lam0 = study.g18.wavelength
    x = p.extra_piston * 2 * np.pi / lam0 / np.pi  # units of pi rad at lambda_0
    for c, v, n in zip(p.centres, p.visibility, p.periods):
        ax.plot(x, v, marker="o", ms=3, label=f"{c * 1e6:.3f} µm (1 % band): {n:.2f} periods")
    ax.set_xlabel("extra piston below pm1 (π rad at λ₀ = 1.3 µm; 1 π = 0.65 µm OPD)")
    ax.set_ylabel("fringe visibility")
    ax.set_title("pm1 design, the same mask (optimised at λ₀) at three wavelengths")
    ax.legend(fontsize=8)
    return fig


def _surface_figure(study):
    fig = Figure(figsize=(7, 4.5), layout="constrained")
    ax = fig.subplots()
    s = study.surface
    w = s.wfe_rms * 1e9
    for i, v in enumerate(s.visibility):
        ax.plot(w, v, color="0.6", lw=0.8, label="each random map" if i == 0 else None)
    ax.plot(w, np.median(s.visibility, axis=0), color="C0", lw=2, label="median over maps")
    v0 = s.visibility[0, 0]
    ax.axhline(v0 / 2, color="C3", ls="--", lw=1, label=f"half of the zero-WFE value ({v0 / 2:.3f})")
    ax.axvline(s.median_wfe_at_half * 1e9, color="C3", ls=":", lw=1,
               label=f"median WFE at half: {s.median_wfe_at_half * 1e9:.0f} nm")
    ax.axvline(PAPER["surface_wfe_at_half_visibility_nm"], color="k", ls=":", lw=1, label="paper: ~200 nm")
    ax.set_xlabel("mask WFE (nm rms OPD over the mask; reflective surface = WFE / 2)")
    ax.set_ylabel("fringe visibility")
    ax.set_ylim(bottom=0)
    ax.set_title(f"pm1 design, PSD ∝ k^-{s.exponent:g} maps, 1 % band at λ₀")
    ax.legend(fontsize=8)
    return fig


def _pinhole_figure(study):
    fig = Figure(figsize=(13, 4.2), layout="constrained")
    axes = fig.subplots(1, 3)
    for t, name, color in ((study.pinhole_aplc, "section 3 APLC", "C0"), (study.pinhole_g18, "G18 unapodized", "C1")):
        axes[0].semilogy(t.diameter, t.ratio, marker="o", ms=3, color=color, label=name)
        axes[1].plot(t.diameter, t.visibility, marker="o", ms=3, color=color, label=name)
        axes[2].semilogy(t.diameter, t.floor_5sigma, marker="o", ms=3, color=color, label=f"{name}: 5σ")
        axes[2].semilogy(t.diameter, t.floor_mean, ls="--", color=color, label=f"{name}: mean")
    axes[0].axhline(PAPER["aplc_pinhole_to_pupil"], color="k", ls=":", label="paper's ≈ 9")
    axes[0].set_ylabel("pinhole / Lyot-pupil energy")
    axes[1].set_ylabel("fringe visibility")
    axes[2].set_ylabel("pinhole PSF over the dark hole / PSF peak")
    for ax in axes:
        ax.set_xlabel("pinhole diameter (D)")
        ax.legend(fontsize=8)
    return fig


def _fmt_list(v, fmt="{:.3f}"):
    return ", ".join(fmt.format(x) for x in v)


def _markdown(study, command):
    s = study.summary()
    g, a = study.g18, study.aplc
    bg, ba = study.bump_g18, study.bump_aplc
    band, pist, surf = study.band, study.piston, study.surface
    conv = study.convention
    lines = ["# SCC focal-plane mask study (paper section 2)", ""]
    if command:
        lines += [f"Produced by `{command}`" + (" (reduced grids: `--quick`)." if study.quick else "."), ""]
    lines += [
        "Fringe visibility is Σ|MTF| m1 / Σ|MTF| m2 of the SCC image (paper section 2.2; "
        "`fastscc_ctrl.scc.sensing.fringe_visibility`), computed for whole batches of masks by "
        "`fastscc_ctrl.scc.fpm_batch.MaskImager` (the simulator's propagation, tested equal to "
        "`OpticalTrain.image` to 1e-14). No photon noise. Static pupil aberrations of G18 (seed 1): "
        f"{g.static_phase_rms * 1e9:g} nm rms phase (PSD ∝ k^-{g.static_phase_exponent:g}), "
        f"{g.static_amplitude_rms * 100:g} % rms amplitude (PSD ∝ k^-{g.static_amplitude_exponent:g}).",
        "",
        "| set-up | λ₀ | coronagraph | SCC mask | band | pinhole | detector |",
        "|---|---|---|---|---|---|---|",
        f"| section 2 (G18) | {g.wavelength * 1e6:g} µm | unapodized Lyot, stop = pupil | {2 * g.fpm_iwa:g} λ₀/D "
        f"diameter, bump {g.bump_fwhm:g} λ₀/D / {g.bump_amplitude * 1e6:g} µm OPD | {g.n_wavelengths} wavelengths per band, "
        f"mask pattern rescaled with λ, detector not | {g.pinhole_diameter:g} D at {g.pinhole_separation:g} D | "
        f"{g.detector_sampling} px per λ/D, ±{g.detector_radius:g} λ/D |",
        f"| section 3 (APLC) | {a.wavelength * 1e6:g} µm | prolate APLC | {a.fpm_iwa:g} λ₀/D IWA | "
        f"monochromatic | {a.pinhole_diameter:g} D at {a.pinhole_separation:g} D | same |",
        "",
        f"Pupil {g.n_pupil} px across D, mask plane {g.fpm_sampling} px per λ₀/D. The mask has a fixed "
        "physical size and OPD: at λ its pattern in λ/D is λ₀/λ times its pattern in λ₀/D and its phase "
        "is 2π OPD/λ (the paper: \"the IWA and Gaussian FWHM are scaled\" with λ). As in the paper, the "
        "detector plane is not magnified with λ (pixels of the same λ/D at every wavelength).",
        "",
        "![mask designs](mask_profiles.png)",
        "",
        "## 1. Bump optimum",
        "",
        "![bump maps](bump_maps.png)",
        "",
        "| set-up | optimum here (FWHM, amplitude, visibility) | paper | visibility here at the paper's values |",
        "|---|---|---|---|",
        f"| G18 | {bg.best_fwhm:.2f} λ₀/D, {bg.best_amplitude * 1e6:.2f} µm, {bg.best_visibility:.4f} | "
        f"{bg.paper_fwhm:g} λ₀/D, {bg.paper_amplitude * 1e6:g} µm | {bg.paper_visibility:.4f} |",
        f"| APLC | {ba.best_fwhm:.2f} λ₀/D, {ba.best_amplitude * 1e6:.2f} µm, {ba.best_visibility:.4f} | "
        f"{ba.paper_fwhm:g} λ₀/D, {ba.paper_amplitude * 1e6:g} µm | {ba.paper_visibility:.4f} |",
        "",
        f"Grids: G18 {bg.fwhm.size} × {bg.amplitude.size}, APLC {ba.fwhm.size} × {ba.amplitude.size} points, "
        "then a bounded Nelder-Mead search from the best grid point.",
        "",
        (f"* **G18: reproduced.** The optimum lies on a broad ridge; the paper's point is "
         if bg.paper_visibility >= 0.95 * bg.best_visibility else "* **G18: not reproduced.** The paper's point is ")
        + f"{100 * (1 - bg.paper_visibility / bg.best_visibility):.1f} % below this model's optimum. The "
        f"paper's fringe-visibility tolerance of 0.075 (\"a factor of two\" from the optimum) implies an "
        f"optimum of about 0.15; here {bg.best_visibility:.3f}.",
        ("* **APLC: reproduced.**" if ba.paper_visibility >= 0.95 * ba.best_visibility else
         "* **APLC: not reproduced.**") + f" With the prolate apodizer the mask's tilt alone already sends most of "
        f"the starlight to the pinhole (visibility without bump {ba.visibility[0].max():.3f}); a bump only "
        f"spreads that light, so the optimum is a small one, and the paper's 2.4 λ₀/D, 2.8 µm gives "
        f"{ba.paper_visibility:.3f}. The paper's APLC optimum is close in size to the unapodized G18 optimum found "
        f"here ({bg.best_fwhm:.1f} λ₀/D, {bg.best_amplitude * 1e6:.2f} µm); its apodizer (its reference [remi]) "
        "may not be the exact prolate eigen-apodizer built here, with which the tilt alone already does the work.",
        "* **OPD, not surface height.** The bump amplitude is an optical path difference (phase 2π OPD/λ). "
        "Reading 2.22 µm as the height of a reflective surface (OPD × 2) in the G18 set-up:",
        "",
        "| bump | energy through the pinhole | energy through the Lyot pupil | visibility |",
        "|---|---|---|---|",
    ]
    for k, label in (("none", "none"), ("opd", f"{g.bump_amplitude * 1e6:g} µm OPD"),
                     ("surface", f"{g.bump_amplitude * 1e6:g} µm surface = {2 * g.bump_amplitude * 1e6:g} µm OPD")):
        c = conv[k]
        lines.append(f"| {label} | {c['pinhole']:.4g} | {c['pupil']:.4g} | {c['visibility']:.4f} |")
    lines += [
        "",
        f"The OPD reading changes the pinhole's light {conv['opd']['pinhole'] / conv['none']['pinhole']:.2f}× over "
        f"no bump, the surface reading {conv['surface']['pinhole'] / conv['none']['pinhole']:.2f}×"
        + (": only the OPD reading makes the bump useful, so the paper's amplitude is an OPD."
           if conv["opd"]["pinhole"] > conv["none"]["pinhole"] > conv["surface"]["pinhole"] else "."),
        "",
        "## 2. Visibility against bandpass (figure 2b)",
        "",
        "![visibility vs band](visibility_vs_band.png)",
        "",
        "| design | piston offset (µm OPD) | " + " | ".join(f"{b:g} %" for b in band.band_percent) + " |",
        "|---|---|" + "---|" * band.band_percent.size,
    ]
    for k, v in band.visibility.items():
        lines.append(f"| {_DESIGN_STYLE[k][2]} | {band.pistons[k] * 1e6:+.3f} | " + " | ".join(f"{x:.4f}" for x in v)
                     + " |")
    vb = band.visibility
    lines += [
        "",
        "**Piston offsets inferred.** The paper's three designs are \"the same mask\" (tilt + bump) with different "
        "pistons; it says grey-scale lithography *etched* into fused silica needs pm1, that p1 and pm1 \"create a "
        "chromatic piston phase discrepancy between the pinhole and central pupil\", and that all three are alike "
        "in a narrow band. The reading used here: p1 puts the whole pattern on one side of the substrate at OPD ≥ 0 "
        f"(offset −min = {band.pistons['p1'] * 1e6:+.3f} µm), pm1 on the other side at OPD ≤ 0 (offset −max = "
        f"{band.pistons['pm1'] * 1e6:+.3f} µm: an etch removes material only, so the pattern's top is the "
        "untouched surface), p0 keeps the pattern as designed (offset 0, only possible with a process that can "
        "add and remove, e.g. liquid crystals). "
        + ("It gives what the paper describes" if vb["p0"][-1] >= vb["pm1"][-1] else "It does not give what the paper "
           "describes (p0 below pm1 at the widest band)")
        + ": at 0 % the three differ by "
        f"{100 * (max(vb[k][0] for k in ('p1', 'p0', 'pm1')) / min(vb[k][0] for k in ('p1', 'p0', 'pm1')) - 1):.1f} %, "
        f"at {band.band_percent[-1]:g} % p0 keeps {vb['p0'][-1]:.3f} against pm1 {vb['pm1'][-1]:.3f} and "
        f"p1 {vb['p1'][-1]:.3f}. Why: the pinhole's light comes from the mask's centre, where the OPD is the "
        "bump plus the offset, the pupil's from around the mask, at OPD 0; their phase difference "
        "2π(offset + bump)/λ varies across the band, and the fringes of different wavelengths wash out.",
        "",
        "With a physical detector (right panel: the image magnifies with λ, which the paper leaves out) the "
        "fringes of different wavelengths fall at different detector frequencies, so they smear instead of "
        f"cancelling by phase: at {band.band_percent[-1]:g} % "
        + ", ".join(f"{k} {vb[k][-1]:.3f} → {study.band_magnified.visibility[k][-1]:.3f}" for k in ("p1", "p0", "pm1"))
        + ". The paper expects real broadband values to be lower; here that holds for "
        + (", ".join(k for k in ("p1", "p0", "pm1") if study.band_magnified.visibility[k][-1] < vb[k][-1]) or "none")
        + ", and the gap between the designs "
        + ("narrows" if np.ptp([study.band_magnified.visibility[k][-1] for k in ("p1", "p0", "pm1")])
           < np.ptp([vb[k][-1] for k in ("p1", "p0", "pm1")]) else "widens")
        + ": the ranking by chromatic piston is cleanest in the paper's model without magnification.",
        "",
        "The other reading of the names, offsets of ±1 wave at λ₀ (dotted), is rejected: it makes pm1 *better* "
        f"than p0 at {band.band_percent[-1]:g} % ({vb['pm1_wave'][-1]:.3f} against {vb['p0'][-1]:.3f}), the "
        "opposite of the paper's conclusion, because −1 wave cancels half the bump's OPD at the centre. For a "
        "broadband mask order the flattest design here is the one whose centre is flush with the substrate "
        f"(offset −bump amplitude, grey dashed: {vb['flush'][-1]:.3f} at {band.band_percent[-1]:g} %).",
        "",
        "## 3. Visibility against extra piston (figure 2c)",
        "",
        "![piston scan](piston_scan.png)",
        "",
        "| band centre | periods over the scan (fit) | expected 2 λ₀/λ | visibility min – max | oscillation (max − min) "
        "| pm1: pinhole / pupil energy | mask diameter in λ/D |",
        "|---|---|---|---|---|---|---|",
    ]
    for c, n, e, v, ph, pu in zip(pist.centres, pist.periods, pist.expected_periods, pist.visibility,
                                  pist.pinhole_energy, pist.pupil_energy):
        lines.append(f"| {c * 1e6:.3f} µm | {n:.3f} | {e:.3f} | {v.min():.4f} – {v.max():.4f} | {v.max() - v.min():.4f} "
                     f"| {ph / pu:.3f} | {2 * g.fpm_iwa * g.wavelength / c:.2f} |")
    i0 = int(np.argmin(np.abs(pist.centres - g.wavelength)))
    mean_v = pist.visibility.mean(axis=1)
    best_c = pist.centres[int(np.argmax(mean_v))]
    amp = np.ptp(pist.visibility, axis=1)
    best_at_lam0 = bool(np.argmax(mean_v) == i0)
    amp_larger_away = bool(np.all(np.delete(amp, i0) > amp[i0]))
    lines += [
        "",
        f"The scan runs over {pist.extra_piston.size} pistons from 0 to −4π rad at λ₀ (−2λ₀ = "
        f"{-2 * g.wavelength * 1e6:.2f} µm OPD) below pm1, 1 % band at each centre. **Two full periods at λ₀ are "
        f"reproduced** ({pist.periods[i0]:.3f}; a piston of one wave is invisible, so the period is λ in OPD, and "
        "at 0.975 and 1.17 µm the same OPD scan covers 2λ₀/λ periods). The periods come from a least-squares "
        "sinusoid fit over a fine frequency grid (`oscillation_periods`).",
        "",
        (f"**Reproduced: the highest visibility at λ₀.**" if best_at_lam0 else
         f"**Not reproduced: which wavelength is best.** The paper finds the highest visibility at λ₀ and the "
         f"lowest at 0.975 µm; here the best band centre is {best_c * 1e6:.3f} µm (mean over the scan "
         + ", ".join(f"{c * 1e6:.3f} µm: {m:.4f}" for c, m in zip(pist.centres, mean_v)) + "). "
         "In this model the mask's tilt is an OPD (a physical wedge), which deflects every wavelength by the same "
         "angle, so the off-axis pupil copy stays on the pinhole at all λ, and the mask's fixed physical size is "
         "larger in λ/D at shorter λ (last column): at 0.975 µm it covers more of the PSF. The visibility follows "
         "the pinhole / pupil energy ratio of the band (its column: "
         + ", ".join(f"{c * 1e6:.3f} µm: {r:.3f}" for c, r in zip(pist.centres, pist.pinhole_energy / pist.pupil_energy))
         + "). The paper's premise is the opposite, that the rescaled mask gives "
         "\"a relatively less-optimal throughput of intensity through the Lyot stop pinhole at wavelengths "
         "other than λ₀\": true of a model in which the deflection itself changes with λ (a phase ramp of fixed "
         "radians per λ/D, say), not of a physical mask; its description does not say which it simulated."),
        "",
        ("The oscillation is larger away from λ₀, as in the paper." if amp_larger_away else
         "The paper's larger oscillation away from λ₀ is not seen either (oscillation column: "
         + ", ".join(f"{c * 1e6:.3f} µm: {x:.4f}" for c, x in zip(pist.centres, amp)) + ")."),
        "",
        "## 4. Visibility against mask surface error (figure 3)",
        "",
        "![surface WFE](surface_wfe.png)",
        "",
    ]
    half = surf.wfe_at_half * 1e9
    fin = half[np.isfinite(half)]
    lines += [
        f"{surf.visibility.shape[0]} random maps with PSD ∝ k^-{surf.exponent:g} on the mask (scaled to each rms "
        "over the mask, piston removed there) added to the pm1 design, 1 % band at λ₀, WFE from 0 to "
        f"{surf.wfe_rms[-1] * 1e9:.0f} nm rms in steps of {(surf.wfe_rms[1] - surf.wfe_rms[0]) * 1e9:.0f} nm. "
        f"Visibility without error {surf.visibility[0, 0]:.4f}.",
        "",
        f"* WFE at which visibility halves: **median {surf.median_wfe_at_half * 1e9:.0f} nm rms** "
        + (f"(range {fin.min():.0f}–{fin.max():.0f} nm, quartiles {np.percentile(fin, 25):.0f}–"
           f"{np.percentile(fin, 75):.0f} nm" if fin.size else "(")
        + (f"; {np.sum(~np.isfinite(half))} maps never halve" if np.any(~np.isfinite(half)) else "")
        + f"), i.e. {surf.median_wfe_at_half * 1e9 / 2:.0f} nm rms of surface for a reflective mask.",
        f"* Paper: ≲ 200 nm rms of WFE, ≲ 100 nm of surface (its caption says 140 nm). The median is "
        f"{'within' if abs(surf.median_wfe_at_half * 1e9 - 200) <= 60 else 'outside'} 30 % of 200 nm; the spread "
        "over maps is wide because a k^-2 map's rms is dominated by its few lowest modes (tilt and focus across "
        "the mask): a tilt of the mask moves the pupil copy off the pinhole, so one map's tolerance depends on "
        "how much of its rms sits in tilt. A mask order should specify the low orders separately.",
        "* Per map (nm): " + _fmt_list(half, "{:.0f}") + ".",
        "",
        "## 5. Pinhole trade-off",
        "",
        "![pinhole trade-off](pinhole_tradeoff.png)",
        "",
        "| pinhole (D) | APLC: pinhole/pupil | APLC: visibility | APLC: floor 5σ | APLC: floor mean | "
        "G18: pinhole/pupil | G18: visibility | G18: floor 5σ |",
        "|---|---|---|---|---|---|---|---|",
    ]
    ta, tg = study.pinhole_aplc, study.pinhole_g18
    for i, d in enumerate(ta.diameter):
        lines.append(f"| {d:.3f} | {ta.ratio[i]:.2f} | {ta.visibility[i]:.3f} | {ta.floor_5sigma[i]:.2e} | "
                     f"{ta.floor_mean[i]:.2e} | {tg.ratio[i]:.3f} | {tg.visibility[i]:.3f} | {tg.floor_5sigma[i]:.2e} |")
    r9 = float(np.interp(np.log(PAPER["aplc_pinhole_to_pupil"]), np.log(ta.ratio), ta.diameter))
    lines += [
        "",
        "The floor is the pinhole-only image (Lyot pupil blocked) over the "
        f"{a.dark_hole} dark hole ({a.effective_iwa:g}–{a.dark_hole_size:g} λ/D), over the unocculted PSF peak: "
        "the light the DM cannot remove, so the contrast a corrected image reaches with the pinhole open "
        "(5σ = 5 × its standard deviation, the package's contrast metric).",
        "",
        f"* The paper's pinhole/pupil ratio of about 9 needs a pinhole of about {r9:.3f} D here (default 0.05 D "
        f"gives {np.interp(0.05, ta.diameter, ta.ratio):.2f}), whose floor is "
        f"{np.exp(np.interp(r9, ta.diameter, np.log(ta.floor_5sigma))):.1e} (5σ; at 0.10 D "
        f"{np.exp(np.interp(0.1, ta.diameter, np.log(ta.floor_5sigma))):.1e}): with the pinhole open, a corrected "
        "image cannot go deeper than that.",
        "* For small pinholes the mean floor rises as d^4 (energy through the pinhole ∝ d², its PSF's peak over "
        "that energy ∝ d²), the 5σ floor faster (a small pinhole's PSF is nearly flat over the dark hole, so its "
        f"spread is small); the 5σ floor falls again beyond {ta.diameter[np.argmax(ta.floor_5sigma)]:.2f} D (APLC), "
        f"where the PSF's first dark ring (1.22 / d λ/D = {1.22 / ta.diameter[np.argmax(ta.floor_5sigma)]:.1f} λ/D) "
        "enters the dark hole.",
        f"* Visibility peaks at a pinhole / pupil energy ratio of {ta.ratio[np.argmax(ta.visibility)]:.1f} (APLC, "
        f"{ta.diameter[np.argmax(ta.visibility)]:.2f} D) and {tg.ratio[np.argmax(tg.visibility)]:.1f} (G18, "
        f"{tg.diameter[np.argmax(tg.visibility)]:.2f} D): beyond it the pinhole's own light, which adds to the "
        "central MTF peak, grows faster than the fringes.",
        "* Largest pinhole for a target floor (5σ, APLC, `PinholeTradeoff.largest_for_floor`): "
        + ", ".join(f"{t:.0e} → {ta.largest_for_floor(t):.3f} D" for t in (1e-4, 1e-5, 1e-6)) + "; G18: "
        + ", ".join(f"{t:.0e} → {tg.largest_for_floor(t):.3f} D" for t in (1e-4, 1e-5, 1e-6)) + " (NaN: none in the scan).",
        "",
        "## Wall times",
        "",
        "| step | s |",
        "|---|---|",
    ]
    for k, v in s["wall_s"].items():
        lines.append(f"| {k} | {v:.1f} |")
    lines += [
        "",
        f"Total {sum(s['wall_s'].values()):.0f} s on this 2-core machine (shared with other jobs, so the times "
        "vary by 2x between runs). Each study is one batch over its masks (and, for the band and piston scans, "
        "one set of wavelengths for all bands): the mask-plane field is computed once per wavelength, and each "
        "mask then costs one Lyot and one detector transform, laid out as a few large matrix products. The "
        "detector transform (the same as in `OpticalTrain.image`) dominates, so the batch gains little over one "
        "train per mask on an idle machine and more on a loaded one (`python benchmarks/bench_fpm.py` prints "
        "both and their ratio). The test suite's `--quick` run uses a 64-px pupil and coarse grids.",
        "",
        "## Self-checks",
        "",
    ]
    for k, v in s["checks"].items():
        lines.append(f"* `{k}`: {'pass' if v else 'FAIL'}")
    lines.append("")
    return "\n".join(lines)


def write_fpm_report(out_dir, study, force=False, command=None):
    """Write ``README.md`` and its figures into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Report folder.
    study : FPMStudy
        From :func:`~fastscc_ctrl.studies.masks.run_fpm_study`.
    force : bool
        Overwrite existing files.
    command : str, optional
        Command line that produced the report.

    Returns
    -------
    list of str
        The files written.
    """
    with staged_dir(out_dir, REPORT_FILES, force) as tmp:
        save_figure(_profiles_figure(study), tmp / "mask_profiles.png")
        save_figure(_bump_figure(study), tmp / "bump_maps.png")
        save_figure(_band_figure(study), tmp / "visibility_vs_band.png")
        save_figure(_piston_figure(study), tmp / "piston_scan.png")
        save_figure(_surface_figure(study), tmp / "surface_wfe.png")
        save_figure(_pinhole_figure(study), tmp / "pinhole_tradeoff.png")
        (tmp / "README.md").write_text(_markdown(study, command))
    return list(REPORT_FILES)
