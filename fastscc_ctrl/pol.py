"""Pseudo open-loop data from closed-loop telemetry.

Closed-loop measurements are y = H_rej (phi + n) in the discrete model (exact for
frame-averaged measurements, DESIGN.md "The loop model"). They are turned back into open-loop
data either in the time domain, POL_k = y_k + (DM average over frame k), with the DM commands
recorded or rebuilt from y with the known controller (:func:`pseudo_open_loop`), or in the
frequency domain, PSD_CL / |H_rej(g_CL)|^2 (Poyneer & Véran 2005, JOSA A 22, 1515), guarded
against leakage where |H_rej|^2 is tiny (:func:`pseudo_open_loop_psd`).
"""

import numpy as np

from .controllers import Integrator, LinearController
from .loop import LoopModel, controller_terms, split_delay
from .margins import is_stable, max_stable_gain

__all__ = [
    "pseudo_open_loop",
    "pseudo_open_loop_psd",
    "closed_loop_rejection2",
    "check_closed_loop_controller",
    "REJECTION_FLOOR",
]

#: |H_rej(g_CL)|^2 floor of the frequency-domain pseudo open-loop estimate (-20 dB).
REJECTION_FLOOR = 1e-2


def _dm_average(u, ts, delay):
    """Frame average of the DM over each frame: (1 - a) u[k-1-m] + a u[k-2-m] (zero before 0)."""
    m, a = split_delay(ts, delay)
    out = np.zeros_like(u, dtype=float)
    out[1 + m:] += (1 - a) * u[:u.shape[0] - 1 - m]
    if a > 0:
        out[2 + m:] += a * u[:u.shape[0] - 2 - m]
    return out


def _as_controller(controller, name="controller"):
    """A LinearController, or an Integrator of the given gains (float or per-mode array)."""
    if isinstance(controller, LinearController):
        return controller
    if controller is None:
        raise ValueError(f"{name} must be given (a controller or integrator gains)")
    return Integrator(controller)


def pseudo_open_loop(y, ts, delay, controller=None, commands=None):
    """Pseudo open-loop series from closed-loop measurements (time domain).

    POL_k = y_k + (1 - a) u_{k-1-m} + a u_{k-2-m}: the measurement plus the frame average of
    the DM (discrete model, exact for frame-averaged measurements; DESIGN.md). ``u`` are the
    recorded ``commands`` if given, else rebuilt from ``y`` by the loop's controller,
    A(q^-1) u = B(q^-1) y (:meth:`~fastscc_ctrl.controllers.LinearController.filter`, all
    modes at once). Commands from before the record are unknown and taken as zero: for an
    integrator this leaves a constant offset, removed by the PSD's detrend; for a stable
    controller a transient that decays with its poles. With recorded commands the first
    m + 2 frames (which need earlier commands) are dropped.

    Parameters
    ----------
    y : ndarray (n_frames, ...)
        Closed-loop measurements, time on axis 0.
    ts, delay : float
        Frame period and delay (s).
    controller : LinearController or float or ndarray, optional
        The controller that ran the loop (its mode shape broadcasts against ``y``'s), or
        integrator gains; needed without ``commands``.
    commands : ndarray like ``y``, optional
        Recorded DM commands u_k (computed from frame k).

    Returns
    -------
    ndarray
        The pseudo open-loop series, (n_frames, ...) or (n_frames - m - 2, ...) with
        recorded commands.
    """
    y = np.asarray(y, dtype=float)
    if commands is not None:
        commands = np.asarray(commands, dtype=float)
        if commands.shape != y.shape:
            raise ValueError(f"commands must have the telemetry's shape {y.shape}, got {commands.shape}")
        m, _ = split_delay(ts, delay)
        return (y + _dm_average(commands, ts, delay))[m + 2:]
    u = _as_controller(controller).filter(y)
    return y + _dm_average(u, ts, delay)


