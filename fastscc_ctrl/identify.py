"""Per-mode model identification: AR(1) turbulence plus white noise by exact Gaussian likelihood.

Each mode's open-loop (or pseudo open-loop) record is modelled as s_k = phi_k + n_k with
phi_k = p phi_{k-1} + w_k (var w = q, stationary start) and white noise n_k (var r). Its exact
Gaussian log-likelihood is the Kalman filter's prediction-error decomposition (Harvey,
*Forecasting, Structural Time Series Models and the Kalman Filter*, 1989, sec. 3.4):

    log L = -1/2 sum_k [log(2 pi S_k) + e_k^2 / S_k],

with the innovations e_k = s_k - shat_{k|k-1} and their variances S_k = P_{k|k-1} + r from the
time-varying Riccati recursion started at the stationary variance P_{0|-1} = q / (1 - p^2).
Writing q = sigma^2, r = sigma^2 lambda, the maximum over sigma^2 is closed-form
(sigma^2 = mean(e^2 / S) of the unit-q filter), which leaves two parameters per mode
(p, lambda); they are found by a damped Newton iteration on every mode at once, from the
maximum of the Whittle likelihood on a grid (:func:`_start`). Standard errors come from the
inverse of the observed information (the negative Hessian of log L in (p, log q, log r),
by central differences), the Cramér-Rao bound the maximum-likelihood estimate reaches for long
records.
"""

from dataclasses import dataclass

import numpy as np

__all__ = ["AR1NoiseFit", "fit_ar1_noise"]

_P_MAX = 1 - 1e-6  # |p| below this: a stationary process
_LAM_RANGE = (1e-8, 1e8)  # noise-to-drive variance ratio r / q


@dataclass(frozen=True)
class AR1NoiseFit:
    """The maximum-likelihood AR(1) + white-noise model of every mode.

    Parameters
    ----------
    pole, q, r : ndarray (M,)
        The AR(1) pole p, the driving variance q and the noise variance r of each mode.
    pole_se, q_se, r_se : ndarray (M,)
        Their standard errors (inverse observed information; NaN where it is singular).
    loglik : ndarray (M,)
        The maximum of the exact Gaussian log-likelihood.
    n_frames : int
        Frames of each record.
    """

    pole: np.ndarray
    q: np.ndarray
    r: np.ndarray
    pole_se: np.ndarray
    q_se: np.ndarray
    r_se: np.ndarray
    loglik: np.ndarray
    n_frames: int


def _filter(y, p, lam):
    """Innovations sums of the unit-q Kalman filter: (sum e^2 / S, sum log S), per mode.

    ``y`` (N, M), ``p`` and ``lam`` (M,): one Python loop over the frames, vectorised over
    the modes (the Riccati part does not depend on the data).
    """
    n = y.shape[0]
    pp = p * p
    big = 1.0 / (1.0 - pp)  # stationary P_{0|-1} for q = 1
    x = np.zeros(y.shape[1])
    sum_q = np.zeros(y.shape[1])
    sum_log = np.zeros(y.shape[1])
    for k in range(n):
        s = big + lam
        e = y[k] - x
        sum_q += e * e / s
        sum_log += np.log(s)
        gain = big / s
        x = p * (x + gain * e)
        big = pp * big * lam / s + 1.0
    return sum_q, sum_log


def _profile(y, p, lam):
    """Profile log-likelihood over sigma^2 and the maximising sigma^2 (module docstring)."""
    n = y.shape[0]
    sum_q, sum_log = _filter(y, p, lam)
    sigma2 = sum_q / n
    return -0.5 * (n * np.log(2 * np.pi * sigma2) + sum_log + n), sigma2


def _full(y, p, logq, logr):
    """Exact log-likelihood at (p, log q, log r)."""
    q, r = np.exp(logq), np.exp(logr)
    sum_q, sum_log = _filter(y / np.sqrt(q), p, r / q)
    n = y.shape[0]
    return -0.5 * (n * np.log(2 * np.pi) + n * np.log(q) + sum_log + sum_q)


