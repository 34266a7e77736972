"""Closed-loop adaptive re-optimisation of integrator gains, one call per update.

Every ``update_every`` frames an RTC passes the block of closed-loop measurements it has just
recorded (and, if it has them, the DM commands) to :meth:`GainAdapter.update`, which

1. rebuilds pseudo open-loop data in the time domain, POL_k = y_k + (DM average over frame
   k), with the recorded or rebuilt commands (:func:`fastscc_ctrl.pol.pseudo_open_loop`;
   exact for frame-averaged measurements) -- the time-domain route, not
   PSD_CL / |H_rej|^2, which amplifies estimation errors where |H_rej| is small (MagAO-X
   PR #381);
2. estimates each mode's PSD (the package's pipeline, :func:`fastscc_ctrl.spectra.open_loop_spectrum`,
   with :attr:`AdaptiveConfig.estimator`, by default the whole-block multitaper) and the gain g_opt
   minimising the chosen objective (paper eq. 2 in the discrete model, or the within-frame
   residual of :mod:`fastscc_ctrl.science`) within the margin-limited bounds
   (:class:`~fastscc_ctrl.gains.GainSearch`, both loop models);
3. applies a damped, rate-limited step,
   g <- clip((1 - beta) g + beta g_opt, g / (1 + r), g (1 + r)),
   a first-order low-pass of the estimates (beta) with a bounded relative change per update
   (r) -- SPECULA's ``max_inc`` and MagAO-X's gain leak, in relative form because gains span
   decades;
4. checks the resulting loops (stable in the discrete model, gain and phase margins in both
   models) before they are returned; a mode whose new gain fails keeps its previous one.

The state (:class:`AdaptiveState`) is immutable and holds everything the next update needs,
so an RTC can keep it between calls, log it, or restart from it.

:class:`ControllerAdapter` does the same for synthesised controllers
(:mod:`fastscc_ctrl.synthesis`): each update re-synthesises every mode's Youla parameter
Q = Q_0(g_0) + FIR(theta) from the block, and moves (g_0, theta) a fraction beta of the way
to the new solution. Every point of that path is a stabilising controller (Q_0(g) is stable
for every g below the stability limit and an FIR is stable: the Youla parametrisation), and the
modulus margin of the blended controller is checked before it is used.

Part of the core layer (no matplotlib, no simulators); cvxpy only through
:mod:`fastscc_ctrl.synthesis`, for the controller adapter.
"""

from dataclasses import dataclass, field, replace

import numpy as np

from .controllers import Integrator
from .gains import GainSearch, minimize_cost, rejection_coefficients
from .loop import LoopModel, as_plant
from .margins import crossover_margins, is_stable, margin_limited_gain, margins
from .science import ScienceSpectra, minimize_science_cost, spectra_from_telemetry
from .spectra import Estimator, open_loop_spectrum
from .synthesis import SynthesisSpec, synthesize, youla_controller

__all__ = ["AdaptiveConfig", "AdaptiveState", "GainAdapter", "ControllerState", "ControllerAdapter"]


