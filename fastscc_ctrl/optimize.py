"""From telemetry to a gain map: the whole of Gerard et al. 2018 section 3.2.1, steps 1-4.

:func:`optimize_gains` takes open- or closed-loop modal telemetry, estimates each mode's
(pseudo) open-loop PSD, chooses the gain (and leak) minimising paper eq. 2 within the
stability margins, checks every mode's loop, and returns a :class:`~fastscc_ctrl.gainmap.GainMap`.

Defaults, and why:

- The PSD comes from the package's one pipeline (:func:`~fastscc_ctrl.spectra.open_loop_spectrum`)
  with its default estimator, the whole-record sine multitaper, which resolves 1/(N T); the
  known-truth comparison with the paper's 256-frame Welch segments (``nperseg=256``) is in
  ``reports/gains`` (``python sims/gains_report.py``) and ``tests/test_gains_truth.py``.
- The cost is minimised in the discrete model, where the integral of |H_rej|^2 - |H_n|^2
  over the band is the constant f_n for every gain, so that J(g) = E[residual] + sigma_n^2
  exactly (Gendron & Léna 1994): its minimiser is the least frame-averaged residual, noise
  included. In the hybrid model (``model="hybrid"``, the paper's) the identity drifts with
  the gain (0.70 at tau = 0), which biases noisy modes.
- A mode is switched off (gain 0, FLAG_SWITCHED_OFF) when its best gain lowers the measured
  variance J(0) = integral of PSD by less than ``search.min_improvement`` of J(0) (default
  0.01 %) or by less than ``search.min_significance`` (default 1) standard errors of that
  estimate (:func:`~fastscc_ctrl.gains.improvement_standard_error`): in the discrete model
  J(0) - J(g) is exactly the residual saved, so control is kept only where the data show
  that it helps. One standard error is the threshold that keeps every mode of the
  known-truth cases near its open-loop residual at worst without switching off modes that
  control still helps (the comparison of thresholds: ``reports/gains``).
- Optical gain G (scalar or per mode): the loop gain is G g. The optimiser works on the
  loop gain k (its minimiser does not depend on the PSD's scale, so the measured PSD is
  used as is), the margins and bounds apply to k, and the map holds g = k / G. The PSD kept
  for reports is in the units of the true wavefront, PSD_meas / G^2.

What ``combine="amplitude"`` does to the gains: the amplitude A = sqrt(c^2 + s^2) of a pair
loses the pair's phase. Where the signal dominates, A ~ |phi| + n_par: the fluctuation of
the amplitude of a two-component Gaussian signal has variance (2 - pi/2) sigma_phi^2 =
0.43 sigma_phi^2 (Rayleigh statistics) against 2 sigma_phi^2 in the summed PSD, while the
noise enters through its one component along the signal, sigma_n^2 against 2 sigma_n^2: the
SNR the optimiser sees is 0.43 x the pair's. Where the noise dominates, A is the noise's
Rayleigh amplitude and the signal enters only at second order. Either way the noise of an
amplitude is neither additive nor white, the apparent SNR is too low, and the gains of
faint modes come out too low (``tests/test_gains_options.py`` measures it against the summed
pair's map at SNR <= 1). :func:`optimize_gains` warns when
``combine="amplitude"``; ``"sum"`` (the default) is the pair's exact PSD.
"""

import math
import numbers
import warnings

import numpy as np

from ._version import __version__
from .controllers import LeakyIntegrator, LinearController
from .dropouts import DEFAULT_MAX_GAP, DROPOUT_MODES, fill_dropouts, fill_series
from .gainmap import (FLAG_LOW_SNR, FLAG_MARGIN_BOUND, FLAG_MASKED, FLAG_NO_SIGNAL, FLAG_SWITCHED_OFF,
                      GainMap, now_utc)
from .crossings import golden_section_min
from .gains import (GainSearch, cost_curves_diag, gain_grid, improvement_standard_error, minimize_cost,
                    rejection_coefficients)
from .sensor_noise import AffineNoise
from .identify import fit_ar_noise
from .limits import model_residual
from .loop import LoopModel, Plant
from .margins import crossover_margins, is_stable, margin_limited_gain
from .psd import DEFAULT_TAPERS
from .spectra import POL_METHODS, Estimator, open_loop_spectrum
from .science import ScienceSpectra, minimize_science_cost

__all__ = ["optimize_gains", "model_gains", "DEFAULT_LEAKS", "POL_METHODS", "OBJECTIVES", "SPECTRA"]

