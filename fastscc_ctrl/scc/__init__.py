"""Lightweight SCC end-to-end simulator: optics, sensing, calibration, fast reconstruction,
and the closed-loop engine (:mod:`~fastscc_ctrl.scc.engine`); the studies run on it live in
:mod:`fastscc_ctrl.studies`.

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
from .engine import ClosedLoopEngine, ClosedLoopRun, frame_segments
from .contrast import contrast_5sigma, contrast_annular, contrast_curve, dark_hole_mask, photon_noise_limit
from .dm import DeformableMirror, FourierModes, fourier_modes
from .reconstructor import RealTimeReconstructor
from .optics import OpticalTrain, prolate_apodizer
from .photometry import photons_per_frame
from .sensing import SideLobeSensor, fringe_visibility, i_minus, mtf
from .system import SCCSystem

__all__ = [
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
    "ClosedLoopEngine",
    "ClosedLoopRun",
    "frame_segments",
    "contrast_curve",
    "dark_hole_mask",
]
