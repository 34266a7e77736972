"""The SCC focal-plane mask study of this paper's section 2 (mask manufacture), and its trade-offs.

Set-up of section 2.1 (the G18 set-up, Gerard et al. 2018, AJ 156, 106): lambda_0 = 1.3 um,
an unapodized Lyot coronagraph with a 6 lambda_0/D diameter SCC mask whose bump has a
4.7 lambda_0/D FWHM and a 2.22 um amplitude (OPD: phase 2 pi OPD / lambda), five
wavelengths per band, the mask pattern rescaled with wavelength but not the detector plane
(:class:`~fastscc_ctrl.scc.fpm_batch.MaskImager` with ``detector_magnification=False``),
static aberrations of G18 (25 nm rms, PSD ~ k^-1.5 phase; 1 % rms, PSD ~ k^-2 amplitude),
no photon noise. Beside it, the section-3 set-up (prolate APLC, 2.5 lambda_0/D IWA,
lambda_0 = 1.65 um, monochromatic), the package's default :class:`SCCConfig`.

Studies (each returns a frozen dataclass with ``to_dict``):

* :func:`bump_map`: fringe visibility over bump FWHM x amplitude (paper sections 2.1, 3.1);
* :func:`band_scan`: visibility against bandpass for mask designs that differ by a piston
  (figure 2b; :func:`design_pistons` gives the p1, p0, pm1 offsets);
* :func:`piston_scan`: visibility against extra piston over 4 pi at lambda_0 (figure 2c);
* :func:`surface_scan`: visibility against mask surface WFE (figure 3);
* :func:`pinhole_tradeoff`: pinhole diameter against pinhole / pupil light, visibility and
  the pinhole PSF's floor in the dark hole (section 3.1's limit);
* :func:`bump_convention`: the light through the pinhole with the bump read as OPD or as a
  reflective surface height (OPD = 2 x height).
"""

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
from ..scc.aberrations import power_law_screen, static_aberrations
from ..scc.config import SCCConfig
from ..scc.contrast import contrast_5sigma, dark_hole_mask
from ..scc.fpm_design import check_bump_grids, grid_optimum, refine_bump_optimum
from ..scc.fpm_batch import MaskImager, band_wavelengths, fringe_visibilities
from ..scc.optics import OpticalTrain, prolate_apodizer, pupil_support, scc_fpm_opd

__all__ = [
    "PAPER",
    "g18_config",
    "FPMSetup",
    "design_pistons",
    "oscillation_periods",
    "half_crossing",
    "BumpMap",
    "bump_map",
    "BandScan",
    "band_scan",
    "PistonScan",
    "piston_scan",
    "SurfaceScan",
    "surface_scan",
    "PinholeTradeoff",
    "pinhole_tradeoff",
    "bump_convention",
    "FPMStudy",
    "run_fpm_study",
]

#: Numbers of this paper's sections 2 and 3.1.
PAPER = {
    "g18_wavelength": 1.3e-6,
    "g18_fpm_diameter_lod": 6.0,
    "g18_bump_fwhm_lod": 4.7,
    "g18_bump_amplitude_um": 2.22,
    "aplc_bump_fwhm_lod": 2.4,
    "aplc_bump_amplitude_um": 2.8,
    "piston_periods": 2.0,
    "piston_wavelengths_um": (0.975, 1.17, 1.3),
    "surface_wfe_at_half_visibility_nm": 200.0,
    "surface_height_at_half_visibility_nm": 100.0,
    "caption_surface_nm": 140.0,
    "visibility_tolerance": 0.075,
    "aplc_pinhole_to_pupil": 9.0,
}


def g18_config(**changes):
    """:class:`SCCConfig` of the section-2 (G18) set-up; ``changes`` override any field.

    lambda_0 = 1.3 um, SCC mask radius 3 lambda_0/D, bump 4.7 lambda_0/D FWHM and 2.22 um OPD,
    five wavelengths over a 1 % band (this paper, section 2.1). Other fields keep the
    package defaults (G18's static aberrations, pinhole at 1.6 D of 0.05 D).

    Parameters
    ----------
    **changes
        SCCConfig fields.

    Returns
    -------
    SCCConfig
    """
    base = {
        "wavelength": PAPER["g18_wavelength"],
        "fpm_iwa": PAPER["g18_fpm_diameter_lod"] / 2,
        "bump_fwhm": PAPER["g18_bump_fwhm_lod"],
        "bump_amplitude": PAPER["g18_bump_amplitude_um"] * 1e-6,
        "n_wavelengths": 5,
        "bandwidth": 0.01,
    }
    base.update(changes)
    return SCCConfig(**base)