@dataclass(frozen=True)
class AdaptiveConfig:
    """How the gains are re-optimised.

    Parameters
    ----------
    update_every : int
        Frames per update (the block of telemetry passed to :meth:`GainAdapter.update`),
        >= ``nperseg`` (>= 16 for the multitaper estimate).
    nperseg : int or None
        The block's PSD estimate (:class:`~fastscc_ctrl.spectra.Estimator`): Welch segments
        of this length (even, >= 8), or None (default) for the whole-block multitaper
        estimate, the package's (:data:`~fastscc_ctrl.spectra.DEFAULT_ESTIMATOR`).
    beta : float
        Damping in (0, 1]: the fraction of the way to the new optimum taken per update.
    max_rel_step : float
        Largest relative change of a gain per update, r > 0 (g may move within
        [g / (1 + r), g (1 + r)]).
    objective : {"frame", "science"}
        What the gains minimise.
    search : GainSearch
        Gain bounds and required margins.
    """

    update_every: int = 2048
    nperseg: int = None
    beta: float = 0.5
    max_rel_step: float = 1.0
    objective: str = "frame"
    search: GainSearch = field(default_factory=GainSearch)

    def __post_init__(self):
        est = Estimator(self.nperseg)  # validates nperseg
        shortest = 16 if est.nperseg is None else est.nperseg
        if int(self.update_every) != self.update_every or self.update_every < shortest:
            raise ValueError(f"update_every must be an integer >= {shortest} (nperseg = "
                             f"{self.nperseg}), got {self.update_every!r}")
        if not 0 < self.beta <= 1:
            raise ValueError(f"beta must be in (0, 1], got {self.beta}")
        if not self.max_rel_step > 0:
            raise ValueError(f"max_rel_step must be > 0, got {self.max_rel_step}")
        if self.objective not in ("frame", "science"):
            raise ValueError(f"objective must be 'frame' or 'science', got {self.objective!r}")

    @property
    def estimator(self):
        """The block's PSD estimator (:class:`~fastscc_ctrl.spectra.Estimator`)."""
        return Estimator(self.nperseg)

    def to_dict(self):
        """Parameters as a plain dict (``search`` as a dict of its fields).

        Returns
        -------
        dict
        """
        d = {k: getattr(self, k) for k in ("update_every", "nperseg", "beta", "max_rel_step",
                                           "objective")}
        d["search"] = dict(vars(self.search))
        return d

    @classmethod
    def from_dict(cls, d):
        """Inverse of :meth:`to_dict`.

        Parameters
        ----------
        d : dict

        Returns
        -------
        AdaptiveConfig
        """
        kw = {k: d[k] for k in ("update_every", "nperseg", "beta", "max_rel_step", "objective") if k in d}
        if "search" in d:
            kw["search"] = GainSearch(**d["search"])
        return cls(**kw)


@dataclass(frozen=True)
class AdaptiveState:
    """What the adapter knows between updates.

    Parameters
    ----------
    gains : ndarray (M,)
        The gains in use (those the next block of telemetry is recorded with).
    n_updates : int
        Updates done so far.
    last_optimum : ndarray (M,) or None
        The unfiltered optimum g_opt of the last update.
    rejected : ndarray of bool (M,) or None
        Modes whose step failed the margin check at the last update (they kept their gain).
    """

    gains: np.ndarray
    n_updates: int = 0
    last_optimum: np.ndarray = None
    rejected: np.ndarray = None

    def __post_init__(self):
        g = np.atleast_1d(np.asarray(self.gains, dtype=float))
        if g.ndim != 1 or not np.all(np.isfinite(g)) or np.any(g < 0):
            raise ValueError("gains must be a finite 1-d array of gains >= 0")
        object.__setattr__(self, "gains", g)


