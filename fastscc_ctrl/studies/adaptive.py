"""Adaptive re-optimisation in the SCC closed loop: convergence from a poor map, and tracking.

The scenario (:class:`AdaptiveScenario`): after the open loop of ``config.open_loop_frames``
frames (the telemetry of the map a user would load, :func:`open_loop_map`), the closed loops
run in blocks of ``block_frames`` frames, in lockstep over the same atmosphere:

- ``adaptive``: integrators starting from ``initial_gain`` on every controlled pair; after
  every block :meth:`fastscc_ctrl.adaptive.GainAdapter.update` turns that block's measured
  coefficients and the controllers' recorded outputs into pseudo open-loop data and moves
  the gains a damped, rate-limited, margin-checked step towards its optimum; the new gains
  are loaded between two frames without resetting the DM
  (:meth:`~fastscc_ctrl.controllers.FilterState.retune`);
- ``adaptive_controllers`` (with ``controllers``): the same with
  :class:`~fastscc_ctrl.adaptive.ControllerAdapter` (Youla + FIR of ``order`` taps,
  re-synthesised from every block);
- ``open_loop_map``: the map optimised by the same rule on the open-loop telemetry, fixed;
- ``g<gain>`` for each of ``fixed_gains``; and the open loop beside them, whose record of each
  regime gives the regime's open-loop-optimised target map (same rule, same objective).

Conditions change at block boundaries: from ``wind_change_block`` the wind is
``wind_factor`` times faster (frozen flow: the screen's clock runs that much faster,
t' = t_c + f (t - t_c), so the speckles move continuously), from ``star_change_block`` the
star is ``delta_mag`` magnitudes fainter (photo-electrons x 10^(-0.4 delta_mag)).

Per block and loop: the 5-sigma full-dark-hole contrast of the block's exposure (its mean
noisy image, this paper's section 3.2.2 metric over ``block_frames`` T), and the measured
residual, the variance of the measured coefficients per controlled pair (the frame-averaged
residual and noise that paper eq. 2 minimises; ``fastscc_ctrl.studies.closed_loop``).
"""

import time
from dataclasses import dataclass

import numpy as np

from ..controllers import FilterController, Integrator
from ..scc.engine import ClosedLoopEngine, progress_bar
from .closed_loop import SimulationConfig, _check_number, _controlled, _pair_integrators

__all__ = ["AdaptiveScenario", "simulate_adaptive", "open_loop_map"]


