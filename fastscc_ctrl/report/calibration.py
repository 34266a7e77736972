"""SCC calibration report (paper figure 4): Markdown, images, contrast curves.

Written through :func:`fastscc_ctrl.report._files.staged_dir`: all files or none, and no
existing file replaced without ``force``; ``check_report_dir`` (re-exported from there) fails
early, before any computation.
"""

import numpy as np
from matplotlib.colors import LogNorm
from matplotlib.figure import Figure

from ._files import check_report_dir, save_figure, staged_dir
from .fpm import bump_panel

__all__ = ["REPORT_FILES", "BUMP_FILE", "CUTOFF_FILE", "check_report_dir", "write_calibration_report", "PAPER"]

REPORT_FILES = ("calibration.md", "images.png", "contrast_curves.png")
BUMP_FILE = "bump_visibility.png"
CUTOFF_FILE = "svd_cutoff.png"

#: The paper's figure 4 numbers (section 3.1).
PAPER = {
    "pinhole_to_pupil_intensity": 9.0,
    "improvement_pinhole": 3.0,
    "improvement_pinhole_blocked": 16.0,
    "improvement_amplitude_fpm": 1.8,
    "bump_fwhm": 2.4,
    "bump_amplitude_um": 2.8,
}


def _outline(ax, config):
    """Dark hole (square or half square) and effective IWA on an image in lambda/D."""
    from matplotlib.patches import Circle, Rectangle

    h = config.dark_hole_size
    x0 = 0.0 if config.dark_hole == "half" else -h
    ax.add_patch(Rectangle((x0, -h), h - x0, 2 * h, fill=False, ec="cyan", lw=0.8))
    ax.add_patch(Circle((0, 0), config.effective_iwa, fill=False, ec="cyan", lw=0.8, ls="--"))


def _images_figure(data):
    sys_ = data["system"]
    u = sys_.optics.u_det
    ext = [u[0], u[-1], u[0], u[-1]]
    titles = {
        "before": "before calibration",
        "before_pinhole_blocked": "before, pinhole blocked",
        "after": "after correction",
        "after_pinhole_blocked": "after, pinhole blocked",
        "after_amplitude_fpm": "after, opaque mask",
    }
    fig = Figure(figsize=(16, 3.6), layout="constrained")
    axes = fig.subplots(1, len(titles))
    norm = LogNorm(1e-8, 1e-3)
    for ax, (key, title) in zip(axes, titles.items()):
        im = ax.imshow(np.clip(data["images"][key] / sys_.psf_peak, 1e-12, None), origin="lower",
                       extent=ext, norm=norm, cmap="inferno")
        _outline(ax, sys_.config)
        ax.set_title(title)
        ax.set_xlabel("x (λ/D)")
        ax.set_ylabel("y (λ/D)")
    fig.colorbar(im, ax=axes, label="intensity / unocculted PSF peak")
    return fig


def _curves_figure(data, config):
    labels = {
        "before": "before calibration (pinhole open)",
        "before_pinhole_blocked": "before, pinhole blocked",
        "after": "after FAST correction (pinhole open)",
        "after_pinhole_blocked": "same command, pinhole blocked",
        "after_amplitude_fpm": "opaque mask, calibrated and corrected",
    }
    fig = Figure(figsize=(7, 5.5), layout="constrained")
    ax = fig.subplots()
    for key, label in labels.items():
        r, c = data["curves"][key]
        ax.semilogy(r, c, marker="o", ms=3, label=label, ls="--" if "blocked" in key and "before" in key else "-")
    ax.axvline(config.effective_iwa, color="0.5", ls=":", label=f"effective IWA {config.effective_iwa:g} λ/D")
    ax.axvline(config.dark_hole_size, color="0.5", ls="--", label="dark-hole edge (corners beyond)")
    ax.set_xlabel("separation (λ/D)")
    ax.set_ylabel("5σ contrast (1 λ/D annuli)")
    ax.set_title(f"{config.dark_hole} dark hole, {config.fpm_iwa:g} λ/D IWA, no photon noise")
    ax.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    return fig