class GainAdapter:
    """Per-update re-optimisation of the integrator gains of many modal loops (module docstring).

    Parameters
    ----------
    plant : Plant
        Frame period and delay (the sampled loop: its discrete model; the gains are bounded
        in both models).
    config : AdaptiveConfig
        Update rule.

    Examples
    --------
    >>> import numpy as np
    >>> from fastscc_ctrl.loop import Plant
    >>> adapter = GainAdapter(Plant(0.004, 0.001), AdaptiveConfig(update_every=512, nperseg=128))
    >>> state = adapter.initial_state(np.full(3, 0.2))
    >>> state.gains
    array([0.2, 0.2, 0.2])
    """

    def __init__(self, plant, config=None):
        self.config = config or AdaptiveConfig()
        self.plant = as_plant(plant, "discrete")
        s = self.config.search
        self.gain_max = s.gain_max or min(
            margin_limited_gain(self.plant.with_model(m), 1.0, s.min_gain_margin, s.min_phase_margin)
            for m in ("hybrid", "discrete"))

    def initial_state(self, gains):
        """The state before the first update.

        Parameters
        ----------
        gains : array_like (M,)
            Starting gains (e.g. a poor uniform map, or last night's).

        Returns
        -------
        AdaptiveState
        """
        return AdaptiveState(np.asarray(gains, dtype=float))

    def optimum(self, measurements, gains, commands=None):
        """g_opt of every mode from one block of closed-loop telemetry (steps 1-2).

        Parameters
        ----------
        measurements : ndarray (N, M) or tuple (cos, sin)
            Closed-loop measurements recorded with ``gains``; a (cos, sin) tuple for Fourier
            pairs, whose summed PSD sets the pair's one gain.
        gains : ndarray (M,)
            The integrator gains of that loop.
        commands : ndarray (N, M) or tuple, optional
            The recorded DM commands (else rebuilt from the measurements).

        Returns
        -------
        ndarray (M,)
        """
        cfg = self.config
        # a Fourier pair's cosine and sine share one gain: their PSDs are summed
        spec = open_loop_spectrum(measurements, LoopModel(self.plant, Integrator(gains)), commands,
                                  cfg.estimator, pair_sum_dtype=np.float64).spectrum
        f, psd = spec.f, spec.flat().astype(float)
        g_lo = cfg.search.gain_min
        if cfg.objective == "frame":
            coeffs = rejection_coefficients(self.plant, f)
            return minimize_cost(f, psd, coeffs, g_lo, self.gain_max, cfg.search.n_grid,
                                 weights=spec.weights)[0]
        spectra = ScienceSpectra.from_measured(f, psd, self.plant, weights=spec.weights)
        return minimize_science_cost(spectra, 1.0, g_lo, self.gain_max, cfg.search.n_grid)[0]

    def step(self, gains, g_opt):
        """The damped, rate-limited, margin-checked step from ``gains`` towards ``g_opt``.

        Parameters
        ----------
        gains, g_opt : ndarray (M,)
            Current gains and the new estimates of the optimum.

        Returns
        -------
        new_gains : ndarray (M,)
            clip((1 - beta) g + beta g_opt, g / (1 + r), g (1 + r)), a zero gain allowed to
            grow to beta g_opt (no relative bound from zero); modes failing the check keep g.
        rejected : ndarray of bool (M,)
            Those modes.
        """
        cfg = self.config
        g = np.asarray(gains, dtype=float)
        target = (1 - cfg.beta) * g + cfg.beta * np.asarray(g_opt, dtype=float)
        lo, hi = g / (1 + cfg.max_rel_step), g * (1 + cfg.max_rel_step)
        new = np.where(g > 0, np.clip(target, lo, hi), target)
        ok = self._acceptable(new)
        return np.where(ok, new, g), ~ok

    def _acceptable(self, gains):
        """Stable in the discrete model and within the margins of both models (or gain 0)."""
        s = self.config.search
        ok = np.ones(gains.size, bool)
        for model in ("discrete", "hybrid"):
            loop = LoopModel(self.plant.with_model(model), Integrator(gains))
            cm = crossover_margins(loop)
            ok &= (gains == 0) | ((cm["gain_margin"] >= s.min_gain_margin * (1 - 1e-9))
                                  & (cm["phase_margin_deg"] >= s.min_phase_margin - 1e-6))
            if model == "discrete":
                ok &= np.asarray(is_stable(loop)) | (gains == 0)
        return ok

    def update(self, state, measurements, commands=None):
        """One update: the new state from the block of telemetry recorded with ``state.gains``.

        Parameters
        ----------
        state : AdaptiveState
            Before the update.
        measurements : ndarray (N, M) or tuple (cos, sin)
            The last ``update_every`` frames of closed-loop measurements (N >= nperseg).
        commands : ndarray (N, M) or tuple, optional
            The DM commands of those frames.

        Returns
        -------
        AdaptiveState
            With the new gains to load for the next block.
        """
        for y in (measurements if isinstance(measurements, tuple) else (measurements,)):
            if np.ndim(y) != 2 or np.shape(y)[1] != state.gains.size:
                raise ValueError(f"measurements must have shape (n_frames, {state.gains.size}), "
                                 f"got {np.shape(y)}")
        g_opt = self.optimum(measurements, state.gains, commands)
        new, rejected = self.step(state.gains, g_opt)
        return replace(state, gains=new, n_updates=state.n_updates + 1, last_optimum=g_opt,
                       rejected=rejected)


