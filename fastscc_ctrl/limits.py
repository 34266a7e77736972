"""The limit of control: the smallest frame residual any causal controller can reach.

For the sampled loop (:class:`~fastscc_ctrl.loop.Plant`, discrete model) with tau = (m + a) T,
the DM's frame average is d_k = z^-(1+m) ((1 - a) + a z^-1) u_k and a command u_k may use the
measurement y_k. The pseudo open loop s_k = y_k + d_k = phi_k + n_k (turbulence plus noise) is
known up to frame k when u_k is computed, and u_k reaches the frame averages from k + 1 + m
on. For a < 1/2 the DM's mixing D(z) = (1 - a) + a z^-1 has its zero -a / (1 - a) inside the
unit circle, so any causal, stable filter of s can be realised as d = z^-(1+m) (filter of s)
(the Youla parametrisation of a stable plant), and the smallest frame residual E[(phi - d)^2]
is the (1 + m)-step prediction error of phi from s_0 .. s_k.

AR(1) turbulence plus white noise, phi_k = p phi_{k-1} + w_k (var w = q), s_k = phi_k + n_k
(var n = r): the Kalman filter's steady state (Anderson & Moore, *Optimal Filtering*, 1979,
ch. 4) has the one-step prediction variance P solving P = p^2 P r / (P + r) + q, i.e. the
positive root of

    P^2 + P (r (1 - p^2) - q) - q r = 0,

and gain K = P / (P + r). The prediction of phi_{k+1+m} is p^(1+m) times the filtered
estimate, whose error is p^(2m) P + q (1 - p^(2m)) / (1 - p^2): the limit J_lim. For unit
variance (q = 1 - p^2) and m = 0 this is J_lim = q [(1 - r) + sqrt((1 - r)^2 + 4 r / q)] / 2.
It is reached by

    C(z) = p^(1+m) K / (D(z) [1 - (1 - K) p z^-1 - K p^(1+m) z^-(1+m)]),

which for m = 0 is p K / (D(z) (1 - p z^-1)): the filtered estimate's recursion, its
prediction, and the inverse of D (derivation: set d = z^-(1+m) p^(1+m) phihat and
s = y + d in phihat = K s / (1 - (1 - K) p z^-1)).

**Any AR(n) + noise model** (:class:`~fastscc_ctrl.identify.ARNoiseModel`, state x_k of the
companion form, F, e_1): the steady-state Kalman filter (prediction covariance P from the
DARE, gain K = P e_1 / (P_11 + r)) has the filtered covariance P_f = P - P e_1 e_1' P /
(P_11 + r), and the (1 + m)-step prediction error is

    J_lim = e_1' [F^(1+m) P_f F^(1+m)' + q sum_{j=0}^{m} F^j e_1 e_1' F^j'] e_1

(Anderson & Moore 1979, ch. 3-4), which for n = 1 is the closed form above (checked in the
tests). The filtered estimate obeys xhat_k = Psi xhat_{k-1} + K s_k with Psi = (I - K e_1') F,
so the prediction is T(z) s with T(z) = e_1' F^(1+m) (I - z^-1 Psi)^-1 K = N_T / C_T,
C_T(z^-1) = det(I - z^-1 Psi) and N_T = sum_j z^-j e_1' F^(1+m) B_j K, B_j = sum_{i<=j} c_i
Psi^(j-i) (the adjugate's coefficients). The controller that reaches the limit is

    C(z) = N_T / (D(z) [C_T - z^-(1+m) N_T]).

**Residual of any controller on a model.** The frame residual of a loop on AR(n) + noise is
the integral over the frame Nyquist band of S_phi |H_rej|^2 + S_n |H_n|^2 (discrete model,
exact for the sampled loop), i.e. the output variance of rational filters driven by white
noise, which :func:`white_noise_gain` evaluates exactly from the polynomials (Åström's
recursion, no frequency grid).
"""

import numpy as np

from .controllers import FilterController, conv_rows
from .identify import ARNoiseModel, _dare, det_coefficients
from .loop import as_loop, as_plant

