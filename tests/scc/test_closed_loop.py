"""The SCC closed loop: frame timing, configuration, and the physics of the quick configuration."""

import dataclasses
import json
import math
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.cli import main
from fastscc_ctrl.scc.engine import frame_segments
from fastscc_ctrl.studies.closed_loop import SimulationConfig, run_simulation, simulate
from fastscc_ctrl.loop import Plant

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "sims" / "configs" / "quick.toml"
PAPER = ROOT / "sims" / "configs" / "paper.toml"


@pytest.mark.parametrize("delay_frames", [0.0, 0.25, 0.5, 0.999, 1.0, 1.25, 2.7])
@pytest.mark.parametrize("substeps", [1, 2, 4, 7])
def test_segments_reproduce_the_discrete_loop_model(delay_frames, substeps):
    # Discrete model: tau = (m + a) T, frame k sees (1 - a) u_{k-1-m} + a u_{k-2-m}.
    ts = 0.004
    mid, weight, lag = frame_segments(Plant(ts, delay_frames * ts), substeps)
    m, a = math.floor(delay_frames), delay_frames - math.floor(delay_frames)
    assert weight.sum() == pytest.approx(1.0, abs=1e-12)
    assert np.all((mid > 0) & (mid < ts))
    assert set(lag) <= {m + 1, m + 2}
    assert weight[lag == m + 2].sum() == pytest.approx(a, abs=1e-12)
    assert weight[lag == m + 1].sum() == pytest.approx(1 - a, abs=1e-12)
    # at least the requested sub-steps, one more where the update falls inside one
    assert mid.size in (substeps, substeps + 1)


def test_paper_timing_is_four_one_millisecond_segments():
    mid, weight, lag = frame_segments(Plant(0.004, 0.001), 4)
    assert_allclose(mid, [0.0005, 0.0015, 0.0025, 0.0035])
    assert_allclose(weight, 0.25)
    assert lag.tolist() == [2, 1, 1, 1]


def test_config_round_trip_and_tables():
    cfg = SimulationConfig.from_toml(PAPER)
    assert cfg.scc.dark_hole == "full" and cfg.delay == 0.001 and cfg.gains == (0.2, 1.1)
    assert SimulationConfig.from_dict(cfg.to_dict()) == cfg
    nested = SimulationConfig.from_dict({"scc": {"wind_speed": 5.0}, "loop": {"delay": 0.002}})
    flat = SimulationConfig.from_dict({"wind_speed": 5.0, "delay": 0.002})
    assert nested == flat and flat.scc.wind_speed == 5.0
    assert json.loads(json.dumps(cfg.to_dict())) == cfg.to_dict()


@pytest.mark.parametrize("data, words", [
    ({"windspeed": 3.0}, ["unknown key 'windspeed'"]),
    ({"delay": -1e-3}, ["delay", "[0.0, 0.04]"]),
    ({"substeps": 0}, ["substeps", "[1, 64]"]),
    ({"gains": [0.2, 5.0]}, ["gains", "(0.0, 4.0]"]),
    ({"gain_model": "exact"}, ["gain_model", "hybrid"]),
    ({"open_loop_frames": 100, "nperseg": 256}, ["open_loop_frames", "[512, 100000]"]),
    ({"gain_map": "/no/such/map.fits"}, ["gain_map", "/no/such/map.fits"]),
    ({"wind_speed": 1e3}, ["wind_speed", "[0, 100]"]),
])
def test_bad_config_is_one_line_naming_the_key(data, words):
    with pytest.raises(ValueError) as exc:
        SimulationConfig.from_dict(data)
    msg = str(exc.value)
    assert "\n" not in msg
    for w in words:
        assert w in msg


