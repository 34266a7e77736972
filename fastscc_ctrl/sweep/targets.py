"""What a sweep can run: a small registry of targets.

A target is a simulation with a configuration dataclass and a run function. The sweep engine
(:mod:`fastscc_ctrl.sweep.engine`) knows targets only through :class:`Target`:

- ``load(spec)`` turns the command line's target specification (nothing for ``demo``, a
  CONFIG.toml path for ``simulate``) into the base configuration;
- ``to_dict(config)`` / ``from_dict(data)`` convert a configuration to and from a plain dict;
  ``from_dict`` validates (a ``ValueError`` naming the key and its accepted range), which is
  how every grid point is checked before any task starts;
- ``run(config, seed)`` runs one point and returns its figures as a JSON-like dict (nested
  dicts of numbers and strings; the table flattens them to ``outer.inner`` columns);
- ``plots`` names the figure groups the report draws against each swept parameter.

Targets:

``demo``
    The modal demo (:func:`fastscc_ctrl.demo.run_demo`): keys are the fields of
    :class:`~fastscc_ctrl.demo.DemoConfig` (``delay``, ``wind_speed``, ``snr_at_1``, ...).
``simulate``
    The SCC closed loop (:func:`fastscc_ctrl.studies.closed_loop.run_simulation`) on a CONFIG.toml:
    keys are those of :class:`~fastscc_ctrl.studies.closed_loop.SimulationConfig` (the SCC and
    loop keys, without their ``[scc]``/``[loop]`` table). Listed only where
    :mod:`fastscc_ctrl.studies.closed_loop` exists.
"""

import importlib
import importlib.util
from dataclasses import dataclass
from typing import Callable

__all__ = ["Target", "PlotGroup", "TARGETS", "get_target", "available_targets"]


@dataclass(frozen=True)
class PlotGroup:
    """A family of figures the report draws together against a swept parameter.

    Parameters
    ----------
    prefix : str
        Column prefix: the group's members are the table columns ``prefix.NAME`` (one line
        each, e.g. one per controller).
    label : str
        Y-axis label, with units.
    reference : str, optional
        A single column drawn as a dotted black reference line (e.g. the open loop); not a
        member even when it carries the prefix.
    reference_label : str
        Legend text of the reference.
    """

    prefix: str
    label: str
    reference: str | None = None
    reference_label: str = "reference"

    def __post_init__(self):
        if not self.prefix or not self.label:
            raise ValueError("PlotGroup needs a prefix and a label")


@dataclass(frozen=True)
class Target:
    """A simulation the sweep can run (module docstring).

    Parameters
    ----------
    name : str
        Name on the command line.
    load : callable
        ``load(spec) -> config``; ``spec`` is ``None`` or the target's file argument.
    to_dict, from_dict : callable
        Configuration to a plain dict and back (``from_dict`` validates).
    run : callable
        ``run(config, seed) -> dict`` of the run's figures.
    default_seed : int
        Seed of a sweep given neither ``--seeds`` nor a ``seed`` grid.
    plots : tuple of PlotGroup
        Figure groups of the report.
    """

    name: str
    load: Callable
    to_dict: Callable
    from_dict: Callable
    run: Callable
    default_seed: int = 1
    plots: tuple = ()

    def __post_init__(self):
        if not self.name.isidentifier():
            raise ValueError(f"target name must be an identifier, got {self.name!r}")
        if isinstance(self.default_seed, bool) or not isinstance(self.default_seed, int) \
                or self.default_seed < 0:
            raise ValueError(f"default_seed must be an integer >= 0, got {self.default_seed!r}")


# --- demo -------------------------------------------------------------------------------

def _demo_load(spec):
    """The demo's default configuration (it takes no file)."""
    from ..demo import DemoConfig

    if spec is not None:
        raise ValueError(f"target demo takes no configuration file, got {spec!r}")
    return DemoConfig()


def _demo_to_dict(config):
    """DemoConfig -> dict."""
    return config.to_dict()


def _demo_from_dict(data):
    """dict -> validated DemoConfig (lists become tuples, as the dataclass holds them)."""
    from ..demo import DemoConfig

    return DemoConfig(**{k: tuple(v) if isinstance(v, list) else v for k, v in data.items()})


