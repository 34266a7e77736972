"""The console script's plumbing: argv, shared options, --version, pipes, Ctrl-C."""

import argparse
import ast
import json
import os
import signal
import subprocess
import sys
from importlib.metadata import version
from pathlib import Path

import pytest

import fastscc_ctrl
from fastscc_ctrl.cli import build_parser, main

PACKAGE = Path(fastscc_ctrl.__file__).parent


def _subparsers():
    parser = build_parser()
    action = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return parser, action.choices


def test_version_and_module_entry_point():
    r = subprocess.run([sys.executable, "-m", "fastscc_ctrl", "--version"], capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() == f"fastscc-ctrl {version('fastscc_ctrl')}"


def test_module_entry_point_runs_the_same_command(capsys):
    r = subprocess.run([sys.executable, "-m", "fastscc_ctrl", "margins", "--gain", "0.7", "--json"],
                       capture_output=True, text=True)
    assert r.returncode == 0, r.stderr
    assert main(["margins", "--gain", "0.7", "--json"]) == 0
    assert json.loads(r.stdout) == json.loads(capsys.readouterr().out)


def test_no_library_module_reads_sys_argv():
    # static: only cli.main may look at sys.argv (as its default argument list)
    readers = []
    for path in sorted(PACKAGE.rglob("*.py")):
        tree = ast.parse(path.read_text(), str(path))
        for node in ast.walk(tree):
            if (isinstance(node, ast.Attribute) and node.attr == "argv"
                    and isinstance(node.value, ast.Name) and node.value.id == "sys"):
                readers.append(str(path.relative_to(PACKAGE)))
    assert set(readers) == {"cli.py"}, readers


def test_report_provenance_is_the_argv_given(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["something-else", "--bogus"])
    out = tmp_path / "my rep"
    assert main(["margins", "--gain", "0.5", "--report", str(out)]) == 0
    text = (out / "margins.md").read_text()
    assert f"    fastscc-ctrl margins --gain 0.5 --report '{out}'\n" in text  # shell-quoted
    assert "bogus" not in text


def test_shared_options_and_help_texts():
    parser, subs = _subparsers()
    assert set(subs) >= {"margins", "gains", "rejection", "demo", "calibrate"}
    for name, sub in subs.items():
        opts = {s: a for a in sub._actions for s in a.option_strings}
        assert "--json" in opts and "--force" in opts, name
        for flag in ("--json", "--force"):
            assert isinstance(opts[flag], argparse._StoreTrueAction) and opts[flag].default is False
        if "--report" in opts:
            assert opts["--report"].metavar == "DIR" and opts["--report"].default is None
        for a in sub._actions:  # every option says what it does
            assert a.help, f"{name} {a.option_strings or a.dest} has no help text"
        text = sub.format_help()
        assert "%%" not in text, name
    assert "console script" not in parser.format_help()


def test_seed_rule_is_one_for_all_commands(capsys):
    _, subs = _subparsers()
    seeded = [n for n, s in subs.items() if any("--seed" in a.option_strings for a in s._actions)]
    assert {"demo", "calibrate"} <= set(seeded)
    for name in seeded:
        seed = next(a for a in subs[name]._actions if "--seed" in a.option_strings)
        assert seed.type("0") == 0
        with pytest.raises(argparse.ArgumentTypeError, match=">= 0"):
            seed.type("-1")
    # end to end through ``python -m fastscc_ctrl`` (argparse's error path, SystemExit(2));
    # the other bad-input tests call cli.main in process
    r = subprocess.run([sys.executable, "-m", "fastscc_ctrl", "demo", "--seed", "-1"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "--seed" in r.stderr and ">= 0" in r.stderr
    assert len(r.stderr.splitlines()) == 1 and r.stdout == ""


def test_closed_pipe_ends_quietly():
    # 3000 gains x 2 models of JSON (~1.5 MB) cannot fit in a pipe buffer: the writer
    # meets the closed pipe whatever the timing of `head`
    gains = " ".join(str(0.001 * k) for k in range(1, 3001))
    cmd = (f"{sys.executable} -m fastscc_ctrl margins --json --gain {gains} | head -1;"
           " echo \"rc=${PIPESTATUS[0]}\"")
    r = subprocess.run(["bash", "-c", cmd], capture_output=True, text=True)
    assert r.stdout.splitlines() == ["[", "rc=0"]
    assert r.stderr == ""


def test_closed_pipe_before_any_output():
    read, write = os.pipe()
    os.close(read)  # nobody will ever read
    p = subprocess.run([sys.executable, "-m", "fastscc_ctrl", "margins", "--json"],
                       stdout=write, stderr=subprocess.PIPE, text=True)
    os.close(write)
    assert p.returncode == 0 and p.stderr == ""


# A process started in the background by a non-interactive shell inherits SIGINT ignored, and
# Python then installs no KeyboardInterrupt handler: restore it, as an interactive shell has it.
_INTERRUPTIBLE = """
import signal, sys, time
signal.signal(signal.SIGINT, signal.default_int_handler)
import fastscc_ctrl.demo
def slow(seed, progress=None):
    sys.stderr.write("ready\\n"); sys.stderr.flush()
    time.sleep(60)
fastscc_ctrl.demo.run_demo = slow
from fastscc_ctrl.cli import main
sys.exit(main(["demo", "--out", sys.argv[1]]))
"""


def test_ctrl_c_is_exit_130_one_line(tmp_path):
    out = tmp_path / "demo"
    p = subprocess.Popen([sys.executable, "-c", _INTERRUPTIBLE, str(out)],
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    # not a terminal: the demo's progress is a line when it starts (fastscc_ctrl._progress)
    assert p.stderr.readline().startswith("fastscc-ctrl demo: ")
    assert p.stderr.readline() == "ready\n"
    p.send_signal(signal.SIGINT)
    stdout, stderr = p.communicate(timeout=60)
    assert p.returncode == 130
    assert stderr.splitlines() == ["fastscc-ctrl demo: interrupted"]
    assert stdout == "" and not out.exists()


def test_ctrl_c_while_writing_leaves_no_partial_report(tmp_path, monkeypatch, capsys):
    import fastscc_ctrl.report.margins as rep

    saved = []

    def interrupted_save(fig, path):
        if saved:
            raise KeyboardInterrupt
        saved.append(path)
        fig.savefig(path)

    monkeypatch.setattr(rep, "save_figure", interrupted_save)
    out = tmp_path / "rep"
    assert main(["margins", "--report", str(out)]) == 130
    assert saved and not out.exists()  # one figure was written, then removed with the stage
    assert capsys.readouterr().err == "fastscc-ctrl margins: interrupted\n"


def test_ctrl_c_inside_an_atomic_write_leaves_nothing(tmp_path):
    from fastscc_ctrl._atomic import atomic_path

    target = tmp_path / "gains.fits"
    with pytest.raises(KeyboardInterrupt):
        with atomic_path(target) as tmp:
            tmp.write_bytes(b"half a file")
            raise KeyboardInterrupt
    assert list(tmp_path.iterdir()) == []
