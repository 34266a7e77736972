"""The demo at a delay where its high constant gain is unstable: figures kept, no fit."""

import json

import numpy as np

from fastscc_ctrl.cli import main
from fastscc_ctrl.demo import DemoConfig, run_demo
from fastscc_ctrl.margins import max_stable_gain
from fastscc_ctrl.report.demo import summary


def test_unstable_high_gain_keeps_the_figures_and_records_why_there_is_no_fit(tmp_path, capsys):
    delay = 0.006  # discrete g_max = 2 sin(pi / (2 (2 m + 1)))... below 1.1 here:
    assert max_stable_gain(0.004, delay, model="discrete") < 1.1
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