def _start(y):
    """Starting (p, lambda) of every mode: the maximum of the Whittle likelihood on a grid.

    The Whittle approximation -sum_k [log S(f_k) + I(f_k) / S(f_k)] over the periodogram I
    (Whittle 1953) costs one FFT per mode and no recursion, so a grid of poles and noise
    ratios covers the slow, noise-buried modes whose exact likelihood has a second, spurious
    maximum near p = 0 (white noise).
    """
    n = y.shape[0]
    spec = np.abs(np.fft.rfft(y, axis=0)[1:n // 2]) ** 2 / n  # (K, M), DC dropped
    w = 2 * np.pi * np.arange(1, n // 2) / n
    poles = np.r_[0.0, 0.5, 1 - np.geomspace(0.3, 3e-4, 14)]
    lams = np.geomspace(1e-4, 1e5, 19)
    best = np.full(y.shape[1], -np.inf)
    p0 = np.full(y.shape[1], 0.5)
    l0 = np.ones(y.shape[1])
    for p in poles:
        ar = 1.0 / np.abs(1 - p * np.exp(-1j * w)) ** 2  # (K,)
        for lam in lams:
            g = ar + lam
            sigma2 = np.mean(spec / g[:, None], axis=0)
            ll = -w.size * np.log(sigma2) - np.sum(np.log(g))
            better = ll > best
            best[better], p0[better], l0[better] = ll[better], p, lam
    return np.clip(p0, 0.0, 0.9995), np.clip(l0, *_LAM_RANGE)


def fit_ar1_noise(series, n_newton=30):
    """Maximum-likelihood AR(1) + white noise of every mode of a record (module docstring).

    Parameters
    ----------
    series : ndarray (n_frames, ...)
        One record per mode, time on axis 0 (at least 64 frames); the mean is removed.
    n_newton : int
        Most Newton steps on the profile likelihood.

    Returns
    -------
    AR1NoiseFit
        Arrays over the modes flattened in C order.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> w = rng.standard_normal((6000, 1)) * np.sqrt(1 - 0.9 ** 2)
    >>> phi = np.zeros_like(w)
    >>> for k in range(1, 6000):
    ...     phi[k] = 0.9 * phi[k - 1] + w[k]
    >>> fit = fit_ar1_noise(phi + 0.3 * rng.standard_normal(phi.shape))
    >>> bool(abs(fit.pole[0] - 0.9) < 4 * fit.pole_se[0])
    True
    """
    y = np.asarray(series, dtype=float)
    if y.ndim < 1 or y.shape[0] < 64 or not np.all(np.isfinite(y)):
        raise ValueError(f"series must be finite with at least 64 frames on axis 0, got shape {y.shape}")
    y = y.reshape(y.shape[0], -1)
    y = y - y.mean(axis=0)
    if np.any(np.all(y == 0, axis=0)):
        raise ValueError("series has a constant mode: no model to fit")
    p, lam = _start(y)
    # Newton on (atanh p, log lambda), all modes at once, central differences, step halving
    u = np.stack([np.arctanh(p), np.log(lam)])
    h = 1e-4

    def ll(v):
        return _profile(y, np.clip(np.tanh(v[0]), -_P_MAX, _P_MAX), np.clip(np.exp(v[1]), *_LAM_RANGE))[0]

    f0 = ll(u)
    for _ in range(n_newton):
        e = np.eye(2)[:, :, None] * h
        fp = np.stack([ll(u + e[i]) for i in range(2)])
        fm = np.stack([ll(u - e[i]) for i in range(2)])
        grad = (fp - fm) / (2 * h)
        hess = np.empty((2, 2, u.shape[1]))
        for i in range(2):
            hess[i, i] = (fp[i] - 2 * f0 + fm[i]) / (h * h)
        fpp = ll(u + e[0] + e[1])
        hess[0, 1] = hess[1, 0] = (fpp - fp[0] - fp[1] + f0) / (h * h)
        # Newton step where the Hessian is negative definite, else a gradient step
        det = hess[0, 0] * hess[1, 1] - hess[0, 1] ** 2
        newton = (hess[0, 0] < 0) & (det > 0)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = -np.stack([hess[1, 1] * grad[0] - hess[0, 1] * grad[1],
                              -hess[0, 1] * grad[0] + hess[0, 0] * grad[1]]) / det
        step = np.where(newton, step, 0.1 * grad / np.maximum(np.abs(grad).max(axis=0), 1e-12))
        step = np.clip(np.nan_to_num(step), -1.0, 1.0)
        best = f0.copy()
        taken = np.zeros(u.shape[1], bool)
        for scale in (1.0, 0.5, 0.25, 0.125):  # step halving until the likelihood rises
            trial = u + scale * step * ~taken
            ft = ll(trial)
            better = (ft > best) & ~taken
            u[:, better] = trial[:, better]
            best[better] = ft[better]
            taken |= better
        done = np.max(np.abs(step), initial=0.0) < 1e-7 or not taken.any()
        f0 = best
        if done:
            break
    p = np.clip(np.tanh(u[0]), -_P_MAX, _P_MAX)
    lam = np.clip(np.exp(u[1]), *_LAM_RANGE)
    loglik, sigma2 = _profile(y, p, lam)
    q, r = sigma2, sigma2 * lam
    # standard errors: observed information in (p, log q, log r), central differences
    theta = np.stack([p, np.log(q), np.log(r)])
    steps = np.array([1e-4, 1e-3, 1e-3])
    f_c = _full(y, *theta)
    info = np.empty((3, 3, theta.shape[1]))
    for i in range(3):
        di = np.zeros((3, 1))
        di[i] = steps[i]
        fpi, fmi = _full(y, *(theta + di)), _full(y, *(theta - di))
        info[i, i] = -(fpi - 2 * f_c + fmi) / steps[i] ** 2
        for j in range(i):
            dj = np.zeros((3, 1))
            dj[j] = steps[j]
            fpp = _full(y, *(theta + di + dj))
            fpm = _full(y, *(theta + di - dj))
            fmp = _full(y, *(theta - di + dj))
            fmm = _full(y, *(theta - di - dj))
            info[i, j] = info[j, i] = -(fpp - fpm - fmp + fmm) / (4 * steps[i] * steps[j])
    cov = np.full_like(info, np.nan)
    ok = np.all(np.isfinite(info), axis=(0, 1))
    cov[:, :, ok] = np.moveaxis(np.linalg.pinv(np.moveaxis(info[:, :, ok], -1, 0)), 0, -1)
    var = np.stack([cov[i, i] for i in range(3)])
    se = np.sqrt(np.where(var > 0, var, np.nan))
    return AR1NoiseFit(p, q, r, se[0], q * se[1], r * se[2], loglik, int(y.shape[0]))
