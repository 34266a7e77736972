"""The SCC's optical gain: its sensitivity under the atmosphere against the daytime calibration.

Under the atmosphere the pinhole's reference and the probes' coherent spots dim (their
Strehl ratio falls), so a coefficient responds to the DM by less than the daytime calibration
says, and an integrator of gain g runs as G g. Per mode k,

    G_k = d_k(state) / d_k(daytime),

with d_k the diagonal of the response: the measured coefficient k when the DM moves mode k by
one unit. In daytime it is the diagonal of ``W R^T`` exactly (W: the reconstructor, R: the
references, :mod:`fastscc_ctrl.scc.calibration`).

**Truth** (the simulator's, :func:`response_diagonal`): at a pupil state, for K patterns of
random signs eps (Rademacher), the noiseless images I(state +- delta sum_j eps_j p_j): the
coefficients of their difference, c = W (I+ - I-) / (2 delta), are linear in eps up to third
order in delta, and E[c_k eps_k] = d_k (the other modes' responses average out:
E[eps_j eps_k] = 0 for j != k); the sample mean over states and patterns estimates it.

**Measurement** (the loop's own, :func:`dither_response`): a run whose command is a dither
delta eps_t (independent random signs per frame and mode, no feedback) beside the open loop.
Frame t sees the command of lag l for the fraction w_l of its exposure (the plant's timing,
:func:`~fastscc_ctrl.scc.engine.frame_segments`), the DM subtracts the command, so with
x_t = sum_l w_l eps_(t-l),

    y_t = -d_k delta x_t + (aberrations + noise),

independent of x_t; least squares gives d_k = -sum_t y_t x_t / (delta sum_t x_t^2), with the
standard error from the residual. One mode's estimate is noisy (the turbulence is the noise);
the pooled G (inverse-variance weighted mean of G_k over the modes) is what the optimiser uses
(``optimize_gains(..., optical_gain=G)``: the gain map is the loop gain over G). This is the
dithering of pyramid-sensor optical-gain tracking (Esposito et al. 2015, AO4ELT4; Chambouleyron
et al. 2020, A&A 644, A6) applied to the SCC's Fourier modes.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["daytime_response", "response_diagonal", "DitherController", "dither_response", "dither_amplitude",
           "OpticalGain", "pooled_gain"]


def daytime_response(reconstructor):
    """Diagonal of the calibrated response ``W R^T`` (exact; 0 on inactive modes).

    Parameters
    ----------
    reconstructor : Reconstructor

    Returns
    -------
    ndarray, shape (n_modes,)
    """
    return np.einsum("ij,ij->i", reconstructor.matrix, reconstructor.references)


def response_diagonal(system, reconstructor, opds, rng, n_patterns=8, delta=0.1):
    """The simulator's truth: the response diagonal d_k at given pupil states (module docstring).

    Parameters
    ----------
    system : SCCSystem
        Optics, DM and static amplitude (the OPDs below include any static phase).
    reconstructor : Reconstructor
    opds : ndarray, shape (n_states, n_pupil, n_pupil)
        Pupil OPD (m) of each state (static phase + atmosphere + the DM's shape).
    rng : numpy.random.Generator
        Draws the signs.
    n_patterns : int
        Sign patterns per state.
    delta : float
        Probe scale (coefficient units) of each mode in a pattern.

    Returns
    -------
    mean : ndarray, shape (n_modes,)
        Sample mean of c_k eps_k (0 on inactive modes).
    sem : ndarray, shape (n_modes,)
        Its standard error.
    """
    modes = system.modes
    active = np.flatnonzero(modes.active)
    amp = reconstructor.probe_amplitude
    samples = []
    for opd in np.asarray(opds, float):
        eps = np.zeros((n_patterns, modes.n_modes))
        eps[:, active] = rng.choice([-1.0, 1.0], (n_patterns, active.size))
        dm = system.dm.opd(delta * amp * np.tensordot(eps, modes.patterns, axes=1))
        plus = system.optics.image(opd + dm, system.static_amplitude)
        minus = system.optics.image(opd - dm, system.static_amplitude)
        c = reconstructor.coefficients(np.asarray(plus - minus, float)) / (2 * delta)
        samples.append(c * eps)
    s = np.concatenate(samples)
    return s.mean(axis=0), s.std(axis=0, ddof=1) / np.sqrt(s.shape[0])


class DitherController:
    """A 'controller' that ignores the measurement and commands random signs (a dither).

    Shaped like :class:`~fastscc_ctrl.controllers.FilterController` for the engine: each
    :meth:`make_state` (one for the cosines, one for the sine) gives a state whose ``step(y)``
    returns ``amplitude * eps`` with eps independent +-1 of the pair layout, and keeps them
    (``state.history``).

    Parameters
    ----------
    shape : tuple of int
        Pair layout.
    amplitude : float or ndarray
        Dither (coefficient units), scalar or per pair (0 on modes not dithered).
    seed : int
        Seed of the signs (each state a child stream).
    """

    def __init__(self, shape, amplitude, seed):
        self.shape = tuple(shape)
        self.amplitude = np.broadcast_to(np.asarray(amplitude, float), self.shape)
        self._seeds = np.random.SeedSequence(seed)

    def make_state(self):
        """A new state (its own random stream).

        Returns
        -------
        object with ``step(y)`` and ``history`` (list of the commands)
        """
        return _DitherState(self.amplitude, np.random.default_rng(self._seeds.spawn(1)[0]))


class _DitherState:
    def __init__(self, amplitude, rng):
        self.amplitude = amplitude
        self.rng = rng
        self.history = []

    def step(self, y):
        u = self.amplitude * self.rng.choice([-1.0, 1.0], self.amplitude.shape)
        self.history.append(u)
        return u


def dither_response(coeffs, commands, lag_weights):
    """The loop's measurement of the response diagonal from a dither record (module docstring).

    Parameters
    ----------
    coeffs : ndarray, shape (T, n_modes)
        Measured coefficients of the dither run, frame by frame.
    commands : ndarray, shape (T, n_modes)
        The dither commands (coefficient units) computed from each frame (command t acts from
        frame t + 1 on).
    lag_weights : ndarray, shape (L + 1,)
        Fraction of a frame's exposure with the command of lag l (index l; index 0 unused = 0).

    Returns
    -------
    d : ndarray, shape (n_modes,)
        Least-squares response (NaN where the mode was not dithered).
    se : ndarray, shape (n_modes,)
        Its standard error.
    """
    y = np.asarray(coeffs, float)
    u = np.asarray(commands, float)
    w = np.asarray(lag_weights, float)
    n_lag = w.size - 1
    t = y.shape[0]
    x = sum(w[l] * u[n_lag - l:t - l] for l in range(1, n_lag + 1))  # frames n_lag .. T-1
    y = y[n_lag:]
    sxx = np.sum(x * x, axis=0)
    with np.errstate(invalid="ignore", divide="ignore"):
        d = -np.sum(y * x, axis=0) / sxx
        resid = y + d * x
        se = np.sqrt(np.sum(resid**2, axis=0) / (y.shape[0] - 1) / sxx)
    d[sxx == 0] = np.nan
    se[sxx == 0] = np.nan
    return d, se


def dither_amplitude(coeffs, day, lag_weights, n_frames, target_error=0.01, least=0.2, most=1.0):
    """The dither whose pooled optical gain has a given predicted standard error.

    From :func:`dither_response`'s least squares: with the dither x_t = delta sum_l w_l eps_(t-l)
    (Rademacher signs, independent over frames and modes) the response of mode k has variance
    v_k / (n delta^2 sum_l w_l^2) over n frames, v_k the variance of what else the coefficient
    carries (turbulence and photon noise: the open loop's own record); over the daytime
    response d_k (G ~ 1) and pooled by inverse variance (:func:`pooled_gain`),

        SE(G)^2 = 1 / (n delta^2 sum_l w_l^2 sum_k d_k^2 / v_k),

    solved for delta. A fainter star raises v_k and so the dither, up to ``most``: the
    measurement keeps its precision where a fixed dither would lose it (10^(0.2 dm) for dm
    magnitudes where photon noise dominates).

    Parameters
    ----------
    coeffs : ndarray, shape (T, n_modes)
        Open-loop coefficients recorded before the dither starts.
    day : ndarray, shape (n_modes,)
        Daytime response diagonal (:func:`daytime_response`; 0 on inactive modes).
    lag_weights : ndarray
        As for :func:`dither_response`.
    n_frames : int
        Frames the dither will run.
    target_error : float
        Predicted standard error of the pooled G.
    least, most : float
        The range of the returned dither (coefficient units).

    Returns
    -------
    float
    """
    v = np.var(np.asarray(coeffs, float), axis=0)
    w2 = float(np.sum(np.asarray(lag_weights, float) ** 2))
    ok = (np.asarray(day) != 0) & (v > 0)
    info = n_frames * w2 * float(np.sum(np.asarray(day)[ok] ** 2 / v[ok]))
    if info <= 0:
        return float(most)
    return float(np.clip(1.0 / (target_error * np.sqrt(info)), least, most))


def pooled_gain(ratio, se):
    """Inverse-variance weighted mean of per-mode optical gains, and its standard error.

    Parameters
    ----------
    ratio, se : ndarray
        Per-mode G_k and standard errors (NaN entries left out).

    Returns
    -------
    gain, error : float
    """
    ok = np.isfinite(ratio) & np.isfinite(se) & (se > 0)
    w = 1.0 / se[ok] ** 2
    return float(np.sum(w * ratio[ok]) / np.sum(w)), float(1.0 / np.sqrt(np.sum(w)))


@dataclass(frozen=True)
class OpticalGain:
    """An optical-gain measurement beside the simulator's truth.

    Parameters
    ----------
    measured, measured_error : float
        Pooled dither measurement and its standard error.
    truth, truth_error : float
        Pooled truth at the dither run's states.
    per_mode_measured, per_mode_truth : ndarray, shape (n_modes,)
        G_k (NaN on inactive modes).
    per_mode_measured_error, per_mode_truth_error : ndarray, shape (n_modes,)
        Their standard errors.
    radius : ndarray, shape (n_modes,)
        Each mode's separation (lambda/D).
    """

    measured: float
    measured_error: float
    truth: float
    truth_error: float
    per_mode_measured: np.ndarray
    per_mode_truth: np.ndarray
    per_mode_measured_error: np.ndarray
    per_mode_truth_error: np.ndarray
    radius: np.ndarray

    def by_radius(self, edges):
        """Pooled G (:func:`pooled_gain`) in separation bins, measured and truth.

        Parameters
        ----------
        edges : sequence of float
            Bin edges (lambda/D).

        Returns
        -------
        list of dict
            ``r_lo``, ``r_hi``, ``n_modes``, ``measured``, ``measured_error``, ``truth``,
            ``truth_error``.
        """
        out = []
        for lo, hi in zip(edges[:-1], edges[1:]):
            s = (self.radius > lo) & (self.radius <= hi) & np.isfinite(self.per_mode_measured)
            if s.any():
                m, m_se = pooled_gain(self.per_mode_measured[s], self.per_mode_measured_error[s])
                t, t_se = pooled_gain(self.per_mode_truth[s], self.per_mode_truth_error[s])
                out.append({"r_lo": float(lo), "r_hi": float(hi), "n_modes": int(s.sum()), "measured": m,
                            "measured_error": m_se, "truth": t, "truth_error": t_se})
        return out
