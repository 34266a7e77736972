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