__all__ = ["ar1_limit", "ar1_optimal_controller", "model_limit", "kalman_controller", "model_residual",
           "component_residual", "white_noise_gain"]

_LAM_MIN = 1e-12  # r / q below this: treated as this (a noise-free record's Riccati limit)


def _ar1_args(plant, pole, q, r):
    plant = as_plant(plant, "discrete")
    if not plant.a < 0.5:
        raise ValueError(f"the limit needs a delay fraction a < 1/2 (the DM mixing's zero inside the "
                         f"unit circle), got a = {plant.a:g}")
    p, q, r = np.broadcast_arrays(*(np.asarray(v, dtype=float) for v in (pole, q, r)))
    if not (np.all(np.abs(p) < 1) and np.all(np.isfinite(p))):
        raise ValueError("pole must be finite with |pole| < 1 (a stationary AR(1) process)")
    if not (np.all(q > 0) and np.all(np.isfinite(q))):
        raise ValueError("q (the driving variance) must be finite and > 0")
    if not (np.all(r >= 0) and np.all(np.isfinite(r))):
        raise ValueError("r (the noise variance) must be finite and >= 0")
    return plant, p, q, r


def _riccati(p, q, r):
    """One-step prediction variance P and Kalman gain K of AR(1) + white noise (module docstring)."""
    b = r * (1 - p * p) - q
    big = 0.5 * (-b + np.sqrt(b * b + 4 * q * r))
    return big, np.where(big + r > 0, big / np.where(big + r > 0, big + r, 1.0), 1.0)


def ar1_limit(plant, pole, q, r):
    """The smallest frame residual any causal controller reaches on AR(1) turbulence plus noise.

    Parameters
    ----------
    plant : Plant or LoopModel
        Frame period and delay, tau = (m + a) T with a < 1/2 (module docstring).
    pole : float or array_like
        AR(1) pole p of the frame-averaged turbulence, |p| < 1.
    q : float or array_like
        Variance of its driving noise (1 - p^2 for unit variance), > 0.
    r : float or array_like
        Variance of the white measurement noise per frame, >= 0.

    Returns
    -------
    float or ndarray
        J_lim = p^(2m) P + q (1 - p^(2m)) / (1 - p^2), broadcast over the arguments.

    Examples
    --------
    >>> from fastscc_ctrl.loop import Plant
    >>> p, r = 0.99, 0.1
    >>> q = 1 - p * p
    >>> j = float(ar1_limit(Plant(0.004, 0.001), p, q, r))
    >>> round(j, 6) == round(q * ((1 - r) + ((1 - r) ** 2 + 4 * r / q) ** 0.5) / 2, 6)
    True
    """
    plant, p, q, r = _ar1_args(plant, pole, q, r)
    big, _ = _riccati(p, q, r)
    m = plant.m
    out = p ** (2 * m) * big + q * (1 - p ** (2 * m)) / (1 - p * p)
    return float(out) if out.ndim == 0 else out


def ar1_optimal_controller(plant, pole, q, r):
    """The controller that reaches :func:`ar1_limit`, one per mode (module docstring).

    Parameters
    ----------
    plant, pole, q, r
        As for :func:`ar1_limit`.

    Returns
    -------
    FilterController
        C(z) = p^(1+m) K / (D(z) [1 - (1 - K) p z^-1 - K p^(1+m) z^-(1+m)]), with the
        arguments' broadcast shape as its mode shape.
    """
    plant, p, q, r = _ar1_args(plant, pole, q, r)
    _, k = _riccati(p, q, r)
    m = plant.m
    den = np.zeros(p.shape + (2 + m,))
    den[..., 0] = 1.0
    den[..., 1] -= (1 - k) * p
    den[..., 1 + m] -= k * p ** (1 + m)
    a = conv_rows(den.reshape(-1, den.shape[-1]), np.array([1.0 - plant.a, plant.a])).reshape(p.shape + (-1,))
    b = (p ** (1 + m) * k)[..., None]
    return FilterController(b, a)


