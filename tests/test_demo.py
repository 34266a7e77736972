"""The demo (the README's main command): report files, JSON summary, the paper's result."""

import json
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits

from fastscc_ctrl.cli import main
from fastscc_ctrl.demo import DemoConfig, half_dark_hole
from fastscc_ctrl.report.demo import DEMO_FILES


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo") / "rep"
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["demo", "--out", str(out), "--json"]) == 0
    return out, json.loads(buf.getvalue())


def test_report_files_and_summary(demo):
    out, info = demo
    assert {p.name for p in out.iterdir()} == set(DEMO_FILES)
    assert set(info["residual_variance"]) == {"g0.2", "g1.1", "optimised"}
    assert info["gain_map"] == str(out / "gain_map.fits")
    assert info["delay_true_s"] == 0.001
    text = (out / "README.md").read_text()
    for fig in DEMO_FILES[2:]:
        assert f"({fig})" in text  # every figure is embedded
    with fits.open(out / "gain_map.fits") as hdul:
        assert hdul[0].data.shape == (32, 16)
        assert hdul[0].header["TS"] == 0.004


def test_committed_report_is_what_its_command_makes(demo, sims_script):
    # reports/demo/README.md, made by `fastscc-ctrl demo --out reports/demo --seed 1 --force`,
    # against this run of the same job (seed 1, the default): every number of the report, with
    # sims/check_reports.py's comparison (times and dates aside); only the quoted command differs
    root = Path(__file__).resolve().parents[1]
    check = sims_script("check_reports")

    def without_command(text):
        return "\n".join(line for line in text.splitlines() if not line.startswith("    fastscc-ctrl demo"))

    committed = without_command((root / "reports" / "demo" / "README.md").read_text())
    made = without_command((demo[0] / "README.md").read_text())
    assert len(check.comparable(committed)) > 40  # the comparison sees the report's numbers
    assert check.differences(committed, made) == []


def test_gain_map_physics(demo):
    # The map an RTC loads: zero inside the effective IWA (5 lambda/D), positive outside; its
    # PHASE_MARGIN / GAIN_MARGIN extensions are the margins of its own gains (recomputed), at
    # least the required 30 deg and 2 in both models; bright (small-separation, high-SNR)
    # modes get high gains: the gain falls with separation (paper sec. 3.2.2).
    import fastscc_ctrl as fc
    from scipy.stats import spearmanr

    out, info = demo
    cfg = DemoConfig()
    with fits.open(out / "gain_map.fits") as hdul:
        g = hdul[0].data.astype(float)
        pm, gmar = hdul["PHASE_MARGIN"].data.astype(float), hdul["GAIN_MARGIN"].data.astype(float)
        flags = hdul["FLAGS"].data
    kx, ky = half_dark_hole(cfg.n_actuators)
    s = np.hypot(kx, ky)
    inside = s <= cfg.iwa_lod
    # outside the IWA every mode is controlled unless switched off (bit 3: control would not
    # beat open loop)
    assert np.all(g[inside] == 0) and np.all((g[~inside] > 0) | (flags[~inside] & 8 > 0))
    assert int((~inside).sum()) == info["n_controlled"]
    assert np.all(flags[inside] & 1)  # bit 0: not controlled
    on = ~inside & (g > 0)
    for model in ("hybrid", "discrete"):
        m = fc.margins(fc.LoopModel(cfg.ts, cfg.delay, fc.Integrator(g[on]), model))
        assert np.all(m.stable) and np.all(m.gain_margin >= 2 * (1 - 1e-6))
        assert np.all(m.phase_margin_deg >= 30 - 1e-6)
        if model == cfg.model:
            np.testing.assert_allclose(pm[on], m.phase_margin_deg, rtol=1e-9)
            np.testing.assert_allclose(gmar[on], m.gain_margin, rtol=1e-9)
    assert spearmanr(g[on], s[on]).statistic < 0


def test_json_keys_are_documented(demo):
    from test_docs import documented_json_keys

    assert set(demo[1]) == documented_json_keys("demo")


def test_optimised_map_beats_both_constant_gains(demo):
    # the paper's result (sec. 3.2.2), on the frame-averaged and the within-frame residual
    _, info = demo
    rv, rms = info["residual_variance"], info["residual_variance_within_frame"]
    assert rv["optimised"] < min(rv["g0.2"], rv["g1.1"])
    assert rms["optimised"] < min(rms["g0.2"], rms["g1.1"])
    assert rv["optimised"] < info["open_loop_variance"]


def test_delay_fit_recovers_the_simulated_delay(demo):
    _, info = demo
    assert abs(info["delay_fit_s"] / info["delay_true_s"] - 1) < 0.05


def test_existing_report_kept(demo, capsys):
    out, _ = demo
    before = (out / "README.md").read_bytes()
    assert main(["demo", "--out", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "README.md").read_bytes() == before


def test_half_dark_hole_layout():
    kx, ky = half_dark_hole(32)
    assert kx.shape == (32, 16) and kx.min() == 0.5 and kx.max() == 15.5
    assert ky.min() == -15.5 and ky.max() == 15.5 and np.all(np.diff(ky[:, 0]) == 1)


def test_config_validation():
    with pytest.raises(ValueError, match="n_open"):
        DemoConfig(n_open=100)
    with pytest.raises(ValueError, match="ts"):
        DemoConfig(ts=0)


def test_sweep_points_share_their_random_numbers():
    # What docs/sweeps.rst promises: with one seed the open loop is the same at every delay and
    # for every list of gains, and a constant-gain loop the same beside other gains (bit for bit).
    import dataclasses

    from fastscc_ctrl.demo import run_demo

    base = DemoConfig(n_open=256, n_closed=256)
    a = run_demo(base, seed=5)
    slower = run_demo(dataclasses.replace(base, delay=2 * base.delay), seed=5)
    more = run_demo(dataclasses.replace(base, constant_gains=(0.3, *base.constant_gains)), seed=5)
    np.testing.assert_array_equal(slower.open_loop_variance, a.open_loop_variance)
    np.testing.assert_array_equal(more.open_loop_variance, a.open_loop_variance)
    for name in a.residual:
        np.testing.assert_array_equal(more.residual[name], a.residual[name])
    assert not np.array_equal(slower.residual["g1.1"], a.residual["g1.1"])  # the delay changes the loops
