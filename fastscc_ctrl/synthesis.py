"""Per-mode controllers beyond the integrator: Youla parametrisation and convex optimisation.

The discrete plant P(z) = z^-(1+m) ((1 - a) + a z^-1) (tau = (m + a) T,
:class:`~fastscc_ctrl.loop.Plant`) is stable, so every controller that stabilises the loop is
C = Q / (1 - P Q) with Q stable (the Youla-Kucera parametrisation for a stable plant;
Zhou, Doyle & Glover, *Robust and Optimal Control*, sec. 12.1; Boyd & Barratt, *Linear
Controller Design: Limits of Performance*, ch. 7). Q is the commands response H_u of the loop,
H_rej = 1 - P Q and H_n = P Q. Here

    Q = Q_0 + sum_{j=0}^{n-1} theta_j z^-j,    Q_0 = g_0 / (1 - z^-1 + g_0 P),

where Q_0 belongs to the mode's optimal integrator g_0 (under the same robustness
constraint), so theta = 0 is feasible and the synthesised controller is never worse than
that integrator. Both objectives of :mod:`fastscc_ctrl.science` are quadratic in H_u
(:class:`~fastscc_ctrl.science.QuadraticCost`), hence convex quadratics in theta:

    J(theta) = J(Q_0) - 2 c^T theta + theta^T H theta,
    H_jl = sum_k w_k s_uu,k cos((j - l) 2 pi f_k T)        (Toeplitz),
    c_j  = Re sum_k w_k (X_k - s_uu,k conj(Q_0,k)) e^{-2 pi i j f_k T},

minimised subject to |H_rej(f)| <= 1 / m_min (modulus margin >= m_min, which implies gain
margin >= 1 / (1 - m_min) and phase margin >= 2 arcsin(m_min / 2); Skogestad & Postlethwaite,
*Multivariable Feedback Control*, sec. 2.4) and optionally |H_n(f)| <= h_n,max on a grid, a
second-order cone program solved by Clarabel through cvxpy. One DPP-parametrised problem
(cvxpy Parameters: the Cholesky factor of H, the linear term, and H_rej of Q_0 on the grid)
is compiled once and re-solved per mode.

With Q_0 = N_0 / D_0, N_0 = g_0, D_0 = 1 - z^-1 + g_0 P and F = sum theta_j z^-j,

    C(z) = (g_0 + D_0 F) / ((1 - z^-1) - P D_0 F),

whose loop has the characteristic polynomial A + P B = D_0: the closed-loop poles are those of
the integrator's loop, whatever theta.

cvxpy is imported only here and in :mod:`fastscc_ctrl.adaptive` (the layer rule of :doc:`/architecture`).
"""

import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ._atomic import atomic_path
from ._version import __version__
from .controller_file import (FILTER_KEYS, PROVENANCE_KEYS, TABLE_COLUMNS, core_cards,
                              read_controller_file)
from .controllers import FilterController, Integrator, conv_rows
from .gainmap import now_utc
from .loop import HasPlant, LoopModel, Plant, as_plant
from .margins import margins
from .science import QuadraticCost, minimize_science_cost

__all__ = [
    "SynthesisSpec",
    "SynthesisResult",
    "modulus_limited_gain",
    "best_integrators",
    "integrator_baseline",
    "youla_controller",
    "YoulaProblem",
    "synthesize",
    "read_controllers",
    "DEFAULT_LEAKS",
    "TABLE_COLUMNS",
]

#: Leak grid of the leaky-integrator comparison (the gains pipeline's).
DEFAULT_LEAKS = tuple(np.round(np.linspace(0.9, 1.0, 11), 10))