class FPMSetup:
    """An optical train and its static aberrations, for mask studies.

    Parameters
    ----------
    config : SCCConfig
        Optical parameters (its ``fpm`` must be ``"scc"``).
    apodized : bool
        True: the prolate APLC apodizer (section 3); False: an unapodized Lyot
        coronagraph (G18, section 2).
    seed : int
        Seed of the static phase and amplitude screens (:func:`static_aberrations`).
    apodizer : ndarray, optional
        Reuse an apodizer (skips its computation; ``apodized`` is then ignored).

    Attributes
    ----------
    config : SCCConfig
    optics : OpticalTrain
    pupil_opd, pupil_amplitude : ndarray
        Static aberrations.
    """

    def __init__(self, config, apodized, seed=1, apodizer=None):
        if config.fpm != "scc":
            raise ValueError(f"config.fpm must be 'scc' for a mask study, got {config.fpm!r}")
        pupil = pupil_support(config)
        if apodizer is None:
            if apodized:
                x = (np.arange(config.n_pupil) - (config.n_pupil - 1) / 2) / config.n_pupil
                apodizer, _ = prolate_apodizer(pupil, x, config.fpm_iwa, config.fpm_sampling)
            else:
                apodizer = pupil
        self.config = config
        self.seed = seed
        self.optics = OpticalTrain(config, apodizer=apodizer)
        self.pupil_opd, self.pupil_amplitude = static_aberrations(config, pupil, np.random.default_rng(seed))

    def variant(self, **changes):
        """The same apodizer and static aberrations with some config fields changed.

        Parameters
        ----------
        **changes
            SCCConfig fields (not those that change the pupil sampling).

        Returns
        -------
        FPMSetup
        """
        return FPMSetup(dataclasses.replace(self.config, **changes), True, self.seed, self.optics.apodizer)

    def imager(self, lams, detector_magnification=False):
        """A :class:`MaskImager` of this set-up at wavelengths ``lams`` (m).

        Parameters
        ----------
        lams : array_like
            Wavelengths (m).
        detector_magnification : bool
            See :class:`MaskImager`; False is the paper's section-2 model.

        Returns
        -------
        MaskImager
        """
        return MaskImager(self.optics, lams, self.pupil_opd, self.pupil_amplitude, detector_magnification)

    def band(self, centre=None, bandwidth=None):
        """Wavelengths and weights of a band of ``config.n_wavelengths`` (default: the config's band).

        Parameters
        ----------
        centre : float, optional
            Central wavelength (m); default lambda_0.
        bandwidth : float, optional
            Fractional bandpass; default ``config.bandwidth`` (0 when monochromatic).

        Returns
        -------
        lams, weights : ndarray
        """
        c = self.config
        bw = (c.bandwidth if c.n_wavelengths > 1 else 0.0) if bandwidth is None else bandwidth
        return band_wavelengths(c.wavelength if centre is None else centre, bw, c.n_wavelengths)

    def mask_opd(self, surface_error=None, **changes):
        """Mask OPD map (m) on ``optics.fpm_u`` (:func:`~fastscc_ctrl.scc.optics.scc_fpm_opd`).

        Parameters
        ----------
        surface_error : ndarray, optional
            Extra OPD map (m) on the mask.
        **changes
            SCCConfig fields of the mask (``bump_fwhm``, ``bump_amplitude``, ``fpm_piston``).

        Returns
        -------
        ndarray, shape (n_f, n_f)
        """
        c = dataclasses.replace(self.config, **changes) if changes else self.config
        u = self.optics.fpm_u
        return scc_fpm_opd(u, u, c, surface_error, self.optics.pinhole_separation)

    @property
    def mask_inside(self):
        """Mask pixels inside the IWA, shape (n_f, n_f)."""
        u = self.optics.fpm_u
        return u[None, :] ** 2 + u[:, None] ** 2 <= self.config.fpm_iwa**2


def design_pistons(setup):
    """Piston offsets (m OPD) of the three mask designs p1, p0, pm1 of figure 2a.

    The same pattern (tilt + bump, :func:`scc_fpm_opd` with no piston) with the offsets

    * ``p1 = -min(pattern)``: the whole pattern at OPD >= 0 (one-sided, raised);
    * ``p0 = 0``: the pattern as designed, zero tilt at the mask centre;
    * ``pm1 = -max(pattern)``: the whole pattern at OPD <= 0 (one-sided, sunk: what an
      etch into the substrate gives, the grey-scale lithography design).

    Parameters
    ----------
    setup : FPMSetup

    Returns
    -------
    dict
        ``{"p1": float, "p0": 0.0, "pm1": float}``.
    """
    pattern = setup.mask_opd(fpm_piston=0.0)[setup.mask_inside]
    return {"p1": float(-pattern.min()), "p0": 0.0, "pm1": float(-pattern.max())}