@dataclass(frozen=True)
class ControllerState:
    """Synthesised controllers between updates: Q = Q_0(g_0) + FIR(theta) per mode.

    Parameters
    ----------
    gains : ndarray (M,)
        Integrator gains g_0 of Q_0.
    taps : ndarray (M, n)
        FIR taps theta.
    n_updates : int
        Updates done so far.
    rejected : ndarray of bool (M,) or None
        Modes whose blended controller failed the margin check at the last update.
    """

    gains: np.ndarray
    taps: np.ndarray
    n_updates: int = 0
    rejected: np.ndarray = None

    def __post_init__(self):
        g = np.atleast_1d(np.asarray(self.gains, dtype=float))
        t = np.atleast_2d(np.asarray(self.taps, dtype=float))
        if g.ndim != 1 or t.shape[0] != g.size or not (np.all(np.isfinite(g)) and np.all(np.isfinite(t))):
            raise ValueError(f"gains (M,) and taps (M, n) must be finite, got {g.shape}, {t.shape}")
        object.__setattr__(self, "gains", g)
        object.__setattr__(self, "taps", t)

    def controller(self, plant):
        """The controllers C(z) of the state.

        Parameters
        ----------
        plant : Plant
            Frame period and delay.

        Returns
        -------
        FilterController
            :func:`~fastscc_ctrl.synthesis.youla_controller` of (g_0, theta).
        """
        return youla_controller(plant, self.gains, self.taps)


class ControllerAdapter:
    """Per-update re-synthesis of the controllers of many modal loops (module docstring).

    Parameters
    ----------
    plant : Plant
        Frame period and delay (the sampled, discrete-model loop).
    spec : SynthesisSpec
        What to synthesise (order, modulus margin, objective).
    nperseg : int or None
        Each block's PSD estimate: Welch segments of this length, or None (default) for the
        whole-block multitaper estimate (:class:`~fastscc_ctrl.spectra.Estimator`).
    beta : float
        Damping in (0, 1].
    """

    def __init__(self, plant, spec=None, nperseg=None, beta=0.5):
        self.plant = as_plant(plant, "discrete")
        if not 0 < beta <= 1:
            raise ValueError(f"beta must be in (0, 1], got {beta}")
        self.spec = spec or SynthesisSpec()
        self.estimator, self.beta = Estimator(nperseg), float(beta)

    def initial_state(self, gains):
        """Integrators (no FIR part) as the starting controllers.

        Parameters
        ----------
        gains : array_like (M,)
            Starting integrator gains.

        Returns
        -------
        ControllerState
        """
        g = np.asarray(gains, dtype=float).ravel()
        return ControllerState(g, np.zeros((g.size, self.spec.order)))

    def update(self, state, measurements, commands=None):
        """One update from the block of closed-loop telemetry recorded with ``state``'s controllers.

        Parameters
        ----------
        state : ControllerState
            Before the update.
        measurements : ndarray (N, M) or tuple (cos, sin)
            The block of closed-loop measurements.
        commands : ndarray or tuple, optional
            Its recorded DM commands.

        Returns
        -------
        ControllerState
        """
        ctrl = state.controller(self.plant)
        spectra = spectra_from_telemetry(measurements, LoopModel(self.plant, ctrl), commands,
                                         self.estimator)
        res = synthesize(spectra, self.spec)
        b = self.beta
        g_new = (1 - b) * state.gains + b * res.integrator_gain
        taps_new = (1 - b) * state.taps + b * res.taps
        mar = margins(LoopModel(self.plant, youla_controller(self.plant, g_new, taps_new)))
        ok = np.asarray(mar.stable) & (np.asarray(mar.modulus_margin)
                                       >= self.spec.min_modulus_margin * (1 - 1e-9))
        return ControllerState(np.where(ok, g_new, state.gains),
                               np.where(ok[:, None], taps_new, state.taps),
                               state.n_updates + 1, ~ok)