def _model_args(plant, model):
    plant = as_plant(plant, "discrete")
    if not plant.a < 0.5:
        raise ValueError(f"the limit needs a delay fraction a < 1/2 (the DM mixing's zero inside the "
                         f"unit circle), got a = {plant.a:g}")
    if not isinstance(model, ARNoiseModel):
        raise TypeError(f"model must be an ARNoiseModel, got {type(model).__name__}")
    return plant, model


def _drift(model, drift):
    """The drift variances (M,) checked, or None."""
    if drift is None:
        return None
    d = np.broadcast_to(np.asarray(drift, dtype=float), (model.n_modes,))
    if not (np.all(d > 0) and np.all(np.isfinite(d))):
        raise ValueError("drift (the offset's random-walk step variance) must be finite and > 0")
    return d


def _state_space(model, drift):
    """F (M, N, N), observation h (M, N) and drive Q (M, N, N) of the model in units of q:
    the AR(n) companion form, with ``drift`` an offset state c_(k+1) = c_k + v_k appended."""
    f = model.transition()
    n = model.order
    obs = np.zeros((model.n_modes, n + (drift is not None)))
    obs[:, 0] = 1.0
    drive = np.zeros((model.n_modes,) + (obs.shape[1],) * 2)
    drive[:, 0, 0] = 1.0
    if drift is None:
        return f, obs, drive
    fa = np.zeros(drive.shape)
    fa[:, :n, :n] = f
    fa[:, n, n] = 1.0
    obs[:, n] = 1.0
    drive[:, n, n] = drift / model.q
    return fa, obs, drive


def _filter(model, noise_scale=1.0, drift=None):
    """F, h, Q, filtered covariance P_f and gain K of the steady-state Kalman filter (unit q)."""
    lam = np.maximum(noise_scale * model.r / model.q, _LAM_MIN)
    f, obs, drive = _state_space(model, drift)
    p = _dare(f, lam) if drift is None else _dare(f, lam, obs=obs, drive=drive)
    ph = np.einsum("mij,mj->mi", p, obs)
    sbar = np.einsum("mi,mi->m", obs, ph) + lam
    pf = p - ph[:, :, None] * ph[:, None, :] / sbar[:, None, None]
    return f, obs, drive, pf, ph / sbar[:, None]


def _powers(f, k):
    """F^0 .. F^k, a list of (M, n, n) arrays."""
    out = [np.broadcast_to(np.eye(f.shape[-1]), f.shape).copy()]
    for _ in range(k):
        out.append(out[-1] @ f)
    return out


def model_limit(plant, model, drift=None):
    """The smallest frame residual any causal controller reaches on each mode's model.

    Parameters
    ----------
    plant : Plant or LoopModel
        Frame period and delay, tau = (m + a) T with a < 1/2 (module docstring).
    model : ARNoiseModel
        AR(n) turbulence plus white noise of every mode (:mod:`fastscc_ctrl.identify`).
    drift : array_like (M,), optional
        With a value (> 0), the turbulence also holds a random-walk offset of this step
        variance per frame (:func:`kalman_controller`), and the limit is that model's.

    Returns
    -------
    ndarray (M,)
        J_lim = h' [F^(1+m) P_f F^(1+m)' + sum_{j<=m} F^j Q F^j'] h, times q (for AR(n) alone
        h = e_1 and Q = e_1 e_1').

    Examples
    --------
    >>> from fastscc_ctrl.identify import ARNoiseModel
    >>> from fastscc_ctrl.loop import Plant
    >>> model = ARNoiseModel([[0.99]], [1 - 0.99 ** 2], [0.1])
    >>> j = model_limit(Plant(0.004, 0.001), model)
    >>> bool(abs(j[0] - ar1_limit(Plant(0.004, 0.001), 0.99, 1 - 0.99 ** 2, 0.1)) < 1e-12)
    True
    """
    plant, model = _model_args(plant, model)
    f, obs, drive, pf, _ = _filter(model, 1.0, _drift(model, drift))
    pw = _powers(f, plant.m + 1)
    ahead = pw[plant.m + 1]
    pred = ahead @ pf @ np.swapaxes(ahead, -1, -2)
    total = pred + sum(pw[j] @ drive @ np.swapaxes(pw[j], -1, -2) for j in range(plant.m + 1))
    return model.q * np.einsum("mi,mij,mj->m", obs, total, obs)


