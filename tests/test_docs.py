"""The documentation tells the truth: the tutorial runs, the JSON tables list the real keys."""

import contextlib
import io
import json
import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from fastscc_ctrl.cli import main

DOCS = Path(__file__).resolve().parents[1] / "docs"


def _blocks(text):
    """(language, code) of every ``.. code-block::`` of an rst page, in order."""
    out = []
    for m in re.finditer(r"^\.\. code-block:: (\w+)\n\n((?:(?:    .*)?\n)+)", text, re.M):
        code = "\n".join(line[4:] for line in m.group(2).splitlines())
        out.append((m.group(1), code.strip() + "\n"))
    return out


@pytest.mark.slow
def test_tutorial_runs_as_written(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    blocks = _blocks((DOCS / "tutorial.rst").read_text())
    assert [lang for lang, _ in blocks].count("python") >= 4
    namespace = {}
    for lang, code in blocks:
        if lang == "python":
            with contextlib.redirect_stdout(io.StringIO()):
                exec(compile(code, "tutorial.rst", "exec"), namespace)
        else:
            for line in code.splitlines():
                argv = shlex.split(line.removeprefix("$ "))
                assert argv[0] == "fastscc-ctrl"
                with contextlib.redirect_stdout(io.StringIO()):
                    assert main(argv[1:]) == 0, line
    assert (tmp_path / "gains_report" / "gains.md").exists()
    assert (tmp_path / "rejection_report" / "rejection.md").exists()


def documented_json_keys(command):
    """Keys listed in the ``--json`` table of ``command`` in docs/formats.rst.

    Parameters
    ----------
    command : str
        Sub-command name.

    Returns
    -------
    set of str
        Every ````key```` named in the first column of that table.
    """
    text = (DOCS / "formats.rst").read_text()
    start = text.index(f".. _json-{command}:")
    end = text.find(".. _json-", start + 1)
    section = text[start:end if end > 0 else None]
    keys = set()
    for first in re.findall(r"^      \* - (.*)$", section, re.M):
        keys |= set(re.findall(r"``(\w+)``", first))
    for more in re.findall(r"further keys\n        - (.*?)(?:\n\n|\Z)", section, re.S):
        keys |= set(re.findall(r"``(\w+)``", more))
    return keys - {"key"}


def _json(argv):
    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(argv) == 0
    return json.loads(buf.getvalue())


def test_json_tables_of_the_quick_commands(tmp_path):
    rec = _json(["margins", "--gain", "0.5", "--json"])
    assert documented_json_keys("margins") == set(rec[0])
    rng = np.random.default_rng(0)
    y = rng.standard_normal((1024, 6))
    np.save(tmp_path / "ol.npy", y)
    np.savez(tmp_path / "cl.npz", coeffs=0.5 * y + rng.standard_normal((1024, 6)), ts=0.004, gain=0.5)
    out = _json(["gains", str(tmp_path / "ol.npy"), "--ts", "0.004", "--delay", "0.001",
                 "--out", str(tmp_path / "g.json"), "--json"])
    assert documented_json_keys("gains") == set(out)
    out = _json(["rejection", "--open-loop", str(tmp_path / "ol.npy"), "--closed-loop",
                 str(tmp_path / "cl.npz"), "--max-delay", "0.5", "--json"])
    assert documented_json_keys("rejection") == set(out)


def test_json_tables_of_the_long_commands():
    # their keys are constants of the code (the runs themselves are tested elsewhere)
    from fastscc_ctrl.commands.calibrate import JSON_KEYS as calibrate_keys
    from fastscc_ctrl.scc.closed_loop import JSON_KEYS as simulate_keys

    assert documented_json_keys("simulate") == set(simulate_keys)
    assert set(calibrate_keys) <= documented_json_keys("calibrate")
    assert documented_json_keys("sweep") == {"n_runs", "n_failed", "n_skipped", "results", "report", "wall_s"}


def test_plain_text_formulas_are_escaped_for_sphinx():
    # the docs extension keeps rst markup and escapes plain-text maths (|H|^2, I_-, *shape)
    import sys

    sys.path.insert(0, str(DOCS / "_ext"))
    from fastscc_tables import escape_plain_maths

    lines = ["|H_rej|^2 of I_- at (n_frames, *shape), ``a|b`` :func:`x_y` *emphasis*",
             "* a list item", "Example::", "", "    |literal| *block*", "done_"]
    escape_plain_maths(None, "function", "f", None, {}, lines)
    assert lines == [r"\|H_rej\|^2 of I\_- at (n_frames, \*shape), ``a|b`` :func:`x_y` *emphasis*",
                     "* a list item", "Example::", "", "    |literal| *block*", r"done\_"]