@dataclass(frozen=True)
class AdaptiveScenario:
    """An adaptive SCC closed-loop run (module docstring).

    Parameters
    ----------
    block_frames : int
        Frames per update, in [64, 100000], >= 2 ``nperseg``. Default 512 (2.05 s at 4 ms).
    n_blocks : int
        Blocks of closed loop, in [1, 1000]. Default 12.
    nperseg : int or None
        Each update's PSD estimate: None (default) for the whole-block sine multitaper (the
        package's estimator), or Welch segments of this length, even, in [16, block_frames / 2].
    initial_gain : float
        Starting gain of every controlled pair, in (0, 2]. Default 0.2.
    beta : float
        Damping of the update, in (0, 1]. Default 0.5.
    max_rel_step : float
        Largest relative gain change per update, in (0, 10]. Default 1 (x2).
    objective : str
        ``"frame"`` (paper eq. 2, default) or ``"science"``.
    wind_change_block : int
        First block with the faster wind, in [0, n_blocks]; n_blocks (or 0 with
        ``wind_factor`` 1) for none. Default 4.
    wind_factor : float
        Wind speed multiplier from then on, in (0, 8]. Default 2.
    star_change_block : int
        First block with the fainter star, in [0, n_blocks]. Default 8.
    delta_mag : float
        Magnitudes fainter from then on, in [-5, 10]. Default 1.5.
    fixed_gains : tuple of float
        Constant-gain loops run beside, each in (0, 4], at most 4. Default (1.1,).
    controllers : bool
        Also run the controller adapter. Default False.
    order : int
        FIR taps of its synthesis, in [1, 64]. Default 8.
    """

    block_frames: int = 512
    n_blocks: int = 12
    nperseg: int = None
    initial_gain: float = 0.2
    beta: float = 0.5
    max_rel_step: float = 1.0
    objective: str = "frame"
    wind_change_block: int = 4
    wind_factor: float = 2.0
    star_change_block: int = 8
    delta_mag: float = 1.5
    fixed_gains: tuple = (1.1,)
    controllers: bool = False
    order: int = 8

    def __post_init__(self):
        _check_number("block_frames", self.block_frames, 64, 100000, integer=True)
        _check_number("n_blocks", self.n_blocks, 1, 1000, integer=True)
        if self.nperseg is not None:
            _check_number("nperseg", self.nperseg, 16, self.block_frames // 2, integer=True)
            if self.nperseg % 2:
                raise ValueError(f"nperseg must be None or an even integer in [16, {self.block_frames // 2}], "
                                 f"got {self.nperseg}")
        _check_number("initial_gain", self.initial_gain, 0.0, 2.0, low_open=True)
        _check_number("beta", self.beta, 0.0, 1.0, low_open=True)
        _check_number("max_rel_step", self.max_rel_step, 0.0, 10.0, low_open=True)
        if self.objective not in ("frame", "science"):
            raise ValueError(f"objective must be 'frame' or 'science', got {self.objective!r}")
        _check_number("wind_change_block", self.wind_change_block, 0, self.n_blocks, integer=True)
        _check_number("wind_factor", self.wind_factor, 0.0, 8.0, low_open=True)
        _check_number("star_change_block", self.star_change_block, 0, self.n_blocks, integer=True)
        _check_number("delta_mag", self.delta_mag, -5.0, 10.0)
        if (isinstance(self.fixed_gains, (str, bytes)) or not hasattr(self.fixed_gains, "__len__")
                or len(self.fixed_gains) > 4):
            raise ValueError(f"fixed_gains must be a list of at most 4 distinct gains in (0, 4], "
                             f"got {self.fixed_gains!r}")
        for g in self.fixed_gains:
            _check_number("fixed_gains", g, 0.0, 4.0, low_open=True)
        object.__setattr__(self, "fixed_gains", tuple(float(g) for g in self.fixed_gains))
        if len({f"{g:g}" for g in self.fixed_gains}) != len(self.fixed_gains):
            raise ValueError(f"fixed_gains must be distinct, got {list(self.fixed_gains)}")
        if not isinstance(self.controllers, bool):
            raise ValueError(f"controllers must be true or false, got {self.controllers!r}")
        _check_number("order", self.order, 1, 64, integer=True)
        for name in ("block_frames", "n_blocks", "nperseg", "wind_change_block", "star_change_block", "order"):
            if getattr(self, name) is not None:
                object.__setattr__(self, name, int(getattr(self, name)))

    def regime(self, block):
        """Index of the regime of a block: 0 before any change, +1 after each change passed.

        Parameters
        ----------
        block : int

        Returns
        -------
        int
        """
        return sum(int(block >= b) for b in self.change_blocks)

    @property
    def change_blocks(self):
        """Blocks at which conditions change (sorted, within the run; a change at block 0 is
        the initial condition, not a change)."""
        out = set()
        if self.wind_factor != 1 and 0 < self.wind_change_block < self.n_blocks:
            out.add(self.wind_change_block)
        if self.delta_mag != 0 and 0 < self.star_change_block < self.n_blocks:
            out.add(self.star_change_block)
        return tuple(sorted(out))

    def describe(self, block):
        """Conditions of a block in words (e.g. ``"wind x2, star +1.5 mag"``).

        Parameters
        ----------
        block : int

        Returns
        -------
        str
        """
        parts = []
        if self.wind_factor != 1 and block >= self.wind_change_block:
            parts.append(f"wind x{self.wind_factor:g}")
        if self.delta_mag != 0 and block >= self.star_change_block:
            parts.append(f"star {self.delta_mag:+g} mag")
        return ", ".join(parts) or "initial"

    def to_dict(self):
        """Parameters as a plain dict.

        Returns
        -------
        dict
        """
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        d["fixed_gains"] = list(self.fixed_gains)
        return d


def _adapter(config, sc):
    from ..adaptive import AdaptiveConfig, GainAdapter

    return GainAdapter(config.plant,
                       AdaptiveConfig(sc.block_frames, sc.nperseg, sc.beta, sc.max_rel_step, sc.objective))


def open_loop_map(adapter, cos, sin):
    """The gains the adapter's rule gives an open-loop record (commands zero: POL = y).

    Parameters
    ----------
    adapter : fastscc_ctrl.adaptive.GainAdapter
    cos, sin : ndarray (n_frames, M)
        Open-loop coefficients of the controlled pairs.

    Returns
    -------
    ndarray (M,)
    """
    zero = np.zeros(cos.shape[1])
    return adapter.optimum((cos, sin), zero, (np.zeros_like(cos), np.zeros_like(sin)))



def simulate_adaptive(config, scenario=AdaptiveScenario(), seed=1, progress=False):
    """Run the scenario of the module docstring.

    Parameters
    ----------
    config : SimulationConfig
        Instrument, star, atmosphere, frame timing and the open loop's length; its closed-loop
        keys (gains, maps) are not used.
    scenario : AdaptiveScenario
    seed : int
        Random seed, >= 0.
    progress : bool
        A progress bar on stderr.

    Returns
    -------
    dict
        ``scenario``, ``blocks`` (per block: ``block``, ``regime``, ``conditions`` and per loop
        ``contrast_dh`` and ``measured_residual``), ``gains`` (per block, after its update: the
        adaptive gains' median, the median of abs(g / g_target - 1) over the pairs whose
        target is > 0.01, against the target of the next block's regime, and the median
        relative step abs(g_new / g_old - 1) of the update), ``targets`` (per
        regime: the median target gain), ``open_loop_map`` (its median gain), ``adaptive_gains``
        (the pair-layout gain maps after each update, a list), ``target_gains`` (the targets
        in the pair layout), ``rejected`` and ``controller_rejected`` (per update, the pairs
        that kept their gains or controllers after the margin check), ``controller_spec`` (the
        controller adapter's synthesis, or None), ``settle_frames`` (left
        out at the start of each block's residual), ``loaded_gains`` (the gains the adaptive
        loop's cosine and sine filters hold at the end), ``photons_per_frame``, ``psf_peak``,
        ``wind_change_time_s`` (simulation time of the wind change; 0 without), ``loop_s``
        and ``wall_s`` (seconds), ``seed``, ``config``.

    Raises
    ------
    ValueError
        One line, for a bad argument, or a run longer than the largest frozen-flow screen
        (64 pupil diameters) covers.
    """
    from threadpoolctl import threadpool_limits

    if not isinstance(config, SimulationConfig):
        raise ValueError(f"config must be a SimulationConfig, got {type(config).__name__}")
    if not isinstance(scenario, AdaptiveScenario):
        raise ValueError(f"scenario must be an AdaptiveScenario, got {type(scenario).__name__}")
    if isinstance(seed, bool) or not isinstance(seed, (int, np.integer)) or seed < 0:
        raise ValueError(f"seed must be an integer >= 0, got {seed!r}")
    with threadpool_limits(limits=1, user_api="blas"):
        return _simulate_adaptive(config, scenario, int(seed), progress)


def _warp(config, sc):
    """Screen time of a simulation time: frozen flow sped up by wind_factor after the change."""
    if sc.wind_factor == 1 or sc.wind_change_block >= sc.n_blocks:
        return None, 0.0
    t_c = (config.open_loop_frames + sc.wind_change_block * sc.block_frames) * config.ts
    f = sc.wind_factor
    return (lambda t: t if t < t_c else t_c + f * (t - t_c)), t_c


def _simulate_adaptive(config, sc, seed, progress):

    t_start = time.perf_counter()
    ts = config.ts
    n_ol, n_blk = config.open_loop_frames, sc.block_frames
    warp, t_c = _warp(config, sc)
    t_end = (n_ol + sc.n_blocks * n_blk + 1) * ts
    duration = t_end if warp is None else warp(t_end)
    eng = ClosedLoopEngine(config, seed, duration)
    eng.atm_time = warp
    modes, system = eng.modes, eng.system
    rt = eng.recon.real_time()
    shape = modes.pair_shape
    act = modes.split_pairs(modes.active)[0]  # controlled pairs, pair layout
    adapter = _adapter(config, sc)

    ol = eng.new_run("open_loop", None, rt, n_ol)
    with progress_bar(progress, n_ol, "open loop (telemetry)") as bar:
        for k, _, _, ys in eng.open_loop_blocks([ol], 0, n_ol):
            ol.coeffs[k:k + len(ys)] = [y for (y,) in ys]
            if bar is not None:
                bar.update(len(ys))
    cos, sin = _controlled(modes, act, ol.coeffs)
    g_ol = np.zeros(shape)
    g_ol[act] = open_loop_map(adapter, cos, sin)

    g0 = np.where(act, sc.initial_gain, 0.0)
    ctrl = {"open_loop": None, "adaptive": _pair_integrators(g0), "open_loop_map": _pair_integrators(g_ol)}
    ctrl.update({f"g{g:g}": _pair_integrators(np.full(shape, g)) for g in sc.fixed_gains})
    names = ["open_loop", "adaptive"] + (["adaptive_controllers"] if sc.controllers else []) \
        + ["open_loop_map"] + [f"g{g:g}" for g in sc.fixed_gains]
    c_adapter = c_state = None
    if sc.controllers:
        from ..adaptive import ControllerAdapter
        from ..synthesis import SynthesisSpec

        c_adapter = ControllerAdapter(config.plant, SynthesisSpec(sc.order, objective=sc.objective),
                                      sc.nperseg, sc.beta)
        c_state = c_adapter.initial_state(g0[act])
        ctrl["adaptive_controllers"] = _pair_controller(c_state.controller(config.plant), act)
    runs = [eng.new_run(n, ctrl[n], rt, n_blk) for n in names]
    for r in runs:
        r.commands = np.zeros((n_blk, rt.n_modes), np.float32)
    state = adapter.initial_state(g0[act])
    settle = min(16, n_blk // 8)  # frames of each block left out of its measured residual
    dh_peak = system.psf_peak
    blocks, gains_log, rejected, gain_maps, ol_blocks, steps, c_rejected = [], [], [], [], [], [], []
    t0 = time.perf_counter()
    with progress_bar(progress, sc.n_blocks * n_blk, f"adaptive closed loops ({len(runs)} runs)") as bar:
        for b in range(sc.n_blocks):
            eng.photon_scale = 10 ** (-0.4 * sc.delta_mag) if b >= sc.star_change_block else 1.0
            sums = [np.zeros((eng.n_det, eng.n_det)) for _ in runs]
            for i in range(n_blk):
                _, noisy, ys = eng.frame(runs, n_ol + b * n_blk + i)
                for j, r in enumerate(runs):
                    sums[j] += noisy[j]
                    r.coeffs[i] = ys[j]
                    if r.last_u is not None:
                        r.commands[i] = r.last_u
                if bar is not None:
                    bar.update(1)
            row = {"block": b, "regime": sc.regime(b), "conditions": sc.describe(b), "contrast_dh": {},
                   "measured_residual": {}}
            for j, r in enumerate(runs):
                row["contrast_dh"][r.name] = float(system.contrast(sums[j] / n_blk))
                yc, ysn = _controlled(modes, act, r.coeffs, settle)
                row["measured_residual"][r.name] = float((np.var(yc, axis=0) + np.var(ysn, axis=0)).mean())
            blocks.append(row)
            ol_blocks.append(_controlled(modes, act, runs[0].coeffs))
            # the updates: this block's measurements and recorded commands -> the next block's loops
            a_run = runs[names.index("adaptive")]
            g_old = state.gains
            state = adapter.update(state, _controlled(modes, act, a_run.coeffs),
                                   _controlled(modes, act, a_run.commands))
            steps.append(float(np.median(np.abs(state.gains / g_old - 1))))
            g_new = np.zeros(shape)
            g_new[act] = state.gains
            for st in (a_run.cos_state, a_run.sin_state):
                st.retune(*Integrator(g_new).coefficients())
            gain_maps.append(g_new)
            rejected.append(int(state.rejected.sum()))
            if c_adapter is not None:
                c_run = runs[names.index("adaptive_controllers")]
                c_state = c_adapter.update(c_state, _controlled(modes, act, c_run.coeffs),
                                           _controlled(modes, act, c_run.commands))
                c_rejected.append(int(c_state.rejected.sum()))
                new = _pair_controller(c_state.controller(config.plant), act)
                for st in (c_run.cos_state, c_run.sin_state):
                    st.retune(new.b, new.a)
    loop_s = time.perf_counter() - t0
    # targets: the open-loop-optimised map of each regime, from the open loop beside the others
    n_reg = sc.regime(sc.n_blocks - 1) + 1
    targets = []
    for reg in range(n_reg):
        sel = [ol_blocks[b] for b in range(sc.n_blocks) if sc.regime(b) == reg]
        targets.append(open_loop_map(adapter, np.concatenate([s[0] for s in sel]),
                                     np.concatenate([s[1] for s in sel])))
    for b, g_map in enumerate(gain_maps):
        tgt = targets[sc.regime(min(b + 1, sc.n_blocks - 1))]
        g = g_map[act]
        on = tgt > 0.01
        gains_log.append({"block": b, "median_gain": float(np.median(g)),
                          "median_deviation": float(np.median(np.abs(g[on] / tgt[on] - 1))),
                          "median_step": steps[b]})
    return {"scenario": sc.to_dict(), "blocks": blocks, "gains": gains_log,
            "targets": [{"regime": reg, "median_gain": float(np.median(t)), "n_pairs": int(t.size)}
                        for reg, t in enumerate(targets)],
            "open_loop_map": {"median_gain": float(np.median(g_ol[act]))},
            "adaptive_gains": gain_maps, "target_gains": [_scatter(t, act) for t in targets],
            "rejected": rejected, "controller_rejected": c_rejected, "settle_frames": settle,
            "controller_spec": None if c_adapter is None else c_adapter.spec.to_dict(),
            "loaded_gains": [st.coefficients()[0][..., 0].copy() for st in (a_run.cos_state, a_run.sin_state)],
            "photons_per_frame": float(system.n_photons), "psf_peak": float(dh_peak),
            "wind_change_time_s": t_c, "loop_s": loop_s, "wall_s": time.perf_counter() - t_start,
            "seed": seed, "config": config.to_dict()}


def _scatter(values, act):
    out = np.zeros(act.shape)
    out[act] = values
    return out


def _pair_controller(ctrl, act):
    """A controller of the controlled pairs (M,) scattered into the pair layout (C = 0 elsewhere)."""
    b, a = ctrl.coefficients()
    bb = np.zeros(act.shape + b.shape[-1:])
    aa = np.zeros(act.shape + a.shape[-1:])
    aa[..., 0] = 1.0
    bb[act], aa[act] = b, a
    return FilterController(bb, aa)