def _cutoff_figure(scan):
    fig = Figure(figsize=(11, 5.2), layout="constrained")
    ax_s, ax_c = fig.subplots(1, 2)
    st = [r for r in scan["static"] if "svd_cutoff" in r]
    maps = [r for r in scan["static"] if "svd_cutoff" not in r]
    cut = [r["svd_cutoff"] for r in st]
    ax_s.loglog(cut, [r["after"] for r in st], "o-", label="after, pinhole open (whole dark hole)")
    ax_s.loglog(cut, [r["after_annular"] for r in st], "o--", label="after, pinhole open (annuli, G18)")
    ax_s.loglog(cut, [r["after_blocked"] for r in st], "s-", label="after, pinhole blocked")
    for r in maps:
        ax_s.axhline(r["after"], color="C0", lw=1, ls=":", label="MAP reconstructor (default), pinhole open")
    ax_s.set_xlabel("SVD cutoff on C = R Rᵀ (relative)")
    ax_s.set_ylabel("5σ contrast, half dark hole")
    ax_s.set_title("one static correction, no noise")
    ax_s.invert_xaxis()
    ax_s.grid(True, which="both", alpha=0.3)
    ax_s.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    cl = [r for r in scan["closed_loop"] if "svd_cutoff" in r]
    cl_map = [r for r in scan["closed_loop"] if "svd_cutoff" not in r]
    cut = [r["svd_cutoff"] for r in cl]
    gains = [k for k in cl[0] if k.startswith("g")]
    for i, g in enumerate(gains):
        ax_c.loglog(cut, [r[g]["contrast_dh"] for r in cl], "o-", color=f"C{i}", label=f"g = {g[1:]}, whole dark hole")
        ax_c.loglog(cut, [r[g]["contrast_dh_annular"] for r in cl], "o--", color=f"C{i}",
                    label=f"g = {g[1:]}, annuli (G18)")
        for r in cl_map:
            ax_c.axhline(r[g]["contrast_dh"], color=f"C{i}", lw=1, ls=":", label=f"g = {g[1:]}, MAP (default)")
    ax_c.axvline(scan["tuned"], color="k", ls=":", label=f"tuned default {scan['tuned']:g}")
    ax_c.axvline(0.15, color="0.5", ls=":", label="paper's 0.15")
    ax_c.set_xlabel("SVD cutoff on C = R Rᵀ (relative)")
    ax_c.set_ylabel("5σ contrast, full dark hole, after the loop")
    ax_c.set_title(f"closed loop with photon noise ({scan['closed_loop_s']:g} s, paper config)")
    ax_c.invert_xaxis()
    ax_c.grid(True, which="both", alpha=0.3)
    ax_c.legend(fontsize=8, loc="upper center", bbox_to_anchor=(0.5, -0.14), ncol=2)
    return fig


def _bump_figure(bump):
    fig = Figure(figsize=(6.5, 4.5), layout="constrained")
    bump_panel(fig, fig.subplots(), bump, paper=(PAPER["bump_fwhm"], PAPER["bump_amplitude_um"]))
    return fig


def _factor(a, b):
    return a / b if b > 0 else float("nan")


