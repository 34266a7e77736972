"""Per-mode model identification: AR(n) turbulence plus white noise by exact Gaussian likelihood.

Each mode's open-loop (or pseudo open-loop) record is modelled as s_k = phi_k + n_k with the
stationary AR(n) process phi_k = sum_i a_i phi_{k-i} + w_k (var w = q) and white noise n_k
(var r); n = 1 is an exponentially correlated mode, n = 2 also a damped oscillator (a
frozen-flow line). In state-space form x_k = (phi_k, .., phi_{k-n+1}), x_{k+1} = F x_k + e_1
w_k, s_k = e_1' x_k + n_k with F the companion matrix of a.

**Exact likelihood.** The steady-state Kalman filter (prediction covariance P, the DARE's
solution by the doubling algorithm, Anderson & Moore, *Optimal Filtering*, 1979, sec. 4.4)
started from xhat_0 = 0 turns the record into e = L s with L unit lower triangular: the
innovations filter A(z) / C(z), A(z) = 1 - sum a_i z^-i and C(z) = det(I - z^-1 Phi) with
Phi = F (I - K e_1'), K = P e_1 / Sbar, Sbar = P_11 + r. Its output is not white because the
record starts from the stationary state covariance Pi (the Lyapunov solution), not P: writing
x_0 as a N(0, P) part plus an independent N(0, Pi - P) part (Pi >= P),

    Cov(e) = Sbar I + U D U',    U_k = e_1' Phi^k,    D = Pi - P,

so, with det L = 1, the exact log-likelihood of s ~ N(0, Sigma) is

    log L = -1/2 [N log(2 pi) + N log Sbar + log det(I + D G) + (e'e - b' D (I + G D)^-1 b / Sbar) / Sbar],

G = U'U / Sbar, b = U'e (the matrix determinant lemma and the Woodbury identity; an n x n
problem per mode). e and U are one linear recursion x_k = in_k - sum c_i x_{k-i} (U's
columns obey C's recursion, Cayley-Hamilton), compiled and threaded over the records
(:mod:`fastscc_ctrl._compiled`). This equals the prediction-error decomposition of the time-varying Kalman filter
(Harvey, *Forecasting, Structural Time Series Models and the Kalman Filter*, 1989, sec. 3.4)
and the dense Gaussian density (checked in the tests).

**Fit.** The parameters are the partial autocorrelations kappa_1..n of the AR part (|kappa| < 1
is stationarity; Levinson's step-up gives a), q and lambda = r / q. q is profiled out
(q = mean of the unit-q quadratic form), leaving n + 1 parameters per mode, found by a
quasi-Newton ascent of the exact likelihood on all modes at once (:func:`_scoring`: exact
gradients by forward differences, Whittle's information as the first curvature, BFGS
updates, steps shortened until log L rises) from the best of several starts (a Whittle-likelihood
grid for AR(1), Whittle 1953; for AR(2) the AR(1) fit and screened oscillators, double poles and
the modified Yule-Walker estimate). :func:`refine_ar_noise` runs the same ascent from a given
model. Standard errors: the inverse of Whittle's expected information in (a, log q, log r).
The order of each mode is the candidate with the smallest information criterion (BIC by
default, Schwarz 1978: -2 log L + (n + 2) log N, plus log(N / 2) for the oscillator's
frequency, searched over the N / 2 Fourier frequencies; AIC: -2 log L + 2 (n + 2)); AR(2) is
fitted only where a Whittle screen says it could win.
"""

from dataclasses import dataclass

import numpy as np
import scipy.fft
import scipy.ndimage

from ._compiled import dare_doubling, innovation_sums

__all__ = ["ARNoiseModel", "ARNoiseFit", "fit_ar_noise", "refine_ar_noise", "log_likelihood", "kalman_terms",
           "det_coefficients", "cumulative_periodogram_test", "is_stationary", "ORDERS", "CRITERIA"]

#: Candidate AR orders of :func:`fit_ar_noise`.
ORDERS = (1, 2)
#: Information criteria of the order choice.
CRITERIA = ("bic", "aic")

_KAPPA_MAX = 1 - 1e-7  # |partial autocorrelation| below this: a stationary process
_LAM_RANGE = (1e-8, 1e8)  # noise-to-drive variance ratio r / q
_LL_TOL = 1e-3  # a step that raises log L by less than this per record ends the iteration


@dataclass(frozen=True)
class ARNoiseModel:
    """AR(n) turbulence plus white noise, one model per mode (module docstring).

    Parameters
    ----------
    coef : ndarray (M, n)
        a_1..a_n of phi_k = sum_i a_i phi_{k-i} + w_k (zero-padded for a lower order).
    q : ndarray (M,)
        Variance of the driving noise w, > 0.
    r : ndarray (M,)
        Variance of the white measurement noise per frame, >= 0.
    """

    coef: np.ndarray
    q: np.ndarray
    r: np.ndarray

    def __post_init__(self):
        coef = np.atleast_2d(np.asarray(self.coef, dtype=float))
        q = np.broadcast_to(np.asarray(self.q, dtype=float), coef.shape[:1]).copy()
        r = np.broadcast_to(np.asarray(self.r, dtype=float), coef.shape[:1]).copy()
        if not (np.all(np.isfinite(coef)) and np.all(q > 0) and np.all(np.isfinite(q))
                and np.all(r >= 0) and np.all(np.isfinite(r))):
            raise ValueError("coef must be finite, q finite and > 0, r finite and >= 0")
        object.__setattr__(self, "coef", coef)
        object.__setattr__(self, "q", q)
        object.__setattr__(self, "r", r)
        if not np.all(is_stationary(coef)):
            raise ValueError("every mode's AR part must be stationary (all poles inside the unit circle)")

    @property
    def n_modes(self):
        """Number of modes."""
        return int(self.coef.shape[0])

    @property
    def order(self):
        """State dimension n (the padded AR order)."""
        return int(self.coef.shape[1])

    def poles(self):
        """Poles of the AR part, roots of z^n - a_1 z^(n-1) - .. - a_n.

        Returns
        -------
        ndarray of complex (M, n)
        """
        return np.linalg.eigvals(self.transition()) if self.order > 1 else self.coef.astype(complex)

    def transition(self):
        """Companion matrices F of the state (phi_k, .., phi_{k-n+1}).

        Returns
        -------
        ndarray (M, n, n)
        """
        return _companion(self.coef)

    def state_covariance(self):
        """Stationary covariance Pi of the state (phi_k, .., phi_{k-n+1}).

        Returns
        -------
        ndarray (M, n, n)
        """
        return self.q[:, None, None] * _lyapunov(self.transition())

    def variance(self):
        """Stationary variance of phi (the open-loop frame residual without noise).

        Returns
        -------
        ndarray (M,)
        """
        return self.state_covariance()[:, 0, 0]

    def turbulence_psd(self, f, ts):
        """One-sided PSD of phi, 2 T q / |A(e^{2 pi i f T})|^2 (units^2/Hz), shape (M, K).

        Parameters
        ----------
        f : array_like (K,)
            Frequencies (Hz), in [0, 1 / (2 T)].
        ts : float
            Frame period T (s).

        Returns
        -------
        ndarray (M, K)
        """
        zinv = np.exp(-2j * np.pi * np.asarray(f, dtype=float) * ts)
        a = np.ones(self.coef.shape[:1] + zinv.shape, dtype=complex)
        for i in range(self.order):
            a -= self.coef[:, i, None] * zinv ** (i + 1)
        return 2 * ts * self.q[:, None] / np.abs(a) ** 2

    def psd(self, f, ts):
        """One-sided PSD of the record s = phi + n (turbulence plus 2 T r).

        Parameters
        ----------
        f : array_like (K,)
            Frequencies (Hz).
        ts : float
            Frame period T (s).

        Returns
        -------
        ndarray (M, K)
        """
        return self.turbulence_psd(f, ts) + 2 * ts * self.r[:, None]

    def to_dict(self):
        """Plain lists (JSON).

        Returns
        -------
        dict
            ``coef``, ``q``, ``r``.
        """
        return {"coef": self.coef.tolist(), "q": self.q.tolist(), "r": self.r.tolist()}


