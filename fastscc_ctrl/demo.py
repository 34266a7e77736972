"""The demo: the whole FAST gain-optimisation job on built-in defaults from the paper.

Gerard et al. 2018 section 3.2: a 250 Hz loop with a 1 ms delay controlling the Fourier modes
of the half dark hole of a 32 x 32 DM, each a cosine/sine pair, whose speckles are measured
with an SNR that falls with separation. The job:

1. margins of the constant gains 0.2 and 1.1 (both loop models);
2. 2,000 frames of open-loop telemetry from the modal simulator (:mod:`fastscc_ctrl.modal`);
3. the optimised gain map (paper eq. 2, :func:`~fastscc_ctrl.optimize.optimize_gains`),
   written as FITS; modes inside the effective inner working angle (5 lambda/D) get gain 0;
4. closed loops with g = 0.2, g = 1.1 and the optimised map on one new turbulence
   realisation (the same for the three), and their residual variance per mode and over the
   dark hole, both frame-averaged (what the SCC measures) and within frames (what a science
   image integrates);
5. the empirical rejection (paper eq. 3) of the g = 1.1 loop and the delay fitted to it.

The mode set (:func:`~fastscc_ctrl.modal.make_mode_set`): separation s = |k| lambda/D,
turbulence rms ~ 1/s (a -2 power-law phase screen), normalised so that the whole dark hole
holds the paper's 100 nm rms of residual AO atmosphere, frozen flow at ``wind_speed`` on a
``diameter`` telescope (knee v s / D), and SNR = ``snr_at_1`` s^-``snr_index`` per frame.
"""

from dataclasses import asdict, dataclass

import numpy as np

from .controllers import Integrator
from .loop import LoopModel, Plant
from .margins import is_stable, margins
from .modal import ModalLoop, make_mode_set
from .optimize import OBJECTIVES, optimize_gains
from .rejection import empirical_rejection, fit_rejection

__all__ = ["DemoConfig", "DemoResult", "run_demo", "half_dark_hole"]


@dataclass(frozen=True)
class DemoConfig:
    """Parameters of the demo (defaults: the paper's case).

    Parameters
    ----------
    ts, delay : float
        Frame period and loop delay (s).
    n_actuators : int
        DM actuators across (the half dark hole has n/2 x n Fourier modes).
    iwa_lod : float
        Effective inner working angle (lambda/D): modes within it are not controlled.
    n_open : int
        Open-loop frames for the gain optimisation.
    n_closed : int
        Closed-loop frames of each verification run.
    constant_gains : tuple of float
        The constant gains compared with the optimised map.
    wfe_nm : float
        Total rms of the turbulence over the dark hole (nm).
    wind_speed, diameter : float
        Frozen-flow wind (m/s) and telescope diameter (m).
    snr_at_1, snr_index : float
        Per-frame SNR at 1 lambda/D and its power-law fall with separation.
    model : str
        Loop model of the gain optimisation (default ``"discrete"``, as
        :func:`~fastscc_ctrl.optimize.optimize_gains`).
    n_sub : int
        Turbulence samples per frame in the simulator.
    objective : str
        What the gain map minimises: ``"frame"`` (default, paper eq. 2, the frame-averaged
        residual) or ``"science"`` (the within-frame residual).
    """

    ts: float = 0.004
    delay: float = 0.001
    n_actuators: int = 32
    iwa_lod: float = 5.0
    n_open: int = 2000
    n_closed: int = 2000
    constant_gains: tuple = (0.2, 1.1)
    wfe_nm: float = 100.0
    wind_speed: float = 10.0
    diameter: float = 8.0
    snr_at_1: float = 200.0
    snr_index: float = 2.0
    model: str = "discrete"
    n_sub: int = 4
    objective: str = "frame"

    def __post_init__(self):
        Plant(self.ts, self.delay, self.model)  # validates ts, delay and model
        for name in ("n_actuators", "n_open", "n_closed", "n_sub"):
            v = getattr(self, name)
            if int(v) != v or v < (2 if name == "n_actuators" else 1):
                raise ValueError(f"{name} must be a positive integer, got {v!r}")
        for name in ("iwa_lod", "wfe_nm", "wind_speed", "diameter", "snr_at_1"):
            if not getattr(self, name) > 0:
                raise ValueError(f"{name} must be > 0, got {getattr(self, name)!r}")
        if self.objective not in OBJECTIVES:
            raise ValueError(f"objective must be one of {OBJECTIVES}, got {self.objective!r}")
        if self.n_open < 256:
            raise ValueError(f"n_open must be >= 256 frames (one Welch segment), got {self.n_open}")

    @property
    def plant(self):
        """The loop's :class:`~fastscc_ctrl.loop.Plant` (ts, delay, model)."""
        return Plant(self.ts, self.delay, self.model)

    def to_dict(self):
        """Parameters as a plain dict.

        Returns
        -------
        dict
            Field name -> value (JSON-compatible).
        """
        return asdict(self)