def kalman_controller(plant, model, noise_scale=1.0, drift=None):
    """The controller that reaches :func:`model_limit`, one per mode (module docstring).

    Parameters
    ----------
    plant, model
        As for :func:`model_limit`.
    noise_scale : float or array_like (M,)
        Design for a noise variance ``noise_scale * r`` (>= 1 gives a more cautious filter:
        the family the margin-bounded controllers of :mod:`fastscc_ctrl.lqg` search); 1 is
        the optimum.
    drift : array_like (M,), optional
        Integral action: the model's turbulence also holds an offset c that drifts as a random
        walk, c_(k+1) = c_k + v_k with var v = ``drift`` (> 0, the model's units per frame),
        state (x, c), observation h = (e_1, 1). Its Kalman predictor follows any constant, so
        the controller's denominator vanishes at z = 1 (H_rej(1) = 0, as an integrator's).
        The step variance sets how fast an offset is taken out: about sqrt(drift / S) of it
        per frame, S the innovation variance (:func:`fastscc_ctrl.lqg.lqg_controllers`).

    Returns
    -------
    FilterController
        b = N_T (N taps), a = D (C_T - z^-(1+m) N_T), shapes (M, N) and (M, N + m + 3), N the
        state dimension (n, or n + 1 with ``drift``).
    """
    plant, model = _model_args(plant, model)
    scale = np.broadcast_to(np.asarray(noise_scale, dtype=float), (model.n_modes,))
    if not np.all(scale > 0):
        raise ValueError("noise_scale must be > 0")
    f, obs, _, _, gain = _filter(model, scale, _drift(model, drift))
    n, m = f.shape[-1], plant.m
    psi = f - gain[..., :, None] * np.einsum("mi,mij->mj", obs, f)[..., None, :]  # (I - K h') F
    c = np.concatenate([np.ones((model.n_modes, 1)), det_coefficients(psi)], axis=1)  # (M, n + 1)
    lead = np.einsum("mi,mij->mj", obs, _powers(f, m + 1)[m + 1])  # h' F^(1+m), (M, n)
    num = np.empty((model.n_modes, n))
    bj = np.broadcast_to(np.eye(n), psi.shape).copy()
    for j in range(n):
        if j:
            bj = c[:, j, None, None] * np.eye(n) + psi @ bj
        num[:, j] = np.einsum("mi,mij,mj->m", lead, bj, gain)
    den = np.zeros((model.n_modes, n + m + 2))
    den[:, :n + 1] = c
    den[:, 1 + m:1 + m + n] -= num
    return FilterController(num, conv_rows(den, np.array([1.0 - plant.a, plant.a])))