def oscillation_periods(x, y, max_periods=None, n_grid=4000):
    """Number of periods of the dominant oscillation of ``y(x)`` over the span of ``x``.

    Least-squares fit of ``a + b cos(2 pi nu t) + c sin(2 pi nu t)`` (t = (x - x_0) / span) on a
    fine grid of ``nu`` (the Lomb-Scargle periodogram: Lomb 1976, Ap&SS 39, 447; Scargle
    1982, ApJ 263, 835), refined by a parabola through the best grid point.

    Parameters
    ----------
    x : ndarray, shape (n,)
        Sample positions (any order), n >= 4.
    y : ndarray, shape (n,)
        Samples.
    max_periods : float, optional
        Highest frequency searched (periods per span); default (n - 1) / 2 (Nyquist).
    n_grid : int
        Grid points in frequency.

    Returns
    -------
    float
        Periods over ``max(x) - min(x)``.
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    if x.shape != y.shape or x.ndim != 1 or x.size < 4:
        raise ValueError("x and y must be 1-D arrays of the same length >= 4")
    span = x.max() - x.min()
    t = (x - x.min()) / span
    hi = (x.size - 1) / 2 if max_periods is None else max_periods
    nu = np.linspace(0.25, hi, n_grid)
    yc = y - y.mean()
    arg = 2 * np.pi * nu[:, None] * t[None, :]
    basis = np.stack([np.ones_like(arg), np.cos(arg), np.sin(arg)], axis=-1)  # (n_nu, n, 3)
    gram = np.einsum("fni,fnj->fij", basis, basis)
    rhs = np.einsum("fni,n->fi", basis, yc)
    coef = np.linalg.solve(gram, rhs[..., None])[..., 0]
    power = np.einsum("fi,fi->f", coef, rhs)  # explained sum of squares
    j = int(np.clip(np.argmax(power), 1, nu.size - 2))
    p0, p1, p2 = power[j - 1:j + 2]
    denom = p0 - 2 * p1 + p2
    shift = 0.5 * (p0 - p2) / denom if denom != 0 else 0.0
    return float(nu[j] + np.clip(shift, -1, 1) * (nu[1] - nu[0]))


def half_crossing(x, y, level):
    """First ``x`` where ``y`` falls to ``level``, linearly interpolated (NaN if it never does).

    Parameters
    ----------
    x : ndarray, shape (n,)
        Increasing abscissae.
    y : ndarray, shape (..., n)
        Curves.
    level : float or ndarray, shape (...)
        Level per curve.

    Returns
    -------
    ndarray, shape (...)
    """
    x = np.asarray(x, dtype=float)
    y = np.asarray(y, dtype=float)
    level = np.broadcast_to(np.asarray(level, dtype=float), y.shape[:-1])
    below = y <= level[..., None]
    out = np.full(y.shape[:-1], np.nan)
    for idx in np.ndindex(y.shape[:-1]):
        hits = np.flatnonzero(below[idx])
        if hits.size == 0:
            continue
        i = hits[0]
        if i == 0:
            out[idx] = x[0]
            continue
        y0, y1 = y[idx][i - 1], y[idx][i]
        out[idx] = x[i - 1] + (level[idx] - y0) * (x[i] - x[i - 1]) / (y1 - y0)
    return out


@dataclass(frozen=True)
class BumpMap:
    """Fringe visibility over the bump's FWHM and amplitude, and its refined optimum.

    Parameters
    ----------
    fwhm : ndarray, shape (n_f,)
        FWHM grid (lambda_0/D).
    amplitude : ndarray, shape (n_a,)
        Amplitude grid (m OPD).
    visibility : ndarray, shape (n_a, n_f)
    best_fwhm, best_amplitude, best_visibility : float
        Refined optimum (lambda_0/D, m, -).
    paper_fwhm, paper_amplitude, paper_visibility : float
        The paper's values and the visibility this model gives there.
    """

    fwhm: np.ndarray
    amplitude: np.ndarray
    visibility: np.ndarray
    best_fwhm: float
    best_amplitude: float
    best_visibility: float
    paper_fwhm: float
    paper_amplitude: float
    paper_visibility: float

    def to_dict(self):
        """Plain-dict form (lists), e.g. for JSON.

        Returns
        -------
        dict
            Field name -> value, arrays as lists.
        """
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in dataclasses.asdict(self).items()}


def bump_map(setup, fwhm, amplitude, paper=(4.7, 2.22e-6), refine=True):
    """Fringe visibility over bump FWHM x amplitude, in the set-up's band; refined optimum.

    The visibility of a grid of masks (vectorised over the grid), then a bounded
    Nelder-Mead search (Nelder & Mead 1965; scipy ``minimize``) from the best grid point;
    the optimum is the best of every point evaluated (grid, search, the paper's point).

    Parameters
    ----------
    setup : FPMSetup
    fwhm : array_like
        FWHM grid (lambda_0/D), >= 2 values > 0.
    amplitude : array_like
        Amplitude grid (m OPD), >= 2 values >= 0.
    paper : (float, float)
        The paper's optimum (lambda_0/D, m), evaluated too.
    refine : bool
        Run the Nelder-Mead refinement.

    Returns
    -------
    BumpMap
    """
    fwhm, amplitude = check_bump_grids(fwhm, amplitude)
    lams, w = setup.band()
    imager = setup.imager(lams)
    maps = [setup.mask_opd(bump_fwhm=float(f), bump_amplitude=float(a)) for a in amplitude for f in fwhm]
    vis = imager.visibilities(np.asarray(maps), w[None])[:, 0].reshape(amplitude.size, fwhm.size)

    def fv(f, a):
        return float(imager.visibilities(setup.mask_opd(bump_fwhm=float(f), bump_amplitude=float(a))[None],
                                         w[None])[0, 0])

    best = refine_bump_optimum(fv, fwhm, amplitude, vis, maxfev=80) if refine else grid_optimum(fwhm, amplitude, vis)
    v_paper = fv(*paper)
    if v_paper > best[2]:  # every evaluated point is a candidate
        best = (paper[0], paper[1], v_paper)
    return BumpMap(fwhm, amplitude, vis, float(best[0]), float(best[1]), float(best[2]),
                   float(paper[0]), float(paper[1]), v_paper)


@dataclass(frozen=True)
class BandScan:
    """Fringe visibility against bandpass for mask designs that differ by a piston (figure 2b).

    Parameters
    ----------
    band_percent : ndarray, shape (n_b,)
        Delta lambda / lambda_0 x 100.
    pistons : dict
        Design name -> piston offset (m OPD).
    visibility : dict
        Design name -> ndarray, shape (n_b,).
    """

    band_percent: np.ndarray
    pistons: dict
    visibility: dict

    def to_dict(self):
        """Plain-dict form (lists), e.g. for JSON.

        Returns
        -------
        dict
            Field name -> value, arrays as lists.
        """
        return {"band_percent": self.band_percent.tolist(), "pistons": dict(self.pistons),
                "visibility": {k: v.tolist() for k, v in self.visibility.items()}}


def band_scan(setup, band_percent, pistons, detector_magnification=False):
    """Fringe visibility of each design against bandpass, ``config.n_wavelengths`` per band.

    All bands' wavelengths are propagated in one :class:`MaskImager`; each band is a
    weighted sum over them (weights 1 / n in its own block).

    Parameters
    ----------
    setup : FPMSetup
    band_percent : array_like
        Bandpasses (percent of lambda_0), each in [0, 50).
    pistons : dict
        Design name -> piston (m OPD), e.g. :func:`design_pistons`.
    detector_magnification : bool
        False: the paper's model (no magnification in the detector plane); True: a
        physical detector, where the image also magnifies with wavelength.

    Returns
    -------
    BandScan
    """
    band_percent = np.asarray(band_percent, dtype=float)
    if band_percent.ndim != 1 or np.any((band_percent < 0) | (band_percent >= 50)):
        raise ValueError("band_percent must be a 1-D array of values in [0, 50)")
    n = setup.config.n_wavelengths
    lams = np.concatenate([setup.band(bandwidth=b / 100)[0] for b in band_percent])
    weights = np.kron(np.eye(band_percent.size), np.full((1, n), 1.0 / n))
    maps = np.asarray([setup.mask_opd(fpm_piston=float(p)) for p in pistons.values()])
    vis = setup.imager(lams, detector_magnification).visibilities(maps, weights)
    return BandScan(band_percent, dict(pistons), {k: vis[i] for i, k in enumerate(pistons)})


@dataclass(frozen=True)
class PistonScan:
    """Fringe visibility against extra piston below a design's piston (figure 2c).

    Parameters
    ----------
    extra_piston : ndarray, shape (n_p,)
        Extra OPD (m, <= 0) added to ``base_piston``.
    base_piston : float
        The design's piston (m).
    centres : ndarray, shape (n_c,)
        Band centres (m); each band has the set-up's bandwidth.
    visibility : ndarray, shape (n_c, n_p)
    periods : ndarray, shape (n_c,)
        Oscillation periods over the scan (:func:`oscillation_periods`).
    expected_periods : ndarray, shape (n_c,)
        ``span / centre``: a piston of one wave at the band centre is invisible.
    pinhole_energy, pupil_energy : ndarray, shape (n_c,)
        Energy through the pinhole and the Lyot pupil (fraction of the entrance flux) of the
        design itself (no extra piston) in each band.
    """

    extra_piston: np.ndarray
    base_piston: float
    centres: np.ndarray
    visibility: np.ndarray
    periods: np.ndarray
    expected_periods: np.ndarray
    pinhole_energy: np.ndarray
    pupil_energy: np.ndarray

    def to_dict(self):
        """Plain-dict form (lists), e.g. for JSON.

        Returns
        -------
        dict
            Field name -> value, arrays as lists.
        """
        return {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in dataclasses.asdict(self).items()}


def piston_scan(setup, base_piston, centres, n_steps=48, span_rad=4 * np.pi):
    """Fringe visibility against extra negative piston, over ``span_rad`` of phase at lambda_0.

    The extra OPD runs over ``[0, -span_rad lambda_0 / (2 pi))`` (endpoint excluded, so a
    periodic curve has whole periods on the grid). A uniform piston inside the IWA changes the
    phase between the light the mask sends to the pinhole and the light diffracted into the
    Lyot pupil; monochromatic images are periodic in it with period lambda (a piston of one
    wave is invisible), so over a 4 pi span at lambda_0 the visibility at band centre lambda
    has ``2 lambda_0 / lambda`` periods.

    Parameters
    ----------
    setup : FPMSetup
    base_piston : float
        The design's piston (m), e.g. ``design_pistons(setup)["pm1"]``.
    centres : array_like
        Band centres (m), each band of ``config.bandwidth`` and ``n_wavelengths``.
    n_steps : int
        Pistons in the scan, >= 8.
    span_rad : float
        Span of the scan in radians of phase at lambda_0, > 0.

    Returns
    -------
    PistonScan
    """
    if not (isinstance(n_steps, (int, np.integer)) and n_steps >= 8):
        raise ValueError(f"n_steps must be an integer >= 8, got {n_steps!r}")
    if not span_rad > 0:
        raise ValueError(f"span_rad must be > 0, got {span_rad}")
    centres = np.atleast_1d(np.asarray(centres, dtype=float))
    lam0 = setup.config.wavelength
    span = span_rad * lam0 / (2 * np.pi)
    extra = -np.arange(n_steps) * span / n_steps
    n = setup.config.n_wavelengths
    lams = np.concatenate([setup.band(centre=c)[0] for c in centres])
    weights = np.kron(np.eye(centres.size), np.full((1, n), 1.0 / n))
    maps = np.asarray([setup.mask_opd(fpm_piston=float(base_piston + e)) for e in extra])
    imager = setup.imager(lams)
    vis = imager.visibilities(maps, weights).T
    ph, pu = imager.lyot_energies(maps[:1], weights)
    # Whole scan span (n_steps samples over span): the fit's t runs over (n-1)/n of it.
    periods = np.array([oscillation_periods(-extra, v) for v in vis]) * n_steps / (n_steps - 1)
    return PistonScan(extra, float(base_piston), centres, vis, periods, span / centres, ph[0], pu[0])


@dataclass(frozen=True)
class SurfaceScan:
    """Fringe visibility against mask surface WFE over random power-law maps (figure 3).

    Parameters
    ----------
    wfe_rms : ndarray, shape (n_w,)
        WFE rms (m OPD) over the mask (inside the IWA, piston removed).
    visibility : ndarray, shape (n_maps, n_w)
    wfe_at_half : ndarray, shape (n_maps,)
        WFE (m) at which each map's visibility falls to half its zero-WFE value (NaN: never).
    exponent : float
        PSD exponent of the maps.
    piston : float
        The design's piston (m).
    """

    wfe_rms: np.ndarray
    visibility: np.ndarray
    wfe_at_half: np.ndarray
    exponent: float
    piston: float

    @property
    def median_wfe_at_half(self):
        """Median over the maps of :attr:`wfe_at_half` (m)."""
        return float(np.nanmedian(self.wfe_at_half))

    def to_dict(self):
        """Plain-dict form (lists), e.g. for JSON.

        Returns
        -------
        dict
            Field name -> value, arrays as lists.
        """
        d = {k: (v.tolist() if isinstance(v, np.ndarray) else v) for k, v in dataclasses.asdict(self).items()}
        d["median_wfe_at_half"] = self.median_wfe_at_half
        return d


def surface_scan(setup, piston, wfe_rms, n_maps, seed=0, exponent=2.0):
    """Fringe visibility against the WFE of random power-law mask maps, in the set-up's band.

    Each map is a :func:`power_law_screen` on the mask grid with PSD ~ k^-exponent, unit rms
    over the mask (piston removed there), scaled to each WFE; all (map, WFE) pairs are one
    batch.

    Parameters
    ----------
    setup : FPMSetup
    piston : float
        Design piston (m).
    wfe_rms : array_like
        Increasing WFE rms values (m OPD), the first 0.
    n_maps : int
        Number of random maps, >= 1.
    seed : int
        Seed of the maps.
    exponent : float
        PSD exponent (the paper: 2).

    Returns
    -------
    SurfaceScan
    """
    wfe_rms = np.asarray(wfe_rms, dtype=float)
    if wfe_rms.ndim != 1 or wfe_rms.size < 2 or wfe_rms[0] != 0 or np.any(np.diff(wfe_rms) <= 0):
        raise ValueError("wfe_rms must be an increasing 1-D array starting at 0 (m)")
    if not (isinstance(n_maps, (int, np.integer)) and n_maps >= 1):
        raise ValueError(f"n_maps must be an integer >= 1, got {n_maps!r}")
    rng = np.random.default_rng(seed)
    n_f = setup.optics.fpm_u.size
    inside = setup.mask_inside.astype(float)
    unit = np.stack([power_law_screen(n_f, exponent, 1.0, rng, inside) for _ in range(n_maps)])
    base = setup.mask_opd(fpm_piston=float(piston))
    maps = base[None, None] + wfe_rms[None, :, None, None] * unit[:, None]
    lams, w = setup.band()
    vis = setup.imager(lams).visibilities(maps.reshape(-1, n_f, n_f), w[None])[:, 0].reshape(n_maps, -1)
    half = half_crossing(wfe_rms, vis, vis[:, 0] / 2)
    return SurfaceScan(wfe_rms, vis, half, float(exponent), float(piston))


@dataclass(frozen=True)
class PinholeTradeoff:
    """Pinhole diameter against the light it passes, fringe visibility and its PSF floor.

    Parameters
    ----------
    diameter : ndarray, shape (n,)
        Pinhole diameters (D).
    ratio : ndarray, shape (n,)
        Energy through the pinhole / energy through the Lyot pupil.
    visibility : ndarray, shape (n,)
        Fringe visibility.
    floor_mean, floor_max, floor_5sigma : ndarray, shape (n,)
        Mean, maximum and 5-sigma contrast (:func:`contrast_5sigma`) of the pinhole-only
        image over the dark hole, in units of the unocculted PSF peak: what the pinhole's own
        light leaves once the star's speckles are corrected (the DM does not modulate it).
    """

    diameter: np.ndarray
    ratio: np.ndarray
    visibility: np.ndarray
    floor_mean: np.ndarray
    floor_max: np.ndarray
    floor_5sigma: np.ndarray

    def to_dict(self):
        """Plain-dict form (lists), e.g. for JSON.

        Returns
        -------
        dict
            Field name -> value, arrays as lists.
        """
        return {k: v.tolist() for k, v in dataclasses.asdict(self).items()}

    def largest_for_floor(self, target, metric="floor_5sigma"):
        """Largest pinhole diameter (D) of the scan, from the smallest up, whose floor stays <= ``target``.

        Log-interpolated between the last diameter below the target and the next one;
        NaN if even the smallest diameter is above it.

        Parameters
        ----------
        target : float
            Contrast (> 0).
        metric : {"floor_5sigma", "floor_mean", "floor_max"}
            Which floor.

        Returns
        -------
        float
        """
        if not target > 0:
            raise ValueError(f"target must be > 0, got {target}")
        if metric not in ("floor_5sigma", "floor_mean", "floor_max"):
            raise ValueError(f"metric must be floor_5sigma, floor_mean or floor_max, got {metric!r}")
        lf = np.log(getattr(self, metric))
        lt = np.log(target)
        above = np.flatnonzero(lf > lt)
        if above.size == 0:
            return float(self.diameter[-1])
        j = above[0]
        if j == 0:
            return float("nan")
        t = (lt - lf[j - 1]) / (lf[j] - lf[j - 1])
        return float(self.diameter[j - 1] + t * (self.diameter[j] - self.diameter[j - 1]))


def pinhole_tradeoff(setup, diameters):
    """Pinhole / pupil energy, fringe visibility and pinhole PSF floor against pinhole diameter.

    Each diameter is a :meth:`FPMSetup.variant` (same apodizer and aberrations), imaged in the
    set-up's band; the floor is the pinhole-only image over the dark hole (``dark_hole``,
    ``dark_hole_size``, outside ``effective_iwa``) over the unocculted PSF peak. The
    pinhole's image is an Airy pattern of first null ``1.22 / d`` lambda/D, so its floor
    rises with d (G18 section 2; Mazoyer et al. 2013, section 2).

    Parameters
    ----------
    setup : FPMSetup
    diameters : array_like
        Pinhole diameters (D), each in (0, 0.2].

    Returns
    -------
    PinholeTradeoff
    """
    diameters = np.asarray(diameters, dtype=float)
    lams, w = setup.band()
    out = []
    for d in diameters:
        s = setup.variant(pinhole_diameter=float(d))
        imager = s.imager(lams)
        opd = s.mask_opd()[None]
        ph, pu = imager.lyot_energies(opd, w[None])
        img = imager.images(opd, w[None])[0, 0]
        pin = imager.images(opd, w[None], part="pinhole")[0, 0]
        peak = imager.reference_psf(w[None])[0].max()
        c = s.config
        dh = dark_hole_mask(s.optics.u_det, c.dark_hole_size, c.dark_hole == "half", c.effective_iwa)
        out.append((ph[0, 0] / pu[0, 0], fringe_visibilities(img, imager), pin[dh].mean() / peak,
                    pin[dh].max() / peak, contrast_5sigma(pin, peak, dh)))
    return PinholeTradeoff(diameters, *(np.array(col) for col in zip(*out)))


def bump_convention(setup):
    """Energy through the pinhole and the Lyot pupil with no bump, the bump read as OPD, and as a surface.

    Reading ``bump_amplitude`` as the height of a reflective surface doubles its OPD.

    Parameters
    ----------
    setup : FPMSetup

    Returns
    -------
    dict
        ``{"none" | "opd" | "surface": {"pinhole": float, "pupil": float, "visibility": float}}``.
    """
    a = setup.config.bump_amplitude
    lams, w = setup.band()
    imager = setup.imager(lams)
    maps = np.asarray([setup.mask_opd(bump_amplitude=x) for x in (0.0, a, 2 * a)])
    ph, pu = imager.lyot_energies(maps, w[None])
    vis = imager.visibilities(maps, w[None])
    return {k: {"pinhole": float(ph[i, 0]), "pupil": float(pu[i, 0]), "visibility": float(vis[i, 0])}
            for i, k in enumerate(("none", "opd", "surface"))}


#: Grids of the full study and of ``quick`` (a reduced run for the test suite).
_SETTINGS = {
    "full": {
        "overrides": {},
        "g18_fwhm": np.arange(1.0, 8.01, 0.5),
        "aplc_fwhm": np.arange(0.5, 5.01, 0.5),
        "amplitude": np.arange(0.0, 4.01e-6, 0.25e-6),
        "band_percent": np.array([0, 1, 2, 4, 6, 8, 10, 12, 14, 16, 18, 20.0]),
        "piston_steps": 64,
        "wfe_rms": np.arange(0.0, 801e-9, 25e-9),
        "n_maps": 12,
        "pinholes": np.round(np.arange(0.02, 0.2001, 0.01), 3),
    },
    "quick": {
        "overrides": {"n_pupil": 64, "fpm_sampling": 8, "detector_sampling": 5, "detector_radius": 14.0,
                      "dark_hole_size": 10.0, "effective_iwa": 3.0},
        "g18_fwhm": np.array([2.0, 3.5, 5.0, 6.5]),
        "aplc_fwhm": np.array([0.5, 1.5, 2.5]),
        "amplitude": np.array([0.0, 1e-6, 2e-6, 3e-6]),
        "band_percent": np.array([0, 10, 20.0]),
        "piston_steps": 16,
        "wfe_rms": np.arange(0.0, 601e-9, 100e-9),
        "n_maps": 3,
        "pinholes": np.array([0.05, 0.1, 0.15]),
    },
}


@dataclass(frozen=True)
class FPMStudy:
    """All results of :func:`run_fpm_study`.

    Parameters
    ----------
    quick : bool
        Reduced grids and sampling.
    g18, aplc : SCCConfig
        The two set-ups.
    pistons : dict
        :func:`design_pistons` of the G18 set-up, plus the alternative readings
        ``p1_wave`` (+lambda_0), ``pm1_wave`` (-lambda_0) and ``flush`` (-bump amplitude).
    bump_g18, bump_aplc : BumpMap
    convention : dict
        :func:`bump_convention` of the G18 set-up.
    band, band_magnified : BandScan
        Without (the paper's model) and with magnification in the detector plane.
    piston : PistonScan
    surface : SurfaceScan
    pinhole_aplc, pinhole_g18 : PinholeTradeoff
    profiles : (ndarray, dict)
        x (lambda_0/D) across the mask and each design's OPD (m) along y = 0.
    wall_s : dict
        Wall time (s) of each study.
    """

    quick: bool
    g18: SCCConfig
    aplc: SCCConfig
    pistons: dict
    bump_g18: BumpMap
    bump_aplc: BumpMap
    convention: dict
    band: BandScan
    band_magnified: BandScan
    piston: PistonScan
    surface: SurfaceScan
    pinhole_aplc: PinholeTradeoff
    pinhole_g18: PinholeTradeoff
    profiles: tuple
    wall_s: dict

    def checks(self):
        """What the study asserts about itself, each a bool.

        * ``piston_periodic``: the 4 pi scan at lambda_0 has 2 periods, within 0.05 (a 1 %
          band mixes periods within +-0.5 % of lambda_0, i.e. +-0.01 period, plus the fit's
          error on a sampled sinusoid);
        * ``p0_not_worse_than_pm1``: at the widest band p0's visibility >= pm1's.

        Returns
        -------
        dict
        """
        i0 = int(np.argmin(np.abs(self.piston.centres - self.g18.wavelength)))
        return {
            "piston_periodic": bool(abs(self.piston.periods[i0] - 2.0) < 0.05),
            "p0_not_worse_than_pm1": bool(self.band.visibility["p0"][-1] >= self.band.visibility["pm1"][-1]),
        }

    def summary(self):
        """The study's numbers as a JSON-ready dict (the keys of ``sims/fpm_study.py --json``).

        Returns
        -------
        dict
        """
        i0 = int(np.argmin(np.abs(self.piston.centres - self.g18.wavelength)))
        s = self.surface
        half = s.wfe_at_half[np.isfinite(s.wfe_at_half)] * 1e9
        return {
            "quick": self.quick,
            "band_percent": self.band.band_percent.tolist(),
            "visibility_vs_band": {k: self.band.visibility[k].tolist() for k in ("p1", "p0", "pm1")},
            "visibility_vs_band_alternatives": {k: v.tolist() for k, v in self.band.visibility.items()
                                                if k not in ("p1", "p0", "pm1")},
            "visibility_vs_band_detector_magnified": {k: v.tolist() for k, v in self.band_magnified.visibility.items()},
            "design_pistons_um": {k: v * 1e6 for k, v in self.pistons.items()},
            "piston_periods": float(self.piston.periods[i0]),
            "piston_periods_by_wavelength": {f"{c * 1e6:.3f}": float(p)
                                             for c, p in zip(self.piston.centres, self.piston.periods)},
            "surface_wfe_at_half_visibility_nm": s.median_wfe_at_half * 1e9,
            "surface_wfe_at_half_visibility_range_nm": [float(half.min()), float(half.max())] if half.size else None,
            "surface_maps_never_halved": int(np.sum(~np.isfinite(s.wfe_at_half))),
            "bump_optimum_g18": {"fwhm_lod": self.bump_g18.best_fwhm, "amplitude_um": self.bump_g18.best_amplitude * 1e6,
                                 "visibility": self.bump_g18.best_visibility,
                                 "visibility_at_paper_values": self.bump_g18.paper_visibility},
            "bump_optimum_aplc": {"fwhm_lod": self.bump_aplc.best_fwhm,
                                  "amplitude_um": self.bump_aplc.best_amplitude * 1e6,
                                  "visibility": self.bump_aplc.best_visibility,
                                  "visibility_at_paper_values": self.bump_aplc.paper_visibility},
            "bump_convention_g18": self.convention,
            "pinhole_tradeoff_aplc": self.pinhole_aplc.to_dict(),
            "pinhole_tradeoff_g18": self.pinhole_g18.to_dict(),
            "checks": self.checks(),
            "wall_s": dict(self.wall_s),
        }


def run_fpm_study(quick=False, seed=1, map_seed=0):
    """Run every study of this module on the G18 and section-3 set-ups.

    Parameters
    ----------
    quick : bool
        Reduced grids and a coarser sampling (n_pupil 64, 8 mask and 5 detector samples per
        lambda_0/D) for the test suite.
    seed : int
        Seed of the static pupil aberrations.
    map_seed : int
        Seed of the random mask surface maps.

    Returns
    -------
    FPMStudy
    """
    st = _SETTINGS["quick" if quick else "full"]
    wall = {}
    t = time.perf_counter()
    g18 = FPMSetup(g18_config(**st["overrides"]), apodized=False, seed=seed)
    aplc = FPMSetup(SCCConfig(**st["overrides"]), apodized=True, seed=seed)
    wall["setups"] = time.perf_counter() - t

    def timed(name, fn, *args, **kwargs):
        t0 = time.perf_counter()
        out = fn(*args, **kwargs)
        wall[name] = time.perf_counter() - t0
        return out

    pistons = design_pistons(g18)
    lam0 = g18.config.wavelength
    pistons.update({"p1_wave": lam0, "pm1_wave": -lam0, "flush": -g18.config.bump_amplitude})
    bump_g = timed("bump_g18", bump_map, g18, st["g18_fwhm"], st["amplitude"],
                   paper=(PAPER["g18_bump_fwhm_lod"], PAPER["g18_bump_amplitude_um"] * 1e-6))
    bump_a = timed("bump_aplc", bump_map, aplc, st["aplc_fwhm"], st["amplitude"],
                   paper=(PAPER["aplc_bump_fwhm_lod"], PAPER["aplc_bump_amplitude_um"] * 1e-6))
    conv = timed("convention", bump_convention, g18)
    band = timed("band", band_scan, g18, st["band_percent"], pistons)
    designs = {k: pistons[k] for k in ("p1", "p0", "pm1")}
    band_mag = timed("band_magnified", band_scan, g18, st["band_percent"], designs, detector_magnification=True)
    centres = np.array(PAPER["piston_wavelengths_um"]) * 1e-6
    pist = timed("piston", piston_scan, g18, pistons["pm1"], centres, st["piston_steps"])
    surf = timed("surface", surface_scan, g18, pistons["pm1"], st["wfe_rms"], st["n_maps"], map_seed)
    ph_a = timed("pinhole_aplc", pinhole_tradeoff, aplc, st["pinholes"])
    ph_g = timed("pinhole_g18", pinhole_tradeoff, g18, st["pinholes"])
    u = np.linspace(-1.2, 1.2, 481) * g18.config.fpm_iwa
    profiles = (u, {k: scc_fpm_opd(u, np.zeros(1), dataclasses.replace(g18.config, fpm_piston=p), None,
                                   g18.optics.pinhole_separation)[0] for k, p in pistons.items()})
    return FPMStudy(bool(quick), g18.config, aplc.config, pistons, bump_g, bump_a, conv, band, band_mag, pist, surf,
                    ph_a, ph_g, profiles, wall)
