"""SCC report scripts: the adaptive report's sentences hold on its numbers; bad input exits 2."""

import pytest

from fastscc_ctrl.gains import GainSearch
from fastscc_ctrl.report.scc_adaptive import _floor_target_text


def _rows(residuals):
    """Blocks of two regimes: (regime, {loop: residual})."""
    return [{"block": b, "regime": reg, "conditions": ["initial", "star +1.5 mag"][reg], "measured_residual": res}
            for b, (reg, res) in enumerate(residuals)]


def test_a_target_at_the_lowest_gain_is_explained_with_the_residuals():
    g_min = GainSearch().gain_min
    rows = _rows([(0, {"open_loop": 0.2, "adaptive": 0.1}), (1, {"open_loop": 0.4, "adaptive": 0.3}),
                  (1, {"open_loop": 0.6, "adaptive": 0.5})])
    targets = [{"regime": 0, "median_gain": 0.6}, {"regime": 1, "median_gain": g_min}]
    text = _floor_target_text(rows, targets)
    # only regime 1, with its own mean residuals (0.5 open loop, 0.4 adaptive), and every closed loop below
    assert "regime 1 (star +1.5 mag)" in text and "regime 0" not in text
    assert "mean residual 0.5 open loop, 0.4 adaptive" in text and "every closed loop" in text
    assert _floor_target_text(rows, [{"regime": 1, "median_gain": 2 * g_min}]) == ""
    worse = _rows([(1, {"open_loop": 0.4, "adaptive": 0.3, "g1.1": 0.5})])
    assert "1 of the 2 closed loops" in _floor_target_text(worse, [{"regime": 1, "median_gain": g_min}])


@pytest.mark.parametrize("script", ["scc_adaptive", "scc_closed_loop"])
def test_summary_only_without_a_report_exits_2(tmp_path, capsys, sims_script, script):
    mod = sims_script(script)
    out = tmp_path / "none"
    assert mod.main(["--summary-only", "--out", str(out)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "--summary-only" in err and "results.json" in err
    assert not out.exists()


@pytest.mark.parametrize("argv", [["--seed", "-1"]])
def test_bad_seed_exits_2(tmp_path, capsys, sims_script, argv):
    mod = sims_script("scc_adaptive")
    assert mod.main(argv + ["--out", str(tmp_path / "r")]) == 2
    assert "--seed" in capsys.readouterr().err
    assert not (tmp_path / "r").exists()
