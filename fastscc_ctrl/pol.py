"""Pseudo open-loop data from closed-loop telemetry.

Closed-loop measurements are y = H_rej (phi + n) in the discrete model (exact for
frame-averaged measurements, DESIGN.md "The loop model"). They are turned back into open-loop
data either in the time domain, POL_k = y_k + (DM average over frame k), with the DM commands
recorded or rebuilt from y with the known controller (:func:`pseudo_open_loop`), or in the
frequency domain, PSD_CL / |H_rej(g_CL)|^2 (Poyneer & Véran 2005, JOSA A 22, 1515), guarded
against leakage where |H_rej|^2 is tiny (:func:`pseudo_open_loop_psd`).
"""

import numpy as np
import scipy.signal

from .controllers import LeakyIntegrator
from .loop import LoopModel, loop_terms, split_delay
from .margins import is_stable, max_stable_gain

__all__ = [
    "pseudo_open_loop",
    "pseudo_open_loop_psd",
    "check_closed_loop_gain",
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


def pseudo_open_loop(y, ts, delay, gain=None, leak=1.0, commands=None):
    """Pseudo open-loop series from closed-loop measurements (time domain).

    POL_k = y_k + (1 - a) u_{k-1-m} + a u_{k-2-m}: the measurement plus the frame average of
    the DM (discrete model, exact for frame-averaged measurements). ``u`` are the recorded
    ``commands`` if given, else rebuilt from ``y`` by the controller u_k = l u_{k-1} + g y_k
    with per-mode ``gain`` (and ``leak``). Commands from before the record are unknown and
    taken as zero: for the integrator this leaves a constant offset, removed by the PSD's
    detrend; for a leaky one a transient that decays as l^k. With recorded commands the first
    m + 2 frames (which need earlier commands) are dropped.

    Parameters
    ----------
    y : ndarray (n_frames, ...)
    gain, leak : float or ndarray of the mode shape
    commands : ndarray like ``y``, optional

    Returns
    -------
    ndarray
    """
    y = np.asarray(y, dtype=float)
    if commands is not None:
        commands = np.asarray(commands, dtype=float)
        if commands.shape != y.shape:
            raise ValueError(f"commands must have the telemetry's shape {y.shape}, got {commands.shape}")
        m, _ = split_delay(ts, delay)
        return (y + _dm_average(commands, ts, delay))[m + 2:]
    gain = np.broadcast_to(np.asarray(gain, dtype=float), y.shape[1:])
    leak = np.broadcast_to(np.asarray(leak, dtype=float), y.shape[1:])
    u = np.empty_like(y)
    for lv in np.unique(leak):  # one recursive filter per distinct leak, all modes at once
        sel = leak == lv
        u[:, sel] = gain[sel] * scipy.signal.lfilter([1.0], [1.0, -lv], y[:, sel], axis=0)
    return y + _dm_average(u, ts, delay)


def pseudo_open_loop_psd(f, psd_cl, ts, delay, gain, leak=1.0, floor=REJECTION_FLOOR):
    """PSD_CL / max(|H_rej(g_CL)|^2, floor): the frequency-domain pseudo open-loop PSD.

    Guard against leakage: where the loop rejected by more than -10 log10(floor) dB, the
    Welch estimate of PSD_CL is dominated by window leakage and estimation noise, and
    dividing by the tiny |H_rej|^2 would blow that up (cf. MagAO-X PR #381). There the
    division uses ``floor`` instead, which can only under-estimate the open-loop PSD, and
    the resulting error in J(g) for g near g_CL is at most the measured closed-loop power in
    those bins. |H_rej(g_CL)| is from the discrete model (exact for measured frames).
    """
    shape = np.shape(psd_cl)[1:]
    g = np.broadcast_to(np.asarray(gain, dtype=float), shape)[None]
    l = np.broadcast_to(np.asarray(leak, dtype=float), shape)[None]
    d, p = loop_terms(f.reshape((-1,) + (1,) * len(shape)), ts, delay, "discrete", g, l)
    rej2 = np.abs(d) ** 2 / np.abs(d + p) ** 2
    return psd_cl / np.maximum(rej2, floor)


def check_closed_loop_gain(ts, delay, gain, leak, model):
    """Raise ValueError if a closed-loop gain (map) is unstable for the model."""
    gain = np.asarray(gain, dtype=float)
    if np.any(gain < 0) or not np.all(np.isfinite(gain)):
        raise ValueError("closed-loop gain must be finite and >= 0")
    loop = LoopModel(ts, delay, LeakyIntegrator(gain, leak), model)
    bad = ~np.asarray(is_stable(loop))
    if bad.any():
        gmax = max_stable_gain(ts, delay, float(np.max(leak)), model)
        raise ValueError(f"closed-loop gain {float(np.max(gain[bad]) if gain.ndim else gain):.4g} "
                         f"is unstable: the {model} model's maximum stable gain is {gmax:.4g} at "
                         f"ts={ts} s, delay={delay} s")
