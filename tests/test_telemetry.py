"""Telemetry files: what :func:`write_telemetry` writes, :func:`load_telemetry` reads back."""

import numpy as np
import pytest

from fastscc_ctrl._atomic import OutputExistsError
from fastscc_ctrl.loop import Plant
from fastscc_ctrl.telemetry import load_telemetry, write_telemetry


def test_pair_round_trip_keeps_data_and_loop(tmp_path):
    rng = np.random.default_rng(3)
    cos, sin = rng.standard_normal((2, 64, 3, 4)).astype(np.float32)
    path = write_telemetry(tmp_path / "t.fits", (cos, sin), Plant(0.004, 0.0013), gain=0.7)
    tel = load_telemetry(path)
    assert tel.is_pair and tel.mode_shape == (3, 4) and tel.n_frames == 64
    np.testing.assert_array_equal(tel.cos, cos)  # float32 stored exactly, no conversion
    np.testing.assert_array_equal(tel.sin, sin)
    assert (tel.ts, tel.delay, tel.gain) == (0.004, 0.0013, 0.7)
    assert tel.plant() == Plant(0.004, 0.0013)


def test_single_series_without_plant_and_refusals(tmp_path):
    y = np.arange(40.0).reshape(20, 2)
    path = write_telemetry(tmp_path / "y.fits", y)
    tel = load_telemetry(path)
    np.testing.assert_array_equal(tel.coeffs, y)
    assert tel.ts is None and tel.gain == 0.0
    with pytest.raises(ValueError, match="no ts and no delay"):
        tel.plant()
    with pytest.raises(OutputExistsError):  # an existing file is kept without force
        write_telemetry(path, 2 * y)
    np.testing.assert_array_equal(load_telemetry(path).coeffs, y)
    with pytest.raises(ValueError, match="path must end in .fits"):
        write_telemetry(tmp_path / "y.npy", y)
    with pytest.raises(ValueError, match="gain must be"):
        write_telemetry(tmp_path / "z.fits", y, gain=-1.0)
    assert not (tmp_path / "z.fits").exists()