#: Leak grid of the leaky controller's joint optimisation.
DEFAULT_LEAKS = tuple(np.round(np.linspace(0.9, 1.0, 11), 10))
#: What the gains minimise: the frame-averaged residual (paper eq. 2) or the science image's.
OBJECTIVES = ("frame", "science")


def _mode_array(value, shape, name):
    arr = np.asarray(value, dtype=float)
    if arr.ndim and arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}, expected the mode layout {shape}")
    return np.broadcast_to(arr, shape)


def _split(series):
    return series if isinstance(series, tuple) else (series,)


#: What ``optimize_gains`` minimises eq. 2 on.
SPECTRA = ("measured", "model")


def model_gains(model, plant, leak, gain_min, gain_max, n_grid=64):
    """Per-mode gain of g / (1 - l z^-1) minimising the exact frame residual on a model.

    Parameters
    ----------
    model : ARNoiseModel
        AR(n) + noise of every mode (M,).
    plant : Plant
        The sampled loop (discrete model).
    leak : float
        Leak l in (0, 1].
    gain_min, gain_max : float
        The gain bounds (the margins' bound above).
    n_grid : int
        Grid gains (:func:`fastscc_ctrl.gains.gain_grid`) before the golden-section refinement
        between the grid minimum's neighbours.

    Returns
    -------
    gains, costs : ndarray (M,)
        The optimum and :func:`fastscc_ctrl.limits.model_residual` there.
    """
    m = model.n_modes

    def cost(g):
        return model_residual(LoopModel(plant, LeakyIntegrator(g, leak)), model)

    grid = gain_grid(gain_min, gain_max, n_grid)
    values = np.stack([cost(np.full(m, g)) for g in grid])  # a loop over grid gains, all modes each
    return _refine(cost, grid, values)


def _refine(cost, grid, values):
    """Each mode's minimum of ``cost`` (per-mode gains -> costs): golden-section search between
    the neighbours of its grid minimum (``values`` (G, M) on ``grid``), kept where it beats the
    grid point; returns the gains and costs."""
    k = np.argmin(values, axis=0)
    at = values[k, np.arange(values.shape[1])]
    g, j = golden_section_min(cost, grid[np.maximum(k - 1, 0)], grid[np.minimum(k + 1, grid.size - 1)], 60)
    better = at < j
    return np.where(better, grid[k], g), np.where(better, at, j)


def _law_parts(f, w, coeffs, g):
    """a(g) weights and b(g) of :func:`noise_law_gains` for per-mode gains g (M,) or a grid
    (G,) broadcast against the modes: ``(w A / D (K, ·), b (·))``."""
    a_c, b_c, c_c = coeffs
    level = 1.0 / w.sum()  # white PSD level of unit variance
    den = a_c[:, None] + 2 * g[None, :] * b_c[:, None] + g[None, :] ** 2 * c_c[:, None]
    hn = level * (w[:, None] * g[None, :] ** 2 * c_c[:, None] / den).sum(axis=0)
    return w[:, None] * a_c[:, None] / den, hn


def _law_residual(a, b, floor, other, own):
    """J = (a + b (floor + other)) / (1 - b own), infinite where b own >= 1."""
    with np.errstate(divide="ignore", invalid="ignore"):
        j = (a + b * (floor + other)) / (1 - b * own)
    return np.where(b * own < 1, j, np.inf)