@pytest.mark.parametrize("text, words", [
    ("[loop]\nsubstepz = 3\n", ["bad.toml", "substepz"]),
    ("delay = = 1\n", ["bad.toml", "not valid TOML"]),
    ("[loop]\ngain_map = 'missing.fits'\n", ["gain_map", "missing.fits"]),
    ("[atmosphere]\nmodel = 'xao'\n[atmosphere.ao]\ngain = 3.0\n", ["bad.toml", "ao gain", "(0, 2)"]),
    ("[atmosphere]\nmodel = 'cube'\ncube = 'missing.fits'\n", ["cube", "missing.fits"]),
    ("[atmosphere]\nmodel = 'layers'\n[[atmosphere.layers]]\nspeed = 90.0\n", ["layer 1", "coherence_time"]),
    ("[atmosphere]\nmodel = 'layers'\n[[atmosphere.layers]]\ngusts = 1\n", ["gusts", "speed"]),
])
def test_cli_bad_config_exit_2_one_line_no_output(tmp_path, capsys, text, words):
    cfg = tmp_path / "bad.toml"
    cfg.write_text(text)
    out = tmp_path / "out"
    assert main(["simulate", str(cfg), "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("fastscc-ctrl simulate: error:")
    for w in words:
        assert w in err
    assert not out.exists()


def test_cli_missing_config_file(tmp_path, capsys):
    assert main(["simulate", str(tmp_path / "none.toml")]) == 2
    err = capsys.readouterr().err
    assert "none.toml" in err and err.count("\n") == 1


@pytest.fixture(scope="module")
def quick():
    """The quick configuration (the suite's end-to-end run): summary and data."""
    return simulate(SimulationConfig.from_toml(QUICK), seed=1)


@pytest.mark.slow
def test_closed_loop_beats_open_loop_near_the_star(quick):
    summary, _ = quick
    inner = summary["contrast_inner"]
    # The open loop's inner dark hole is dominated by atmospheric speckles (its contrast is
    # many times its photon-noise limit); a loop with bandwidth above the speckles' frozen-
    # flow frequencies (k v / D <= 10 Hz here; crossover ~10-20 Hz at g >= 0.2) removes most
    # of that variance: at least half of it, i.e. the 5-sigma contrast drops by sqrt(2).
    assert summary["contrast_dh"]["open_loop"] > 5 * summary["photon_noise_limit"]["open_loop"]
    for name in ("g0.2", "g1.1", "optimised"):
        assert inner[name] < inner["open_loop"] / math.sqrt(2)


@pytest.mark.slow
def test_measured_rejection_matches_the_discrete_loop_model(quick):
    summary, _ = quick
    for name, r in summary["rejection"].items():
        f = np.asarray(r["f_hz"])
        meas = np.asarray(r["measured_db"])
        df = f[1] - f[0]
        # the loop runs at G g: the optical gain under the atmosphere times the reconstructor's
        # own gain on these pairs (the factor the model used; the measured optical gain is
        # checked against the truth in test_measured_optical_gain_matches_the_truth)
        g = float(name[1:]) * r["optical_gain"]
        from fastscc_ctrl import Integrator, LoopModel

        fine = np.linspace(df / 4, f[-1], 4000)
        h2 = 20 * np.log10(np.abs(LoopModel(0.004, 0.001, Integrator(g), "discrete").h_rej(fine)))
        # PSD_CL / PSD_OL of a linear loop is |H_rej|^2 averaged over the Hann window's
        # spectral main lobe (+-2 bins, non-negative weights): it lies between the model's
        # minimum and maximum there. Checked where the open loop is atmosphere, not photon
        # noise (f <= 10 Hz: the frozen-flow lines k v / D) and away from DC (f >= 2 bins,
        # where the linear detrend removes power). Margin 1.5 dB: the sensor's second-order
        # response to the residual phase (sigma ~ 0.1 rad in closed loop: relative power
        # error ~ sigma, 0.4 dB) and the estimate's scatter: 3 Welch segments (192 frames after
        # the 64 settling ones, nperseg 96) x cos and sin x 28 pairs, a chi-square of ~300 dof
        # (relative std sqrt(2/300) = 8 %, 1 dB at 3 sigma).
        for fk, mk in zip(f, meas):
            if not 2 * df <= fk <= 10.0:
                continue
            band = h2[np.abs(fine - fk) <= 2 * df]
            assert band.min() - 1.5 <= mk <= band.max() + 1.5, (name, fk, mk, band.min(), band.max())


@pytest.mark.slow
def test_measured_optical_gain_matches_the_truth(quick):
    summary, _ = quick
    og = summary["optical_gain"]
    # the dither's pooled estimate against the random-probe truth at the same states: their
    # difference within 4 combined standard errors, and the atmosphere lowers the gain (the
    # truth's error is ~0.6 %: 1 is far outside it)
    assert abs(og["measured"] - og["truth"]) < 4 * np.hypot(og["measured_error"], og["truth_error"])
    assert og["truth"] < 1 - 5 * og["truth_error"]
    assert og["frames"] == 96  # the last quarter of the 384 open-loop frames


@pytest.mark.slow
def test_calibration_improves_the_static_dark_hole(quick):
    _, data = quick
    system = data["system"]
    # one correction of the static aberration (no atmosphere) with the calibrated
    # reconstructor: like for like with the pinhole blocked, the half dark hole (phase and
    # amplitude are correctable there with one DM) gets darker.
    half = dataclasses.replace(system.config, dark_hole="half")
    from fastscc_ctrl.scc import SCCSystem, calibrate

    s = SCCSystem(half, system.static_opd, system.static_amplitude, apodizer=system.optics.apodizer)
    recon = calibrate(s)
    before = s.image()
    cmd = recon.dm_command(recon.coefficients(before))
    assert s.contrast(s.image(cmd, pinhole=False)) < 0.5 * s.contrast(s.image(pinhole=False))


def test_run_simulation_json_keys(tmp_path):
    cfg = dataclasses.replace(SimulationConfig.from_toml(QUICK), open_loop_frames=256, closed_loop_frames=16,
                              nperseg=64, compare_models=False, gains=(0.5,))
    out = run_simulation(cfg, seed=2, out=tmp_path)
    for key in ("contrast_dh", "photon_noise_limit"):
        assert set(out[key]) == {"open_loop", "g0.5", "optimised"}
    assert out["n_frames"]["closed_loop"] == 16
    assert json.loads((tmp_path / "results.json").read_text()) == out
    # the gain map file is what `fastscc-ctrl gains` writes from the telemetry file
    ref = tmp_path / "cli_map.fits"
    assert main(["gains", str(tmp_path / "telemetry.fits"), "--model", "hybrid", "--objective", "frame",
                 "--nperseg", "64", "--optical-gain", str(tmp_path / "optical_gain.npy"), "--out", str(ref)]) == 0
    from fastscc_ctrl import GainMap

    assert_allclose(GainMap.read(ref).gains, GainMap.read(tmp_path / "gain_map_hybrid.fits").gains)


def test_filter_controller_run_equals_the_integrator_run():
    # FilterController([g], [1, -1]) is the integrator g / (1 - z^-1): without photon noise
    # (each loop draws its own) the same loop frame for frame over the same atmosphere, so the
    # same contrast to rounding.
    from fastscc_ctrl.controllers import FilterController

    cfg = dataclasses.replace(SimulationConfig.from_toml(QUICK), open_loop_frames=256, closed_loop_frames=24,
                              nperseg=64, compare_models=False, gains=(0.5,), photon_noise=False)
    out = run_simulation(cfg, seed=3, controllers={"filter": FilterController([0.5], [1.0, -1.0])})
    assert out["contrast_dh"]["filter"] == pytest.approx(out["contrast_dh"]["g0.5"], rel=1e-9)
    assert out["contrast_dh"]["filter"] < out["contrast_dh"]["open_loop"]
    with pytest.raises(ValueError, match="taken"):
        run_simulation(cfg, seed=3, controllers={"g0.5": FilterController([0.5], [1.0, -1.0])})


def test_adaptive_loop_in_simulate():
    """``adaptive_blocks``: the adaptive loop starts at the lowest constant gain, every update at
    most doubles a pair's gain (``max_rel_step`` = 1, in loop-gain units the same ratio), and on
    the bright quick star (where g = 1.1 beats g = 0.2 by ~2.6x) its rising gains beat g = 0.2
    over the window."""
    with pytest.raises(ValueError, match="adaptive_blocks"):
        SimulationConfig.from_dict({**SimulationConfig.from_toml(QUICK).to_dict(), "adaptive_blocks": 5})
    cfg = dataclasses.replace(SimulationConfig.from_toml(QUICK), adaptive_blocks=4, compare_models=False)
    assert "adaptive" in cfg.run_names
    summary, _ = simulate(cfg, seed=2)
    ad = summary["adaptive"]
    hist = np.array(ad["median_gain"])
    assert ad["n_updates"] == 3 and hist.size == 4 and hist[0] == pytest.approx(0.2)
    assert np.all(hist[1:] <= 2 * hist[:-1] * (1 + 1e-9))
    assert hist[-1] > 2 * hist[0]
    ann = summary["contrast_dh_annular"]
    assert ann["adaptive"] < ann["g0.2"]


@pytest.mark.parametrize("value", ["0", "two"])
def test_cli_bad_threads_exit_2_one_line_no_output(tmp_path, capsys, value):
    out = tmp_path / "out"
    with pytest.raises(SystemExit) as exc:  # argparse's exit
        main(["simulate", str(QUICK), "--threads", value, "--out", str(out)])
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--threads" in err and ("1" in err or "integer" in err)
    assert not out.exists()
    with pytest.raises(ValueError, match="threads must be an integer >= 1"):
        simulate(SimulationConfig.from_toml(QUICK), threads=0)