def _demo_run(config, seed):
    """Run the demo at one point; its figures (the ``fastscc-ctrl demo --json`` numbers).

    Parameters
    ----------
    config : DemoConfig
    seed : int

    Returns
    -------
    dict
        Mean residual variances over the controlled dark hole (nm^2 per Fourier mode, frame-
        averaged and within frames) for each constant gain and the optimised map, the open
        loop's, and the delay fitted to the empirical rejection (paper eq. 3).
    """
    from ..demo import run_demo

    r = run_demo(config, seed=seed)
    fit = r.rejection["fit"]
    return {
        "residual_variance": {k: r.dark_hole_mean(v) for k, v in r.residual.items()},
        "residual_variance_within_frame": {k: r.dark_hole_mean(v)
                                           for k, v in r.residual_ms.items()},
        "open_loop_variance": r.dark_hole_mean(r.open_loop_variance),
        "delay_fit_s": float(fit.delay_s) if fit is not None else float("nan"),
        "gain_scale_fit": float(fit.gain_scale) if fit is not None else float("nan"),
        "rejection_residual_db": float(fit.residual_db) if fit is not None else float("nan"),
        "n_controlled": int(r.controlled.sum()),
    }


_DEMO = Target(
    name="demo", load=_demo_load, to_dict=_demo_to_dict, from_dict=_demo_from_dict,
    run=_demo_run, default_seed=1,
    plots=(PlotGroup("residual_variance", "frame-averaged residual (nm² per mode)",
                     reference="open_loop_variance", reference_label="open loop"),
           PlotGroup("residual_variance_within_frame",
                     "within-frame residual (nm² per mode)",
                     reference="open_loop_variance", reference_label="open loop")))


# --- simulate ----------------------------------------------------------------------------

_SIMULATE_MODULE = "fastscc_ctrl.studies.closed_loop"


def _closed_loop():
    return importlib.import_module(_SIMULATE_MODULE)


def _simulate_load(spec):
    """The base configuration read from the CONFIG.toml ``spec``."""
    if spec is None:
        raise ValueError("target simulate needs a CONFIG.toml file")
    return _closed_loop().SimulationConfig.from_toml(spec)


def _simulate_to_dict(config):
    """SimulationConfig -> flat dict (SCC and loop keys)."""
    return config.to_dict()


def _simulate_from_dict(data):
    """flat dict -> validated SimulationConfig."""
    return _closed_loop().SimulationConfig.from_dict(data)


#: Entries of the simulation's JSON that the table already holds in its own columns.
_SIMULATE_BOOKKEEPING = ("config", "seed", "wall_s")


def _simulate_run(config, seed):
    """Run the SCC closed loop at one point; its figures (``fastscc-ctrl simulate --json``).

    Parameters
    ----------
    config : SimulationConfig
    seed : int

    Returns
    -------
    dict
        The dict of :func:`fastscc_ctrl.studies.closed_loop.run_simulation` (``contrast_dh``,
        ``photon_noise_limit``, ``contrast_inner``, ...) less its configuration, seed and
        wall time, which the sweep records itself.
    """
    result = _closed_loop().run_simulation(config, seed=seed, out=None, progress=False)
    return {k: v for k, v in result.items() if k not in _SIMULATE_BOOKKEEPING}


_SIMULATE = Target(
    name="simulate", load=_simulate_load, to_dict=_simulate_to_dict,
    from_dict=_simulate_from_dict, run=_simulate_run, default_seed=1,
    plots=(PlotGroup("contrast_dh", "5σ contrast, full dark hole",
                     reference="contrast_dh.open_loop", reference_label="open loop"),
           PlotGroup("contrast_inner", "5σ contrast, inner dark hole",
                     reference="contrast_inner.open_loop", reference_label="open loop"),
           PlotGroup("contrast_outer", "5σ contrast, outer dark hole",
                     reference="contrast_outer.open_loop", reference_label="open loop")))


#: Every target the package defines, by name (see :func:`available_targets`).
TARGETS = {t.name: t for t in (_DEMO, _SIMULATE)}

_REQUIRES = {"simulate": _SIMULATE_MODULE}


def available_targets():
    """Names of the targets whose code is present in this installation.

    Returns
    -------
    list of str
        ``demo`` always; ``simulate`` where :mod:`fastscc_ctrl.studies.closed_loop` exists.
    """
    return [name for name in TARGETS
            if name not in _REQUIRES or importlib.util.find_spec(_REQUIRES[name]) is not None]


def get_target(name):
    """The target called ``name``.

    Parameters
    ----------
    name : str
        A name from :func:`available_targets`.

    Returns
    -------
    Target

    Raises
    ------
    ValueError
        For a name that is not an available target (the message lists them).
    """
    names = available_targets()
    if name not in names:
        raise ValueError(f"unknown sweep target {name!r}; accepted: {', '.join(names)}")
    return TARGETS[name]
