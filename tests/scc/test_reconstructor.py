"""The side-lobe sensor's interleaved interface and the Fourier-mode pair layout."""

import numpy as np
import pytest
from numpy.testing import assert_allclose, assert_array_equal

from fastscc_ctrl.scc import SCCConfig, SCCSystem, SideLobeSensor

SMALL = SCCConfig(n_pupil=32, fpm_sampling=8, detector_sampling=4, detector_radius=12, n_actuators=16,
                  dark_hole_size=8, effective_iwa=3.0)


@pytest.fixture(scope="module")
def system():
    return SCCSystem(SMALL, dtype=np.complex128)


def test_interleaved_vector_is_a_permutation_of_vector(system):
    sensor = SideLobeSensor(system.optics, dtype=np.float64)
    img = system.image(2e-9 * np.random.default_rng(2).standard_normal((16, 16)))
    v, w = sensor.vector(img), sensor.interleaved_vector(img)
    n = sensor.n_points
    # Exactly the same numbers (a gather, no arithmetic): Re at even, Im at odd positions.
    assert_array_equal(w[0::2], v[:n])
    assert_array_equal(w[1::2], v[n:])
    m = np.random.default_rng(3).standard_normal((5, 2 * n))
    assert_allclose(sensor.interleave_columns(m) @ w, m @ v, rtol=1e-12)


def test_adjoint_is_the_transpose_of_the_sensor(system):
    # <g, X> = w . vector(X) for random real images X and weights w (the definition of the
    # adjoint of a real-linear map), and vector of a one-pixel image reads g's pixel
    sensor = SideLobeSensor(system.optics, dtype=np.float64)
    rng = np.random.default_rng(4)
    x = rng.standard_normal((3, system.optics.n_det, system.optics.n_det))
    w = rng.standard_normal((2, 2 * sensor.n_points))
    g = sensor.adjoint(w)
    assert g.shape == (2, system.optics.n_det, system.optics.n_det)
    assert_allclose(np.einsum("aij,bij->ab", g, x), w @ sensor.vector(x).T, rtol=1e-10)
    one = np.zeros((system.optics.n_det,) * 2)
    one[5, 7] = 1.0
    assert_allclose(w @ sensor.vector(one), g[:, 5, 7], rtol=1e-10, atol=1e-14)


def test_interleave_columns_rejects_a_wrong_width(system):
    sensor = SideLobeSensor(system.optics)
    with pytest.raises(ValueError, match="columns"):
        sensor.interleave_columns(np.zeros((3, 2 * sensor.n_points + 1)))


def test_pair_layout_round_trip(system):
    m = system.modes
    c = np.arange(m.n_modes, dtype=float)
    cos, sin = m.split_pairs(c)
    assert cos.shape == m.pair_shape == (16, 8)
    # mode order (ky, kx, cos/sin): each pair holds one (kx, ky) with its cosine first.
    kx_c, kx_s = m.split_pairs(m.kx)
    assert_array_equal(kx_c, kx_s)
    assert_array_equal(m.split_pairs(m.is_sine)[0], False)
    assert_array_equal(m.join_pairs(cos, sin), c)
    assert_array_equal(m.pair_values(cos)[0::2], m.pair_values(cos)[1::2])
