"""fastscc_ctrl: control theory of fast focal-plane (SCC) wavefront control.

Loop models and stability margins of integrator and leaky-integrator DM control loops,
per-mode gain optimisation from telemetry (Gerard et al. 2018, section 3.2), and loop
simulators to verify them (:mod:`fastscc_ctrl.modal`, :mod:`fastscc_ctrl.scc`).
"""

from ._version import __version__
from .controller_file import ControllerFile, read_controller_file
from .controllers import FilterController, Integrator, LeakyIntegrator
from .gainmap import GainMap
from .gains import GainSearch
from .loop import LoopModel, Plant
from .margins import Margins, is_stable, margins, max_stable_gain, max_stable_scale
from .optimize import optimize_gains
from .rejection import empirical_rejection, fit_rejection
from .telemetry import load_telemetry

__all__ = [
    "__version__",
    "FilterController",
    "Integrator",
    "LeakyIntegrator",
    "Plant",
    "LoopModel",
    "Margins",
    "margins",
    "max_stable_gain",
    "max_stable_scale",
    "is_stable",
    "GainMap",
    "ControllerFile",
    "read_controller_file",
    "GainSearch",
    "optimize_gains",
    "empirical_rejection",
    "fit_rejection",
    "load_telemetry",
]