def write_calibration_report(out_dir, config, summary, data, force=False, command=None, bump=None,
                             cutoff_scan=None):
    """Write ``calibration.md`` and its figures into ``out_dir``.

    Parameters
    ----------
    out_dir : str or Path
        Report folder.
    config : SCCConfig
        Configuration used.
    summary, data : dict
        From :func:`fastscc_ctrl.studies.calibration.figure4_experiment`.
    force : bool
        Overwrite existing files.
    command : str, optional
        Command line that produced the report.
    bump : BumpOptimum, optional
        Adds the fringe-visibility map of the bump and its discussion.
    cutoff_scan : dict, optional
        Adds the SVD-cutoff trade-off (table and :data:`CUTOFF_FILE`): ``static`` (list of dicts
        ``svd_cutoff, n_kept, after, after_annular, after_blocked`` for one static correction),
        ``closed_loop`` (from :func:`fastscc_ctrl.studies.closed_loop.cutoff_scan`),
        ``closed_loop_s`` (loop duration) and ``tuned`` (the chosen cutoff).

    Returns
    -------
    dict
        The improvement factors.
    """
    s = summary
    factors = {
        "improvement_pinhole": _factor(s["contrast_before"], s["contrast_after"]),
        "improvement_pinhole_blocked": _factor(s["contrast_before_pinhole_blocked"],
                                               s["contrast_after_pinhole_blocked"]),
        "improvement_pinhole_blocked_paper_ratio": _factor(s["contrast_before"], s["contrast_after_pinhole_blocked"]),
        "improvement_pinhole_annular": _factor(s["contrast_before_annular"], s["contrast_after_annular"]),
        "improvement_pinhole_blocked_annular": _factor(s["contrast_before_pinhole_blocked_annular"],
                                                       s["contrast_after_pinhole_blocked_annular"]),
        "improvement_amplitude_fpm": _factor(s["contrast_after_pinhole_blocked"], s["contrast_after_amplitude_fpm"]),
    }
    names = (list(REPORT_FILES) + ([BUMP_FILE] if bump is not None else [])
             + ([CUTOFF_FILE] if cutoff_scan else []))
    with staged_dir(out_dir, names, force) as tmp:
        save_figure(_images_figure(data), tmp / "images.png")
        save_figure(_curves_figure(data, config), tmp / "contrast_curves.png")
        if bump is not None:
            save_figure(_bump_figure(bump), tmp / BUMP_FILE)
        if cutoff_scan:
            save_figure(_cutoff_figure(cutoff_scan), tmp / CUTOFF_FILE)
        (tmp / "calibration.md").write_text(_markdown(config, s, factors, command, bump, cutoff_scan))
    return factors


