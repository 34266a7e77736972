"""Pseudo open-loop data from closed-loop telemetry.

Closed-loop measurements are y = H_rej (phi + n) in the discrete model (exact for
frame-averaged measurements). They are turned back into open-loop
data either in the time domain, POL_k = y_k + (DM average over frame k), with the DM commands
recorded or rebuilt from y with the known controller (:func:`pseudo_open_loop`), or in the
frequency domain, PSD_CL / |H_rej(g_CL)|^2 (Poyneer & Véran 2005, JOSA A 22, 1515), guarded
against leakage where |H_rej|^2 is tiny (:func:`pseudo_open_loop_psd`).
"""

import numpy as np

from .loop import LoopModel, as_loop, as_plant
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


def _dm_average(u, plant):
    """Frame average of the DM over each frame, sum_j p_j u[k-j] (zero before 0), with p the
    discrete plant's coefficients (:meth:`~fastscc_ctrl.loop.Plant.coefficients`)."""
    out = np.zeros_like(u, dtype=float)
    for j, pj in enumerate(plant.coefficients()):
        if pj:
            out[j:] += pj * u[:u.shape[0] - j]
    return out


def _sampled_loop(loop):
    """The loop's controller in the sampled (discrete-model) loop."""
    if not isinstance(loop, LoopModel):
        raise ValueError(f"loop must be a LoopModel (the loop that recorded the telemetry), "
                         f"got {type(loop).__name__}")
    return loop.with_model("discrete")


def pseudo_open_loop(y, loop, commands=None):
    """Pseudo open-loop series from closed-loop measurements (time domain).

    POL_k = y_k + (1 - a) u_{k-1-m} + a u_{k-2-m}: the measurement plus the frame average of
    the DM (discrete model, exact for frame-averaged measurements). ``u`` are the recorded
    ``commands`` if given, else rebuilt from ``y`` by the loop's controller,
    A(q^-1) u = B(q^-1) y (:meth:`~fastscc_ctrl.controllers.LinearController.filter`, all
    modes at once). Commands from before the record are unknown and taken as zero: for an
    integrator this leaves a constant offset, removed by the PSD's detrend; for a stable
    controller a transient that decays with its poles. With recorded commands the first
    m + 2 frames (which need earlier commands) are dropped.

    Parameters
    ----------
    y : ndarray (n_frames, ...)
        Closed-loop measurements, time on axis 0.
    loop : LoopModel or Plant
        The loop that recorded ``y`` (its controller's mode shape broadcasts against
        ``y``'s); a plant is enough with recorded ``commands``. The model is ignored (the
        sampled loop is the discrete one).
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
        plant = as_plant(loop)
        commands = np.asarray(commands, dtype=float)
        if commands.shape != y.shape:
            raise ValueError(f"commands must have the telemetry's shape {y.shape}, got {commands.shape}")
        return (y + _dm_average(commands, plant))[plant.m + 2:]
    loop = _sampled_loop(loop)
    return y + _dm_average(loop.controller.filter(y), loop.plant)


def closed_loop_rejection2(f, loop, mode_shape=()):
    """|H_rej(f)|^2 of the sampled (discrete-model) loop.

    Parameters
    ----------
    f : ndarray (K,)
        Frequencies (Hz).
    loop : LoopModel
        The loop (any controller, one per mode or broadcast); its model is ignored.
    mode_shape : tuple
        Mode shape the controller is broadcast to.

    Returns
    -------
    ndarray (K, *mode_shape)
    """
    loop = _sampled_loop(loop)
    f = np.asarray(f, dtype=float)
    rej2 = np.abs(loop.h_rej(f)) ** 2  # (*ctrl.shape, K)
    shape = loop.controller.shape
    target = np.broadcast_shapes(shape, mode_shape)
    rej2 = np.moveaxis(rej2, -1, 0).reshape((f.size,) + (1,) * (len(target) - len(shape)) + shape)
    return np.broadcast_to(rej2, (f.size,) + target)


def pseudo_open_loop_psd(f, psd_cl, loop, floor=REJECTION_FLOOR):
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
    loop : LoopModel
        The loop that recorded the telemetry, its controller broadcast to the mode shape.
    floor : float
        Lower bound of |H_rej|^2 in the division.

    Returns
    -------
    ndarray like ``psd_cl``
    """
    rej2 = closed_loop_rejection2(f, loop, np.shape(psd_cl)[1:])
    return psd_cl / np.maximum(rej2, floor)


def check_closed_loop_controller(loop):
    """Raise ValueError if the loop that recorded closed-loop telemetry is unstable.

    Parameters
    ----------
    loop : LoopModel
        The recorded loop (its controller may be integrator gains, finite and >= 0).

    Returns
    -------
    None
    """
    loop = as_loop(loop)
    bad = ~np.asarray(is_stable(loop))
    if not bad.any():
        return
    where = f" (mode {np.unravel_index(np.argmax(bad), bad.shape)})" if bad.ndim else ""
    at = f"ts={loop.ts} s, delay={loop.delay} s"
    if loop.is_integrator:
        gain = np.broadcast_to(loop.gain, bad.shape)
        gmax = max_stable_gain(loop.plant, float(np.max(np.broadcast_to(loop.leak, bad.shape)[bad])))
        raise ValueError(f"closed-loop gain {float(np.max(gain[bad])):.4g}{where} is unstable: the "
                         f"{loop.model} model's maximum stable gain is {gmax:.4g} at {at}")
    raise ValueError(f"closed-loop controller{where} is unstable in the {loop.model} model at {at}")
