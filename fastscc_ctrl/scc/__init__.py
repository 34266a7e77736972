"""Lightweight SCC end-to-end simulator: optics, sensing, calibration, fast reconstruction.

Matrix Fourier transforms and the semi-analytic Lyot propagation (Soummer et al. 2007)
in numpy; the set-up of Gerard et al. 2018 (SPIE), section 3.1, and G18.

Typical use::

    import numpy as np
    from fastscc_ctrl.scc import SCCConfig, SCCSystem, calibrate, contrast_curve

    system = SCCSystem.with_static_aberrations(SCCConfig(), np.random.default_rng(1))
    recon = calibrate(system)
    before = system.image()
    after = system.image(recon.dm_command(recon.coefficients(before)))
"""

from .aberrations import FrozenFlowScreen, power_law_screen, static_aberrations
from .calibration import Reconstructor, calibrate
from .config import SCCConfig, load_config
from .adaptive_loop import AdaptiveScenario, simulate_adaptive
from .closed_loop import SimulationConfig, run_simulation, simulate
from .contrast import contrast_5sigma, contrast_annular, contrast_curve, dark_hole_mask, photon_noise_limit
from .dm import DeformableMirror, FourierModes, fourier_modes
from .reconstructor import RealTimeReconstructor
from .optics import OpticalTrain, prolate_apodizer
from .photometry import photons_per_frame
from .sensing import SideLobeSensor, fringe_visibility, i_minus, mtf
from .system import SCCSystem

__all__ = [
    "AdaptiveScenario",
    "simulate_adaptive",
    "SCCConfig",
    "load_config",
    "SCCSystem",
    "OpticalTrain",
    "prolate_apodizer",
    "DeformableMirror",
    "FourierModes",
    "fourier_modes",
    "power_law_screen",
    "static_aberrations",
    "FrozenFlowScreen",
    "photons_per_frame",
    "mtf",
    "fringe_visibility",
    "i_minus",
    "SideLobeSensor",
    "calibrate",
    "Reconstructor",
    "RealTimeReconstructor",
    "contrast_5sigma",
    "contrast_annular",
    "photon_noise_limit",
    "SimulationConfig",
    "simulate",
    "run_simulation",
    "contrast_curve",
    "dark_hole_mask",
]
