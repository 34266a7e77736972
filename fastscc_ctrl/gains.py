"""Per-mode gain optimisation from telemetry (Gerard et al. 2018 section 3.2.1, eq. 2).

For every mode, minimise the discretised

    J(g) = integral_0^{f_n} PSD(f) |H_rej(f; g)|^2 df  ~  sum_k w_k PSD_k |H_rej(f_k; g)|^2

over g in [g_min, g_max], where PSD is the measured open-loop (or reconstructed pseudo
open-loop) PSD of the mode, noise included. For white measurement noise this is the true
residual variance (paper eq. 1) plus a constant (Gendron & Léna 1994, A&A 291, 337), so its
minimiser is the gain of least residual; exactly so in the discrete model, where the
integral of |H_rej|^2 - |H_n|^2 over the band is f_n for every gain. The weights w_k are the
quadrature weights of the PSD's bands (:attr:`fastscc_ctrl.psd.Spectrum.weights`; for Welch
bins the bin width, halved at the Nyquist bin: the trapezoid rule with the dropped DC bin).

Vectorised over all modes: |H_rej(f; g)|^2 = A / (A + 2 g B + g^2 C) with A = |d|^2,
B = Re(conj(d) P), C = |P|^2 (d = 1 - l z^-1, P the loop's plant), so J on a gain grid is one
matrix product (modes x frequencies) @ (frequencies x gains); each mode's grid minimum is
then polished by a bracketed Newton iteration on J'(g) = 0 with the analytic derivatives,
to far below 1e-3 in g.

The PSDs come from :mod:`fastscc_ctrl.psd`, closed-loop telemetry is turned into pseudo
open-loop data by :mod:`fastscc_ctrl.pol`, and the margin-limited upper gain bound is
:func:`fastscc_ctrl.margins.margin_limited_gain`.
"""

from dataclasses import dataclass

import numpy as np

from ._cost_kernels import cost_derivatives
from .psd import psd_weights

__all__ = [
    "GainSearch",
    "rejection_coefficients",
    "gain_grid",
    "bracketed_newton",
    "cost_curves",
    "minimize_cost",
    "psd_weights",
    "cost_curves_diag",
    "gain_standard_error",
    "improvement_standard_error",
]


@dataclass(frozen=True)
class GainSearch:
    """Bounds and grid of the per-mode gain search.

    Parameters
    ----------
    gain_max : float or None
        Upper bound of the loop gain; None: the largest gain meeting both margins below. A
        mode whose optimum sits on it is flagged margin-bounded.
    gain_min : float
        Lower bound (> 0); a mode whose optimum sits on it is flagged low-SNR.
    min_gain_margin : float
        Required gain margin (linear, >= 1).
    min_phase_margin : float
        Required phase margin (deg, in [0, 90)).
    n_grid : int
        Coarse grid size before the Newton polish.
    min_improvement : float
        A mode is switched off (gain 0) unless its optimum lowers the measured variance
        J(0) by at least this fraction of J(0), in [0, 1).
    min_significance : float
        ... and by at least this many standard errors of that estimated improvement (>= 0;
        :func:`improvement_standard_error`).
    """

    gain_max: float = None
    gain_min: float = 1e-4
    min_gain_margin: float = 2.0
    min_phase_margin: float = 30.0
    n_grid: int = 64
    min_improvement: float = 1e-4
    min_significance: float = 1.0

    def __post_init__(self):
        if self.gain_max is not None and not self.gain_max > 0:
            raise ValueError(f"gain_max must be > 0, got {self.gain_max}")
        if not 0 < self.gain_min < (self.gain_max or np.inf):
            raise ValueError(f"gain_min must be in (0, gain_max), got {self.gain_min}")
        if not self.min_gain_margin >= 1:
            raise ValueError(f"min_gain_margin must be >= 1, got {self.min_gain_margin}")
        if not 0 <= self.min_phase_margin < 90:
            raise ValueError(f"min_phase_margin must be in [0, 90) deg, got {self.min_phase_margin}")
        if self.n_grid < 8:
            raise ValueError(f"n_grid must be >= 8, got {self.n_grid}")
        if not 0 <= self.min_improvement < 1:
            raise ValueError(f"min_improvement must be in [0, 1), got {self.min_improvement}")
        if not 0 <= self.min_significance < np.inf:
            raise ValueError(f"min_significance must be finite and >= 0, got {self.min_significance}")


