"""Per-mode LQG controllers from telemetry: a fitted model, its limit, margins, predicted residual.

The pipeline: each mode's open-loop (or pseudo open-loop) record is fitted by AR(n) + white
noise (:func:`fastscc_ctrl.identify.fit_ar_noise`, exact maximum likelihood, order by BIC);
the controller is the one that reaches the fitted model's limit
(:func:`fastscc_ctrl.limits.kalman_controller`: the steady-state Kalman predictor through the
DM's delay, i.e. the LQG controller of the frame residual; Anderson & Moore, *Optimal
Filtering*, 1979, ch. 4; Åström & Wittenmark, *Computer-Controlled Systems*, ch. 11).

**Margins.** Each loop's modulus margin min |1 + H_OL| is computed from the written (b, a) in
the exact discrete model (:func:`modulus_margin`); the loop is stable by construction (its
characteristic polynomial is D(z) C_T(z), the DM mixing's minimum-phase factor times the
Kalman predictor's stable denominator, :mod:`fastscc_ctrl.limits`); where the optimum misses the
requested bound, the mode gets the Kalman controller designed for a noise variance beta r with
the smallest beta >= 1 that meets it (a geometric grid, then bisection in log beta): a more
cautious filter, lower bandwidth, larger margin. This is the best controller of that family
under the bound, not of all controllers.

**Integral action** (``LQGSpec(integral_action=True)``). A record's mean (a static
aberration, removed before the fit) is modelled as an offset c that drifts as a random walk,
c_(k+1) = c_k + v_k, added to the AR(n) turbulence (:func:`fastscc_ctrl.limits.kalman_controller`
with ``drift`` = var v): the Kalman predictor follows any constant, so the controller has a pole
at z = 1. The step variance sets the rate kappa at which an offset mu is taken out, kappa ~
sqrt(var v / S) for var v << S (S the innovation variance; the scalar Riccati equation of a
random walk in noise). Over a horizon of N frames the correction's transient costs sum_k
(1 - kappa)^(2k) mu^2 ~ mu^2 / (2 kappa) and the noise the integral action lets through ~ N kappa
S / 2; their sum is least at kappa = mu / sqrt(N S), i.e. var v = mu^2 / N, with mu^2 the
record's squared mean (:attr:`fastscc_ctrl.identify.ARNoiseFit.offset_power`) and N the record's
length unless ``horizon`` says otherwise. The predicted residual and the limit stay those of
the stationary model (the offset is a transient).

**Predicted residual.** The written controller's frame residual on the fitted model
(:func:`fastscc_ctrl.limits.model_residual`), with a standard error by the delta method over
the fit's covariance of (a, log q, log r) (central differences of the residual with the
controller held fixed).
"""

from dataclasses import dataclass

import numpy as np

from .controllers import FilterController
from .identify import ORDERS, ARNoiseFit, ARNoiseModel, fit_ar_noise, is_stationary
from .limits import kalman_controller, model_limit, model_residual
from .loop import HasPlant, LoopModel, Plant, as_plant
from .crossings import golden_section_min
from .pol import pseudo_open_loop

__all__ = ["LQGSpec", "LQGResult", "lqg_controllers", "lqg_from_telemetry", "predicted_residual",
           "modulus_margin"]

_BETA_GRID = 2.0 ** (np.arange(1, 61) / 2)  # noise inflation factors tried, up to 2^30
_DRIFT_FLOOR = 1e-12  # the offset power, relative to the record's variance, below which it is this


@dataclass(frozen=True)
class LQGSpec:
    """What to build: the margin bound and the model identification's choices.

    Parameters
    ----------
    min_modulus_margin : float
        Required modulus margin min |1 + H_OL|, in (0, 1) (default 0.5: gain margin >= 2,
        phase margin >= 29 deg).
    orders : tuple of int
        Candidate AR orders (:data:`fastscc_ctrl.identify.ORDERS`).
    criterion : {"bic", "aic"}
        The order choice.
    integral_action : bool
        Model each mode's record mean as an offset that drifts (module docstring,
        **Integral action**): the controller then has a pole at z = 1 and takes out static
        aberrations (default False: the mean is left alone, the stationary optimum).
    horizon : int or None
        Frames over which the offset's correction is balanced against the noise it lets
        through (>= 1; None: the record's length).
    """

    min_modulus_margin: float = 0.5
    orders: tuple = ORDERS
    criterion: str = "bic"
    integral_action: bool = False
    horizon: int = None

    def __post_init__(self):
        if not 0 < self.min_modulus_margin < 1:
            raise ValueError(f"min_modulus_margin must be in (0, 1), got {self.min_modulus_margin}")
        object.__setattr__(self, "orders", tuple(int(o) for o in self.orders))
        if self.horizon is not None and (int(self.horizon) != self.horizon or self.horizon < 1):
            raise ValueError(f"horizon must be an integer >= 1 or None, got {self.horizon!r}")

    def drift(self, fit):
        """The offset's random-walk step variance per mode (module docstring), or None.

        Parameters
        ----------
        fit : ARNoiseFit

        Returns
        -------
        ndarray (M,) or None
        """
        if not self.integral_action:
            return None
        horizon = fit.n_frames if self.horizon is None else self.horizon
        floor = _DRIFT_FLOOR * (fit.model.variance() + fit.model.r)
        return np.maximum(fit.offset_power, floor) / horizon