def noise_law_gains(f, weights, s_phi, coeffs, floor, own, other, gain_min, gain_max, n_grid=64, fixed=None):
    """Per-mode gain minimising the self-consistent frame residual under a noise law.

    With the law's own-mode term sigma^2 = floor + other + own J (:mod:`fastscc_ctrl.sensor_noise`),
    the residual of g / (1 - l z^-1) is J(g) = (a(g) + b(g) (floor + other)) / (1 - b(g) own),
    a(g) = int S_phi |H_rej|^2, b(g) = int |H_n|^2 / f_n (unit white noise), |H_rej|^2 =
    A / (A + 2 g B + g^2 C) and |H_n|^2 = g^2 C / (A + 2 g B + g^2 C)
    (:func:`fastscc_ctrl.gains.rejection_coefficients`); infinite where b(g) own >= 1 (the noise
    would feed itself without bound).

    Parameters
    ----------
    f, weights : ndarray (K,)
        Frequencies (Hz) and quadrature weights (Hz; weights @ psd = variance).
    s_phi : ndarray (K, M)
        The turbulence PSD (the measured one less the recorded noise's white floor).
    coeffs : tuple of ndarray (K,)
        From :func:`fastscc_ctrl.gains.rejection_coefficients` (the leak chosen).
    floor, own, other : ndarray (M,)
        alpha, B_ii and sum_{j != i} B_ij J_j of the law.
    gain_min, gain_max : float
    n_grid : int
    fixed : ndarray (M,), optional
        Each mode's gain, given: no search, J and the noise at these gains.

    Returns
    -------
    gains, residual, noise : ndarray (M,)
        The optimum (or ``fixed``), J there and the noise variance there.
    """
    w = np.asarray(weights, dtype=float)

    def cost(g):
        rej_m, hn_m = _law_parts(f, w, coeffs, g)
        return _law_residual(np.einsum("km,km->m", s_phi, rej_m), hn_m, floor, other, own)

    if fixed is not None:
        g = np.asarray(fixed, dtype=float)
        j = cost(g)
    else:
        grid = gain_grid(gain_min, gain_max, n_grid)
        rej, hn = _law_parts(f, w, coeffs, grid)  # (K, G), (G,)
        values = _law_residual((s_phi.T @ rej).T, hn[:, None], floor, other, own)  # (G, M)
        g, j = _refine(cost, grid, values)
    return g, j, floor + other + own * j


