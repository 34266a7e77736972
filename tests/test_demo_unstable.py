"""The demo at a delay where its high constant gain is unstable: figures kept, no fit."""

import json

import numpy as np
import pytest

from fastscc_ctrl.cli import main
from fastscc_ctrl.demo import DemoConfig, run_demo
from fastscc_ctrl.margins import max_stable_gain
from fastscc_ctrl.report.demo import summary
from fastscc_ctrl.loop import Plant

# the unstable loop diverges: its float32 outputs overflow to inf, the honest value
DIVERGES = pytest.mark.filterwarnings("ignore:overflow encountered:RuntimeWarning")


@DIVERGES
def test_unstable_high_gain_keeps_the_figures_and_records_why_there_is_no_fit(tmp_path, capsys):
    delay = 0.006  # the discrete model's maximum stable gain is below 1.1 here:
    assert max_stable_gain(Plant(0.004, delay, "discrete")) < 1.1
    cfg = DemoConfig(delay=delay, n_actuators=8, iwa_lod=1.0, n_open=512, n_closed=512)
    result = run_demo(cfg, seed=3)
    assert result.rejection["fit"] is None
    assert "unstable" in result.rejection["error"]
    info = summary(result, tmp_path / "gain_map.fits")
    assert info["delay_fit_s"] is None and "unstable" in info["rejection_error"]
    rv = info["residual_variance"]
    # an unstable loop grows without bound: far above the open loop; the optimised map and
    # the stable low gain stay below it
    assert rv["g1.1"] > 10 * info["open_loop_variance"]
    assert rv["optimised"] < info["open_loop_variance"] and np.isfinite(rv["g0.2"])
    json.dumps(info)  # the --json object stays valid JSON


@DIVERGES
def test_unstable_demo_report_is_written(tmp_path):
    from fastscc_ctrl.report.demo import write_demo_report

    cfg = DemoConfig(delay=0.006, n_actuators=8, iwa_lod=1.0, n_open=512, n_closed=512)
    info = write_demo_report(run_demo(cfg, seed=3), tmp_path / "demo")
    text = (tmp_path / "demo" / "README.md").read_text()
    assert "unstable" in text and info["delay_fit_s"] is None
    assert (tmp_path / "demo" / "rejection.png").stat().st_size > 0