def half_dark_hole(n_actuators):
    """Fourier-mode layout of the half dark hole (paper sec. 3.1).

    Parameters
    ----------
    n_actuators : int
        DM actuators across (even); the DM controls spatial frequencies up to n/2 lambda/D.

    Returns
    -------
    kx, ky : ndarray (n, n/2)
        Spatial frequencies (lambda/D) of the spots: kx = 0.5 .. n/2 - 0.5,
        ky = -(n/2 - 0.5) .. n/2 - 0.5, in the mode layout [y, x].
    """
    half = n_actuators // 2
    kx = np.arange(half) + 0.5
    ky = np.arange(-half, half) + 0.5
    return np.meshgrid(kx, ky)


@dataclass(frozen=True)
class DemoResult:
    """Everything the demo computed (see :func:`run_demo`).

    Parameters
    ----------
    config : DemoConfig
        The parameters of the run.
    separation : ndarray (n, n/2)
        Separation |k| (lambda/D) of each mode, in the mode layout.
    controlled : ndarray of bool (n, n/2)
        Modes outside the effective inner working angle.
    snr : ndarray (n, n/2)
        Per-frame SNR of each mode.
    margin_records : list of dict
        Margins of the constant gains in both models (:meth:`Margins.to_records`).
    gain_map : GainMap
        The optimised map.
    residual, residual_ms : dict of str -> ndarray (n, n/2)
        Residual variance per mode (nm^2, cosine + sine) for ``"g0.2"``, ``"g1.1"`` and
        ``"optimised"``: frame-averaged (what the SCC measures) and within-frame (what the
        science camera integrates).
    open_loop_variance : ndarray (n, n/2)
        Open-loop variance per mode (nm^2).
    rejection : dict
        Empirical rejection of the g = 1.1 loop: ``gain``, ``f`` (Hz), ``ratio``, ``median``
        and ``fit`` (:class:`~fastscc_ctrl.rejection.RejectionFit`, or None where the fit
        failed; ``error`` then says why). For an unstable g = 1.1 loop (long delays) ``f``,
        ``ratio`` and ``median`` are None too: a diverging loop has no rejection.
    seed : int
        Seed of the run.
    """

    config: DemoConfig
    separation: np.ndarray
    controlled: np.ndarray
    snr: np.ndarray
    margin_records: list
    gain_map: object
    residual: dict
    residual_ms: dict
    open_loop_variance: np.ndarray
    rejection: dict
    seed: int

    def dark_hole_mean(self, per_mode):
        """Mean over the controlled modes of a per-mode array (mode layout).

        Parameters
        ----------
        per_mode : array_like (n, n/2)
            One value per mode.

        Returns
        -------
        float
            The mean over :attr:`controlled`.
        """
        return float(np.mean(np.asarray(per_mode)[self.controlled]))