@dataclass(frozen=True)
class LQGResult(HasPlant):
    """LQG controllers of every mode, the fitted models, the limit and the predictions.

    Parameters
    ----------
    controller : FilterController
        One controller per mode, b (M, nb), a (M, na).
    fit : ARNoiseFit
        The fitted models.
    limit : ndarray (M,)
        The smallest frame residual any causal controller reaches on each fitted model.
    predicted_cost, predicted_se : ndarray (M,)
        The written controller's frame residual on its fitted model, and its standard error.
    noise_scale : ndarray (M,)
        beta of the written controller (1: the optimum met the margin bound).
    modulus_margin : ndarray (M,)
        Of the written (b, a), exact discrete model.
    plant : Plant
    spec : LQGSpec
    """

    controller: FilterController
    fit: ARNoiseFit
    limit: np.ndarray
    predicted_cost: np.ndarray
    predicted_se: np.ndarray
    noise_scale: np.ndarray
    modulus_margin: np.ndarray
    plant: Plant
    spec: LQGSpec

    @property
    def n_modes(self):
        """Number of modes."""
        return int(self.limit.size)


def modulus_margin(loop, n_grid=4096, block=1024):
    """min_f |1 + H_OL(f)| of every mode's loop: a grid, then golden-section refinement.

    The minimum over ``n_grid`` frequencies on [0, f_n], refined in the two grid cells
    around it by 40 golden-section steps (0.618^40 ~ 4e-9 of the bracket: the value to
    rounding; the minimum of the grid's
    bracket is the margin's when the grid resolves |1 + H_OL|'s features, as 4,096 points
    do for these controllers; :func:`fastscc_ctrl.margins.margins` gives the same value
    with its crossings, at many times the cost). The sampled loop is the discrete one.

    Parameters
    ----------
    loop : LoopModel
        One controller per mode, shape (M,).
    n_grid : int
        Grid points.
    block : int
        Modes per block (memory: block x n_grid complex values).

    Returns
    -------
    ndarray (M,)
    """
    loop = loop.with_model("discrete")
    b, a = loop.controller.coefficients()
    m = b.shape[0]
    p = loop.plant.coefficients()
    f = np.linspace(0.0, loop.nyquist_hz, n_grid)
    n_pow = max(b.shape[1], a.shape[1], p.size)
    powers = np.exp(-2j * np.pi * f * loop.ts)[None, :] ** np.arange(n_pow)[:, None]  # (n, K)
    plant_f = p @ powers[:p.size]
    out = np.empty(m)
    for lo in range(0, m, block):  # polynomials on the grid as matrix products, by blocks
        sl = slice(lo, min(lo + block, m))
        bb, aa = b[sl], a[sl]
        with np.errstate(divide="ignore", invalid="ignore"):  # |1 + H_OL| = inf at a pole on the circle
            ret = np.abs(1 + (bb @ powers[:bb.shape[1]]) / (aa @ powers[:aa.shape[1]]) * plant_f)
        ret[np.isnan(ret)] = np.inf
        k = np.argmin(ret, axis=1)
        rows = np.arange(ret.shape[0])

        def dist(x, bb=bb, aa=aa):
            zpow = np.exp(-2j * np.pi * x * loop.ts)[:, None] ** np.arange(n_pow)  # (m, n)
            num = np.einsum("mj,mj->m", bb, zpow[:, :bb.shape[1]])
            den = np.einsum("mj,mj->m", aa, zpow[:, :aa.shape[1]])
            with np.errstate(divide="ignore", invalid="ignore"):
                val = np.abs(1 + num / den * (zpow[:, :p.size] @ p))
            return np.where(np.isnan(val), np.inf, val)

        # 40 steps leave 0.618^40 ~ 4e-9 of the two-cell bracket: the margin to rounding
        _, val = golden_section_min(dist, f[np.maximum(k - 1, 0)], f[np.minimum(k + 1, n_grid - 1)], 40)
        out[sl] = np.minimum(val, ret[rows, k])
    return out


def _margin_of(plant, model, beta, drift, idx=None):
    """Modulus margins of the Kalman controllers of the modes ``idx`` (default all)."""
    if idx is not None:
        model = ARNoiseModel(model.coef[idx], model.q[idx], model.r[idx])
        drift = None if drift is None else drift[idx]
    return modulus_margin(LoopModel(plant, kalman_controller(plant, model, beta, drift)))


