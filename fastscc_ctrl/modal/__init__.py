"""Fast time-domain simulator of many independent modal DM control loops.

- :class:`ModalLoop` / :class:`ModalRun` (:mod:`.simulate`): the exact sampled-data loop
  (frame-averaged measurement, DM update tau after the frame, any delay), vectorised over
  modes, with per-mode integrator or leaky gains.
- Turbulence models with exact one-sided PSDs (:mod:`.turbulence`): frozen-flow-like knee
  spectra, AR(1), AR(2), or a user time series, on a fine grid of ``n_sub`` samples per frame.
- Predictions (:mod:`.theory`): :func:`true_residual_variance` (paper eq. 1, frame-averaged)
  and :func:`continuous_residual_variance` (within-frame mean square, hybrid model).
- :func:`make_mode_set`: Fourier modes with SNR falling with separation.

Loop convention: :doc:`/loop_models` and :class:`fastscc_ctrl.loop.Plant`.
"""

from .modes import ModeSet, make_mode_set
from .simulate import ModalLoop, ModalRun, as_gain_arrays
from .theory import continuous_residual_variance, true_residual_variance
from .turbulence import (
    AR1Turbulence,
    AR2Turbulence,
    FrozenFlowTurbulence,
    TimeSeriesTurbulence,
    fold_frequency,
)

__all__ = [
    "ModalLoop",
    "ModalRun",
    "as_gain_arrays",
    "FrozenFlowTurbulence",
    "AR1Turbulence",
    "AR2Turbulence",
    "TimeSeriesTurbulence",
    "fold_frequency",
    "true_residual_variance",
    "continuous_residual_variance",
    "ModeSet",
    "make_mode_set",
]