def run_demo(config=None, seed=1, progress=None):
    """Run the demo (module docstring).

    Parameters
    ----------
    config : DemoConfig, optional
        Parameters; default the paper's case.
    seed : int
        Seed of the numpy Generator behind every random draw.
    progress : callable, optional
        Called with a short label after each step (for a progress bar).

    Returns
    -------
    DemoResult
        Every array the report shows.
    """
    cfg = config or DemoConfig()
    step = progress or (lambda label: None)
    rng = np.random.default_rng(seed)
    kx, ky = half_dark_hole(cfg.n_actuators)
    s = np.hypot(kx, ky)
    controlled = s > cfg.iwa_lod
    shape = s.shape
    modes = make_mode_set(s, wind_speed=cfg.wind_speed, diameter=cfg.diameter,
                          snr_at_1=cfg.snr_at_1, snr_index=cfg.snr_index)
    # cos and sin of every pair: 2 coefficients per mode, total variance wfe_nm^2
    scale = cfg.wfe_nm / np.sqrt(2 * np.sum(modes.turbulence.rms ** 2))
    modes = make_mode_set(s, rms_at_1=scale, wind_speed=cfg.wind_speed, diameter=cfg.diameter,
                          snr_at_1=cfg.snr_at_1, snr_index=cfg.snr_index)
    turb2 = _pairs(modes.turbulence)
    sigma2 = np.concatenate([modes.noise_sigma, modes.noise_sigma])
    n = s.size

    loops = [LoopModel(cfg.plant.with_model(m), Integrator(np.asarray(cfg.constant_gains)))
             for m in ("hybrid", "discrete")]
    records = [r for lp in loops for r in margins(lp).to_records(lp)]
    step("margins")

    ol = ModalLoop(cfg.plant, n_sub=cfg.n_sub).simulate(
        turb2, sigma2, cfg.n_open, open_loop=True, rng=rng)
    cos, sin = (ol.measurements[:, :n].reshape((-1,) + shape),
                ol.measurements[:, n:].reshape((-1,) + shape))
    step("open-loop telemetry")

    gm = optimize_gains((cos, sin), cfg.plant, mask=~controlled,
                        objective=cfg.objective)
    step("gain map")

    cases = {f"g{g:g}": np.full(n, float(g)) for g in cfg.constant_gains}
    cases["optimised"] = np.ravel(gm.gains)
    residual, residual_ms, runs = {}, {}, {}
    cl_seed = rng.integers(2 ** 32)
    for name, g in cases.items():
        g = np.where(controlled.ravel(), g, 0.0)
        run = ModalLoop(cfg.plant, np.concatenate([g, g]), n_sub=cfg.n_sub).simulate(
            turb2, sigma2, cfg.n_closed, rng=np.random.default_rng(cl_seed))
        residual[name] = _pair_variance(run.residual, n, shape)
        residual_ms[name] = (run.residual_ms[:, :n].mean(axis=0, dtype=np.float64)
                             + run.residual_ms[:, n:].mean(axis=0, dtype=np.float64)).reshape(shape)
        runs[name] = run
        step(f"closed loop {name}")
    open_var = _pair_variance(runs["optimised"].turbulence, n, shape)

    g_rej = max(cfg.constant_gains)
    cl = runs[f"g{g_rej:g}"].measurements
    sel = np.concatenate([controlled.ravel(), controlled.ravel()])
    rejection = {"gain": g_rej, "f": None, "ratio": None, "median": None, "fit": None,
                 "error": None}
    if not bool(is_stable(LoopModel(cfg.plant.with_model("discrete"), Integrator(g_rej)))):
        # a diverging loop has no rejection to measure (its PSD is not even finite)
        rejection["error"] = (f"the g = {g_rej:g} loop is unstable at delay {cfg.delay:g} s: "
                              "no rejection to measure")
    else:
        f, ratio, median = empirical_rejection(ol.measurements[:, sel], cl[:, sel], cfg.ts)
        rejection.update(f=f, ratio=ratio, median=median)
        try:
            rejection["fit"] = fit_rejection(f, ratio, cfg.ts, g_rej)
        except ValueError as exc:  # a fit refused by its own residual or bounds
            rejection["error"] = str(exc)
    step("empirical rejection")
    return DemoResult(cfg, s, controlled, modes.snr.reshape(shape), records, gm, residual,
                      residual_ms, open_var, rejection, seed)


def _pairs(turbulence):
    """The same turbulence statistics for the cosine and the sine of every mode."""
    cls = type(turbulence)
    return cls(*(np.concatenate([np.broadcast_to(getattr(turbulence, p), turbulence.shape)] * 2)
                 for p in turbulence._PARAMS))


def _pair_variance(x, n, shape):
    """Variance over time of cos plus that of sin, per mode, in the mode layout."""
    return (x[:, :n].var(axis=0, dtype=np.float64)
            + x[:, n:].var(axis=0, dtype=np.float64)).reshape(shape)
