"""Gain-map files: FITS / JSON / npy round trips, header, atomic writes."""

import numpy as np
import pytest
from astropy.io import fits
from numpy.testing import assert_array_equal

from fastscc_ctrl.gainmap import FLAG_LOW_SNR, GainMap
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.loop import Plant

TS, TAU = 0.004, 0.001


@pytest.fixture(scope="module")
def gain_map():
    rng = np.random.default_rng(0)
    y = rng.standard_normal((1024, 4, 6)).cumsum(axis=0) * 0.05 + rng.standard_normal((1024, 4, 6)) * np.linspace(0.1, 8, 24).reshape(4, 6)
    return optimize_gains(y, Plant(TS, TAU), controller="leaky")


def test_fits_round_trip_and_header(gain_map, tmp_path):
    path = gain_map.write(tmp_path / "g.fits")
    back = GainMap.read(path)
    assert_array_equal(back.gains, gain_map.gains)
    assert_array_equal(back.leaks, gain_map.leaks)
    assert_array_equal(back.flags, gain_map.flags)
    assert_array_equal(back.phase_margin_deg, gain_map.phase_margin_deg)
    assert back.meta == gain_map.meta
    with fits.open(path) as hdul:
        hdr = hdul[0].header
        assert hdul[0].data.shape == (4, 6)  # the input's mode layout
        for key in ("TS", "DELAY", "MODEL", "CONTROL", "PSDMETH", "NTAPERS", "WINDOW", "COMBINE",
                    "GMAX", "GMIN", "MINIMPR", "OPTGAIN", "NFILLED", "DATE", "VERSION"):
            assert key in hdr
        assert "NPERSEG" not in hdr  # the default PSD is the multitaper, no segments
        assert hdr["TS"] == TS and hdr["CONTROL"] == "leaky" and hdr["PSDMETH"] == "multitaper"
        assert hdr["MODEL"] == "discrete" and hdr["OPTGAIN"] == 1.0 and hdr["NFILLED"] == 0
        assert [h.name for h in hdul[1:]] == ["LEAK", "PHASE_MARGIN", "GAIN_MARGIN", "FLAGS"]


def test_json_and_npy_round_trip(gain_map, tmp_path):
    back = GainMap.read(gain_map.write(tmp_path / "g.json"))
    assert_array_equal(back.gains, gain_map.gains)
    assert_array_equal(back.gain_margin, gain_map.gain_margin)
    assert back.meta == gain_map.meta
    # a leaky map in .npy would lose its leaks: refused, nothing written
    with pytest.raises(ValueError, match="drop the leaks"):
        gain_map.write(tmp_path / "g.npy")
    assert not (tmp_path / "g.npy").exists()
    integ = GainMap(gain_map.gains, flags=gain_map.flags)
    np_back = GainMap.read(integ.write(tmp_path / "g.npy"))
    assert_array_equal(np_back.gains, gain_map.gains)
    assert back.low_snr.tolist() == ((gain_map.flags & FLAG_LOW_SNR) > 0).tolist()


def test_existing_file_kept_without_force(gain_map, tmp_path):
    path = tmp_path / "g.fits"
    path.write_bytes(b"precious")
    with pytest.raises(FileExistsError):
        gain_map.write(path)
    assert path.read_bytes() == b"precious"
    gain_map.write(path, force=True)
    assert_array_equal(GainMap.read(path).gains, gain_map.gains)
    assert [p.name for p in tmp_path.iterdir()] == ["g.fits"]  # no temporary left behind


def test_unknown_suffix_rejected(gain_map, tmp_path):
    with pytest.raises(ValueError, match=".fits, .npy or .json"):
        gain_map.write(tmp_path / "g.txt")
    assert not list(tmp_path.iterdir())
