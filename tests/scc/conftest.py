"""Shared fixtures of the SCC tests: a small full-dark-hole system and its calibration."""

import numpy as np
import pytest

from fastscc_ctrl.scc import SCCConfig, SCCSystem, calibrate

#: A small full-dark-hole system (32-px pupil, 16 x 16 actuators): seconds per calibration.
SMALL = SCCConfig(dark_hole="full", n_pupil=32, n_actuators=16, dark_hole_size=8.0, effective_iwa=3.0,
                  detector_radius=12.0, detector_sampling=4, fpm_sampling=8)


@pytest.fixture(scope="session")
def small_config():
    """SMALL (the configuration of :func:`small`)."""
    return SMALL


@pytest.fixture(scope="session")
def small():
    """SMALL with static aberrations (seed 3) and its default (MAP) calibration."""
    system = SCCSystem.with_static_aberrations(SMALL, np.random.default_rng(3))
    return system, calibrate(system)