@dataclass(frozen=True)
class SynthesisSpec:
    """What to synthesise: FIR order, robustness constraints, objective, grids.

    Parameters
    ----------
    order : int
        Number n of FIR taps of the Youla parameter, in [1, 256].
    min_modulus_margin : float
        Required modulus margin m_min = min |1 + H_OL|, in (0, 1) (default 0.5: gain margin
        >= 2, phase margin >= 29 deg).
    max_noise_gain : float or None
        Optional bound on |H_n(f)| on the grid (> 0).
    objective : {"frame", "science"}
        Paper eq. 2 on the measured PSD, or the within-frame residual.
    n_constraint : int
        Grid points of the constraints on [0, f_n], >= 16.
    gain_min : float
        Lower bound of the integrator gains (> 0).
    integral_action : bool
        Keep the integrator's pole at z = 1 (H_rej(0) = 0: static and slow aberrations are
        corrected whatever the PSD says below its first frequency): the linear constraint
        F(1) = sum theta_j = 0, since H_rej(1) = 1 - P(1) Q(1) = -F(1).
    """

    order: int = 8
    min_modulus_margin: float = 0.5
    max_noise_gain: float = None
    objective: str = "frame"
    n_constraint: int = 128
    gain_min: float = 1e-3
    integral_action: bool = True

    def __post_init__(self):
        if int(self.order) != self.order or not 1 <= self.order <= 256:
            raise ValueError(f"order must be an integer in [1, 256], got {self.order!r}")
        object.__setattr__(self, "order", int(self.order))
        if not 0 < self.min_modulus_margin < 1:
            raise ValueError(f"min_modulus_margin must be in (0, 1), got {self.min_modulus_margin}")
        if self.max_noise_gain is not None and not self.max_noise_gain > 0:
            raise ValueError(f"max_noise_gain must be > 0, got {self.max_noise_gain}")
        if self.objective not in ("frame", "science"):
            raise ValueError(f"objective must be 'frame' or 'science', got {self.objective!r}")
        if int(self.n_constraint) != self.n_constraint or self.n_constraint < 16:
            raise ValueError(f"n_constraint must be an integer >= 16, got {self.n_constraint!r}")
        if not self.gain_min > 0:
            raise ValueError(f"gain_min must be > 0, got {self.gain_min}")

    def to_dict(self):
        """Parameters as a plain dict.

        Returns
        -------
        dict
        """
        return {"order": self.order, "min_modulus_margin": self.min_modulus_margin,
                "max_noise_gain": self.max_noise_gain, "objective": self.objective,
                "n_constraint": self.n_constraint, "gain_min": self.gain_min,
                "integral_action": self.integral_action}

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict
            As written by :meth:`to_dict` (missing keys take their defaults).

        Returns
        -------
        SynthesisSpec
        """
        return cls(**{k: d[k] for k in cls.__dataclass_fields__ if k in d})


def modulus_limited_gain(plant, min_modulus_margin, leak=1.0, n_grid=16384):
    """Largest gain of C = g / (1 - l z^-1) with modulus margin >= m (discrete model).

    |1 + g P / d| >= m at f  <=>  q(g) = |P|^2 g^2 + 2 Re(d* P) g + (1 - m^2) |d|^2 >= 0
    (d = 1 - l z^-1). q(0) > 0, so the admissible gains from 0 end at the smallest positive
    root of q over f, min_f (-B - sqrt(B^2 - |P|^2 (1 - m^2) |d|^2)) / |P|^2 where
    B = Re(d* P) < 0 and the discriminant is >= 0. Gains below it are stable (the loop is
    stable at g -> 0 and a pole reaches the unit circle only where 1 + H_OL = 0).

    Parameters
    ----------
    plant : Plant
        Frame period and delay; the sampled (discrete-model) loop is used.
    min_modulus_margin : float
        m in (0, 1).
    leak : float
        Leak l in (0, 1].
    n_grid : int
        Frequencies on (0, f_n]; the grid minimum overestimates the bound by a relative
        ~ (df / feature width)^2, so the result is lowered by 1e-6 relative.

    Returns
    -------
    float
    """
    plant = as_plant(plant, "discrete")
    f = plant.frequencies(n_grid)
    d, p = plant.integrator_terms(f, 1.0, leak)
    cc, bb, aa = np.abs(p) ** 2, (np.conj(d) * p).real, (1 - min_modulus_margin**2) * np.abs(d) ** 2
    disc = bb * bb - cc * aa
    ok = (bb < 0) & (disc >= 0)
    roots = np.where(ok, (-bb - np.sqrt(np.where(ok, disc, 0.0))) / cc, np.inf)
    return float(np.min(roots)) * (1 - 1e-6)


def best_integrators(cost, spec, leaks=(1.0,)):
    """Per-mode optimal (leaky) integrator with modulus margin >= m_min, vectorised over modes.

    Parameters
    ----------
    cost : QuadraticCost
        The objective, modes of shape (M,).
    spec : SynthesisSpec
        Supplies m_min and the lower gain bound.
    leaks : sequence of float
        Candidate leaks; each mode keeps its best.

    Returns
    -------
    gains, leaks, costs : ndarray (M,)
    """
    best = np.full(cost.shape, np.inf)
    g_best, l_best = np.zeros(cost.shape), np.ones(cost.shape)
    for lk in leaks:  # a loop over candidate leaks, each vectorised over all modes
        g_hi = modulus_limited_gain(cost.plant, spec.min_modulus_margin, lk)
        if not g_hi > spec.gain_min:
            raise ValueError(f"the modulus margin {spec.min_modulus_margin} allows no gain above "
                             f"gain_min = {spec.gain_min} at leak {lk}")
        g, j, _ = minimize_science_cost(cost, lk, spec.gain_min, g_hi)
        better = j < best
        best[better], g_best[better], l_best[better] = j[better], g[better], lk
    return g_best, l_best, best


def integrator_baseline(full, spec, leaks=DEFAULT_LEAKS):
    """The modes with signal and their optimal integrators and leaky integrators.

    Parameters
    ----------
    full : QuadraticCost
        The objective of every mode (M,).
    spec : SynthesisSpec
        Supplies the modulus-margin bound and the lower gain bound.
    leaks : sequence of float
        Leak grid of the leaky integrators.

    Returns
    -------
    active : ndarray of bool (M,)
        Modes with a non-zero PSD (a mode without signal gets no controller).
    cost : QuadraticCost
        The objective of the active modes.
    (g0, j0), (gl, ll, jl) : ndarrays over the active modes
        The optimal integrator (gain, cost) and leaky integrator (gain, leak, cost),
        :func:`best_integrators`.
    """
    active = np.sum(full.s_uu, axis=-1) > 0
    cost = QuadraticCost(full.plant, full.f, full.weights, full.s_uu[active],
                         full.cross[active], np.broadcast_to(full.constant, full.shape)[active])
    if not active.any():
        return active, cost, (np.zeros(0), np.zeros(0)), (np.zeros(0), np.ones(0), np.zeros(0))
    g0, _, j0 = best_integrators(cost, spec)
    return active, cost, (g0, j0), best_integrators(cost, spec, leaks)


def youla_controller(plant, g0, taps):
    """C(z) = (g_0 + D_0 F) / ((1 - z^-1) - P D_0 F) of each mode (module docstring).

    Parameters
    ----------
    plant : Plant
        Frame period and delay (the discrete plant's coefficients,
        :meth:`~fastscc_ctrl.loop.Plant.coefficients`).
    g0 : ndarray (M,)
        Integrator gains of Q_0.
    taps : ndarray (M, n)
        FIR taps theta of F(z) = sum theta_j z^-j.

    Returns
    -------
    FilterController
        b of shape (M, n + len(D_0) - 1), a of shape (M, n + len(D_0) + len(P) - 2).
    """
    g0 = np.atleast_1d(np.asarray(g0, dtype=float))
    taps = np.atleast_2d(np.asarray(taps, dtype=float))
    p = as_plant(plant, "discrete").coefficients()
    d0 = g0[:, None] * p[None, :]
    d0[:, 0] += 1.0
    d0[:, 1] -= 1.0
    d0f = conv_rows(d0, taps)
    b = d0f.copy()
    b[:, 0] += g0
    a = -conv_rows(d0f, p)
    a[:, 0] += 1.0
    a[:, 1] -= 1.0
    return FilterController(b, a)


def _toeplitz_terms(cost, q0, n):
    """H (M, n, n) and c (M, n) of J(theta) (module docstring), vectorised over modes."""
    theta = 2 * np.pi * cost.f * cost.ts
    lags = np.arange(n)
    w = cost.weights
    r = np.atleast_2d(cost.s_uu) @ (w[:, None] * np.cos(theta[:, None] * lags))  # (M, n)
    hmat = r[:, np.abs(lags[:, None] - lags[None, :])]
    lin = (np.atleast_2d(cost.cross) - np.atleast_2d(cost.s_uu) * np.conj(q0)) * w
    c = (lin @ np.exp(-1j * theta[:, None] * lags)).real
    return hmat, c


class YoulaProblem:
    """The DPP-parametrised convex problem of one mode, compiled once, re-solved per mode.

    Parameters
    ----------
    plant : Plant
        Frame period and delay (the sampled, discrete-model loop).
    spec : SynthesisSpec
        Order, constraints and grid.

    Notes
    -----
    Variables theta (n,). Parameters: ``chol`` (n, n), the upper Cholesky factor of the
    scaled H; ``lin`` (n,), chol^-T c; ``r0`` (2, K), real and imaginary parts of H_rej of
    Q_0 on the constraint grid. Objective ||chol theta - lin||^2 (= J(theta) - J(Q_0) +
    c^T H^-1 c, scaled). Constraints: || H_rej(f_k) ||_2 <= 1 / m_min and, if set,
    || H_n(f_k) ||_2 <= h_n,max, with H_rej = r0 - P Phi theta, H_n = 1 - H_rej; with
    integral action sum theta = 0.
    """

    def __init__(self, plant, spec):
        import cvxpy as cp

        self.plant, self.spec = as_plant(plant, "discrete"), spec
        n = spec.order
        f = self.plant.nyquist_hz * np.arange(spec.n_constraint + 1) / spec.n_constraint  # 0 .. f_n
        self.f_constraint = f
        pa = self.plant.response(f)[:, None] * np.exp(-2j * np.pi * f[:, None] * self.plant.ts * np.arange(n))
        self.theta = cp.Variable(n)
        self.chol = cp.Parameter((n, n))
        self.lin = cp.Parameter(n)
        self.r0 = cp.Parameter((2, f.size))
        rej = cp.vstack([self.r0[0] - pa.real @ self.theta, self.r0[1] - pa.imag @ self.theta])
        cons = [cp.norm(rej, 2, axis=0) <= 1.0 / spec.min_modulus_margin]
        if spec.max_noise_gain is not None:
            hn = cp.vstack([1.0 - self.r0[0] + pa.real @ self.theta,
                            -self.r0[1] + pa.imag @ self.theta])
            cons.append(cp.norm(hn, 2, axis=0) <= spec.max_noise_gain)
        if spec.integral_action:
            cons.append(cp.sum(self.theta) == 0)
        self.problem = cp.Problem(cp.Minimize(cp.sum_squares(self.chol @ self.theta - self.lin)),
                                  cons)
        if not self.problem.is_dpp():
            raise RuntimeError("the Youla problem must be DPP (parametrised)")

    def solve_one(self, chol, lin, r0):
        """Solve for one mode's parameter values; None if the solver fails.

        Parameters
        ----------
        chol : ndarray (n, n)
        lin : ndarray (n,)
        r0 : ndarray of complex (K,)
            H_rej of Q_0 on :attr:`f_constraint`.

        Returns
        -------
        ndarray (n,) or None
        """
        import cvxpy as cp

        self.chol.value, self.lin.value = chol, lin
        self.r0.value = np.stack([r0.real, r0.imag])
        try:
            self.problem.solve(solver=cp.CLARABEL)
        except cp.error.SolverError:
            return None
        ok = self.problem.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE)
        return np.asarray(self.theta.value, dtype=float) if ok else None


@dataclass(frozen=True)
class SynthesisResult(HasPlant):
    """Synthesised controllers of every mode and their comparison with integrators.

    Parameters
    ----------
    controller : FilterController
        C(z) = B(z^-1)/A(z^-1) per mode, b (M, nb), a (M, na).
    predicted_cost : ndarray (M,)
        The objective of the written (b, a), evaluated from them.
    integrator_gain, integrator_cost : ndarray (M,)
        The optimal integrator under the same modulus margin (Q_0's), and its cost.
    leaky_gain, leaky_leak, leaky_cost : ndarray (M,)
        The optimal leaky integrator (leaks :data:`DEFAULT_LEAKS`) under the same margin.
    modulus_margin : ndarray (M,)
        Of the written (b, a), discrete model (:func:`fastscc_ctrl.margins.margins`).
    fallback : ndarray of bool (M,)
        The solver failed or its controller did not pass the checks: the mode keeps its
        integrator (b = [g_0], a = [1, -1], padded); also a mode without signal, whose
        controller is C = 0 (b = 0, a = 1).
    taps : ndarray (M, n)
        Youla FIR taps (0 where ``fallback``).
    plant : Plant
        Frame period and delay of the loop.
    spec : SynthesisSpec
        What was synthesised.
    timing : dict
        ``setup_s`` (integrators and quadratic forms, all modes), ``solve_s_per_mode`` (the
        conic solves) and ``n_active`` (modes with signal).
    method : ndarray of str (M,), optional
        What each mode got (:func:`fastscc_ctrl.design.design_controllers`): "integrator",
        "lqg", "youla" or "off" (no signal); None: the Youla synthesis alone.
    limit : ndarray (M,), optional
        The smallest frame residual any causal controller reaches on each mode's fitted
        model (:func:`fastscc_ctrl.limits.model_limit`).
    model_cost, model_cost_se : ndarray (M,), optional
        The written controller's frame residual on the fitted model, and its standard error
        (:func:`fastscc_ctrl.lqg.predicted_residual`).
    bartlett_p : ndarray (M,), optional
        p-value of the fitted model's cumulative-periodogram test.
    fit : ARNoiseFit, optional
        The fitted models, of the modes ``fit_modes``.
    fit_modes : ndarray of int, optional
        The mode of each of ``fit``'s rows (the modes with signal; the others have no model,
        limit and model cost 0, ``bartlett_p`` NaN).
    """

    controller: FilterController
    predicted_cost: np.ndarray
    integrator_gain: np.ndarray
    integrator_cost: np.ndarray
    leaky_gain: np.ndarray
    leaky_leak: np.ndarray
    leaky_cost: np.ndarray
    modulus_margin: np.ndarray
    fallback: np.ndarray
    taps: np.ndarray
    plant: Plant
    spec: SynthesisSpec
    timing: dict = field(default_factory=dict)
    method: np.ndarray = None
    limit: np.ndarray = None
    model_cost: np.ndarray = None
    model_cost_se: np.ndarray = None
    bartlett_p: np.ndarray = None
    fit: object = None
    fit_modes: np.ndarray = None

    def __post_init__(self):
        n = np.size(self.predicted_cost)
        if self.controller.shape != (n,):
            raise ValueError(f"controller must hold one controller per mode ({n}), got shape "
                             f"{self.controller.shape}")


    @property
    def n_modes(self):
        """Number of modes."""
        return int(self.predicted_cost.size)

    @property
    def determined(self):
        """Modes whose fitted model determines the prediction (standard error below it), or
        None without a fit."""
        return None if self.model_cost is None else self.model_cost_se < self.model_cost

    def to_dict(self):
        """Everything as plain lists (JSON), one object per mode under ``modes``.

        Returns
        -------
        dict
            ``n_modes``, ``order``, ``ts``, ``delay``, ``spec`` and ``modes`` (each with ``b``,
            ``a``, ``predicted_cost``, ``integrator_cost``, ``integrator_gain``,
            ``leaky_cost``, ``leaky_gain``, ``leaky_leak``, ``modulus_margin``, ``fallback``).
        """
        b, a = self.controller.coefficients()
        modes = [{"b": b[i].tolist(), "a": a[i].tolist(),
                  "predicted_cost": float(self.predicted_cost[i]),
                  "integrator_cost": float(self.integrator_cost[i]),
                  "integrator_gain": float(self.integrator_gain[i]),
                  "leaky_cost": float(self.leaky_cost[i]), "leaky_gain": float(self.leaky_gain[i]),
                  "leaky_leak": float(self.leaky_leak[i]),
                  "modulus_margin": float(self.modulus_margin[i]), "fallback": bool(self.fallback[i])}
                 for i in range(self.n_modes)]
        extra = {}
        if self.method is not None:
            for i, d in enumerate(modes):
                d["method"] = str(self.method[i])
        if self.limit is not None:
            for i, d in enumerate(modes):
                d.update(limit=float(self.limit[i]), model_cost=float(self.model_cost[i]),
                         model_cost_se=float(self.model_cost_se[i]))
            for row, i in enumerate(self.fit_modes):
                modes[i].update(bartlett_p=float(self.bartlett_p[i]), model_order=int(self.fit.order[row]),
                                model=self.fit.model_dict(row))
            det = self.determined
            extra = {"limit_total": float(np.sum(self.limit)),
                     "model_cost_total": float(np.sum(self.model_cost)),
                     "model_cost_total_se": float(np.sqrt(np.sum(self.model_cost_se ** 2))),
                     "n_determined": int(det.sum()),
                     "limit_determined": float(np.sum(self.limit[det])),
                     "model_cost_determined": float(np.sum(self.model_cost[det]))}
        if self.method is not None:
            extra["methods"] = {k: int(np.sum(self.method == k)) for k in ("integrator", "lqg", "youla", "off")}
        return {"n_modes": self.n_modes, "order": self.spec.order, "ts": self.ts,
                "delay": self.delay, "spec": self.spec.to_dict(), **extra, "modes": modes}

    def write(self, path, force=False, mode_shape=None, provenance=None):
        """Write the controllers for an RTC: a FITS table (``.fits``) or JSON (``.json``).

        A per-mode controller file (:mod:`fastscc_ctrl.controller_file`, read back by
        :func:`~fastscc_ctrl.controller_file.read_controller_file`). FITS: the core keys
        (:data:`~fastscc_ctrl.controller_file.CORE_KEYS`: TS, DELAY, MODEL, CONTROL =
        ``filter``, MSHAPE, VERSION, DATE) in the primary header and in the header of the
        CONTROLLERS binary table, one row per mode (C order of the mode layout), columns
        :data:`TABLE_COLUMNS`, whose header also has ORDER, OBJECTIV, MINMM, MAXHN, NCONSTR
        and the ``provenance`` keys. JSON: :meth:`to_dict` plus ``mode_shape``, ``model``,
        ``controller``, ``version``, ``date`` and the ``provenance`` keys. Written
        atomically; an existing file only with ``force``.

        Parameters
        ----------
        path : str or Path
            Output file, ``.fits`` / ``.fit`` / ``.fts`` or ``.json``.
        force : bool
            Replace an existing file.
        mode_shape : tuple of int, optional
            The telemetry's mode layout (default ``(n_modes,)``).
        provenance : dict, optional
            What made the controllers, written where given (not None): ``psd_method``,
            ``nperseg``, ``n_tapers`` (the PSD estimator) and ``command`` (PSDMETH, NPERSEG,
            NTAPERS, COMMAND in FITS).

        Returns
        -------
        Path
            The file written.
        """
        shape = tuple(mode_shape) if mode_shape is not None else (self.n_modes,)
        if int(np.prod(shape)) != self.n_modes:
            raise ValueError(f"mode_shape {shape} does not hold {self.n_modes} modes")
        suffix = str(path).lower().rsplit(".", 1)[-1]
        if suffix not in ("fits", "fit", "fts", "json"):
            raise ValueError(f"output must end in .fits or .json, got {path}")
        known = {key for key, _ in PROVENANCE_KEYS.values()}
        prov = {k: v for k, v in (provenance or {}).items() if v is not None}
        if set(prov) - known:
            raise ValueError(f"provenance keys must be among {sorted(known)}, got {sorted(set(prov) - known)}")
        core = {"ts": self.ts, "delay": self.delay, "model": self.plant.model, "controller": "filter",
                "mode_shape": shape, "version": __version__, "date": now_utc()}
        with atomic_path(path, force) as tmp:
            if suffix == "json":
                import json

                tmp.write_text(json.dumps({**self.to_dict(), **core, "mode_shape": list(shape),
                                           **prov}, indent=1))
                return Path(path)
            from astropy.io import fits

            b, a = self.controller.coefficients()
            nb, na = b.shape[1], a.shape[1]
            cols = [fits.Column("B", f"{nb}D", array=b), fits.Column("A", f"{na}D", array=a)]
            for name, v in (("PRED_COST", self.predicted_cost), ("INT_GAIN", self.integrator_gain),
                            ("INT_COST", self.integrator_cost), ("LEAKY_GAIN", self.leaky_gain),
                            ("LEAKY_LEAK", self.leaky_leak), ("LEAKY_COST", self.leaky_cost),
                            ("MOD_MARGIN", self.modulus_margin)):
                cols.append(fits.Column(name, "D", array=np.asarray(v, dtype=float)))
            cols.append(fits.Column("FALLBACK", "L", array=np.asarray(self.fallback, bool)))
            if self.method is not None:
                cols.append(fits.Column("METHOD", "10A", array=np.asarray(self.method, dtype="U10")))
            if self.limit is not None:
                for name, v in (("LIMIT", self.limit), ("MODEL_COST", self.model_cost),
                                ("MODEL_SE", self.model_cost_se)):
                    cols.append(fits.Column(name, "D", array=np.asarray(v, dtype=float)))
            hdu = fits.BinTableHDU.from_columns(cols, name="CONTROLLERS")
            prim = fits.PrimaryHDU()
            spec = {"order": self.spec.order, "objective": self.spec.objective,
                    "min_modulus_margin": self.spec.min_modulus_margin,
                    "max_noise_gain": self.spec.max_noise_gain or 0.0,  # 0: no bound
                    "n_constraint": self.spec.n_constraint}
            for card, value, comment in core_cards(core):
                prim.header[card] = (value, comment)
            for card, value, comment in (core_cards(core) + core_cards(spec, FILTER_KEYS)
                                         + core_cards(prov, PROVENANCE_KEYS)):
                hdu.header[card] = (value, comment)
            for i, col in enumerate(cols, start=1):
                hdu.header[f"TCOMM{i}"] = TABLE_COLUMNS[col.name][:68]
            fits.HDUList([prim, hdu]).writeto(tmp, overwrite=True)
        return Path(path)


def _scaled_factors(hmat, c, scale):
    """Upper Cholesky factors L (L^T L = H / scale, ridge 1e-12 tr) and L^-T c / scale."""
    n = hmat.shape[-1]
    hs = hmat / scale[:, None, None]
    ridge = 1e-12 * np.trace(hs, axis1=1, axis2=2)[:, None, None] * np.eye(n)
    low = np.linalg.cholesky(hs + ridge)  # lower, H = low low^T
    lin = np.linalg.solve(low, (c / scale[:, None])[..., None])[..., 0]
    return np.swapaxes(low, 1, 2), lin


def synthesize(spectra, spec=SynthesisSpec(), leaks=DEFAULT_LEAKS):
    """Synthesise a controller per mode (module docstring) and check it.

    Parameters
    ----------
    spectra : fastscc_ctrl.science.ScienceSpectra
        The modes' spectra (modes of shape (M,)), from telemetry
        (:meth:`~fastscc_ctrl.science.ScienceSpectra.from_measured`) or a known PSD.
    spec : SynthesisSpec
    leaks : sequence of float
        Leak grid of the leaky-integrator comparison.

    Returns
    -------
    SynthesisResult

    Notes
    -----
    Checks on the written (b, a) of every mode: its cost, evaluated from (b, a), is at most
    the integrator's, and its modulus margin, from :func:`fastscc_ctrl.margins.margins` on a
    dense grid with refinement, is >= m_min (1 - 1e-9); with ``max_noise_gain``, max |H_n| on
    a grid 16 times finer than the constraints' is <= the bound (1 + 1e-3). A mode failing a
    check is re-solved with the bounds tightened by 2 %, then falls back to its integrator
    (which need not meet a ``max_noise_gain`` bound: the mode is then flagged ``fallback``).
    """
    full = spectra.cost(spec.objective)
    if len(full.shape) != 1:
        raise ValueError(f"spectra must hold a 1-d array of modes, got shape {full.shape}")
    if not np.any(np.sum(full.s_uu, axis=-1) > 0):
        raise ValueError("no mode has a non-zero PSD: nothing to control")
    t0 = time.perf_counter()
    active, cost, (g0, j0), (gl, ll, jl) = integrator_baseline(full, spec, leaks)
    q0 = LoopModel(cost.plant, Integrator(g0)).h_u(cost.f)
    hmat, c = _toeplitz_terms(cost, q0, spec.order)
    scale = np.where(np.abs(j0) > 0, np.abs(j0), 1.0)
    chol, lin = _scaled_factors(hmat, c, scale)
    setup = time.perf_counter() - t0
    taps, solve_s = _solve_all(cost.plant, spec, g0, chol, lin)
    _, _, _, bad = _check(cost, spec, g0, j0, taps)
    if bad.any():  # re-solve the failing modes with a 2 % tighter modulus bound
        tight = SynthesisSpec(spec.order, min(0.999, spec.min_modulus_margin * 1.02),
                              None if spec.max_noise_gain is None else 0.98 * spec.max_noise_gain,
                              spec.objective, spec.n_constraint, spec.gain_min,
                              spec.integral_action)
        idx = np.nonzero(bad)[0]
        taps[idx] = _solve_all(cost.plant, tight, g0[idx], chol[idx], lin[idx])[0]
        taps[_check(cost, spec, g0, j0, taps)[3]] = 0.0  # still failing: the integrator
    # every mode in the output; one without signal gets C = 0 (b = 0, a = 1: the open loop)
    n = full.shape[0]
    const = np.broadcast_to(full.constant, (n,)).astype(float)
    g_all, gl_all, ll_all = np.zeros(n), np.zeros(n), np.ones(n)
    j0_all, jl_all, taps_all = const.copy(), const.copy(), np.zeros((n, spec.order))
    g_all[active], gl_all[active], ll_all[active] = g0, gl, ll
    j0_all[active], jl_all[active], taps_all[active] = j0, jl, taps
    b, a = youla_controller(full.plant, g_all, taps_all).coefficients()
    a = a.copy()
    a[~active] = 0.0
    a[~active, 0] = 1.0
    ctrl = FilterController(b, a)
    pred, mm, _ = _evaluate(full, ctrl)
    return SynthesisResult(ctrl, pred, g_all, j0_all, gl_all, ll_all, jl_all, mm,
                           ~np.any(taps_all != 0, axis=1), taps_all, full.plant, spec,
                           {"setup_s": setup, "solve_s_per_mode": solve_s, "n_active": int(active.sum())})


def _solve_all(plant, spec, g0, chol, lin):
    """Taps of every mode by re-solving one parametrised problem; time per solve (s)."""
    prob = YoulaProblem(plant, spec)
    r0 = LoopModel(prob.plant, Integrator(g0)).h_rej(prob.f_constraint)
    taps = np.zeros((g0.size, spec.order))
    t0 = time.perf_counter()
    for i in range(g0.size):  # one small conic solve per mode (the solver is the hot path)
        theta = prob.solve_one(chol[i], lin[i], r0[i])
        if theta is not None and np.all(np.isfinite(theta)):
            taps[i] = theta
    return taps, (time.perf_counter() - t0) / max(g0.size, 1)


def _evaluate(cost, ctrl):
    """Cost, modulus margin and stability of controllers, from their (b, a)."""
    mar = margins(LoopModel(cost.plant, ctrl))
    return (cost.of(ctrl), np.asarray(mar.modulus_margin, dtype=float),
            np.asarray(mar.stable, dtype=bool))


def _check(cost, spec, g0, j0, taps):
    """Controllers from taps, their cost and modulus margin, and which modes fail the checks."""
    ctrl = youla_controller(cost.plant, g0, taps)
    pred, mm, stable = _evaluate(cost, ctrl)
    has_taps = np.any(taps != 0, axis=1)
    bad = has_taps & ((pred > j0) | ~(mm >= spec.min_modulus_margin * (1 - 1e-9)) | ~stable)
    if spec.max_noise_gain is not None:  # |H_n| on a grid 16x finer than the constraints'
        f = cost.plant.nyquist_hz * np.arange(16 * spec.n_constraint + 1) / (16 * spec.n_constraint)
        hn = np.abs(LoopModel(cost.plant, ctrl).h_n(f)).max(axis=-1)
        bad |= has_taps & (hn > spec.max_noise_gain * (1 + 1e-3))
    return ctrl, pred, mm, bad


def read_controllers(path):
    """Read the controllers written by :meth:`SynthesisResult.write`, flattened over modes.

    :func:`fastscc_ctrl.controller_file.read_controller_file` reads the same files (and gain
    maps) in their mode layout, with the plant, flags and provenance.

    Parameters
    ----------
    path : str or Path
        A ``.fits`` or ``.json`` file.

    Returns
    -------
    controller : FilterController
        One controller per mode (b, a of shape (M, nb), (M, na)).
    meta : dict
        ``ts``, ``delay``, ``order``, ``objective``, ``min_modulus_margin``, ``mode_shape``.
    """
    cf = read_controller_file(path)
    if cf.control != "filter":
        raise ValueError(f"{path}: a gain map (CONTROL = {cf.control!r}), not synthesised "
                         "controllers; read it with fastscc_ctrl.controller_file.read_controller_file")
    b, a = cf.controller.coefficients()
    meta = {k: cf.meta.get(k) for k in ("ts", "delay", "order", "objective", "min_modulus_margin",
                                        "mode_shape")}
    return FilterController(b.reshape(-1, b.shape[-1]), a.reshape(-1, a.shape[-1])), meta

