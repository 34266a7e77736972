"""``objective="science"`` of the gain optimisation, verified in the modal simulator."""

import numpy as np
import pytest

from fastscc_ctrl import optimize_gains
from fastscc_ctrl.controllers import Integrator
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop
from fastscc_ctrl.science import ScienceSpectra
from fastscc_ctrl.loop import Plant

TS, DELAY, N_SUB = 0.004, 0.001, 8


def _batch_se(series, n_batches=32):
    """Standard error of the time mean of ``series`` (n_frames,) by batch means.

    The record is cut into 32 batches of 500 frames; the loop's correlation time is at most
    ~ 1 / (2 pi f_c T) ~ 20 frames for the slowest mode here (f_c ~ 2 Hz), so the batch means
    are nearly independent and their scatter / sqrt(32) estimates the standard error
    (Law & Kelton, *Simulation Modeling and Analysis*, sec. 9.5.3).
    """
    batches = series[:series.size // n_batches * n_batches].reshape(n_batches, -1).mean(axis=1)
    return batches.std(ddof=1) / np.sqrt(n_batches)


@pytest.fixture(scope="module")
def maps():
    m = 48
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.05, m), np.linspace(2.0, 30.0, m))
    sigma = np.full(m, 0.1)
    ol = ModalLoop(Plant(TS, DELAY), n_sub=N_SUB).simulate(turb, sigma, 16384, open_loop=True,
                                                   rng=np.random.default_rng(3))
    frame = optimize_gains(ol.measurements, Plant(TS, DELAY, "discrete"), nperseg=1024,
                           objective="frame")
    science = optimize_gains(ol.measurements, Plant(TS, DELAY, "discrete"), nperseg=1024,
                             objective="science")
    return turb, sigma, frame, science


def test_science_objective_meta_and_bounds(maps):
    _, _, frame, science = maps
    assert frame.meta["objective"] == "frame" and science.meta["objective"] == "science"
    # the same margin-limited search interval; the science optimum differs from eq. 2's
    assert np.all(science.gains <= frame.meta["gain_max"] * (1 + 1e-12))
    assert np.max(np.abs(science.gains - frame.gains)) > 0.05


def test_science_gains_lower_the_simulated_science_residual(maps):
    # Both maps run on the same turbulence and noise (common random numbers), so the
    # difference of their summed within-frame residuals has a small, batch-means standard
    # error (_batch_se); it must match the exact prediction (ScienceSpectra.from_psd with the
    # model's continuous PSD; the n_sub = 8 piecewise-constant process differs from it by
    # < 1e-3 of the difference, computed in tests/test_science.py's way) within 4.5 SE, and
    # be a gain (science map lower). Each map's own total must match its prediction within
    # 4.5 SE of its batch means.
    turb, sigma, frame, science = maps
    sp = ScienceSpectra.from_psd(turb.psd, Plant(TS, DELAY), 2 * sigma**2 * TS, n_freq=2048, n_alias=32)
    pred = {k: sp.residual(Integrator(gm.gains)).sum() for k, gm in
            (("frame", frame), ("science", science))}
    series = {}
    for key, gm in (("frame", frame), ("science", science)):
        run = ModalLoop(Plant(TS, DELAY), gm.gains, n_sub=N_SUB).simulate(
            turb, sigma, 16384, rng=np.random.default_rng(4))
        series[key] = run.residual_ms[300:].astype(float).sum(axis=1)
        assert abs(series[key].mean() - pred[key]) < 4.5 * _batch_se(series[key]), key
    diff = series["frame"] - series["science"]
    assert diff.mean() > 4.5 * _batch_se(diff)
    assert abs(diff.mean() - (pred["frame"] - pred["science"])) < 4.5 * _batch_se(diff)


def test_cli_objective_science(tmp_path, capsys):
    # fastscc-ctrl gains --objective science writes the map optimize_gains(objective="science")
    # computes from the same file
    import json

    from fastscc_ctrl.cli import main

    rng = np.random.default_rng(8)
    y = ModalLoop(Plant(TS, DELAY)).simulate(FrozenFlowTurbulence(np.geomspace(1, 0.1, 6), 5.0), 0.1, 2048,
                                      open_loop=True, rng=rng).measurements
    np.save(tmp_path / "ol.npy", y)
    assert main(["gains", str(tmp_path / "ol.npy"), "--ts", str(TS), "--delay", str(DELAY),
                 "--model", "discrete", "--nperseg", "256", "--objective", "science",
                 "--out", str(tmp_path / "g.json"), "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    ref = optimize_gains(y, Plant(TS, DELAY, "discrete"), nperseg=256, objective="science")
    assert out["objective"] == "science"
    np.testing.assert_allclose(out["gains"], np.ravel(ref.gains), rtol=1e-12)