def optimize_gains(coeffs, plant, controller="integrator", nperseg=None,
                   combine="sum", search=None, leaks=DEFAULT_LEAKS, closed_loop_gain=None,
                   closed_loop_leak=1.0, commands=None, pol_method="time", mask=None,
                   objective="frame", n_tapers=DEFAULT_TAPERS, optical_gain=1.0,
                   dropouts="error", max_gap=DEFAULT_MAX_GAP, spectrum="measured", noise=None,
                   constant=None):
    """Optimise a gain (and leak) per mode from telemetry.

    Parameters
    ----------
    coeffs : ndarray (n_frames, ...) or tuple (cos, sin)
        Modal telemetry, time on axis 0; a (cos, sin) tuple for Fourier-mode pairs.
    plant : Plant
        Frame period, loop delay and the loop model of the optimisation and the reported
        margins (module docstring: the discrete model, :class:`~fastscc_ctrl.loop.Plant`'s
        default, is the one in which eq. 2 is the true residual).
    controller : {"integrator", "leaky"}
        ``leaky`` optimises gain and leak jointly (leak on ``leaks``).
    nperseg : int, optional
        Welch segment length (256: the paper's estimator); None (default): the whole-record
        multitaper PSD with ``n_tapers`` sine tapers.
    combine : {"sum", "amplitude"}
        PSD of a cos/sin pair (:func:`~fastscc_ctrl.psd.mode_psd`).
    search : GainSearch, optional
        Gain bounds and margins (default: GainSearch()).
    leaks : tuple of float
        Candidate leaks of the leaky controller.
    closed_loop_gain : float or ndarray or LinearController, optional
        The telemetry is closed-loop, taken with this integrator gain (map), or with this
        controller (any :class:`~fastscc_ctrl.controllers.LinearController`, one per mode);
        it is turned into pseudo open-loop data first.
    closed_loop_leak : float or ndarray
        Leak of that closed loop.
    commands : ndarray or tuple, optional
        Recorded DM commands of the closed loop (same layout as ``coeffs``).
    pol_method : {"time", "psd"}
        Pseudo open-loop reconstruction without recorded commands
        (:mod:`fastscc_ctrl.gains`).
    mask : ndarray of bool, optional
        Mode layout; True = not controlled (gain 0).
    objective : {"frame", "science"}
        ``frame`` (default) minimises paper eq. 2 in ``model`` (the telemetry's
        frame-averaged residual); ``science`` minimises the within-frame residual a science
        exposure integrates, exact in the sampled loop (:mod:`fastscc_ctrl.science`,
        power-law model above f_n; ``model`` then only bounds the gains). Eq. 2 is the
        default because the science objective loses annular contrast in the SCC closed loop
        (``reports/synthesis/README.md``; the modal comparison: ``reports/gains``).
    n_tapers : int
        Sine tapers of the multitaper PSD.
    optical_gain : float or ndarray
        Optical gain G of the sensor (> 0; scalar or mode layout): loop gain = G x gain.
    dropouts : {"error", "fill"}
        NaN/inf samples: an error naming the first, or short gaps (at most ``max_gap``
        frames) filled by linear interpolation (:mod:`fastscc_ctrl.dropouts`).
    max_gap : int
        Longest gap filled (frames).
    spectrum : {"measured", "model"}
        Minimise paper eq. 2 on the measured PSD (default), or exactly on each mode's
        maximum-likelihood AR(1)/AR(2) + noise model of the (pseudo) open-loop series
        (:func:`fastscc_ctrl.identify.fit_ar_noise`; the residual by
        :func:`fastscc_ctrl.limits.model_residual`, minimised on the gain grid and refined by
        golden-section search); frame objective only. The switch-off test stays on the
        measured PSD.
    noise : AffineNoise, optional
        The sensor's noise as a function of the residual (:mod:`fastscc_ctrl.sensor_noise`,
        one entry per flattened mode, in the telemetry's units; e.g.
        :func:`fastscc_ctrl.scc.noise.photon_noise_law`). The noise the record carries is
        measured, as its PSD's white floor over the upper half of the band (the turbulence
        below it), and taken out of the PSD; the record's residual is its mean square less that
        noise; the law's coupling is scaled to reproduce that noise
        (:meth:`~fastscc_ctrl.sensor_noise.AffineNoise.calibrated`: one factor, the floor kept,
        ``diagnostics["noise_coupling_scale"]``); each mode's gain minimises the self-consistent
        frame residual with the noise its own loop will have (:func:`noise_law_gains`), the other
        modes' contributions iterated to their fixed point. Integrators and leaky integrators on the measured spectrum, frame
        objective. None (default): the noise is the record's, as measured.
    constant : float, optional
        No search: every mode gets this integrator gain g (> 0; the loop gain G g) but for the
        modes where g is not predicted to lower the residual (by ``search.min_improvement``
        of J(0) at least), which get 0 (switched off): the modal filter of a constant-gain
        loop. The prediction is made in the exact sampled (discrete) model whatever
        ``plant.model`` (:func:`_constant_saved`): J(0) - J(g) of eq. 2 on the (pseudo)
        open-loop PSD plus the static power of the (pseudo) open-loop series, which the
        integrator removes and the PSD of the detrended record does not hold, or with ``noise``
        the open loop's residual less the law's self-consistent one at g (a mode whose noise
        would run away is switched off). A closed-loop record without ``commands`` holds no
        static part (its DM held it), and with ``pol_method="psd"`` no series at all: the
        static power is then not counted. On a mode the sensor cannot see an integrator rejects
        nothing and injects noise, so an unfiltered constant gain can leave more than the open
        loop (``reports/closed_loop/magnitudes``). The margins are reported in ``plant.model``,
        not required (the gain is the user's), but the loop of every unmasked mode must be
        stable in both models. Integrator, frame objective, measured spectrum.

    Returns
    -------
    GainMap

    Raises
    ------
    ValueError
        Bad input, or a mode whose optimised loop would violate the margins (possible only
        with an explicit ``search.gain_max``).

    Notes
    -----
    The default gain bound and the final check use the margins of both models: the discrete
    model is exact for the sampled loop (the hybrid model alone would allow unstable gains at
    small delays: at tau = 0 its maximum stable gain is 4.93, the real loop's 2.0), and the
    hybrid one carries the continuous-time phase lag of the DM's hold that the paper's 45 deg
    criterion is stated in. Reported margins are those of ``model``.
    """
    search = search or GainSearch()
    if not isinstance(plant, Plant):
        raise ValueError(f"plant must be a Plant, got {type(plant).__name__}")
    ts, delay, model = plant.ts, plant.delay, plant.model
    sampled = plant.with_model("discrete")
    if controller not in ("integrator", "leaky"):
        raise ValueError(f"controller must be 'integrator' or 'leaky', got {controller!r}")
    if pol_method not in POL_METHODS:
        raise ValueError(f"pol_method must be one of {POL_METHODS}, got {pol_method!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    if dropouts not in DROPOUT_MODES:
        raise ValueError(f"dropouts must be one of {DROPOUT_MODES}, got {dropouts!r}")
    if spectrum not in SPECTRA:
        raise ValueError(f"spectrum must be one of {SPECTRA}, got {spectrum!r}")
    if spectrum == "model" and objective != "frame":
        raise ValueError("spectrum='model' needs objective='frame' (the model is of the frames)")
    if noise is not None and not isinstance(noise, AffineNoise):
        raise ValueError(f"noise must be an AffineNoise or None, got {type(noise).__name__}")
    if noise is not None and (objective != "frame" or spectrum != "measured"):
        raise ValueError("noise (a noise law) needs objective='frame' and spectrum='measured'")
    if constant is not None:
        if (isinstance(constant, bool) or not isinstance(constant, numbers.Real)
                or not (math.isfinite(constant) and constant > 0)):
            raise ValueError(f"constant must be a finite gain > 0, got {constant!r}")
        if controller != "integrator" or objective != "frame" or spectrum != "measured":
            raise ValueError("constant (a filtered constant gain) needs controller='integrator', "
                             "objective='frame' and spectrum='measured'")
    if combine == "amplitude" and isinstance(coeffs, tuple):
        warnings.warn("combine='amplitude' (the paper's sqrt(cos^2 + sin^2)) shows the optimiser "
                      "an SNR 0.43x or less of the pair's and lowers the gains of faint modes (see "
                      "fastscc_ctrl.optimize); combine='sum' is the pair's exact PSD",
                      stacklevel=2)
    parts = _split(coeffs)
    mode_shape = np.shape(parts[0])[1:]
    n_frames = np.shape(parts[0])[0]
    mask = np.zeros(mode_shape, bool) if mask is None else np.asarray(mask)
    if mask.shape != mode_shape:
        raise ValueError(f"mask has shape {mask.shape}, expected the mode layout {mode_shape}")
    mask = mask.astype(bool)
    og = np.asarray(optical_gain, dtype=float)
    if og.ndim and og.shape != mode_shape:
        raise ValueError(f"optical gain has shape {og.shape}, expected the mode layout {mode_shape}")
    if not (np.all(np.isfinite(og)) and np.all(og > 0)):
        raise ValueError(f"optical gain must be finite and > 0, got values in [{og.min():.3g}, {og.max():.3g}]")
    og_modes = np.broadcast_to(og, mode_shape)
    if constant is not None:  # eq. 2 holds for a stable loop only (a masked mode stays open)
        for mdl in ("discrete", "hybrid"):
            stable = np.asarray(is_stable(LoopModel(plant.with_model(mdl), LeakyIntegrator(constant * og_modes))))
            bad = ~stable & ~mask
            if bad.any():
                k = tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), mode_shape)) if mode_shape else ()
                raise ValueError(f"constant gain {constant:g} makes the loop unstable in the {mdl} model "
                                 f"(mode {k}: loop gain {constant * og_modes[k]:.4g})")
    n_filled = 0
    if dropouts == "fill":
        parts, n_filled = fill_series(parts, max_gap)
        if commands is not None:
            commands = tuple(fill_dropouts(c, max_gap, "commands")[0] for c in _split(commands))
            commands = commands if len(commands) == 2 else commands[0]

    recorded = plant
    if closed_loop_gain is not None:
        # the recorded loop's loop gain: optical gain x its controller
        if isinstance(closed_loop_gain, LinearController):  # any controller per mode
            ctrl_cl = closed_loop_gain if np.all(og == 1) else closed_loop_gain.scaled(og_modes)
        else:
            ctrl_cl = LeakyIntegrator(og_modes * _mode_array(closed_loop_gain, mode_shape, "closed-loop gain"),
                                      _mode_array(closed_loop_leak, mode_shape, "closed-loop leak"))
        recorded = LoopModel(sampled, ctrl_cl)
    elif commands is not None:
        raise ValueError("commands need closed_loop_gain (the telemetry is then closed-loop)")
    ols = open_loop_spectrum(parts if len(parts) == 2 else parts[0], recorded, commands,
                             Estimator(nperseg, n_tapers, combine), pol_method)
    spec, series, path = ols.spectrum, ols.series, ols.path
    f, w = spec.f, spec.weights
    psd2 = spec.flat()
    n_modes = psd2.shape[1]
    no_signal = ~(psd2.sum(axis=0) > 0)
    active = ~mask.ravel() & ~no_signal
    if not active.any():
        raise ValueError(f"no mode to control: {int(mask.sum())} masked and {int(no_signal.sum())} "
                         "without signal (constant or zero series) of "
                         f"{n_modes} modes")

    # the active modes' PSDs (np.compress: numpy 2's column fancy-indexing is ~70x slower on (126, 16384))
    psd_a = psd2 if active.all() else np.compress(active, psd2, axis=1)
    leak_grid = (1.0,) if controller == "integrator" else tuple(leaks)
    # the margins hold in the chosen model and in the exact sampled-data (discrete) one: the
    # hybrid model is not conservative everywhere (at tau = 0 it allows g < 4.93 where the
    # real loop is unstable above 2)
    check_models = tuple(dict.fromkeys((model, "discrete", "hybrid")))
    best_j = np.full(active.sum(), np.inf)
    gains_a = np.zeros(active.sum())
    leaks_a = np.ones(active.sum())
    low_a = np.zeros(active.sum(), bool)
    highs = []
    spectra = (ScienceSpectra.from_measured(f, psd_a, sampled, weights=w)
               if objective == "science" else None)
    fitted = None
    if spectrum == "model":  # in loop-gain units: the series carry the optical gain
        fit = fit_ar_noise(tuple(x.reshape(x.shape[0], -1)[:, active] for x in series)
                           if isinstance(series, tuple) else series.reshape(series.shape[0], -1)[:, active])
        fitted = fit.model
    up_a = np.zeros(active.sum(), bool)
    law = None
    if noise is not None:
        if noise.n_modes != n_modes:
            raise ValueError(f"noise holds {noise.n_modes} modes, the telemetry {n_modes}")
        # the recorded noise, measured: the PSD's white floor over the upper half of the band;
        # the residual the record left is its mean square (the raw, recorded coefficients, pairs
        # summed as their PSDs are) less that noise
        mean_sq = _mean_square(parts)
        upper = f > 0.5 * f[-1]  # the floor's level, a weighted mean (multitaper bands widen with f)
        noise_rec = (w[upper] @ psd2[upper]) / w[upper].sum() * w.sum()
        j_rec = np.maximum(mean_sq - noise_rec, 0.0)
        # the law's coupling calibrated on the record: the one scale with which it reproduces the
        # noise measured there (:meth:`AffineNoise.calibrated`)
        noise, noise_scale = noise.calibrated(mean_sq, noise_rec, active)
        s_phi = psd_a - noise_rec[active] / w.sum()
        own = np.diag(noise.coupling)[active]
        law = (s_phi, noise, j_rec, own)
        res_cl, noise_cl = np.zeros(active.sum()), np.zeros(active.sum())
    for lk in leak_grid:  # a loop over candidate leaks, each vectorised over all modes
        g_hi = search.gain_max or min(margin_limited_gain(
            plant.with_model(mdl), lk, search.min_gain_margin, search.min_phase_margin)
            for mdl in check_models)
        if g_hi <= search.gain_min:
            raise ValueError(f"gain bound {g_hi:.4g} (from the margins at leak {lk}) is not above "
                             f"gain_min = {search.gain_min}")
        highs.append(g_hi)
        if constant is not None:  # the loop gains G g, evaluated in the exact sampled model, not searched
            g = constant * np.compress(active, og_modes.ravel())
            if law is not None:
                g, j, _, j_law, var_law = _law_gains(f, w, sampled, lk, search, g_hi, active, law, fixed=g)
            else:
                j = cost_curves_diag(f, psd_a, g, rejection_coefficients(sampled, f, lk), w)
            low = np.zeros(g.shape, bool)
        elif fitted is not None:
            g, j = model_gains(fitted, sampled, lk, search.gain_min, g_hi, search.n_grid)
            low = g <= search.gain_min * (1 + 1e-9)
        elif law is not None:
            g, j, low, j_law, var_law = _law_gains(f, w, plant, lk, search, g_hi, active, law)
        elif spectra is None:
            g, j, low = minimize_cost(f, psd_a, rejection_coefficients(plant, f, lk),
                                      search.gain_min, g_hi, search.n_grid, weights=w)
        else:
            g, j, low = minimize_science_cost(spectra, lk, search.gain_min, g_hi, search.n_grid)
        better = (j < best_j) | (constant is not None)  # a constant gain is kept, whatever its cost
        best_j[better], gains_a[better], leaks_a[better], low_a[better] = j[better], g[better], lk, low[better]
        if law is not None:
            res_cl[better], noise_cl[better] = j_law[better], var_law[better]
        up_a[better] = (g[better] >= g_hi * (1 - 1e-12)) & (constant is None)

    # switched off: the best loop does not lower the measured variance J(0) by the margin,
    # or not by min_significance standard errors of that estimated improvement (for either
    # objective: the measured, frame-averaged variance is what the telemetry can test)
    j_open = w @ psd_a
    if constant is not None:  # off where the gain is not predicted to lower the residual
        saved = _constant_saved(j_open, best_j, series, psd_a, active, ts,
                                None if law is None else (noise_rec, res_cl))
        off_a = (saved < search.min_improvement * j_open) | ~(saved > 0)
    else:
        off_a = np.zeros(active.sum(), bool)
        for lk in np.unique(leaks_a):  # the few distinct leaks chosen
            sel = leaks_a == lk
            gain_saved, sd = improvement_standard_error(
                f, np.compress(sel, psd_a, axis=1), rejection_coefficients(plant, f, lk),
                gains_a[sel], spec.dof, w)
            off_a[sel] = ((gain_saved < search.min_improvement * j_open[sel])
                          | (gain_saved <= search.min_significance * sd))
    gains_a[off_a] = 0.0

    gains = np.zeros(n_modes)  # loop gains k = G g
    lks = np.ones(n_modes)
    gains[active], lks[active] = gains_a, leaks_a
    flags = (mask.ravel() * FLAG_MASKED + no_signal * FLAG_NO_SIGNAL).astype(np.uint8)
    on = np.nonzero(active)[0]
    flags[on[low_a]] |= FLAG_LOW_SNR
    flags[on[off_a]] |= FLAG_SWITCHED_OFF
    flags[on[up_a & ~off_a]] |= FLAG_MARGIN_BOUND
    loop = LoopModel(plant, LeakyIntegrator(gains, lks))
    cm = crossover_margins(loop)
    if constant is None:  # a constant gain is the user's: its margins reported (its stability checked first)
        for mdl in check_models:
            lm = loop.with_model(mdl)
            _check_margins(gains, cm if mdl == model else crossover_margins(lm), np.asarray(is_stable(lm)),
                           search, mdl)
    uniform_og = bool(np.all(og_modes == og_modes.flat[0]))
    meta = {"ts": float(ts), "delay": float(delay), "model": model, "controller": controller,
            "nperseg": None if nperseg is None else int(nperseg),
            "window": "hann" if spec.method == "welch" else "sine tapers",
            "psd_method": spec.method, "n_tapers": int(n_tapers) if spec.method == "multitaper" else None,
            "combine": combine if len(parts) == 2 else "none",
            "gain_max": float(max(highs)), "gain_min": float(search.gain_min),
            "min_gain_margin": float(search.min_gain_margin),
            "min_phase_margin": float(search.min_phase_margin),
            "min_improvement": float(search.min_improvement),
            "optical_gain": float(og_modes.flat[0] if uniform_og else np.median(og_modes)),
            "n_filled": int(n_filled), "path": path,
            "objective": objective, "spectrum": spectrum, "n_frames": int(n_frames), "date": now_utc(),
            "constant": None if constant is None else float(constant), "version": __version__}
    meta = {k: v for k, v in meta.items() if v is not None}  # a FITS card cannot hold None
    og_flat = og_modes.ravel()
    diag = {"f": f, "psd": psd2 / og_flat ** 2, "weights": w, "dof": spec.dof, "spectrum": spec,
            "gain_min": search.gain_min, "gain_max_by_leak": dict(zip(leak_grid, highs)),
            "cost": best_j, "cost_open": j_open, "active": active, "loop_gains": gains,
            "optical_gain": og_flat, "combine": combine, "n_tapers": n_tapers,
            "science_spectra": spectra,  # the active modes' (objective "science"), else None
            # with a noise law (telemetry units): the record's noise and residual (all modes),
            # the predicted closed-loop residual and noise of the active modes at their gains
            "noise_recorded": None if law is None else noise_rec, "residual_recorded": None if law is None else j_rec,
            "noise_coupling_scale": None if law is None else noise_scale,
            "residual_closed_loop": None if law is None else res_cl,
            "noise_closed_loop": None if law is None else noise_cl,
            # the (pseudo) open-loop series the PSD came from, for a report's estimator study
            "series": series}
    # the controller gains g = k / G (a constant gain: exactly itself where kept)
    mapped = gains / og_flat if constant is None else np.where(gains > 0, float(constant), 0.0)
    return GainMap(mapped.reshape(mode_shape),
                   lks.reshape(mode_shape) if controller == "leaky" else None,
                   cm["phase_margin_deg"].reshape(mode_shape), cm["gain_margin"].reshape(mode_shape),
                   flags.reshape(mode_shape), meta, diag,
                   optical_gain=None if uniform_og else np.array(og_modes, dtype=float))


