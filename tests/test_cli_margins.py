"""The ``fastscc-ctrl margins`` command: JSON contract, bad input, report files."""

import json

import pytest

from fastscc_ctrl.cli import main

KEYS = {"model", "ts", "delay", "gain", "leak", "stable", "phase_margin_deg", "crossover_hz",
        "gain_margin", "gain_margin_db", "phase_crossover_hz", "delay_margin_s",
        "modulus_margin", "max_stable_gain", "correction_bandwidth_hz", "noise_gain"}


def test_json_one_object_per_model_and_gain(capsys):
    assert main(["margins", "--gain", "0.2", "1.1", "3.0", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert len(out) == 6
    assert KEYS <= set(out[0])
    hybrid = {r["gain"]: r for r in out if r["model"] == "hybrid"}
    assert abs(hybrid[1.1]["phase_margin_deg"] - 45) < 0.5
    # g = 3 is above the hybrid maximum stable gain (2.53) but below the discrete one (4)
    assert hybrid[3.0]["stable"] is False and hybrid[3.0]["delay_margin_s"] is None
    assert [r["stable"] for r in out if r["model"] == "discrete"] == [True, True, True]


@pytest.mark.parametrize("argv, name", [
    (["--ts", "0"], "--ts"), (["--ts", "-0.004"], "--ts"), (["--delay=-1e-3"], "--delay"),
    (["--gain", "-0.1"], "--gain"), (["--leak", "0"], "--leak"), (["--leak", "1.2"], "--leak"),
    (["--ts", "abc"], "--ts"), (["--gain", "nan"], "--gain"), (["--model", "fancy"], "--model")])
def test_bad_input_is_one_line_exit_2(argv, name, run_cli):
    # In process (the console script's exit code and streams, tests/conftest.py); the real
    # entry point's exit code is checked end to end in test_cli_plumbing and test_cli_gains.
    # "--delay=-1e-3": as two words argparse would read "-1e-3" as an option, and the case
    # would never reach the range check.
    r = run_cli("margins", *argv)
    assert r.code == 2
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and name in lines[0] and "Traceback" not in r.err
    assert r.out == ""


def test_report_written_and_not_overwritten(tmp_path, capsys):
    out = tmp_path / "rep"
    assert main(["margins", "--report", str(out), "--json"]) == 0
    names = {p.name for p in out.iterdir()}
    assert names == {"margins.md", "bode.png", "rejection_noise.png", "nyquist.png"}
    text = (out / "margins.md").read_text()
    assert "| hybrid | 1.1 |" in text and "| discrete | 0.2 |" in text
    before = (out / "margins.md").stat().st_mtime_ns
    capsys.readouterr()
    assert main(["margins", "--report", str(out)]) == 2
    assert "--force" in capsys.readouterr().err
    assert (out / "margins.md").stat().st_mtime_ns == before
    assert {p.name for p in out.iterdir()} == names  # no staging folder left behind
    assert main(["margins", "--report", str(out), "--force"]) == 0


def test_report_with_a_zero_gain(tmp_path, capsys):
    # g = 0 (no loop): no crossovers, stable; the figures skip the absent margins
    out = tmp_path / "rep"
    assert main(["margins", "--gain", "0", "0.5", "--report", str(out), "--json"]) == 0
    recs = json.loads(capsys.readouterr().out)
    zero = [r for r in recs if r["gain"] == 0]
    assert all(r["stable"] and r["gain_margin"] is None and r["phase_crossover_hz"] is None
               for r in zero)
    assert (out / "bode.png").exists()


def test_legend_below_lists_a_repeated_label_once():
    # a reference curve drawn in both panels of a figure appears once in the shared legend
    from matplotlib.figure import Figure

    from fastscc_ctrl.report._files import legend_below

    fig = Figure()
    left, right = fig.subplots(1, 2)
    for ax, name in ((left, "g = 0.2"), (right, "LQG")):
        ax.plot([0, 1], label="open loop")
        ax.plot([1, 0], label=name)
    legend = legend_below(fig)
    assert [t.get_text() for t in legend.get_texts()] == ["open loop", "g = 0.2", "LQG"]
    assert legend_below(fig) is not legend and len(fig.legends) == 1  # replaced, not added


def test_failed_report_leaves_no_folder(tmp_path):
    from fastscc_ctrl.report._files import staged_dir

    out = tmp_path / "new" / "rep"
    with pytest.raises(RuntimeError, match="boom"):
        with staged_dir(out, ["a.md"]) as tmp:
            (tmp / "a.md").write_text("half")
            raise RuntimeError("boom")
    assert not out.exists()  # the folder it created is gone again
    keep = tmp_path / "keep"
    keep.mkdir()
    (keep / "mine.txt").write_text("x")
    with pytest.raises(RuntimeError):
        with staged_dir(keep, ["a.md"]):
            raise RuntimeError("boom")
    assert [p.name for p in keep.iterdir()] == ["mine.txt"]  # a user's folder is untouched


# --- margins --controllers FILE: every mode's loop of a per-mode controller file -------------

from pathlib import Path  # noqa: E402

import numpy as np  # noqa: E402

OLD = Path(__file__).resolve().parent / "data" / "old_format"  # files of the former layout


def _records(run_cli, *argv):
    r = run_cli("margins", "--controllers", *argv, "--json")
    assert r.code == 0, r.err
    return json.loads(r.out), r.err


def test_controllers_json_one_object_per_model_and_mode(run_cli):
    from fastscc_ctrl.controller_file import read_controller_file
    from fastscc_ctrl.margins import margins

    recs, err = _records(run_cli, OLD / "controllers.fits")
    assert err == ""
    assert [r["mode"] for r in recs] == [[0, 0], [0, 1], [1, 0], [1, 1]]
    assert all(r["model"] == "discrete" and r["ts"] == 0.004 and r["delay"] == 0.0013 for r in recs)
    assert KEYS - {"gain", "leak"} | {"b", "a", "fallback", "mode"} <= set(recs[0])
    cf = read_controller_file(OLD / "controllers.fits")
    ref = margins(cf.loop())
    np.testing.assert_array_equal([r["modulus_margin"] for r in recs], ref.modulus_margin.ravel())
    np.testing.assert_array_equal([r["b"] for r in recs], cf.controller.b.reshape(4, -1))
    # the JSON twin of the file gives the same records; --model both: the hybrid loops too
    assert _records(run_cli, OLD / "controllers.json")[0] == recs
    both, _ = _records(run_cli, OLD / "controllers.fits", "--model", "both")
    assert [r["model"] for r in both] == ["hybrid"] * 4 + ["discrete"] * 4 and both[4:] == recs
    assert both[0]["phase_margin_deg"] != recs[0]["phase_margin_deg"]


def test_controllers_of_a_gain_map_and_its_optical_gain_note(run_cli):
    from fastscc_ctrl.controllers import LeakyIntegrator
    from fastscc_ctrl.gainmap import GainMap
    from fastscc_ctrl.loop import LoopModel, Plant
    from fastscc_ctrl.margins import margins

    recs, err = _records(run_cli, OLD / "gain_map_leaky.json")
    gm = GainMap.read(OLD / "gain_map_leaky.json")
    assert [r["gain"] for r in recs] == gm.gains.ravel().tolist()
    assert [r["leak"] for r in recs] == gm.leaks.ravel().tolist()
    assert [r["flags"] for r in recs] == gm.flags.ravel().tolist()
    ref = margins(LoopModel(Plant(0.004, 0.0013), LeakyIntegrator(gm.gains, gm.leaks)))
    np.testing.assert_array_equal([r["phase_margin_deg"] for r in recs], ref.phase_margin_deg.ravel())
    # the map records a per-mode optical gain: one line says the margins are without it
    lines = err.strip().splitlines()
    assert len(lines) == 1 and "optical gain" in lines[0] and "without it" in lines[0]
    # --ts / --delay replace the file's
    other, _ = _records(run_cli, OLD / "gain_map_leaky.fits", "--delay", "0.002")
    ref2 = margins(LoopModel(Plant(0.004, 0.002), LeakyIntegrator(gm.gains, gm.leaks)))
    assert all(r["delay"] == 0.002 for r in other)
    np.testing.assert_array_equal([r["phase_margin_deg"] for r in other], ref2.phase_margin_deg.ravel())


def test_controllers_summary(run_cli):
    r = run_cli("margins", "--controllers", OLD / "controllers.fits")
    assert r.code == 0 and r.err == ""
    lines = r.out.splitlines()
    assert "4 modes in the layout (2, 2), filter controllers, 4 controlled" in lines[0]
    assert "T_s = 4 ms, tau = 1.3 ms; 0 fallback" in lines[0]
    assert lines[1].split() == ["model", "modes", "controlled", "stable", "min_phase_margin_deg",
                                "min_gain_margin", "min_modulus_margin", "max_noise_gain"]
    row = lines[2].split()
    assert row[:4] == ["discrete", "4", "4", "4"]
    recs, _ = _records(run_cli, OLD / "controllers.fits")
    worst = min(recs, key=lambda x: x["modulus_margin"])
    assert row[8:10] == [f"{worst['modulus_margin']:.4g}", "[" + ",".join(map(str, worst["mode"])) + "]"]
    assert len(lines) == 3  # every loop stable: no line of unstable loops
    # a map with switched-off and masked modes names its flags; a zero gain is no control
    r = run_cli("margins", "--controllers", OLD / "gain_map_bare.fits", "--ts", "0.004", "--delay", "0.001")
    assert r.code == 0
    assert "3 modes in the layout (3,), integrators, 2 controlled" in r.out and "flags: 1 masked" in r.out


def test_controllers_unstable_loops_are_listed(tmp_path, run_cli):
    from fastscc_ctrl.gainmap import GainMap

    GainMap(np.array([0.5, 3.0]), flags=np.zeros(2, np.uint8),
            meta={"ts": 0.004, "delay": 0.001, "model": "hybrid"}).write(tmp_path / "g.json")
    r = run_cli("margins", "--controllers", tmp_path / "g.json")  # hybrid: the file's model
    assert r.code == 0
    assert r.out.splitlines()[2].split()[:4] == ["hybrid", "2", "2", "1"]
    assert "unstable loops: 1 (hybrid [1])" in r.out
    recs, _ = _records(run_cli, tmp_path / "g.json", "--model", "discrete")
    assert [x["stable"] for x in recs] == [True, True]  # g = 3 < 4: a stable sampled loop


@pytest.mark.parametrize("case, name", [
    ("missing", "--controllers"), ("suffix", "--controllers"), ("broken", "--controllers"),
    ("gain", "--gain"), ("leak", "--gain and --leak"), ("report", "--report"), ("no_ts", "--ts"),
    ("no_delay", "--delay")])
def test_controllers_bad_input_is_one_line_exit_2(case, name, tmp_path, run_cli):
    args = ["--controllers", OLD / "controllers.fits"]
    if case == "missing":
        args = ["--controllers", tmp_path / "none.fits"]
    elif case == "suffix":
        (tmp_path / "c.txt").write_text("0.5")
        args = ["--controllers", tmp_path / "c.txt"]
    elif case == "broken":
        (tmp_path / "c.json").write_text('{"modes": [{"b": [1.0]}]}')
        args = ["--controllers", tmp_path / "c.json"]
    elif case == "gain":
        args += ["--gain", "0.5"]
    elif case == "leak":
        args += ["--leak", "0.99"]
    elif case == "report":
        args += ["--report", tmp_path / "rep"]
    elif case == "no_ts":
        args = ["--controllers", OLD / "gain_map_bare.fits", "--delay", "0.001"]
    elif case == "no_delay":
        args = ["--controllers", OLD / "gain_map_bare.fits", "--ts", "0.004"]
    r = run_cli("margins", *args, "--json")
    assert r.code == 2
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and name in lines[0] and "Traceback" not in r.err, r.err
    assert r.out == "" and not (tmp_path / "rep").exists()