@dataclass(frozen=True)
class ARNoiseFit:
    """The maximum-likelihood AR(n) + white-noise model of every mode.

    Parameters
    ----------
    model : ARNoiseModel
        The chosen model of every mode (coefficients padded to the largest candidate order).
    order : ndarray of int (M,)
        The chosen AR order of each mode.
    coef_se : ndarray (M, n)
        Standard errors of ``model.coef`` (NaN where the information is singular, 0 where
        padded).
    q_se, r_se : ndarray (M,)
        Standard errors of q and r.
    cov : ndarray (M, n + 2, n + 2)
        Covariance of (a_1..a_n, log q, log r) (rows of padded coefficients are 0).
    loglik : ndarray (M,)
        The maximum of the exact Gaussian log-likelihood at the chosen order.
    criterion : ndarray (len(orders), M)
        The information criterion of every candidate order.
    orders : tuple of int
        The candidate orders.
    n_frames : int
        Frames of each record.
    offset_power : ndarray (M,)
        The squared mean of each mode's record (averaged over its records), removed before
        the fit: the static part that integral action takes out
        (:class:`fastscc_ctrl.lqg.LQGSpec`).
    """

    model: ARNoiseModel
    order: np.ndarray
    coef_se: np.ndarray
    q_se: np.ndarray
    r_se: np.ndarray
    cov: np.ndarray
    loglik: np.ndarray
    criterion: np.ndarray
    orders: tuple
    n_frames: int
    offset_power: np.ndarray

    @property
    def n_modes(self):
        """Number of modes."""
        return self.model.n_modes

    def model_dict(self, i):
        """Mode ``i``'s model as plain numbers: ``order``, ``coef``, ``q``, ``r`` and their SEs.

        Parameters
        ----------
        i : int
            Mode index (flattened).

        Returns
        -------
        dict
        """
        n = int(self.order[i])
        return {"order": n, "coef": self.model.coef[i, :n].tolist(), "q": float(self.model.q[i]),
                "r": float(self.model.r[i]), "coef_se": self.coef_se[i, :n].tolist(),
                "q_se": float(self.q_se[i]), "r_se": float(self.r_se[i])}


# ----------------------------------------------------------------------------- state space
def is_stationary(coef):
    """Whether each row of AR coefficients has all its poles inside the unit circle.

    Parameters
    ----------
    coef : ndarray (M, n)
        a_1..a_n per row.

    Returns
    -------
    ndarray of bool (M,)
    """
    coef = np.atleast_2d(coef)
    return np.all(np.abs(np.linalg.eigvals(_companion(coef))) < 1, axis=-1)


def _companion(coef):
    n = coef.shape[-1]
    f = np.zeros(coef.shape[:-1] + (n, n))
    f[..., 0, :] = coef
    for i in range(1, n):
        f[..., i, i - 1] = 1.0
    return f


def _lyapunov(f):
    """Pi = F Pi F' + e_1 e_1' for every mode (vec form, (I - F x F) vec Pi = vec e_1 e_1')."""
    n = f.shape[-1]
    kron = np.einsum("...ij,...kl->...ikjl", f, f).reshape(f.shape[:-2] + (n * n, n * n))
    rhs = np.zeros(f.shape[:-2] + (n * n,))
    rhs[..., 0] = 1.0
    return np.linalg.solve(np.eye(n * n) - kron, rhs[..., None])[..., 0].reshape(f.shape)


def _dare(f, lam, n_iter=64, obs=None, drive=None):
    """Kalman prediction covariance P = F P F' - F P h (h' P h + lam)^-1 h' P F' + Q.

    The structure-preserving doubling algorithm (Chu, Fan & Lin, *Linear Algebra Appl.* 396,
    2005) on the dual control DARE with A = F', G = h h' / lam, H = Q; quadratic
    convergence, each mode stopped when its update is below 1e-13 relative
    (:func:`fastscc_ctrl._compiled.dare_doubling`). By default the
    observation is h = e_1 and the drive Q = e_1 e_1' (the companion form of AR(n), unit q);
    ``obs`` (M, n) and ``drive`` (M, n, n) give another state-space model (an offset state,
    :func:`fastscc_ctrl.limits.kalman_controller`), which needs a stabilising solution:
    (F, h') detectable and no mode of F on the unit circle that Q does not drive.
    """
    n = f.shape[-1]
    if n == 1 and obs is None and drive is None:  # the scalar Riccati equation's positive root
        p2 = f[..., 0, 0] ** 2
        bq = lam * (1 - p2) - 1
        return (0.5 * (-bq + np.sqrt(bq * bq + 4 * lam)))[..., None, None]
    a = np.swapaxes(f, -1, -2)
    if obs is None:
        g = np.zeros(a.shape)
        g[..., 0, 0] = 1.0 / lam
    else:
        g = obs[..., :, None] * obs[..., None, :] / np.asarray(lam)[..., None, None]
    if drive is None:
        h = np.zeros(a.shape)
        h[..., 0, 0] = 1.0
    else:
        h = np.broadcast_to(drive, a.shape)
    return dare_doubling(a, g, h, 1e-13, n_iter)