def _law_gains(f, w, plant, leak, search, g_hi, active, law, n_outer=8, fixed=None):
    """:func:`noise_law_gains` on the active modes, the other modes' noise contributions
    iterated to their fixed point (the inactive modes keep their recorded residual); the cost
    returned is the predicted measured variance J + sigma^2. ``fixed``: the active modes'
    gains, given (no search)."""
    s_phi, noise, j_rec, own = law
    b_other = noise.coupling - np.diag(np.diag(noise.coupling))
    j_all = j_rec.copy()
    coeffs = rejection_coefficients(plant, f, leak)
    for _ in range(n_outer):
        # a mode whose noise runs away (J infinite) feeds the others its recorded residual
        other = (b_other @ np.where(np.isfinite(j_all), j_all, j_rec))[active]
        g, j, var = noise_law_gains(f, w, s_phi, coeffs, noise.floor[active], own, other,
                                    search.gain_min, g_hi, search.n_grid, fixed=fixed)
        # inf - inf where a fixed gain's noise runs away; a change over a residual near 0 overflows to inf
        with np.errstate(invalid="ignore", over="ignore"):
            change = np.max(np.abs(j - j_all[active]) / np.maximum(j, 1e-300), initial=0.0)
        j_all[active] = j
        if change < 1e-6:
            break
    return g, j + var, g <= search.gain_min * (1 + 1e-9), j, var


