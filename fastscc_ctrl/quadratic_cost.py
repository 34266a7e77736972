"""Per-mode costs quadratic in the commands response H_u, and their integrator-family minimum.

Both objectives of the gain optimisation are of one form on a grid f_j of the frame band
(:class:`QuadraticCost`; :mod:`fastscc_ctrl.science` builds them from spectra): paper eq. 2
(the measured, frame-averaged residual) and the within-frame residual the science camera
integrates,

    J(H_u) = constant - 2 sum_j w_j Re(H_u(f_j) X_j) + sum_j w_j |H_u(f_j)|^2 S_uu,j,

where H_u = C / (1 + P C) is the commands response of the sampled (discrete-model) loop. For
the integrator family C = g / (1 - l z^-1), H_u = g / (d + g P) with d = 1 - l z^-1, so J(g)
is a sum of ratios of quadratics in g (:func:`integrator_cost_curves`), minimised per mode by
the package's one 1-D minimiser (a grid bracket, then the bracketed Newton polish of
:func:`fastscc_ctrl.gains.bracketed_newton`) in :func:`minimize_science_cost`.
"""

from dataclasses import dataclass

import numpy as np

from .controllers import as_controller
from .gains import bracketed_newton, gain_grid
from .loop import HasPlant, LoopModel, Plant

__all__ = ["QuadraticCost", "integrator_cost_curves", "minimize_science_cost"]


class _OnGrid(HasPlant):
    """Loop pieces on the frame-band grid ``f`` of a cost or spectra (its ``plant``)."""

    def _validate(self, power):
        """Check the plant, the grid, ``cross`` and the non-negative density ``power``."""
        if not isinstance(self.plant, Plant):
            raise ValueError(f"plant must be a Plant, got {type(self.plant).__name__}")
        # the sampled loop: these spectra are those of the frame-averaged measurements
        object.__setattr__(self, "plant", self.plant.with_model("discrete"))
        f = np.asarray(self.f, dtype=float)
        if f.ndim != 1 or np.shape(self.weights) != f.shape:
            raise ValueError("f and weights must be 1-d arrays of one length")
        for name in (power, "cross"):
            if np.shape(getattr(self, name))[-1:] != f.shape:
                raise ValueError(f"{name} must have the grid's length {f.size} on its last axis")
        if np.any(np.asarray(getattr(self, power)) < 0) or not np.all(np.isfinite(getattr(self, power))):
            raise ValueError(f"{power} must be finite and >= 0")

    def plant_response(self):
        """Discrete plant P on the grid (:meth:`~fastscc_ctrl.loop.Plant.response`).

        Returns
        -------
        ndarray of complex (K,)
            z^-(1+m) ((1 - a) + a z^-1) at z = exp(2 pi i f T).
        """
        return self.plant.response(self.f)

    def commands(self, controller):
        """H_u = B / (A + P B) of a controller on the grid (:meth:`~fastscc_ctrl.loop.LoopModel.h_u`).

        Parameters
        ----------
        controller : LinearController or tuple (b, a)
            Any controller (:func:`~fastscc_ctrl.controllers.as_controller`).

        Returns
        -------
        ndarray of complex, shape ``controller.shape + (K,)``
        """
        return LoopModel(self.plant, as_controller(controller)).h_u(self.f)


@dataclass(frozen=True)
class QuadraticCost(_OnGrid):
    """A per-mode cost quadratic in the commands response H_u, on a grid of the frame band.

    J(H_u) = constant - 2 sum_j w_j Re(H_u(f_j) cross_j) + sum_j w_j |H_u(f_j)|^2 s_uu_j.
    Both objectives have this form (:meth:`ScienceSpectra.science_cost`,
    :meth:`ScienceSpectra.frame_cost`); it is convex in H_u (s_uu >= 0), and H_u is affine
    in the taps of a Youla parameter (:mod:`fastscc_ctrl.synthesis`).

    Parameters
    ----------
    plant : Plant
        Frame period T and delay tau (the discrete model is used).
    f : ndarray (K,)
        Grid on [0, f_n] (Hz).
    weights : ndarray (K,)
        Quadrature weights (Hz).
    s_uu : ndarray (..., K)
        Weight of |H_u|^2, >= 0.
    cross : ndarray of complex (..., K)
        Weight of -2 Re(H_u .).
    constant : ndarray (...)
        The cost of H_u = 0 (the open loop).
    """

    plant: Plant
    f: np.ndarray
    weights: np.ndarray
    s_uu: np.ndarray
    cross: np.ndarray
    constant: np.ndarray

    def __post_init__(self):
        self._validate("s_uu")

    @property
    def shape(self):
        """Mode shape (the leading axes of ``s_uu``)."""
        return np.shape(self.s_uu)[:-1]


    def of_response(self, h_u):
        """J for a given commands response.

        Parameters
        ----------
        h_u : ndarray of complex (..., K)
            H_u(f_j), broadcast against the modes.

        Returns
        -------
        ndarray
            constant - 2 sum w Re(H_u cross) + sum w |H_u|^2 s_uu.
        """
        w = self.weights
        return (self.constant - 2.0 * np.sum(w * (h_u * self.cross).real, axis=-1)
                + np.sum(w * (h_u.real ** 2 + h_u.imag ** 2) * self.s_uu, axis=-1))

    def of(self, controller):
        """J of a controller (its shape broadcasts against the modes).

        Parameters
        ----------
        controller : LinearController or tuple (b, a)

        Returns
        -------
        ndarray
        """
        return self.of_response(self.commands(controller))