def rejection_coefficients(plant, f, leak=1.0):
    """A, B, C with |H_rej(f; g)|^2 = A / (A + 2 g B + g^2 C) (module docstring).

    Parameters
    ----------
    plant : Plant
        Frame period, delay and loop model (:class:`~fastscc_ctrl.loop.Plant`).
    f : ndarray (K,)
        Frequencies (Hz).
    leak : float
        Leak of C(z) = g / (1 - l z^-1).

    Returns
    -------
    a, b, c : ndarray (K,)
        |d|^2, Re(conj(d) P), |P|^2 with d = 1 - l z^-1 and P the plant.
    """
    d, p = plant.integrator_terms(f, 1.0, leak)
    return np.abs(d) ** 2, (np.conj(d) * p).real, np.abs(p) ** 2


def _weights(f, weights):
    return psd_weights(f) if weights is None else np.asarray(weights, dtype=float)


def cost_curves(f, psd, gains, coeffs, weights=None):
    """J(g) of every mode on a gain grid.

    Parameters
    ----------
    f : ndarray (K,)
        Frequencies of the PSD bands (Hz).
    psd : ndarray (K, M)
        PSD of each of M modes.
    gains : ndarray (G,)
    coeffs : tuple of ndarray (K,)
        From :func:`rejection_coefficients`.
    weights : ndarray (K,), optional
        Quadrature weights (Hz) of the bands (:attr:`fastscc_ctrl.psd.Spectrum.weights`);
        default :func:`~fastscc_ctrl.psd.psd_weights` (uniform Welch bins).

    Returns
    -------
    ndarray (M, G)
    """
    a, b, c = coeffs
    g = np.asarray(gains, dtype=float)[None, :]
    rej = a[:, None] / (a[:, None] + 2 * g * b[:, None] + g * g * c[:, None])  # (K, G)
    return np.asarray(psd, dtype=float).T @ (_weights(f, weights)[:, None] * rej)