def closed_loop_rejection2(f, ts, delay, controller, mode_shape=()):
    """|H_rej(f)|^2 of the sampled (discrete-model) loop of ``controller``.

    Parameters
    ----------
    f : ndarray (K,)
        Frequencies (Hz).
    ts, delay : float
    controller : LinearController or float or ndarray
        Or integrator gains.
    mode_shape : tuple
        Mode shape the controller is broadcast to.

    Returns
    -------
    ndarray (K, *mode_shape)
    """
    ctrl = _as_controller(controller)
    d, bp = controller_terms(ctrl, f, ts, delay, "discrete")
    rej2 = np.abs(d) ** 2 / np.abs(d + bp) ** 2  # (*ctrl.shape, K)
    target = np.broadcast_shapes(ctrl.shape, mode_shape)
    rej2 = np.moveaxis(rej2, -1, 0).reshape((f.size,) + (1,) * (len(target) - len(ctrl.shape))
                                            + ctrl.shape)
    return np.broadcast_to(rej2, (f.size,) + target)


def pseudo_open_loop_psd(f, psd_cl, ts, delay, controller, floor=REJECTION_FLOOR):
    """PSD_CL / max(|H_rej|^2, floor): the frequency-domain pseudo open-loop PSD.

    Guard against leakage: where the loop rejected by more than -10 log10(floor) dB, the
    Welch estimate of PSD_CL is dominated by window leakage and estimation noise, and
    dividing by the tiny |H_rej|^2 would blow that up (cf. MagAO-X PR #381). There the
    division uses ``floor`` instead, which can only under-estimate the open-loop PSD, and
    the resulting error in J(g) for g near g_CL is at most the measured closed-loop power in
    those bins. |H_rej| is from the discrete model (exact for measured frames; Poyneer &
    Véran 2005).

    Parameters
    ----------
    f : ndarray (K,)
        PSD frequencies (Hz).
    psd_cl : ndarray (K, ...)
        Closed-loop PSD of each mode.
    ts, delay : float
    controller : LinearController or float or ndarray
        The loop's controller, or integrator gains, broadcast to the mode shape.
    floor : float
        Lower bound of |H_rej|^2 in the division.

    Returns
    -------
    ndarray like ``psd_cl``
    """
    rej2 = closed_loop_rejection2(np.asarray(f, dtype=float), ts, delay, controller,
                                  np.shape(psd_cl)[1:])
    return psd_cl / np.maximum(rej2, floor)


def check_closed_loop_controller(ts, delay, controller, model):
    """Raise ValueError if the loop that recorded closed-loop telemetry is unstable.

    Parameters
    ----------
    ts, delay : float
    controller : LinearController or float or ndarray
        Or integrator gains (finite, >= 0).
    model : {"hybrid", "discrete"}

    Returns
    -------
    None
    """
    if not isinstance(controller, LinearController):
        gain = np.asarray(controller, dtype=float)
        if np.any(gain < 0) or not np.all(np.isfinite(gain)):
            raise ValueError("closed-loop gain must be finite and >= 0")
        controller = Integrator(gain)
    loop = LoopModel(ts, delay, controller, model)
    bad = ~np.asarray(is_stable(loop))
    if not bad.any():
        return
    where = f" (mode {np.unravel_index(np.argmax(bad), bad.shape)})" if bad.ndim else ""
    if loop.is_integrator:
        gain = np.broadcast_to(loop.gain, bad.shape)
        gmax = max_stable_gain(ts, delay, float(np.max(np.broadcast_to(loop.leak, bad.shape)[bad])), model)
        raise ValueError(f"closed-loop gain {float(np.max(gain[bad])):.4g}{where} is unstable: the "
                         f"{model} model's maximum stable gain is {gmax:.4g} at ts={ts} s, "
                         f"delay={delay} s")
    raise ValueError(f"closed-loop controller{where} is unstable in the {model} model at "
                     f"ts={ts} s, delay={delay} s")