def _noise_scales(plant, model, bound, drift=None):
    """The smallest beta >= 1 per mode whose Kalman controller meets the modulus-margin bound,
    and that controller's modulus margin."""
    beta = np.ones(model.n_modes)
    mm = _margin_of(plant, model, beta, drift)
    ok = mm >= bound
    lo = np.ones(model.n_modes)
    for b in _BETA_GRID:  # geometric grid on the failing modes
        idx = np.nonzero(~ok)[0]
        if idx.size == 0:
            break
        got = _margin_of(plant, model, np.full(idx.size, b), drift, idx)
        passed = got >= bound
        beta[idx[passed]], mm[idx[passed]] = b, got[passed]
        lo[idx[~passed]] = b
        ok[idx[passed]] = True
    if not ok.all():
        raise ValueError(f"{int((~ok).sum())} modes meet the modulus margin {bound} with no noise "
                         f"inflation up to {_BETA_GRID[-1]:.3g}")
    idx = np.nonzero(beta > 1)[0]
    hi, low, mm_hi = beta[idx], lo[idx], mm[idx]
    for _ in range(8 if idx.size else 0):  # bisection in log beta, vectorised over the bound modes
        mid = np.sqrt(hi * low)
        got = _margin_of(plant, model, mid, drift, idx)
        passed = got >= bound
        hi, mm_hi = np.where(passed, mid, hi), np.where(passed, got, mm_hi)
        low = np.where(passed, low, mid)
    beta[idx], mm[idx] = hi, mm_hi
    return beta, mm


def _residual_gradient(loop, fit):
    """Residual of each loop on its fitted model and its gradient in (a, log q, log r), (M, d)."""
    model = fit.model
    n = model.order
    cost = model_residual(loop, model)
    theta = np.concatenate([model.coef, np.log(model.q)[:, None], np.log(model.r)[:, None]], axis=1)
    d = theta.shape[1]
    grad = np.zeros((model.n_modes, d))
    h = 1e-4
    for i in range(d):
        vals = []
        for sign in (1.0, -1.0):
            t = theta.copy()
            t[:, i] += sign * h
            t = np.where(is_stationary(t[:, :n])[:, None], t, theta)  # no step out of stationarity
            vals.append(model_residual(loop, ARNoiseModel(t[:, :n], np.exp(t[:, n]), np.exp(t[:, n + 1]))))
        grad[:, i] = (vals[0] - vals[1]) / (2 * h)
    return cost, grad


def predicted_residual(loop, fit, baseline=None):
    """Frame residual of each loop on its fitted model and the delta-method standard error.

    Parameters
    ----------
    loop : LoopModel
        One controller per mode.
    fit : ARNoiseFit
    baseline : LoopModel, optional
        Also return the baseline's residual on the model and the standard error of the
        difference baseline - loop (the same fitted parameters enter both).

    Returns
    -------
    cost, se : ndarray (M,)
    base_cost, diff_se : ndarray (M,)
        Only with ``baseline``.
    """
    cov = np.nan_to_num(fit.cov)
    cost, grad = _residual_gradient(loop, fit)
    se = np.sqrt(np.maximum(np.einsum("mi,mij,mj->m", grad, cov, grad), 0.0))
    if baseline is None:
        return cost, se
    base, gb = _residual_gradient(baseline, fit)
    gd = gb - grad
    return cost, se, base, np.sqrt(np.maximum(np.einsum("mi,mij,mj->m", gd, cov, gd), 0.0))


def lqg_controllers(fit, plant, spec=LQGSpec()):
    """LQG controllers of fitted models, margin-bounded (module docstring).

    Parameters
    ----------
    fit : ARNoiseFit
        From :func:`fastscc_ctrl.identify.fit_ar_noise`.
    plant : Plant or LoopModel
        The loop's frame period and delay (a < 1/2).
    spec : LQGSpec

    Returns
    -------
    LQGResult
    """
    plant = as_plant(plant, "discrete")
    if not isinstance(fit, ARNoiseFit):
        raise TypeError(f"fit must be an ARNoiseFit, got {type(fit).__name__}")
    drift = spec.drift(fit)
    beta, mm = _noise_scales(plant, fit.model, spec.min_modulus_margin, drift)
    ctrl = kalman_controller(plant, fit.model, beta, drift)
    loop = LoopModel(plant, ctrl)
    cost, se = predicted_residual(loop, fit)
    return LQGResult(ctrl, fit, model_limit(plant, fit.model), cost, se, beta, mm, plant, spec)


def lqg_from_telemetry(series, loop, spec=LQGSpec(), commands=None):
    """Fit each mode's model to open- or closed-loop telemetry and build its LQG controller.

    Parameters
    ----------
    series : ndarray (n_frames, ...)
        Modal telemetry, time on axis 0 (mode axes flattened in C order in the result).
    loop : Plant or LoopModel
        A plant for open-loop telemetry; for closed-loop telemetry the loop that recorded it,
        whose pseudo open loop (:func:`fastscc_ctrl.pol.pseudo_open_loop`) is fitted.
    spec : LQGSpec
    commands : ndarray, optional
        Recorded DM commands of a closed-loop record.

    Returns
    -------
    LQGResult
    """
    y = np.asarray(series, dtype=float)
    if isinstance(loop, LoopModel):
        y = pseudo_open_loop(y, loop, commands)
        plant = loop.plant
    else:
        plant = as_plant(loop)
    fit = fit_ar_noise(y, spec.orders, spec.criterion)
    return lqg_controllers(fit, plant, spec)
