"""The fast :meth:`OpticalTrain.image` against the step-by-step reference route."""

import dataclasses

import numpy as np
import pytest

from fastscc_ctrl.scc import SCCConfig, SCCSystem
from fastscc_ctrl.scc.mft import centred_coordinates

SMALL = SCCConfig(n_pupil=32, fpm_sampling=8, detector_sampling=4, detector_radius=12, n_actuators=16,
                  dark_hole_size=8, effective_iwa=3.0)


@pytest.fixture(scope="module")
def systems():
    cfg = dataclasses.replace(SMALL, n_pupil=48, bump_fwhm=1.5, bump_amplitude=0.4e-6)
    rng = np.random.default_rng(7)
    double = SCCSystem.with_static_aberrations(cfg, rng, dtype=np.complex128)
    single = SCCSystem(cfg, double.static_opd, double.static_amplitude, apodizer=double.optics.apodizer,
                       dtype=np.complex64)
    command = 3e-9 * rng.standard_normal((2, cfg.n_actuators, cfg.n_actuators))
    return double, single, command


@pytest.mark.parametrize("pinhole", [True, False])
def test_fast_image_equals_reference_complex128(systems, pinhole):
    # Same arithmetic in another order: agreement to double rounding (measured ~3e-16 of the peak).
    double, _, command = systems
    opd = double.pupil_opd(command)
    ref = double.optics.image_reference(opd, double.static_amplitude, pinhole)
    fast = double.optics.image(opd, double.static_amplitude, pinhole)
    assert fast.shape == ref.shape == (2, double.optics.n_det, double.optics.n_det)
    assert fast.dtype == np.float64
    assert np.abs(fast - ref).max() < 1e-12 * ref.max()


def test_fast_image_complex64_is_at_float32_rounding(systems):
    # All-single-precision train against the complex128 reference: float32 rounding through
    # three MFT stages (measured ~1e-6 of the peak here and on the benchmark's 128-px grid).
    double, single, command = systems
    for cmd in (None, command[0], command):
        ref = double.optics.image_reference(double.pupil_opd(cmd), double.static_amplitude)
        fast = single.image(cmd)
        assert fast.dtype == np.float64
        assert np.abs(fast - ref).max() < 1e-5 * ref.max()


def test_fast_image_polychromatic_and_no_aberrations():
    cfg = dataclasses.replace(SMALL, n_wavelengths=3, bandwidth=0.2)
    system = SCCSystem.with_static_aberrations(cfg, np.random.default_rng(8), dtype=np.complex128)
    ot = system.optics
    for opd, amp in ((None, None), (system.pupil_opd(), system.static_amplitude)):
        ref = ot.image_reference(opd, amp)
        assert np.abs(ot.image(opd, amp) - ref).max() < 1e-12 * ref.max()


def test_fast_image_any_batch_shape(systems):
    # a batch is imaged frame by frame into its output: leading axes of any shape, an empty
    # batch, each frame equal to the reference's and to the frame imaged alone (to the bit)
    double, _, command = systems
    ot = double.optics
    opd = double.pupil_opd(3e-9 * np.random.default_rng(9).standard_normal((2, 2) + command.shape[1:]))
    fast = ot.image(opd, double.static_amplitude)
    ref = ot.image_reference(opd, double.static_amplitude)
    assert fast.shape == ref.shape == (2, 2, ot.n_det, ot.n_det)
    assert np.abs(fast - ref).max() < 1e-12 * ref.max()
    assert np.array_equal(fast[1, 0], ot.image(opd[1, 0], double.static_amplitude))
    empty = ot.image(opd[:0, 0], double.static_amplitude)
    assert empty.shape == (0, ot.n_det, ot.n_det) and empty.dtype == np.float64


def test_threads_give_the_same_images_to_the_bit(systems, monkeypatch):
    # the frames of a batch shared among threads are each computed as alone; the small train is
    # below the size worth sharing (useful_threads gives 1), so the threshold is lowered here
    import fastscc_ctrl.scc.optics as optics_module

    double, single, command = systems
    for ot, system in ((single.optics, single), (double.optics, double)):
        assert ot.useful_threads(2) == 1
        opd = system.pupil_opd(3e-9 * np.random.default_rng(10).standard_normal((5,) + command.shape[1:]))
        serial = ot.image(opd, system.static_amplitude, threads=1)
        monkeypatch.setattr(optics_module, "MIN_SHARED_MACS", 0)
        assert ot.useful_threads(2) == 2
        assert np.array_equal(ot.image(opd, system.static_amplitude, threads=2), serial)
        monkeypatch.undo()
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        single.optics.image(None, threads=0)


def test_macs_per_frame_counts_the_products_of_a_frame(systems):
    # the count of useful_threads against the shapes of the matrices a frame multiplies
    # (mask plane F E F^T, Lyot B G B^T, pinhole B_y G B_x^T, detector D L and [D L, D_ph P] [D; D_ph]^T)
    _, single, _ = systems
    ot = single.optics
    m = ot._fast[0]
    n = ot.x.size
    macs = (m["f"].shape[0] * n * n + m["f"].shape[0] * n * m["f_t"].shape[1]
            + m["b"].shape[0] * m["b"].shape[1] * m["b"].shape[1] + m["b"].shape[0] * m["b"].shape[1] * n
            + m["b_ph_y"].shape[0] * m["b_ph_y"].shape[1] ** 2 + m["b_ph_y"].shape[0] ** 2 * m["b_ph_y"].shape[1]
            + m["d"].shape[0] * n * n + m["d_ph_y"].shape[0] * m["d_ph_y"].shape[1] ** 2
            + m["d_cat_t"].shape[0] * m["d"].shape[0] * m["d_cat_t"].shape[1])
    assert ot.macs_per_frame == macs * ot.lams.size


def test_dm_flushed_influence_matches_the_dense_formula():
    # The influence matrix drops entries below 1e-100 of its peak (subnormal products are slow):
    # the OPD equals the untruncated formula to double rounding.
    system = SCCSystem(SMALL, dtype=np.complex128)
    dm, cfg = system.dm, SMALL
    pitch = 1.0 / cfg.n_actuators
    x_act = centred_coordinates(cfg.n_actuators, pitch)
    log_c = np.log(cfg.actuator_coupling)
    lattice = np.exp(log_c * np.arange(-20, 21) ** 2).sum()
    h = np.exp(log_c * ((system.optics.x[:, None] - x_act[None, :]) / pitch) ** 2) / lattice
    c = 1e-8 * np.random.default_rng(9).standard_normal((cfg.n_actuators, cfg.n_actuators))
    ref = h @ c @ h.T
    assert np.abs(dm.opd(c) - ref).max() <= 1e-14 * np.abs(ref).max()
