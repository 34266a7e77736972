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
"""

import numpy as np

from .controllers import FilterController
from .loop import as_plant

__all__ = ["ar1_limit", "ar1_optimal_controller"]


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
    d = np.array([1.0 - plant.a, plant.a])
    den = np.zeros(p.shape + (2 + m,))
    den[..., 0] = 1.0
    den[..., 1] -= (1 - k) * p
    den[..., 1 + m] -= k * p ** (1 + m)
    a = np.zeros(p.shape + (den.shape[-1] + 1,))
    for j, dj in enumerate(d):
        a[..., j:j + den.shape[-1]] += dj * den
    b = (p ** (1 + m) * k)[..., None]
    return FilterController(b, a)