def det_coefficients(phi):
    """c_1..c_n of det(I - x Phi) = 1 + sum c_i x^i (Faddeev-LeVerrier), shape (..., n).

    Parameters
    ----------
    phi : ndarray (..., n, n)

    Returns
    -------
    ndarray (..., n)
    """
    n = phi.shape[-1]
    c = np.zeros(phi.shape[:-2] + (n,))
    m = np.zeros_like(phi)
    eye = np.eye(n)
    prev = np.ones(phi.shape[:-2])
    for k in range(1, n + 1):
        m = phi @ m + prev[..., None, None] * eye
        prev = -np.trace(phi @ m, axis1=-2, axis2=-1) / k
        c[..., k - 1] = prev
    return c


def kalman_terms(coef, lam):
    """Steady-state Kalman filter of AR(n) + noise with unit q (module docstring).

    Parameters
    ----------
    coef : ndarray (M, n)
        AR coefficients.
    lam : ndarray (M,)
        Noise-to-drive variance ratio r / q, > 0.

    Returns
    -------
    f, p, pi, gain, sbar
        Companion matrices (M, n, n), prediction covariance P, stationary covariance Pi,
        filter gain K = P e_1 / Sbar (M, n) and innovation variance Sbar = P_11 + lam (M,).
    """
    f = _companion(coef)
    p = _dare(f, lam)
    sbar = p[..., 0, 0] + lam
    return f, p, _lyapunov(f), p[..., :, 0] / sbar[..., None], sbar


# ----------------------------------------------------------------------------- likelihood
def _unit_terms(y, coef, lam, cols=None):
    """(quadratic form, log det) of the unit-q model (module docstring), summed over records.

    ``y`` (N, M, g): g independent records per mode sharing one model (a Fourier pair's
    cosine and sine: g = 2). Per parameter column j, on the records ``y[:, cols[j]]``
    (``cols`` None: column j). The recursions run compiled
    (:func:`fastscc_ctrl._compiled.innovation_sums`).
    """
    n_frames, n_modes, g = y.shape
    n = coef.shape[-1]
    cols = np.arange(n_modes) if cols is None else cols
    f, p, pi, gain, sbar = kalman_terms(coef, lam)
    phi = f - (f @ gain[..., :, None]) * np.eye(n)[0]  # F (I - K e_1')
    c = det_coefficients(phi)
    d = pi - p
    # the inputs that start C's recursion at U_0 .. U_{n-1} (U_k = e_1' Phi^k, U_0 = e_1')
    rows = [np.broadcast_to(np.eye(n)[0], coef.shape)]
    for _ in range(1, n):
        rows.append(np.einsum("mi,mij->mj", rows[-1], phi))
    starts = np.stack([rows[k] + sum(c[:, i - 1, None] * rows[k - i] for i in range(1, k + 1))
                       for k in range(n)])  # (n, M, n)
    flat = y.reshape(n_frames, n_modes * g)
    ycols = (cols[:, None] * g + np.arange(g)).ravel()  # every record of each parameter column
    rep = np.repeat(np.arange(cols.size), g)
    ee, b, gram = innovation_sums(flat, ycols, coef[rep], c[rep], starts[:, rep])
    quad, logdet = _combine(n_frames, ee, b, gram, d[rep], sbar[rep])
    return quad.reshape(-1, g).sum(axis=1), logdet.reshape(-1, g).sum(axis=1)


def _combine(n_frames, ee, b, gram, d, sbar):
    """(quadratic form, log det) from e'e, U'e and U'U (module docstring)."""
    gram = gram / sbar[:, None, None]
    eye = np.eye(d.shape[-1])
    logdet = n_frames * np.log(sbar) + np.linalg.slogdet(eye + d @ gram)[1]
    sol = np.linalg.solve(eye + gram @ d, b[..., None])[..., 0]
    quad = (ee - np.einsum("mi,mij,mj->m", b, d, sol) / sbar) / sbar
    return quad, logdet


def log_likelihood(y, coef, q, r):
    """Exact Gaussian log-likelihood of zero-mean records under AR(n) + noise (module docstring).

    Parameters
    ----------
    y : ndarray (N, M)
        One record per column.
    coef : ndarray (M, n)
        AR coefficients (stationary).
    q, r : ndarray (M,)
        Driving and noise variances, > 0.

    Returns
    -------
    ndarray (M,)
    """
    y = np.asarray(y, dtype=float)
    q, r = np.asarray(q, dtype=float), np.asarray(r, dtype=float)
    quad, logdet = _unit_terms(y[:, :, None], np.asarray(coef, dtype=float), r / q)
    n = y.shape[0]
    return -0.5 * (n * np.log(2 * np.pi) + n * np.log(q) + logdet + quad / q)


def _step_up(kappa):
    """AR coefficients from partial autocorrelations (Levinson-Durbin step-up), (M, n)."""
    a = np.zeros(kappa.shape)
    for j in range(kappa.shape[-1]):
        prev = a[..., :j].copy()
        a[..., :j] = prev - kappa[..., j, None] * prev[..., ::-1]
        a[..., j] = kappa[..., j]
    return a


def _profile(y, u, cols=None):
    """Profile log-likelihood over q at u = (atanh kappa_1..n, log lambda), and q, per column."""
    kappa = np.clip(np.tanh(u[:-1].T), -_KAPPA_MAX, _KAPPA_MAX)
    lam = np.clip(np.exp(u[-1]), *_LAM_RANGE)
    quad, logdet = _unit_terms(y, _step_up(kappa), lam, cols)
    n = y.shape[0] * y.shape[2]
    q = quad / n
    return -0.5 * (n * np.log(2 * np.pi * q) + logdet + n), q


