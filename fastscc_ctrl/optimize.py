"""From telemetry to a gain map: the whole of Gerard et al. 2018 section 3.2.1, steps 1-4.

:func:`optimize_gains` takes open- or closed-loop modal telemetry, estimates each mode's
(pseudo) open-loop PSD, chooses the gain (and leak) minimising paper eq. 2 within the
stability margins, checks every mode's loop, and returns a :class:`~fastscc_ctrl.gainmap.GainMap`.
"""

import numpy as np

from ._version import __version__
from .controllers import LeakyIntegrator, LinearController
from .gainmap import FLAG_LOW_SNR, FLAG_MASKED, FLAG_NO_SIGNAL, GainMap, now_utc
from .gains import GainSearch, minimize_cost, rejection_coefficients
from .loop import LoopModel
from .margins import crossover_margins, is_stable, margin_limited_gain
from .pol import check_closed_loop_controller, pseudo_open_loop, pseudo_open_loop_psd
from .psd import mode_psd
from .science import ScienceSpectra, minimize_science_cost

__all__ = ["optimize_gains", "DEFAULT_LEAKS", "POL_METHODS", "OBJECTIVES"]

#: Leak grid of the leaky controller's joint optimisation.
DEFAULT_LEAKS = tuple(np.round(np.linspace(0.9, 1.0, 11), 10))
POL_METHODS = ("time", "psd")
#: What the gains minimise: the frame-averaged residual (paper eq. 2) or the science image's.
OBJECTIVES = ("frame", "science")


def _mode_array(value, shape, name):
    arr = np.asarray(value, dtype=float)
    if arr.ndim and arr.shape != shape:
        raise ValueError(f"{name} has shape {arr.shape}, expected the mode layout {shape}")
    return np.broadcast_to(arr, shape)


def _split(series):
    return series if isinstance(series, tuple) else (series,)