def gain_grid(lo, hi, n):
    """The gains that bracket a minimum: geometric at low gains (where faint modes' optima sit),
    linear above.

    Parameters
    ----------
    lo, hi : float
        Gain bounds, 0 < lo < hi.
    n : int
        About ``n`` gains: ``n // 3`` geometric and the rest linear, duplicates removed.

    Returns
    -------
    ndarray
        Increasing gains from ``lo`` to ``hi``.
    """
    return np.unique(np.concatenate([np.geomspace(lo, hi, n // 3), np.linspace(lo, hi, n - n // 3)]))


def bracketed_newton(derivatives, g, lo, hi, n_newton, tol):
    """Newton's method on J'(g) = 0 for every mode at once, kept inside a bracket.

    The one 1-D polish of both objectives' minimisers (:func:`minimize_cost`,
    :func:`fastscc_ctrl.quadratic_cost.minimize_science_cost`): the bracket [lo, hi] shrinks
    to the side where J' changes sign; a step that leaves it, or one with J'' <= 0, is
    replaced by the bracket's midpoint (bisection). Press et al., *Numerical Recipes*, 3rd
    ed., sec. 9.4 (``rtsafe``).

    Parameters
    ----------
    derivatives : callable
        ``derivatives(g)`` -> (J'(g), J''(g)), arrays of the modes' shape.
    g : ndarray (M,)
        Starting gains, inside [lo, hi].
    lo, hi : ndarray (M,)
        The bracket of each mode's minimum.
    n_newton : int
        Most steps.
    tol : float
        The steps stop once no gain moves by more than ``tol``.

    Returns
    -------
    ndarray (M,)
        The polished gains.
    """
    for _ in range(n_newton):
        d1, d2 = derivatives(g)
        hi = np.where(d1 > 0, g, hi)
        lo = np.where(d1 > 0, lo, g)
        with np.errstate(divide="ignore", invalid="ignore"):
            step = g - d1 / d2
        ok = (d2 > 0) & (step >= lo) & (step <= hi)
        g_new = np.where(ok, step, 0.5 * (lo + hi))
        done = np.max(np.abs(g_new - g), initial=0.0) < tol
        g = g_new
        if done:
            break
    return g


def minimize_cost(f, psd, coeffs, g_lo, g_hi, n_grid=64, n_newton=6, tol=1e-6, weights=None):
    """Minimiser of each mode's J(g) on [g_lo, g_hi] (module docstring).

    Newton steps (at most ``n_newton``) stop once no gain moves by more than ``tol``; from
    the parabolic vertex of the grid minimum that takes two or three.

    Parameters
    ----------
    f, psd, coeffs
        As for :func:`cost_curves`.
    g_lo, g_hi : float
        Gain bounds.
    n_grid, n_newton : int
        Coarse grid size; most Newton steps.
    tol : float
        Gain step below which the Newton polish stops.
    weights : ndarray (K,), optional
        Quadrature weights (Hz), as for :func:`cost_curves`.

    Returns
    -------
    gains, cost : ndarray (M,)
        Minimiser and minimum of the discretised J.
    at_lower : ndarray of bool (M,)
        Optimum on the lower bound (J increasing from g_lo: a low-SNR mode).
    """
    psd = np.asarray(psd, dtype=float)
    grid = gain_grid(g_lo, g_hi, n_grid)
    w = _weights(f, weights)
    jg = cost_curves(f, psd, grid, coeffs, w)
    i = np.argmin(jg, axis=1)
    lo = grid[np.maximum(i - 1, 0)]
    hi = grid[np.minimum(i + 1, grid.size - 1)]
    # start: vertex of the parabola through the three grid points about the minimum
    ic = np.clip(i, 1, grid.size - 2)
    x0, x1, x2 = grid[ic - 1], grid[ic], grid[ic + 1]
    rows = np.arange(psd.shape[1])
    y0, y1, y2 = jg[rows, ic - 1], jg[rows, ic], jg[rows, ic + 1]
    den = (x0 - x1) * (x0 - x2) * (x1 - x2)
    aa = (x2 * (y1 - y0) + x1 * (y0 - y2) + x0 * (y2 - y1))
    bb = (x2 ** 2 * (y0 - y1) + x1 ** 2 * (y2 - y0) + x0 ** 2 * (y1 - y2))
    with np.errstate(divide="ignore", invalid="ignore"):
        g = np.where(aa * den > 0, -bb / (2 * aa), grid[i])
    g = np.clip(np.where(np.isfinite(g), g, grid[i]), lo, hi)
    # each mode's w P a, mode-major, for the compiled derivatives (one pass per Newton step)
    pwt = np.multiply(psd.T, w * coeffs[0], out=np.empty(psd.shape[::-1]))

    def derivatives(g):
        return cost_derivatives(pwt, coeffs, g)

    g = bracketed_newton(derivatives, g, lo, hi, n_newton, tol)
    # the bounds themselves when J is monotone over the bracket that touches them
    for bound, first in ((g_lo, i == 0), (g_hi, i == grid.size - 1)):
        psd_first = np.compress(first, psd, axis=1)  # (column fancy-indexing is far slower)
        jb = cost_curves(f, psd_first, [bound], coeffs, w)[:, 0]
        jg_now = cost_curves_diag(f, psd_first, g[first], coeffs, w)
        take = jb <= jg_now
        g[np.nonzero(first)[0][take]] = bound
    cost = cost_curves_diag(f, psd, g, coeffs, w)
    return g, cost, g <= g_lo * (1 + 1e-12)


def cost_curves_diag(f, psd, gains, coeffs, weights=None):
    """J(g_m) of each mode m at its own gain g_m (the diagonal of :func:`cost_curves`).

    Parameters
    ----------
    f, psd
        As for :func:`cost_curves`.
    gains : ndarray (M,)
        One gain per mode.
    coeffs
        As for :func:`cost_curves`.
    weights : ndarray (K,), optional
        Quadrature weights (Hz), as for :func:`cost_curves`.

    Returns
    -------
    ndarray (M,)
    """
    a, b, c = (v[:, None] for v in coeffs)
    g = np.asarray(gains, dtype=float)[None, :]
    rej = a / (a + 2 * g * b + g * g * c)
    return np.sum(np.asarray(psd, dtype=float) * _weights(f, weights)[:, None] * rej, axis=0)


def gain_standard_error(f, psd, coeffs, gains, dof, weights=None):
    """Standard error of each mode's minimiser of J from the PSD's estimation noise.

    The minimiser solves J'(g) = 0, so to first order (the delta method for an M-estimator,
    Casella & Berger, *Statistical Inference*, 2nd ed., sec. 10.1.2) sd(g) = sd(J') / J''.
    J' = sum_k w_k P_k dR_k/dg with R = |H_rej|^2 = a / D, dR/dg = -2 a q / D^2
    (q = b + g c, D = a + 2 g b + g^2 c) and J'' = sum_k w_k P_k a (8 q^2 / D - 2 c) / D^2;
    each band's estimate is a scaled chi-square variable with nu_k degrees of freedom,
    var(P_k) = 2 P_k^2 / nu_k, independent between bands, so
    var(J') = sum_k (w_k P_k dR_k/dg)^2 2 / nu_k.

    Parameters
    ----------
    f, psd, coeffs
        As for :func:`cost_curves` (``psd`` (K, M)).
    gains : ndarray (M,)
        The gains (minimisers) at which to linearise.
    dof : ndarray (K,)
        Degrees of freedom of each band (:attr:`fastscc_ctrl.psd.Spectrum.dof`).
    weights : ndarray (K,), optional
        Quadrature weights (Hz), as for :func:`cost_curves`.

    Returns
    -------
    ndarray (M,)
        sd(g); inf where J'' <= 0 (no interior minimum).
    """
    a, b, c = (np.asarray(v, dtype=float)[:, None] for v in coeffs)
    g = np.asarray(gains, dtype=float)[None, :]
    wp = np.asarray(psd, dtype=float) * _weights(f, weights)[:, None]
    q = b + g * c
    inv = 1.0 / (a + g * (b + q))
    d1 = -2.0 * a * q * inv * inv
    d2 = np.sum(wp * a * (8.0 * q * q * inv - 2.0 * c) * inv * inv, axis=0)
    var1 = np.sum((wp * d1) ** 2 * (2.0 / np.asarray(dof, dtype=float)[:, None]), axis=0)
    with np.errstate(divide="ignore", invalid="ignore"):
        return np.where(d2 > 0, np.sqrt(var1) / d2, np.inf)


def improvement_standard_error(f, psd, coeffs, gains, dof, weights=None):
    """Estimated improvement J(0) - J(g) of each mode and its standard error.

    J(0) - J(g) = sum_k w_k P_k (1 - R_k(g)), R = |H_rej|^2; with var(P_k) = 2 P_k^2 / nu_k,
    independent bands (as in :func:`gain_standard_error`), its variance is
    sum_k (w_k P_k (1 - R_k))^2 2 / nu_k. In the discrete model the improvement is the true
    residual saved by control (Gendron & Léna 1994), so a mode whose estimate is within a
    standard error of zero may well gain nothing.

    Parameters
    ----------
    f, psd, coeffs
        As for :func:`cost_curves` (``psd`` (K, M)).
    gains : ndarray (M,)
        The gains at which to evaluate.
    dof : ndarray (K,)
        Degrees of freedom of each band.
    weights : ndarray (K,), optional
        Quadrature weights (Hz), as for :func:`cost_curves`.

    Returns
    -------
    improvement, sd : ndarray (M,)
    """
    a, b, c = (np.asarray(v, dtype=float)[:, None] for v in coeffs)
    g = np.asarray(gains, dtype=float)[None, :]
    t = np.asarray(psd, dtype=float) * _weights(f, weights)[:, None] * (1.0 - a / (a + 2 * g * b + g * g * c))
    var = np.sum(t * t * (2.0 / np.asarray(dof, dtype=float)[:, None]), axis=0)
    return t.sum(axis=0), np.sqrt(var)