def _mean_square(parts):
    """Each mode's mean square over the frames (its mean included), a pair's two series summed."""
    n_frames = np.shape(parts[0])[0]
    return sum(np.mean(np.asarray(p, dtype=float).reshape(n_frames, -1) ** 2, axis=0) for p in parts)


def _static_power(parts, psd_low, active, ts):
    """The active modes' static power, which an integrator removes and the PSD of the
    detrended record does not hold.

    Each series' sample mean m estimates its static part mu with variance v = S(0) / (2 N T)
    (one-sided PSD S near f = 0, here ``psd_low``, a pair's the sum of its two series', so each
    gets half), E[m^2] = mu^2 + v: the power is sum(m^2) - v (unbiased).
    """
    n_frames = np.shape(parts[0])[0]
    v = psd_low / (2 * n_frames * ts)
    means = (np.compress(active, np.mean(np.asarray(p, dtype=float).reshape(n_frames, -1), axis=0)) for p in parts)
    return sum(m * m for m in means) - v


def _constant_saved(j_open, cost, series, psd_a, active, ts, law=None):
    """The residual a constant gain is predicted to save on each active mode (``constant``).

    Without a law: J(0) - J(g) in the sampled model, the exact residual saved (Gendron & Léna
    1994), plus the (pseudo) open loop's static power (:func:`_static_power`; none when only
    its PSD is known). With a law ``(noise_rec, res_cl)``: the open loop's residual, the
    (pseudo) open-loop series' mean square less the recorded noise (its static part included),
    less the law's self-consistent residual at g (infinite where the noise would run away).
    """
    parts = None if series is None else _split(series)
    if law is None:
        static = 0.0 if parts is None else _static_power(parts, psd_a[:3].mean(axis=0), active, ts)
        return j_open - cost + static
    noise_rec, res_cl = law
    if parts is None:
        zero = j_open - noise_rec[active]
    else:
        zero = np.compress(active, _mean_square(parts) - noise_rec)
    with np.errstate(invalid="ignore"):
        return zero - res_cl


def _check_margins(gains, cm, stable, search, model):
    """Every controlled mode stable and within the required margins of ``model``, else ValueError."""
    on = gains > 0
    pm, gm = cm["phase_margin_deg"], cm["gain_margin"]
    bad = on & (~stable | (gm < search.min_gain_margin * (1 - 1e-9))
                | (pm < search.min_phase_margin - 1e-6))
    if bad.any():
        k = int(np.argmax(bad))
        why = (f"the loop is unstable (gain margin {gm[k]:.3g} < 1)" if not stable[k] else
               f"gain margin {gm[k]:.3g} < {search.min_gain_margin} or phase margin {pm[k]:.3g} < "
               f"{search.min_phase_margin} deg")
        raise ValueError(
            f"{int(bad.sum())} modes would violate the margins of the {model} model (e.g. mode {k}: "
            f"gain {gains[k]:.4g}, {why}); lower search.gain_max or relax "
            "search.min_gain_margin / search.min_phase_margin")