def _batched(fun, y, points, modes=None):
    """``fun(y, u, cols)`` at several parameter points (list of (d, m) arrays), in one pass.

    ``modes`` (m,): the records' modes of the points' columns (default all, in order), so a
    subset of modes is evaluated without copying the records.
    """
    n_pts = len(points)
    modes = np.arange(y.shape[1]) if modes is None else modes
    m = modes.size
    vals = fun(y, np.concatenate(points, axis=1), np.tile(modes, n_pts))
    return [tuple(v[i * m:(i + 1) * m] for v in vals) if isinstance(vals, tuple) else vals[i * m:(i + 1) * m]
            for i in range(n_pts)]


def _scores(coef, lam, w):
    """d log S(w_k) / d(a_1..a_n, log q, log r) of the unit-q model, shape (K, M, n + 2).

    S = q / |A|^2 + r with A = 1 - sum a_i e^{-i w i}: d log S / d a_i = tau 2 Re(e^{-i w i} / A),
    d log S / d log q = tau, d log S / d log r = 1 - tau, tau = (q / |A|^2) / S.
    """
    n = coef.shape[-1]
    zinv = np.exp(-1j * w)[:, None]
    powers = [zinv ** (i + 1) for i in range(n)]
    a = 1 - sum(coef[:, i] * powers[i] for i in range(n))
    ar = 1.0 / np.abs(a) ** 2
    tau = ar / (ar + lam)
    out = np.empty(a.shape + (n + 2,))
    for i in range(n):
        out[..., i] = 2 * tau * np.real(powers[i] / a)
    out[..., n] = tau
    out[..., n + 1] = 1 - tau
    return out


def _frequency_weights(n_frames, w):
    """Weights of the one-sided Fourier frequencies in the Whittle information (Nyquist: 1/2)."""
    wts = np.ones(w.size)
    if n_frames % 2 == 0 and np.isclose(w[-1], np.pi):
        wts[-1] = 0.5
    return wts


