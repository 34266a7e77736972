"""Random streams of the SCC closed loop: each from (seed, purpose), never from the other loops.

What ``docs/sweeps.rst`` promises a sweep: points with the same seed share their random numbers.
The open loop of a run (its telemetry and its exposure beside the closed loops) must therefore be
the same, bit for bit, for every delay and every list of constant gains, and a constant-gain loop
the same whichever other loops run beside it (issue 23 item 6).
"""

import collections
import dataclasses
from pathlib import Path

import numpy as np
import pytest

from fastscc_ctrl.controllers import Integrator
from fastscc_ctrl.loop import Plant
from fastscc_ctrl.scc.engine import ClosedLoopEngine, frame_segments
from fastscc_ctrl.studies.closed_loop import SimulationConfig, simulate

QUICK = Path(__file__).resolve().parents[2] / "sims" / "configs" / "quick.toml"


def _config(**kw):
    base = dataclasses.replace(SimulationConfig.from_toml(QUICK), open_loop_frames=192, closed_loop_frames=12,
                               nperseg=64, compare_models=False)
    return dataclasses.replace(base, **kw)


@pytest.fixture(scope="module")
def runs():
    """Three points of a sweep with seed 4: the delay 1 ms (on a sub-step edge) and 1.5 ms (a
    fifth segment per frame for the loops), and another list of constant gains."""
    cases = {"base": _config(gains=(0.2,)), "delay": _config(gains=(0.2,), delay=0.0015),
             "gains": _config(gains=(0.5, 0.2, 1.1))}
    return {k: simulate(cfg, seed=4) for k, cfg in cases.items()}


def test_open_loop_does_not_depend_on_delay_or_gains(runs):
    base = runs["base"]
    assert base[0]["n_frames"]["segments_per_frame"] == 4
    assert runs["delay"][0]["n_frames"]["segments_per_frame"] == 5  # the loops' frames are cut at 1.5 ms
    for other in ("delay", "gains"):
        summary, data = runs[other]
        assert summary["n_frames"]["segments_per_frame_open_loop"] == 4
        # bit-identical: the same screens, the same images, the open loop's own noise stream
        np.testing.assert_array_equal(data["telemetry"][0], base[1]["telemetry"][0])
        np.testing.assert_array_equal(data["telemetry"][1], base[1]["telemetry"][1])
        np.testing.assert_array_equal(data["images"]["open_loop"], base[1]["images"]["open_loop"])
        assert summary["contrast_dh"]["open_loop"] == base[0]["contrast_dh"]["open_loop"]


def test_a_loop_does_not_depend_on_the_loops_beside_it(runs):
    # g = 0.2 with its own noise stream and the same open-loop telemetry: the same exposure
    # whether it runs alone or beside g = 0.5 and g = 1.1 (and the map made from that telemetry too)
    base, gains = runs["base"], runs["gains"]
    for name in ("g0.2", "optimised"):
        np.testing.assert_array_equal(gains[1]["images"][name], base[1]["images"][name])
        assert gains[0]["contrast_dh"][name] == base[0]["contrast_dh"][name]
    # while the delay, which changes the loops themselves, changes their exposures
    assert runs["delay"][0]["contrast_dh"]["g0.2"] != base[0]["contrast_dh"]["g0.2"]


def test_noise_streams_are_keyed_by_name_and_occurrence():
    eng = ClosedLoopEngine.__new__(ClosedLoopEngine)  # the streams only: no instrument needed
    eng._noise_root = np.random.SeedSequence(9).spawn(3)[2]
    eng._made = collections.Counter()
    first = eng.noise_stream("open_loop").standard_normal(4)
    g = eng.noise_stream("g0.2").standard_normal(4)
    second = eng.noise_stream("open_loop").standard_normal(4)
    eng._made.clear()
    assert np.array_equal(eng.noise_stream("open_loop").standard_normal(4), first)  # reproducible
    assert not np.array_equal(first, second) and not np.array_equal(first, g)  # distinct streams


def test_open_loop_segments_are_the_equal_substeps():
    plant = Plant(0.004, 0.0015)
    mid, weight, _ = frame_segments(plant, 4)
    mid_ol, weight_ol, _ = frame_segments(plant, 4, split=False)
    assert mid.size == 5 and mid_ol.size == 4
    np.testing.assert_allclose(mid_ol, [0.0005, 0.0015, 0.0025, 0.0035])
    np.testing.assert_allclose(weight_ol, 0.25)
    assert weight.sum() == pytest.approx(1.0)


def _same(a, b):
    """Equal to the bit, through dicts, lists and arrays (NaN equal to NaN)."""
    if isinstance(a, dict):
        return isinstance(b, dict) and a.keys() == b.keys() and all(_same(a[k], b[k]) for k in a)
    if isinstance(a, (list, tuple)):
        return isinstance(b, (list, tuple)) and len(a) == len(b) and all(map(_same, a, b))
    if isinstance(a, (np.ndarray, float, np.floating)):
        return np.array_equal(a, b, equal_nan=True)
    return a == b


def test_threads_and_open_loop_blocks_change_no_number(runs, monkeypatch):
    # The frame's loops, the open loop's blocks of frames and the probe images shared among
    # threads (the small system's frames are below the size worth sharing, so the threshold is
    # lowered): the same run as the serial one, to the bit.
    import fastscc_ctrl.scc.optics as optics_module

    monkeypatch.setattr(optics_module, "MIN_SHARED_MACS", 0)
    summary, data = simulate(_config(gains=(0.2,)), seed=4, threads=2)
    ref_summary, ref_data = runs["base"]
    timing = {"wall_s", "cpu_s", "profile_s", "load_average"}
    for key in set(ref_summary) - timing:
        a, b = summary[key], ref_summary[key]
        if key == "calibration":  # its time aside
            a, b = ({k: v for k, v in x.items() if k != "calibration_s"} for x in (a, b))
        assert _same(a, b), key
    for key, value in ref_data.items():
        if isinstance(value, np.ndarray):
            assert np.array_equal(data[key], value, equal_nan=True), key


def test_open_loop_frames_equal_frame_by_frame():
    cfg = _config(gains=(0.2,))
    engines = [ClosedLoopEngine(cfg, 5, threads=1) for _ in range(2)]
    ols = [e.new_run("open_loop", None, e.recon.real_time(), 8) for e in engines]
    clean, noisy, ys = engines[0].open_loop_frames([ols[0]], 3, 5)
    assert clean.shape == noisy.shape == (5, 1) + (engines[0].n_det,) * 2
    for i in range(5):
        c, n, y = engines[1].frame([ols[1]], 3 + i)
        assert np.array_equal(c[0], clean[i, 0]) and np.array_equal(n[0], noisy[i, 0])
        assert np.array_equal(y[0], ys[i][0])
    third = ClosedLoopEngine(cfg, 5, threads=1)  # blocks of 4 frames: 4 + 1
    ol = third.new_run("open_loop", None, third.recon.real_time(), 8)
    blocks = list(third.open_loop_blocks([ol], 3, 5))
    assert [k for k, *_ in blocks] == [3, 7]
    assert np.array_equal(np.concatenate([c for _, c, _, _ in blocks]), clean)
    assert np.array_equal(np.concatenate([z for _, _, z, _ in blocks]), noisy)
    loop = engines[0].new_run("g0.2", Integrator(0.2), engines[0].recon.real_time(), 8)
    for runs, n in (([loop], 2), ([], 2), ([ols[0]], 0)):
        with pytest.raises(ValueError, match="open loops|n must be an integer >= 1"):
            engines[0].open_loop_frames(runs, 0, n)