def _integrator_terms(cost, leak):
    """Per-frequency pieces of J(g) for C = g / (1 - l z^-1) (see :func:`integrator_cost_curves`).

    Returns ``(dd, bb, cc, u, r1)``: D(g) = dd + 2 g bb + g^2 cc (shape (K,)), and the
    per-mode numerator N(g) = g^2 u - 2 g r1 (shape (..., K)), so that
    J(g) = constant + sum_j w_j N_j(g) / D_j(g).
    """
    d, p = cost.plant.integrator_terms(cost.f, 1.0, leak)  # d = 1 - l z^-1, P
    dd, bb, cc = np.abs(d) ** 2, (np.conj(d) * p).real, np.abs(p) ** 2
    x = cost.cross
    r1 = (x * np.conj(d)).real
    r2 = (x * np.conj(p)).real
    return dd, bb, cc, cost.s_uu - 2.0 * r2, r1


def integrator_cost_curves(cost, gains, leak=1.0):
    """J of every mode on a grid of gains of C = g / (1 - l z^-1).

    With H_u = g / (d + g P), d = 1 - l z^-1: |H_u|^2 = g^2 / D and
    Re(H_u X) = (g Re(X d*) + g^2 Re(X P*)) / D, D = |d|^2 + 2 g Re(d* P) + g^2 |P|^2, so
    J(g) = constant + sum_j w_j [g^2 (s_uu - 2 Re(X P*)) - 2 g Re(X d*)]_j / D_j(g) (X: the
    cost's ``cross``): two matrix products (modes x frequencies) @ (frequencies x gains).

    Parameters
    ----------
    cost : QuadraticCost or ScienceSpectra
        Modes of shape (M,) (or scalar); a ScienceSpectra stands for its science cost.
    gains : array_like (G,)
    leak : float
        Leak l in (0, 1].

    Returns
    -------
    ndarray (M, G)
    """
    cost = _as_cost(cost)
    dd, bb, cc, u, r1 = _integrator_terms(cost, leak)
    g = np.asarray(gains, dtype=float)[None, :]
    inv = cost.weights[:, None] / (dd[:, None] + 2 * g * bb[:, None] + g * g * cc[:, None])
    u2, r2 = np.atleast_2d(u), np.atleast_2d(r1)
    return (np.atleast_1d(cost.constant)[:, None] + u2 @ (g * g * inv) - 2.0 * r2 @ (g * inv))


def _as_cost(cost):
    """A QuadraticCost; a ScienceSpectra stands for its science cost."""
    return cost.science_cost() if hasattr(cost, "science_cost") else cost


def _cost_and_derivatives(terms, w, g):
    """J - variance, J' and J'' of each mode at its own gain g (shape (M,))."""
    dd, bb, cc, u, r1 = terms
    g = g[:, None]
    den = dd + g * (2 * bb + g * cc)
    num = g * (g * u - 2 * r1)
    n1 = 2 * (g * u - r1)
    d1 = 2 * (bb + g * cc)
    inv = 1.0 / den
    q = num * inv
    j0 = np.sum(w * q, axis=-1)
    j1 = np.sum(w * (n1 - q * d1) * inv, axis=-1)
    j2 = np.sum(w * (2 * u - 2 * n1 * d1 * inv - q * 2 * cc + 2 * q * d1 * d1 * inv) * inv, axis=-1)
    return j0, j1, j2


def minimize_science_cost(cost, leak, g_lo, g_hi, n_grid=64, n_newton=8, tol=1e-7):
    """Gain of least cost (by default the within-frame residual) per mode, g in [g_lo, g_hi].

    A grid of ``n_grid`` gains (geometric below, linear above, like the frame objective's
    search) brackets each mode's minimum; a bracketed Newton iteration on J'(g) = 0 with
    the analytic derivatives of :func:`integrator_cost_curves` polishes it (bisection where
    a Newton step leaves the bracket).

    Parameters
    ----------
    cost : ScienceSpectra or QuadraticCost
        Modes of shape (M,); a ScienceSpectra stands for its science cost (use
        ``spectra.frame_cost()`` for paper eq. 2).
    leak : float
        Leak of the controller family (1: integrator).
    g_lo, g_hi : float
        Gain bounds, 0 < g_lo < g_hi (from the stability margins).
    n_grid : int
        Grid size.
    n_newton : int
        Most Newton steps; they stop once no gain moves by more than ``tol``.
    tol : float
        Gain tolerance.

    Returns
    -------
    gains, cost : ndarray (M,)
        Minimiser and J there.
    at_lower : ndarray of bool (M,)
        The optimum is the lower bound (a mode the loop cannot improve: low SNR).
    """
    if not 0 < g_lo < g_hi:
        raise ValueError(f"need 0 < g_lo < g_hi, got {g_lo}, {g_hi}")
    grid = gain_grid(g_lo, g_hi, n_grid)
    cost = _as_cost(cost)
    jg = integrator_cost_curves(cost, grid, leak)
    i = np.argmin(jg, axis=1)
    lo = grid[np.maximum(i - 1, 0)]
    hi = grid[np.minimum(i + 1, grid.size - 1)]
    g = grid[i].astype(float)
    terms = _integrator_terms(cost, leak)
    terms = terms[:3] + tuple(np.atleast_2d(t) for t in terms[3:])
    w = cost.weights
    g = bracketed_newton(lambda x: _cost_and_derivatives(terms, w, x)[1:], g, lo, hi, n_newton, tol)
    j_best = _cost_and_derivatives(terms, w, g)[0]
    j_grid = jg[np.arange(jg.shape[0]), i] - np.atleast_1d(cost.constant)
    take_grid = j_grid < j_best  # never worse than the grid (a Newton step at a kink)
    g = np.where(take_grid, grid[i], g)
    j = np.atleast_1d(cost.constant) + np.where(take_grid, j_grid, j_best)
    return g, j, g <= g_lo * (1 + 1e-12)