def optimize_gains(coeffs, ts, delay, model="hybrid", controller="integrator", nperseg=256,
                   combine="sum", search=None, leaks=DEFAULT_LEAKS, closed_loop_gain=None,
                   closed_loop_leak=1.0, commands=None, pol_method="time", mask=None,
                   objective="frame"):
    """Optimise a gain (and leak) per mode from telemetry.

    Parameters
    ----------
    coeffs : ndarray (n_frames, ...) or tuple (cos, sin)
        Modal telemetry, time on axis 0; a (cos, sin) tuple for Fourier-mode pairs.
    ts, delay : float
        Frame period and loop delay (s).
    model : {"hybrid", "discrete"}
        Loop model of the optimisation and the margins.
    controller : {"integrator", "leaky"}
        ``leaky`` optimises gain and leak jointly (leak on ``leaks``).
    nperseg : int
        Welch segment length.
    combine : {"sum", "amplitude"}
        PSD of a cos/sin pair (:func:`~fastscc_ctrl.psd.mode_psd`).
    search : GainSearch, optional
        Gain bounds and margins (default: GainSearch()).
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
        ``frame`` minimises paper eq. 2 in ``model`` (the telemetry's frame-averaged
        residual); ``science`` the within-frame residual a science exposure integrates, exact
        in the sampled loop (:mod:`fastscc_ctrl.science`, power-law model above f_n).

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
    The default gain bound and the final check use the margins of ``model`` and of the
    discrete model, which is exact for the sampled loop: the hybrid model alone would allow
    unstable gains at small delays (at tau = 0 its maximum stable gain is 4.93, the real
    loop's 2.0). Reported margins are those of ``model``.
    """
    search = search or GainSearch()
    LoopModel(ts, delay, LeakyIntegrator(0.0), model)  # validates ts, delay, model
    if controller not in ("integrator", "leaky"):
        raise ValueError(f"controller must be 'integrator' or 'leaky', got {controller!r}")
    if pol_method not in POL_METHODS:
        raise ValueError(f"pol_method must be one of {POL_METHODS}, got {pol_method!r}")
    if objective not in OBJECTIVES:
        raise ValueError(f"objective must be one of {OBJECTIVES}, got {objective!r}")
    parts = _split(coeffs)
    mode_shape = np.shape(parts[0])[1:]
    n_frames = np.shape(parts[0])[0]
    mask = np.zeros(mode_shape, bool) if mask is None else np.asarray(mask)
    if mask.shape != mode_shape:
        raise ValueError(f"mask has shape {mask.shape}, expected the mode layout {mode_shape}")
    mask = mask.astype(bool)

    path = "open-loop"
    if closed_loop_gain is not None:
        if isinstance(closed_loop_gain, LinearController):  # any controller per mode
            ctrl_cl = closed_loop_gain
        else:
            ctrl_cl = LeakyIntegrator(_mode_array(closed_loop_gain, mode_shape, "closed-loop gain"),
                                      _mode_array(closed_loop_leak, mode_shape, "closed-loop leak"))
        check_closed_loop_controller(ts, delay, ctrl_cl, "discrete")  # the real sampled loop
        if commands is not None:
            cmd = _split(commands)
            if len(cmd) != len(parts):
                raise ValueError("commands must be pairs (cos, sin) exactly when the telemetry is")
            parts = tuple(pseudo_open_loop(y, ts, delay, commands=c) for y, c in zip(parts, cmd))
            path = "pseudo-open-loop (time domain, recorded DM commands)"
        elif pol_method == "time":
            parts = tuple(pseudo_open_loop(y, ts, delay, ctrl_cl) for y in parts)
            path = "pseudo-open-loop (time domain, DM commands rebuilt from the measurements)"
    series = parts if len(parts) == 2 else parts[0]
    f, psd = mode_psd(series, ts, nperseg, combine)
    if closed_loop_gain is not None and commands is None and pol_method == "psd":
        psd = pseudo_open_loop_psd(f, psd, ts, delay, ctrl_cl)
        path = "pseudo-open-loop (PSD_CL / |H_rej|^2, floored)"
    psd2 = psd.reshape(f.size, -1)
    n_modes = psd2.shape[1]
    no_signal = ~(psd2.sum(axis=0) > 0)
    active = ~mask.ravel() & ~no_signal
    if not active.any():
        raise ValueError(f"no mode to control: {int(mask.sum())} masked and {int(no_signal.sum())} "
                         "without signal (constant or zero series) of "
                         f"{n_modes} modes")

    leak_grid = (1.0,) if controller == "integrator" else tuple(leaks)
    # the margins hold in the chosen model and in the exact sampled-data (discrete) one: the
    # hybrid model is not conservative everywhere (at tau = 0 it allows g < 4.93 where the
    # real loop is unstable above 2)
    check_models = tuple(dict.fromkeys((model, "discrete")))
    best_j = np.full(active.sum(), np.inf)
    gains_a = np.zeros(active.sum())
    leaks_a = np.ones(active.sum())
    low_a = np.zeros(active.sum(), bool)
    highs = []
    spectra = ScienceSpectra.from_measured(f, psd2[:, active], ts, delay) if objective == "science" else None
    for lk in leak_grid:  # a loop over candidate leaks, each vectorised over all modes
        g_hi = search.gain_max or min(margin_limited_gain(
            ts, delay, lk, mdl, search.min_gain_margin, search.min_phase_margin) for mdl in check_models)
        if g_hi <= search.gain_min:
            raise ValueError(f"gain bound {g_hi:.4g} (from the margins at leak {lk}) is not above "
                             f"gain_min = {search.gain_min}")
        highs.append(g_hi)
        if spectra is None:
            g, j, low = minimize_cost(f, psd2[:, active], rejection_coefficients(f, ts, delay, model, lk),
                                      search.gain_min, g_hi, search.n_grid)
        else:
            g, j, low = minimize_science_cost(spectra, lk, search.gain_min, g_hi, search.n_grid)
        better = j < best_j
        best_j[better], gains_a[better], leaks_a[better], low_a[better] = j[better], g[better], lk, low[better]

    gains = np.zeros(n_modes)
    lks = np.ones(n_modes)
    gains[active], lks[active] = gains_a, leaks_a
    flags = (mask.ravel() * FLAG_MASKED + no_signal * FLAG_NO_SIGNAL).astype(np.uint8)
    flags[np.nonzero(active)[0][low_a]] |= FLAG_LOW_SNR
    loop = LoopModel(ts, delay, LeakyIntegrator(gains, lks), model)
    cm = crossover_margins(loop)
    for mdl in check_models:
        lm = loop if mdl == model else LoopModel(ts, delay, loop.controller, mdl)
        _check_margins(gains, cm if mdl == model else crossover_margins(lm),
                       np.asarray(is_stable(lm)), search, mdl)
    meta = {"ts": float(ts), "delay": float(delay), "model": model, "controller": controller,
            "nperseg": int(nperseg), "window": "hann", "combine": combine if len(parts) == 2 else "none",
            "gain_max": float(max(highs)), "min_gain_margin": float(search.min_gain_margin),
            "min_phase_margin": float(search.min_phase_margin), "path": path,
            "objective": objective, "n_frames": int(n_frames), "date": now_utc(), "version": __version__}
    diag = {"f": f, "psd": psd2, "gain_min": search.gain_min, "gain_max_by_leak": dict(zip(leak_grid, highs)),
            "cost": best_j, "active": active}
    return GainMap(gains.reshape(mode_shape), lks.reshape(mode_shape) if controller == "leaky" else None,
                   cm["phase_margin_deg"].reshape(mode_shape), cm["gain_margin"].reshape(mode_shape),
                   flags.reshape(mode_shape), meta, diag)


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
            f"gain {gains[k]:.4g}, {why}); lower --gain-max or relax --min-gain-margin / "
            "--min-phase-margin")


