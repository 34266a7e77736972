"""Studies built on the simulators: what the reports under ``reports/`` run.

The simulators (:mod:`fastscc_ctrl.modal`, :mod:`fastscc_ctrl.scc`) hold the physics: optics,
sensing, calibration, the reconstructor and the closed-loop engine. A study sets up an
experiment on them and reduces its output:

- :mod:`~fastscc_ctrl.studies.closed_loop`: the FAST closed loop (paper sections 3.2.1-3.2.2:
  open-loop telemetry, gain maps and synthesised controllers, closed loops beside constant
  gains; ``fastscc-ctrl simulate``);
- :mod:`~fastscc_ctrl.studies.adaptive`: adaptive updates in the SCC closed loop, with a wind
  change and a fainter star;
- :mod:`~fastscc_ctrl.studies.calibration`: the paper's figure 4 (calibrate, correct the
  static aberration once, compare with the pinhole blocked and with an opaque mask);
- :mod:`~fastscc_ctrl.studies.masks`: the section-2 focal-plane mask study.

Nothing below this layer imports it (``tests/test_layers.py``).
"""

from .adaptive import AdaptiveScenario, simulate_adaptive
from .closed_loop import SimulationConfig, run_simulation, simulate

__all__ = ["SimulationConfig", "simulate", "run_simulation", "AdaptiveScenario", "simulate_adaptive"]