def white_noise_gain(num, den):
    """sum_k h_k^2 of N(z^-1) / D(z^-1) per row: the output variance for unit white input.

    Åström's recursion (Åström, *Introduction to Stochastic Control Theory*, 1970, ch. 5,
    sec. 3): with a^n = den, b^n = num (padded to one length), alpha_k = a^k_k / a^k_0,
    beta_k = b^k_k / a^k_0, a^(k-1)_i = a^k_i - alpha_k a^k_(k-i), b^(k-1)_i = b^k_i - beta_k
    a^k_(k-i), and sum h^2 = [sum_k b^k_k beta_k + (b^0_0)^2 / a^0_0] / a^n_0. It is also
    the Schur-Cohn test: D is stable iff every |alpha_k| < 1; unstable rows get inf.

    Parameters
    ----------
    num, den : ndarray (M, p), (M, q)
        Coefficients in ascending powers of z^-1, den[:, 0] != 0.

    Returns
    -------
    ndarray (M,)
    """
    n = max(num.shape[1], den.shape[1])
    a = np.zeros((den.shape[0], n))
    b = np.zeros((den.shape[0], n))
    a[:, :den.shape[1]] = den
    b[:, :num.shape[1]] = num
    a0 = a[:, 0].copy()
    total = np.zeros(a.shape[0])
    stable = np.ones(a.shape[0], bool)
    for k in range(n - 1, 0, -1):
        alpha = a[:, k] / a[:, 0]
        beta = b[:, k] / a[:, 0]
        stable &= np.abs(alpha) < 1
        total += b[:, k] * beta
        rev = a[:, k::-1]  # a_k .. a_0
        a, b = a[:, :k] - alpha[:, None] * rev[:, :k], b[:, :k] - beta[:, None] * rev[:, :k]
    with np.errstate(invalid="ignore", divide="ignore"):
        total += b[:, 0] ** 2 / a[:, 0]
        out = total / a0
    return np.where(stable & (a[:, 0] * a0 > 0), out, np.inf)


def model_residual(loop, model):
    """Frame residual of each mode's loop on its AR(n) + noise model, exact (module docstring).

    With C = B / A_c and the discrete plant z^-(1+m) D, the loop's characteristic polynomial
    chi = A_c + z^-(1+m) D B (:meth:`~fastscc_ctrl.loop.LoopModel.characteristic_polynomial`),
    H_rej = A_c / chi and H_n = z^-(1+m) D B / chi, so the residual is
    q |A_c / (chi A)|^2_2 + r |z^-(1+m) D B / chi|^2_2, each by :func:`white_noise_gain`.

    Parameters
    ----------
    loop : LoopModel
        Any controllers, one per mode (or one broadcast); its model is ignored (the sampled
        loop is the discrete one).
    model : ARNoiseModel
        The modes' turbulence and noise.

    Returns
    -------
    ndarray (M,)
        The frame-averaged residual variance (units of the model's q and r); inf for an
        unstable loop.
    """
    ar = np.concatenate([np.ones((model.n_modes, 1)), -model.coef], axis=1)
    return component_residual(loop, [(np.ones((model.n_modes, 1)), ar, model.q)], model.r)


def component_residual(loop, components, r):
    """Frame residual of each mode's loop on turbulence made of rational components plus noise.

    phi = sum_c (N_c / D_c) w_c (white w_c of variance q_c, independent) and white noise of
    variance r: with chi the loop's characteristic polynomial and C = B / A_c, the residual is
    sum_c q_c |N_c A_c / (D_c chi)|^2_2 + r |z^-(1+m) D B / chi|^2_2 (:func:`model_residual`,
    each term by :func:`white_noise_gain`).

    Parameters
    ----------
    loop : LoopModel
        Any controllers, one per mode (or one broadcast); its model is ignored.
    components : sequence of (num, den, q)
        Per component: numerator and denominator coefficients (M, .) in ascending powers of
        z^-1 (den stable) and the driving variance (M,).
    r : ndarray (M,)
        Noise variance per frame.

    Returns
    -------
    ndarray (M,)
        The frame-averaged residual variance; inf for an unstable loop.
    """
    loop = as_loop(loop)
    m = np.shape(r)[0]
    b, ac = (np.broadcast_to(c, (m, c.shape[-1])) for c in loop.controller.coefficients())
    chi = np.broadcast_to(loop.characteristic_polynomial(), (m, loop.characteristic_polynomial().shape[-1]))
    off = ~np.any(b != 0, axis=1)  # C = 0: H_rej = 1 exactly (A_c's roots cancel in A_c / chi)
    if off.any():
        ac, chi = ac.copy(), chi.copy()
        ac[off], chi[off] = 0.0, 0.0
        ac[off, 0], chi[off, 0] = 1.0, 1.0
    out = sum(q * white_noise_gain(conv_rows(num, ac), conv_rows(den, chi)) for num, den, q in components)
    return out + r * white_noise_gain(conv_rows(b, loop.plant.coefficients()), chi)