def _markdown(config, s, factors, command, bump, cutoff_scan):
    lines = ["# SCC daytime calibration (paper figure 4)", ""]
    if command:
        lines += [f"Produced by `{command}`.", ""]
    lines += [
        f"Set-up: {config.diameter:g} m unobstructed pupil sampled by {config.n_pupil} px, "
        f"λ₀ = {config.wavelength * 1e6:g} µm, {config.n_wavelengths} wavelength(s), prolate APLC apodizer "
        f"(energy throughput {s['apodizer_throughput']:.3f}, eigenvalue Λ = {s['apodizer_eigenvalue']:.6f}), "
        f"SCC mask of {config.fpm_iwa:g} λ₀/D radius with a bump of {config.bump_fwhm:g} λ₀/D FWHM and "
        f"{config.bump_amplitude * 1e6:g} µm OPD, pinhole of {config.pinhole_diameter:g} D at "
        f"{config.pinhole_separation:g} D, detector at {config.detector_sampling} px per λ₀/D out to "
        f"{config.detector_radius:g} λ₀/D, {config.n_actuators}² actuator DM (Gaussian influence functions, "
        f"coupling {config.actuator_coupling:g}), static {config.static_phase_rms * 1e9:g} nm rms (PSD ~ k^-"
        f"{config.static_phase_exponent:g}) + {config.static_amplitude_rms * 100:g} % rms amplitude "
        f"(k^-{config.static_amplitude_exponent:g}), {config.probe_amplitude * 1e9:g} nm probes, "
        f"SVD cutoff {config.svd_cutoff:g}, {config.dark_hole} dark hole. No photon noise.",
        "",
        "Contrast: 5 × standard deviation of the intensity over the dark hole (x > 0 for the half dark "
        f"hole, |x|, |y| ≤ {config.dark_hole_size:g} λ/D, radius > {config.effective_iwa:g} λ/D), divided by the "
        "peak of the unocculted PSF (apodizer and Lyot stop, no mask, pinhole blocked): over the whole dark hole, "
        "and with the standard deviation taken in 1 λ/D annuli and pooled (G18's definition, the one its contrast "
        "curves use). The whole-dark-hole value includes the pinhole PSF's radial slope, which caps the "
        "pinhole-open improvement whatever the correction; the annular one leaves it out. Improvements compare "
        "like with like (pinhole open before and after, or blocked before and after).",
        "",
        "| quantity | whole dark hole | annuli (G18) | paper |",
        "|---|---|---|---|",
        f"| fringe visibility | {s['fringe_visibility']:.3f} | | — |",
        f"| pinhole / pupil intensity | {s['pinhole_to_pupil_intensity']:.2f} | | ≈ 9 |",
        f"| contrast before | {s['contrast_before']:.2e} | {s['contrast_before_annular']:.2e} | — |",
        f"| contrast before, pinhole blocked | {s['contrast_before_pinhole_blocked']:.2e} | "
        f"{s['contrast_before_pinhole_blocked_annular']:.2e} | — |",
        f"| contrast after (pinhole open) | {s['contrast_after']:.2e} | {s['contrast_after_annular']:.2e} | 7e-5 |",
        f"| contrast after, pinhole blocked | {s['contrast_after_pinhole_blocked']:.2e} | "
        f"{s['contrast_after_pinhole_blocked_annular']:.2e} | — |",
        f"| contrast after, opaque mask (pinhole open) | {s['contrast_after_amplitude_fpm']:.2e} | "
        f"{s['contrast_after_amplitude_fpm_annular']:.2e} | — |",
        f"| improvement, pinhole open (before / after) | {factors['improvement_pinhole']:.2f} | "
        f"{factors['improvement_pinhole_annular']:.2f} | 3 |",
        f"| improvement, pinhole blocked (before blocked / after blocked) | "
        f"{factors['improvement_pinhole_blocked']:.2f} | {factors['improvement_pinhole_blocked_annular']:.2f} | — |",
        f"| paper's ratio (before, pinhole open / after, blocked) | "
        f"{factors['improvement_pinhole_blocked_paper_ratio']:.2f} | | 16 |",
        f"| opaque mask vs SCC mask (after blocked / after opaque) | {factors['improvement_amplitude_fpm']:.2f} | | 1.8 |",
        "",
        f"Probes: {config.probe_amplitude * 1e9:g} nm sine/cosine "
        + ("in the entrance pupil (the paper's 'entrance pupil sine/cosine'): each actuator pattern is divided by "
           "the DM's response, which for Gaussian influence functions (coupling "
           f"{config.actuator_coupling:g}) is 0.30 per axis at 15.5 cycles/D, so without it a probe reaches the "
           "pupil at 0.30 of its amplitude at (15.5, 0.5) and 0.09 in the corners."
           if config.probe_normalisation == "pupil" else "on the actuators (not normalised in the pupil)."),
        "",
        f"Also: contrast before with the pinhole blocked {s['contrast_before_pinhole_blocked']:.2e}; opaque mask "
        f"before {s['contrast_before_amplitude_fpm']:.2e}, after with its pinhole blocked "
        f"{s['contrast_after_amplitude_fpm_pinhole_blocked']:.2e}, its fringe visibility "
        f"{s['fringe_visibility_amplitude_fpm']:.2e}. Modes: {s['n_modes']} ({s['n_active_modes']} outside the "
        f"effective IWA), "
        + (f"MAP reconstructor: effective rank {s['effective_rank']:.0f}, {s['n_singular_values_kept']} directions "
           "with SNR >= 1 (prior: the aberrations' modal variance; noise: the star's photon noise)"
           if s.get("reconstructor") == "map" else
           f"{s['n_singular_values_kept']} singular values kept (cutoff {config.svd_cutoff:g} on the "
           f"covariance, {config.svd_cutoff ** 0.5:.3g} on the interaction matrix)")
        + (f"; one frame's photon noise reaches the DM as {s['noise_to_dm_nm']:.3g} nm rms"
           if "noise_to_dm_nm" in s else "")
        + f". Calibration {s['calibration_s']:.1f} s, "
        f"one frame {s['frame_ms']:.2f} ms, real-time reconstruction {s['reconstruct_us']:.0f} µs per frame "
        "(median; the paper estimates 350 µs for two FFTs + < 500 µs for the matrix product). The real-time path "
        "is a float32 partial DFT over the side lobe's bounding box (two real matrix products: the image is "
        "real, so the lobe's rows below f_y = 0 are the conjugates of those above), the "
        "side-lobe mask, two tiny inverse DFTs to I_- at one point per λ/D, the least-squares matrix of the "
        "active probes, and a separable Fourier synthesis of the DM command; it equals the float64 reference "
        "route to float32 precision "
        "(`python benchmarks/bench_scc.py` prints both).",
        "",
        f"Apodizer check: the throughput {s['apodizer_throughput']:.4f} and eigenvalue Λ of the 2-D pixel "
        "eigenproblem agree with an independent 1-D computation of the circular prolate function (Gauss-Legendre "
        "quadrature of the Hankel kernel of Soummer, Aime & Falloon 2003, A&A 397, 1161, eq. 10; the same "
        "eigenproblem as Soummer 2005, ApJ 618, L161, eq. 2-5): Λ = 0.9999734, throughput 0.137206 for a "
        "2.5 λ/D mask on an unobstructed pupil (`tests/scc/test_optics.py`). The number is this eigenproblem's, "
        "not read from a published table.",
        "",
        "![images](images.png)",
        "",
        "![contrast curves](contrast_curves.png)",
        "",
        "## Why the factors differ from the paper's",
        "",
        "* The apodizer is the prolate eigen-apodizer of the 2.5 λ/D mask, not the paper's numerically "
        "optimised APLC (N'Diaye et al.). Its PSF core is positive out past the mask edge, so the star's light "
        "inside the IWA is already in phase: the pinhole is brightest without a bump, and the fringe-visibility "
        "optimum is a small bump (below). The pinhole then carries about twice the light of the Lyot pupil, "
        "not nine times.",
        "* With the pinhole open, the corrected image is limited by the pinhole PSF |A_R|², as in the paper, "
        "so the improvement with the pinhole open is small; blocking it shows the speckle correction itself.",
        "* The paper's SVD cutoff of 0.15 (on the covariance C = R Rᵀ; 0.387 on the singular values of the "
        "interaction matrix R) was tuned for its system on one correction; here the reference vectors span a wide "
        "range, so 0.15 keeps few modes and limits the correction. The default here is tuned as the paper did, "
        "but on what matters for the closed loop (the photon-noise closed loop, section below). The main "
        "reason for the range is that "
        "the focal-plane signal of a DM shape φ is the Fourier transform of A φ (A: apodizer amplitude): the DM's "
        "Fourier modes cover the square actuator grid, but its corners (21 % of the area) lie outside the circular "
        "pupil and the prolate apodizer is below 0.1 in amplitude over the outer rim. Combinations of probes "
        "localised there are nearly invisible, so the covariance matrix is nearly singular (condition number of R "
        "~1e7 on the 16-actuator test system, ~4e5 without the apodizer; its weakest singular directions transmit "
        "< 1e-3 of their energy through the apodized pupil, the strongest ~0.45; `tests/scc/"
        "test_calibration_recovery.py`). Least squares then returns each probe's projection on the well-seen "
        "directions — the same wavefront where the light is, spread over neighbouring modes elsewhere — and a "
        "near-zero cutoff amplifies the images' second-order terms (and the coronagraph's own residual, and in "
        "closed loop the photon noise) along the unseen directions. The pinhole PSF's fall towards its first null "
        "at 24 λ/D and (without the pupil normalisation of the probes) the Gaussian influence "
"functions' attenuation of high spatial frequencies add to the spread.",
        "* The opaque mask's pinhole sees only the light the mask diffracts outside the pupil, which the prolate "
        "apodizer makes very faint; without noise the fringes are still measurable, and its corrected contrast "
        "is comparable to the SCC mask's with the pinhole blocked rather than 1.8 times better.",
        "",
    ]
    if cutoff_scan:
        lines += ["## The SVD cutoff: one static correction and the photon-noise closed loop", "",
                  "A cutoff c on the covariance's singular values is sqrt(c) on those of R (0.15 -> 0.387).", "",
                  "One static correction of this report's system (half dark hole, no noise; same calibration):", "",
                  "| cutoff on C | on R | singular values kept | after, pinhole open | after, open (annuli) | "
                  "after, pinhole blocked |", "|---|---|---|---|---|---|"]
        lines += [(f"| {r['svd_cutoff']:g} | {r['svd_cutoff'] ** 0.5:.3g} " if "svd_cutoff" in r else
                   "| MAP (default) | - ")
                  + f"| {r['n_kept']} | {r['after']:.2e} | "
                  f"{r['after_annular']:.2e} | {r['after_blocked']:.2e} |" for r in cutoff_scan["static"]]
        cl_all = cutoff_scan["closed_loop"]
        cl = [r for r in cl_all if "svd_cutoff" in r]
        gains = [k for k in cl[0] if k.startswith("g")]
        lines += ["", f"Closed loop with photon noise ({cutoff_scan['closed_loop_s']:g} s from a flat DM, "
                  "`sims/configs/paper.toml`: full dark hole, m_H = 0, T_s = 4 ms, τ = 1 ms, the float32 real-time "
                  "path; 5σ contrast over the full dark hole after the loop, whole / annuli):", "",
                  "| cutoff on C | on R | kept | " + " | ".join(f"g = {g[1:]}" for g in gains) + " |",
                  "|---|---|---|" + "---|" * len(gains)]
        lines += [(f"| {r['svd_cutoff']:g} | {r['interaction_cutoff']:.3g} " if "svd_cutoff" in r else
                   f"| MAP (default), effective rank {r['effective_rank']:.0f} | - ")
                  + f"| {r['n_kept']} | "
                  + " | ".join(f"{r[g]['contrast_dh']:.3e} / {r[g]['contrast_dh_annular']:.3e}" for g in gains)
                  + " |" for r in cl_all]
        best = min(cl, key=lambda r: r[gains[-1]]["contrast_dh"])
        lines += ["", f"Tuned value: {cutoff_scan['tuned']:g}, the largest cutoff whose full-dark-hole contrast with "
                  f"g = {gains[-1][1:]} (the constant gain that does best) is within 2 % of the scan's lowest "
                  f"({best[gains[-1]]['contrast_dh']:.3e} at {best['svd_cutoff']:g}; 1e-3 and 3e-3 trade places "
                  "between runs at the 1-2 % level); the default `svd_cutoff` (of `reconstructor = \"tsvd\"`) is "
                  f"{config.svd_cutoff:g}. The default reconstructor is the MAP one (last row: regularised by the "
                  "star's photon noise and the aberrations' modal variance, nothing tuned), which does not diverge "
                  "on a fainter star (`reports/closed_loop/magnitudes`). "
                  "Smaller cutoffs let photon noise through the weakly seen directions; larger ones leave modes "
                  "uncorrected. Without noise, one static correction keeps improving to smaller cutoffs.", "",
                  f"![SVD cutoff]({CUTOFF_FILE})", ""]
    if bump is not None:
        lines += [
            "## Bump design: fringe visibility against FWHM and amplitude",
            "",
            f"Grid of {bump.fwhm.size} × {bump.amplitude.size} points (static aberrations in, monochromatic), "
            f"refined by Nelder-Mead. Optimum: FWHM {bump.best_fwhm:.2f} λ₀/D, amplitude "
            f"{bump.best_amplitude * 1e6:.3f} µm OPD, fringe visibility {bump.best_visibility:.3f} "
            f"(no bump: {bump.visibility[0, 0]:.3f}). Paper: 2.4 λ₀/D and 2.8 µm. At the paper's values this model "
            f"gives fringe visibility {_nearest(bump, 2.4, 2.8e-6):.3f} (nearest grid point).",
            "",
            "The difference comes from the apodizer (above): with a ring of opposite sign inside the IWA, as an "
            "unapodized or weakly apodized PSF has, a bump that puts the ring in phase with the core concentrates "
            "light in the pinhole; the prolate core has no such ring. The amplitude convention matters too: here "
            "amplitude is the transmitted OPD (phase 2π OPD/λ); 2.8 µm is 10.7 rad at 1.65 µm, which wraps to "
            "4.4 rad, and a reflective mask's surface height would be half the OPD.",
            "",
            f"![bump map]({BUMP_FILE})",
            "",
        ]
    return "\n".join(lines)


def _nearest(bump, fwhm, amp):
    j = int(np.argmin(np.abs(bump.fwhm - fwhm)))
    i = int(np.argmin(np.abs(bump.amplitude - amp)))
    return float(bump.visibility[i, j])