def _information(coef, lam, w, wts, jac=None):
    """Whittle's expected information sum_k w_k g_k g_k' (Whittle 1953; Brockwell & Davis 1991,
    sec. 10.8), g the scores of :func:`_scores` (mapped by ``jac`` (M, n + 2, d) if given);
    in blocks of modes, (M, d, d)."""
    m = coef.shape[0]
    d = coef.shape[-1] + 2 if jac is None else jac.shape[-1]
    info = np.empty((m, d, d))
    step = max(1, 2 ** 22 // max(w.size * d, 1))
    for lo in range(0, m, step):
        sl = slice(lo, min(lo + step, m))
        g = _scores(coef[sl], lam[sl], w)
        if jac is not None:
            g = np.einsum("kmi,mij->kmj", g, jac[sl])
        gw = np.transpose(g * np.sqrt(wts)[:, None, None], (1, 2, 0))  # (m, d, K)
        info[sl] = gw @ np.swapaxes(gw, 1, 2)
    return info


def _u_scores(u, w):
    """Scores d log S(w_k) / du in u = (atanh kappa, log lambda), (K, M, d); log q's score
    is 1 (profiled out by :func:`_profile_information`)."""
    d, m = u.shape
    n = d - 1
    h = 1e-6
    jac = np.zeros((m, n + 2, d))
    for j in range(n):  # d a / d u_kappa_j: the step-up map is cheap, central differences
        e = np.zeros((d, 1))
        e[j] = h
        jac[:, :n, j] = (_step_up(np.tanh((u + e)[:-1].T)) - _step_up(np.tanh((u - e)[:-1].T))) / (2 * h)
    jac[:, n + 1, n] = 1.0  # log r = log q + u_lambda
    kappa = np.clip(np.tanh(u[:-1].T), -_KAPPA_MAX, _KAPPA_MAX)
    lam = np.clip(np.exp(u[-1]), *_LAM_RANGE)
    g = _scores(_step_up(kappa), lam, w)
    return np.einsum("kmi,mij->kmj", g, jac)


def _profile_information(g, wts):
    """Expected information of the profile likelihood in u from its scores ``g`` (K, M, d).

    In (u, l = log q) the model is a = step_up(tanh u_kappa), log q = l, log r = l + u_lambda,
    so d log S / d l = 1 and profiling l out leaves the centred information
    sum w g g' - (sum w g)(sum w g)' / sum w (Whittle 1953; Brockwell & Davis 1991, sec. 10.8).
    """
    gw = np.transpose(g * np.sqrt(wts)[:, None, None], (1, 2, 0))  # (M, d, K)
    mean = np.tensordot(wts, g, axes=(0, 0))  # (M, d)
    return gw @ np.swapaxes(gw, 1, 2) - mean[:, :, None] * mean[:, None, :] / wts.sum()


def _scoring(y, u, bands, n_iter):
    """Quasi-Newton ascent of the exact profile likelihood, all modes at once.

    The gradient is the exact likelihood's (forward differences from the current point, one
    batched pass: their bias, h / 2 times the curvature, moves the stationary point by about
    h / 2 = 5e-7 in u, far below any standard error); the curvature starts as Whittle's
    expected information on bands (:func:`_profile_information`: Fisher scoring) and is
    updated by BFGS from the gradients' changes, positive definite throughout (updates that
    would break it are skipped), so every step is an ascent direction; steps are shortened
    until log L rises, and a mode stops when a step raises it by less than ``_LL_TOL`` per
    record.
    """
    d, m = u.shape
    h = 1e-6
    u = u.copy()
    f0 = _profile(y, u)[0]
    wb, nb = bands[0], bands[1]
    active = np.ones(m, bool)
    eye = np.eye(d)
    curv = np.zeros((m, d, d))  # the curvature model of each mode: Whittle, then BFGS updates
    g_prev, u_prev = np.zeros((d, m)), None
    for it in range(n_iter):
        idx = np.nonzero(active)[0]
        if idx.size == 0:
            break
        ua, fc = u[:, idx], f0[idx]
        vals = [v[0] for v in _batched(_profile, y, [ua + h * eye[i][:, None] for i in range(d)], idx)]
        grad = np.stack([(vals[i] - fc) / h for i in range(d)])  # (d, m)
        if it == 0:
            info = y.shape[2] * _profile_information(_u_scores(ua, wb), nb)
            curv[idx] = info + 1e-6 * np.trace(info, axis1=1, axis2=2)[:, None, None] / d * eye
        else:  # BFGS on B ~ -Hessian (Nocedal & Wright, Numerical Optimization, eq. 6.19)
            sv = (ua - u_prev[:, idx]).T
            yv = (g_prev[:, idx] - grad).T
            bs = np.einsum("mij,mj->mi", curv[idx], sv)
            sbs, ys = np.einsum("mi,mi->m", sv, bs), np.einsum("mi,mi->m", yv, sv)
            ok = (ys > 1e-12 * np.maximum(sbs, 1e-300)) & (sbs > 0)
            upd = (-bs[:, :, None] * bs[:, None, :] / np.where(ok, sbs, 1.0)[:, None, None]
                   + yv[:, :, None] * yv[:, None, :] / np.where(ok, ys, 1.0)[:, None, None])
            curv[idx] += np.where(ok[:, None, None], upd, 0.0)
        u_prev = u.copy()
        g_prev[:, idx] = grad
        c_now = curv[idx]
        with np.errstate(invalid="ignore"):
            eig = np.linalg.eigvalsh(np.nan_to_num(c_now))
        bad = ~(np.all(np.isfinite(c_now), axis=(1, 2)) & (eig[:, 0] > 1e-12 * np.abs(eig[:, -1])))
        if bad.any():  # a degenerate curvature model: steepest ascent, scaled, from here on
            scale = np.where(np.isfinite(eig[bad, -1]) & (eig[bad, -1] > 0), eig[bad, -1], 1.0)
            c_now[bad] = scale[:, None, None] * eye
            curv[idx[bad]] = c_now[bad]
        step = np.nan_to_num(np.linalg.solve(c_now, grad.T[..., None])[..., 0].T)
        ascent = grad / np.maximum(np.abs(grad).max(axis=0), 1e-300)  # the fallback direction
        best, taken = fc.copy(), np.zeros(idx.size, bool)
        newu = ua.copy()
        # shortening on the modes still without a rise; steps are capped at 1 in u along their
        # own direction, and where the scoring direction fails, steepest ascent is tried
        tries = [(step, s) for s in (1.0, 0.25, 0.0625, 0.0156)] + [(ascent, s) for s in (0.1, 0.01, 0.001)]
        for direction, s in tries:
            sub = np.nonzero(~taken)[0]
            dsub = direction[:, sub]
            dsub = dsub / np.maximum(np.abs(dsub).max(axis=0), 1.0)
            ft = _profile(y, ua[:, sub] + s * dsub, idx[sub])[0]
            better = ft > best[sub]
            sel = sub[better]
            newu[:, sel] = ua[:, sel] + s * dsub[:, better]
            best[sel] = ft[better]
            taken[sel] = True
            if taken.all():
                break
        u[:, idx] = newu
        f0[idx] = best
        converged = ~taken | (best - fc < _LL_TOL * y.shape[2])  # per record
        active[idx[converged]] = False
    return u, f0


def _periodogram(y):
    """Periodogram (K, M) of records (N, M, g), mean over each mode's g records, DC dropped."""
    n = y.shape[0]
    spec = np.mean(np.abs(scipy.fft.rfft(y, axis=0, workers=-1)[1:(n + 1) // 2]) ** 2, axis=2) / n
    return spec, 2 * np.pi * np.arange(1, (n + 1) // 2) / n


def _bands(spec, w, n_single=256, ratio=1.02):
    """The periodogram averaged over bands: the lowest ``n_single`` ordinates alone, then
    groups whose width grows by ``ratio``; returns band frequencies (B,), counts (B,) and
    means (B, M). The Whittle likelihood on bands, sum_b n_b [log S(w_b) + Ibar_b / S(w_b)],
    is the full one where S is flat across a band (a start and a curvature, never the fit)."""
    edges = list(range(min(n_single, w.size) + 1))
    while edges[-1] < w.size:
        edges.append(min(w.size, edges[-1] + max(1, int(round(edges[-1] * (ratio - 1))))))
    edges = np.asarray(edges)
    counts = np.diff(edges)
    csum = np.concatenate([np.zeros((1,) + spec.shape[1:]), np.cumsum(spec, axis=0)])
    means = (csum[edges[1:]] - csum[edges[:-1]]) / counts[:, None]
    wc = np.concatenate([[0.0], np.cumsum(w)])
    return (wc[edges[1:]] - wc[edges[:-1]]) / counts, counts.astype(float), means


def _whittle_values(bands, coef, lam):
    """Banded Whittle log-likelihood, the scale profiled, of per-mode (coef (M, n), lam (M,)).

    -sum_b n_b [log S(w_b) + Ibar_b / S(w_b)] over the band-averaged periodogram (Whittle
    1953; :func:`_bands`): no recursion, so it screens many candidates cheaply (real
    arithmetic: |A|^2 = (1 - sum a_i cos i w)^2 + (sum a_i sin i w)^2).
    """
    return _whittle_from_ar(bands, _ar_power(bands[0], coef), lam)


def _ar_power(w, coef):
    """1 / |A(e^{-i w})|^2 of per-mode AR coefficients at frequencies w, (K, M)."""
    re = np.ones((w.size, coef.shape[0]))
    im = np.zeros((w.size, coef.shape[0]))
    for i in range(coef.shape[-1]):
        re -= np.cos((i + 1) * w)[:, None] * coef[:, i]
        im += np.sin((i + 1) * w)[:, None] * coef[:, i]
    return 1.0 / (re * re + im * im)


def _whittle_from_ar(bands, ar, lam):
    """:func:`_whittle_values` from 1 / |A|^2 on the bands."""
    wb, nb, spec = bands
    g = ar + lam
    total = nb.sum()
    return -total * np.log(nb @ (spec / g) / total) - nb @ np.log(g)


def _whittle_best(bands, candidates):
    """Index of the best (coef (n,), lambda) candidate, common to all modes, per mode.

    :func:`_whittle_values` for every candidate at once: one matrix product over the bands.
    """
    wb, nb, spec = bands
    zinv = np.exp(-1j * wb)
    g = np.stack([1.0 / np.abs(1 - sum(ci * zinv ** (i + 1) for i, ci in enumerate(c))) ** 2 + lam
                  for c, lam in candidates])  # (C, B)
    total = nb.sum()
    ll = -total * np.log(((nb / g) @ spec) / total) - (np.log(g) @ nb)[:, None]
    return np.argmax(ll, axis=0)


def _start_ar1(bands):
    """Starting u = (atanh p, log lambda): the Whittle maximum on a grid of poles and noise ratios.

    The grid covers the slow, noise-buried modes whose exact likelihood has a second, spurious
    maximum near p = 0 (white noise).
    """
    poles = np.r_[0.0, 0.3, 0.5, 1 - np.geomspace(0.4, 1e-4, 40)]
    lams = np.geomspace(1e-4, 1e5, 37)
    cand = [((p,), lam) for p in poles for lam in lams]
    pick = _whittle_best(bands, cand)
    p0 = np.array([c[0][0] for c in cand])[pick]
    l0 = np.array([c[1] for c in cand])[pick]
    return np.stack([np.arctanh(np.clip(p0, 0.0, 0.9995)), np.log(np.clip(l0, *_LAM_RANGE))])


def _autocovariance(y, n_lags):
    """Sample autocovariances gamma_0..gamma_{n_lags} of every mode, (L, M): lagged products,
    mean over each mode's records."""
    n = y.shape[0]
    return np.stack([np.einsum("tmg,tmg->m", y[:n - k], y[k:]) for k in range(n_lags + 1)]) / (n * y.shape[2])


def _moments_ar2(acov):
    """AR(2) + noise by the modified Yule-Walker equations (lags >= 1 carry no white noise).

    gamma_k = a_1 gamma_{k-1} + a_2 gamma_{k-2} for k >= 3 in least squares, then q, r from
    gamma_1.. and gamma_0 against the unit-q model's autocovariances (Brockwell & Davis, *Time
    Series: Theory and Methods*, 1991, sec. 8.4, for ARMA's extended Yule-Walker equations).
    Returns u = (atanh kappa_1, atanh kappa_2, log lambda), projected into stationarity.
    """
    g = acov
    x1, x2, t = g[2:-1], g[1:-2], g[3:]
    m11, m12, m22 = np.sum(x1 * x1, 0), np.sum(x1 * x2, 0), np.sum(x2 * x2, 0)
    r1, r2 = np.sum(x1 * t, 0), np.sum(x2 * t, 0)
    det = m11 * m22 - m12 ** 2
    ok = det > 1e-12 * m11 * m22
    safe = np.where(ok, det, 1.0)
    a1 = np.where(ok, (m22 * r1 - m12 * r2) / safe, 0.5)
    a2 = np.where(ok, (m11 * r2 - m12 * r1) / safe, 0.0)
    k2 = np.clip(a2, -0.999, 0.999)
    k1 = np.clip(a1 / (1 - k2), -0.999, 0.999)
    return np.stack([np.arctanh(k1), np.arctanh(k2), _log_noise_ratio(g, _step_up(np.stack([k1, k2], -1)))])


def _log_noise_ratio(acov, coef):
    """log(r / q) matching the autocovariances: q from lags >= 1 (least squares), r from lag 0."""
    g = acov
    unit = _lyapunov(_companion(coef))
    model = [unit[:, 0, 0], unit[:, 0, 1]]
    for _ in range(2, g.shape[0]):
        model.append(coef[:, 0] * model[-1] + coef[:, 1] * model[-2])
    model = np.stack(model)
    q = np.maximum(np.sum(g[1:] * model[1:], 0) / np.maximum(np.sum(model[1:] ** 2, 0), 1e-300), 1e-12 * g[0])
    r = np.maximum(g[0] - q * model[0], 1e-6 * g[0])
    return np.log(np.clip(r / q, *_LAM_RANGE))


def _ar2_candidates(y, spec, w, bands):
    """AR(2) candidates (C, 3, M) in u and their banded Whittle log-likelihoods (C, M).

    Damped oscillators rho e^{+-i w_0} at the peak w_0 of the smoothed periodogram (a = (2 rho
    cos w_0, -rho^2): kappa_2 = a_2, kappa_1 = a_1 / (1 - a_2)), double real poles (a smooth
    spectrum falling faster than 1 / f^2), the modified Yule-Walker estimate, each with the
    noise ratio that matches the autocovariances and 10 times less or more.
    """
    m = y.shape[1]
    acov = _autocovariance(y, 24)
    smooth = scipy.ndimage.uniform_filter1d(spec, 5, axis=0)
    w0 = w[np.argmax(smooth, axis=0)]
    shapes = [(np.full(m, rho), w0) for rho in (0.9, 0.97, 0.99, 0.997, 0.999)]
    shapes += [(np.full(m, rho), np.zeros(m)) for rho in (0.8, 0.9, 0.95, 0.98, 0.99, 0.995, 0.998, 0.999)]
    shape_u = [_moments_ar2(acov)]
    for rho, w_osc in shapes:
        k2 = np.clip(-rho * rho, -0.9999, 0.9999)
        k1 = np.clip(2 * rho * np.cos(w_osc) / (1 - k2), -0.99999, 0.99999)
        shape_u.append(np.stack([np.arctanh(k1), np.arctanh(k2),
                                 _log_noise_ratio(acov, _step_up(np.stack([k1, k2], -1)))]))
    cands, vals = [], []
    for c in shape_u:  # |A|^2 once per shape, three noise ratios on it
        ar = _ar_power(bands[0], _step_up(np.tanh(c[:2].T)))
        for shift in (-2.3, 0.0, 2.3):
            cands.append(c + np.array([[0.0], [0.0], [shift]]))
            vals.append(_whittle_from_ar(bands, ar, np.exp(c[2] + shift)))
    return np.stack(cands), np.stack(vals)


def _start_ar2(y, cands, vals, u1):
    """Starting point of AR(2): the two best candidates under the banded Whittle likelihood
    (:func:`_ar2_candidates`) and the AR(1) optimum with kappa_2 = +-0.2 (kappa_2 = 0 is a
    stationary point of AR(2)'s likelihood in all but kappa_2), compared by the exact one."""
    m = y.shape[1]
    order = np.argsort(-vals, axis=0)
    starts = [np.stack([u1[0], np.full(m, side), u1[1]]) for side in (-0.2, 0.2)]
    starts += [cands[order[k], :, np.arange(m)].T for k in range(2)]
    exact = [v[0] for v in _batched(_profile, y, starts)]
    pick = np.argmax(np.stack(exact), axis=0)
    return np.stack(starts)[pick, :, np.arange(m)].T


def _ar2_worth_fitting(bands, u1, vals, needed):
    """Modes where AR(2) could win the criterion, by the Whittle screen.

    Where the best screened AR(2) candidate's banded Whittle likelihood (:func:`_ar2_candidates`)
    beats AR(1)'s by a quarter of the log-likelihood gain ``needed`` that the criterion asks,
    the AR(2) fit is made; elsewhere AR(2) keeps AR(1)'s fit (an AR(2) optimum near AR(1)'s,
    which no candidate sits near, gains too little to win). A local score test of kappa_2 = 0
    cannot serve: AR(2) + noise's information is singular there (the AR(1) + noise spectra's
    tangent space has dimension 3, not 4).
    """
    w1 = _whittle_values(bands, np.tanh(u1[:1].T), np.exp(u1[1]))
    return vals.max(axis=0) - w1 > 0.25 * needed


def _fit_order(y, n, spec, w, bands, u1, n_iter, needed=None):
    if n == 1:
        u, ll = _scoring(y, _start_ar1(bands), bands, n_iter)
    else:
        cands, vals = _ar2_candidates(y, spec, w, bands)
        ll1 = _profile(y, np.stack([u1[0], np.zeros(y.shape[1]), u1[1]]))[0]
        u = np.stack([u1[0], np.zeros(y.shape[1]), u1[1]])
        ll = ll1.copy()
        sel = np.ones(y.shape[1], bool) if needed is None else _ar2_worth_fitting(bands, u1, vals, needed)
        if sel.any():
            sub = (bands[0], bands[1], bands[2][:, sel])
            u0 = _start_ar2(y[:, sel], cands[:, :, sel], vals[:, sel], u1[:, sel])
            u[:, sel], ll[sel] = _scoring(y[:, sel], u0, sub, n_iter)
    _, q = _profile(y, u)
    kappa = np.clip(np.tanh(u[:-1].T), -_KAPPA_MAX, _KAPPA_MAX)
    lam = np.clip(np.exp(u[-1]), *_LAM_RANGE)
    return u, _step_up(kappa), q, q * lam, ll


def _records(series):
    """(N, M, g) float records from an array (n_frames, ...) or a tuple of such (a Fourier
    pair's cosine and sine: one model for both), the mean removed; modes in C order."""
    parts = series if isinstance(series, tuple) else (series,)
    arrs = [np.asarray(p, dtype=float) for p in parts]
    if any(a.shape != arrs[0].shape for a in arrs):
        raise ValueError("the records of a tuple must have one shape")
    if arrs[0].ndim < 1:
        raise ValueError("series must have a time axis (axis 0)")
    y = np.stack([a.reshape(a.shape[0], -1) for a in arrs], axis=-1)
    if y.shape[0] < 64 or not np.all(np.isfinite(y)):
        raise ValueError(f"series must be finite with at least 64 frames on axis 0, got shape "
                         f"{np.shape(arrs[0])}")
    # each record contiguous (the compiled recursion reads records whole), seen as (N, M, g)
    yt = np.ascontiguousarray(np.moveaxis(y, 0, -1))
    yt -= yt.mean(axis=-1, keepdims=True)
    return yt.transpose(2, 0, 1)


def _offset_power(series):
    """Each mode's squared record mean, averaged over its records, (M,)."""
    parts = series if isinstance(series, tuple) else (series,)
    mean = np.stack([np.asarray(p, dtype=float).reshape(np.shape(p)[0], -1).mean(axis=0) for p in parts])
    return np.mean(mean ** 2, axis=0)


def fit_ar_noise(series, orders=ORDERS, criterion="bic", n_iter=20):
    """Maximum-likelihood AR(n) + white noise of every mode, the order by an information criterion.

    Parameters
    ----------
    series : ndarray (n_frames, ...) or tuple (cos, sin)
        One record per mode, time on axis 0 (at least 64 frames), the mean removed; a tuple
        of records of one layout (a Fourier pair's cosine and sine) fits one model to each
        mode's records together (their likelihoods add).
    orders : sequence of int
        Candidate AR orders, a non-empty subset of :data:`ORDERS`.
    criterion : {"bic", "aic"}
        Information criterion of the order choice (module docstring).
    n_iter : int
        Most Fisher-scoring steps per order.

    Returns
    -------
    ARNoiseFit
        Arrays over the modes flattened in C order.

    Examples
    --------
    >>> import numpy as np, scipy.signal
    >>> rng = np.random.default_rng(0)
    >>> phi = scipy.signal.lfilter([1.0], [1, -0.9], rng.standard_normal(6000) * 0.19)
    >>> fit = fit_ar_noise((phi + 0.3 * rng.standard_normal(6000))[:, None])
    >>> int(fit.order[0]), bool(abs(fit.model.coef[0, 0] - 0.9) < 4 * fit.coef_se[0, 0])
    (1, True)
    """
    orders = tuple(sorted({int(o) for o in orders}))
    if not orders or any(o not in ORDERS for o in orders):
        raise ValueError(f"orders must be a non-empty subset of {ORDERS}, got {orders}")
    if criterion not in CRITERIA:
        raise ValueError(f"criterion must be one of {CRITERIA}, got {criterion!r}")
    y = _records(series)
    if np.any(np.all(y == 0, axis=(0, 2))):
        raise ValueError("series has a constant mode: no model to fit")
    n_frames, m, n_rec = y.shape
    spec, w = _periodogram(y)
    bands = _bands(spec, w)
    nmax = orders[-1]
    fits = {}
    u1 = None
    penalty = np.log(n_frames * n_rec) if criterion == "bic" else 2.0
    search = np.log(n_frames / 2)  # the oscillator's frequency, searched (module docstring)
    for n in range(1, nmax + 1):  # AR(2) starts from AR(1)
        if n in orders or n < nmax:
            # with AR(1) a candidate, AR(2) is fitted where it could win: a gain in log L
            # of half the criterion's difference (module docstring)
            needed = 0.5 * (penalty + search) if 1 in orders else None
            fits[n] = _fit_order(y, n, spec, w, bands, u1, n_iter, needed)
            u1 = fits[n][0] if n == 1 else u1
    ic = np.stack([-2 * fits[n][4] + (n + 2) * penalty + (search if n >= 2 else 0.0) for n in orders])
    return _assemble(series, w, orders, ic, fits)


def _assemble(series, w, orders, ic, fits):
    """The ARNoiseFit of the order each mode's criterion ``ic`` (len(orders), M) picks, from
    ``fits[n] = (u, coef, q, r, loglik)``, with standard errors from Whittle's information."""
    n_frames = np.shape(series[0] if isinstance(series, tuple) else series)[0]
    n_rec = len(series) if isinstance(series, tuple) else 1
    pick = np.argmin(ic, axis=0)
    m = pick.size
    nmax = orders[-1]
    order = np.asarray(orders)[pick]
    coef = np.zeros((m, nmax))
    q, r, ll = np.empty(m), np.empty(m), np.empty(m)
    for j, n in enumerate(orders):
        sel = pick == j
        coef[sel, :n] = fits[n][1][sel]
        q[sel], r[sel], ll[sel] = fits[n][2][sel], fits[n][3][sel], fits[n][4][sel]
    cov = np.zeros((m, nmax + 2, nmax + 2))
    wts = _frequency_weights(n_frames, w)
    for n in orders:
        sel = np.nonzero(order == n)[0]
        if sel.size:
            info = n_rec * _information(coef[sel, :n], r[sel] / q[sel], w, wts)
            good = np.all(np.isfinite(info), axis=(1, 2))
            inv = np.full(info.shape, np.nan)
            inv[good] = np.linalg.pinv(info[good], hermitian=True)
            idx = np.r_[np.arange(n), nmax, nmax + 1]
            cov[np.ix_(sel, idx, idx)] = inv
    var = np.diagonal(cov, axis1=1, axis2=2)
    se = np.sqrt(np.where(var >= 0, var, np.nan))
    return ARNoiseFit(ARNoiseModel(coef, q, r), order, se[:, :nmax], q * se[:, nmax],
                      r * se[:, nmax + 1], cov, ll, ic, orders, int(n_frames), _offset_power(series))


def _step_down(coef):
    """Partial autocorrelations of stationary AR coefficients (M, n): :func:`_step_up`'s inverse,
    a^(j-1)_i = (a^(j)_i + kappa_j a^(j)_(j-i)) / (1 - kappa_j^2)."""
    a = np.array(coef, dtype=float)
    kappa = np.zeros(a.shape)
    for j in range(a.shape[-1] - 1, -1, -1):
        kappa[..., j] = a[..., j]
        k = kappa[..., j, None]
        a[..., :j] = (a[..., :j] + k * a[..., :j][..., ::-1]) / (1 - k * k)
    return kappa


def refine_ar_noise(series, model, n_iter=20):
    """The exact-likelihood maximum nearest a given model: the ascent of :func:`fit_ar_noise`
    started from ``model``, its order kept.

    For a warm start (the previous block's fit of a running loop) or a diagnostic: started
    from the true model of a simulated record it finds the maximum likelihood estimate that a
    perfect global search of the order ``model.order`` would (``reports/lqg``).

    Parameters
    ----------
    series : ndarray (n_frames, ...) or tuple (cos, sin)
        As for :func:`fit_ar_noise`.
    model : ARNoiseModel
        One model per mode (modes flattened in C order), order in :data:`ORDERS`.
    n_iter : int
        Most quasi-Newton steps.

    Returns
    -------
    ARNoiseFit
        Every mode of order ``model.order``; ``criterion`` holds the BIC.
    """
    if not isinstance(model, ARNoiseModel):
        raise TypeError(f"model must be an ARNoiseModel, got {type(model).__name__}")
    if model.order not in ORDERS:
        raise ValueError(f"model.order must be one of {ORDERS}, got {model.order}")
    y = _records(series)
    n_frames, m, n_rec = y.shape
    if model.n_modes != m:
        raise ValueError(f"model holds {model.n_modes} modes, series {m}")
    spec, w = _periodogram(y)
    bands = _bands(spec, w)
    n = model.order
    kappa = np.clip(_step_down(model.coef), -_KAPPA_MAX, _KAPPA_MAX)
    u0 = np.concatenate([np.arctanh(kappa).T, np.log(np.clip(model.r / model.q, *_LAM_RANGE))[None]])
    u, ll = _scoring(y, u0, bands, n_iter)
    _, q = _profile(y, u)
    lam = np.clip(np.exp(u[-1]), *_LAM_RANGE)
    fits = {n: (u, _step_up(np.clip(np.tanh(u[:-1].T), -_KAPPA_MAX, _KAPPA_MAX)), q, q * lam, ll)}
    ic = (-2 * ll + (n + 2) * np.log(n_frames * n_rec))[None]
    return _assemble(series, w, (n,), ic, fits)


def cumulative_periodogram_test(series, model):
    """Does each mode's record look like its model? Bartlett's cumulative-periodogram test.

    Under the model the periodogram ordinates divided by the model's spectrum, x_k = I_k / S_k,
    are asymptotically independent exponentials, so the normalised cumulative sum
    C_k = sum_{j<=k} x_j / sum_j x_j stays near k / K; the statistic sqrt(K) max_k |C_k - k/K|
    has Kolmogorov's limiting distribution (Bartlett 1955; Brockwell & Davis, *Time Series:
    Theory and Methods*, 1991, sec. 10.2). A broadband or multi-line spectrum that AR(n) +
    noise cannot follow gives a large statistic and a small p-value.

    Parameters
    ----------
    series : ndarray (n_frames, ...) or tuple (cos, sin)
        The records the model was fitted to (time on axis 0; the mean is removed; a pair's
        periodograms are averaged, a sum of two exponentials per ordinate, which leaves the
        test valid).
    model : ARNoiseModel
        One model per mode (modes flattened in C order).

    Returns
    -------
    statistic, p_value : ndarray (M,)
    """
    y = _records(series)
    if y.shape[1] != model.n_modes:
        raise ValueError(f"series holds {y.shape[1]} modes, the model {model.n_modes}")
    spec, w = _periodogram(y)
    zinv = np.exp(-1j * w)[:, None]
    a = 1 - sum(model.coef[:, i] * zinv ** (i + 1) for i in range(model.order))
    x = spec / (model.q / np.abs(a) ** 2 + model.r)
    c = np.cumsum(x, axis=0) / np.sum(x, axis=0)
    k = x.shape[0]
    stat = np.sqrt(k) * np.max(np.abs(c - np.arange(1, k + 1)[:, None] / k), axis=0)
    import scipy.stats  # here: importing scipy.stats takes ~1 s, a cost every command would pay

    return stat, scipy.stats.kstwobign.sf(stat)
