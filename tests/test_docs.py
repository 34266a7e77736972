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
    assert [lang for lang, _ in blocks].count("python") >= 7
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
    assert (tmp_path / "scc_run" / "README.md").exists() and (tmp_path / "scc_sweep" / "results.parquet").exists()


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
    from fastscc_ctrl.studies.closed_loop import JSON_KEYS as simulate_keys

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


def test_json_tables_of_synthesize_and_margins_controllers(tmp_path):
    import scipy.signal

    from fastscc_ctrl.gainmap import GainMap

    rng = np.random.default_rng(1)
    y = scipy.signal.lfilter([1.0], [1.0, -0.95], rng.standard_normal((1024, 2)), axis=0)
    np.save(tmp_path / "ol.npy", y + 0.1 * rng.standard_normal((1024, 2)))
    out = _json(["synthesize", str(tmp_path / "ol.npy"), "--ts", "0.004", "--delay", "0.001",
                 "--order", "2", "--out", str(tmp_path / "c.fits"), "--json"])
    assert documented_json_keys("synthesize") == set(out)
    GainMap(np.array([0.3, 0.6]), flags=np.zeros(2, np.uint8),
            meta={"ts": 0.004, "delay": 0.001}).write(tmp_path / "g.fits")
    keys = set()
    for name in ("c.fits", "g.fits"):
        recs = _json(["margins", "--controllers", str(tmp_path / name), "--json"])
        assert len(recs) == 2 and len({frozenset(r) for r in recs}) == 1
        keys |= set(recs[0])
    assert documented_json_keys("margins-controllers") == keys


def _controller_files_section():
    text = (DOCS / "formats.rst").read_text()
    start = text.index(".. _controller-files:")
    return text[start:text.index("JSON outputs of the commands", start)]


#: FITS structure keywords (the standard's, astropy's): no content to document.
_STRUCTURE = re.compile(r"^(SIMPLE|BITPIX|NAXIS\d*|EXTEND|XTENSION|PCOUNT|GCOUNT|TFIELDS|"
                        r"TTYPE\d+|TFORM\d+|TDIM\d+|EXTNAME)$")


def test_every_key_of_the_controller_files_is_documented(tmp_path):
    # what the writers really write: each header keyword, extension, table column and JSON
    # key is named in the "Per-mode controller files" section (the gain map's header keywords
    # and their JSON keys through its generated table: gainmap._HEADER)
    from astropy.io import fits

    from fastscc_ctrl import gainmap
    from fastscc_ctrl.controllers import FilterController
    from fastscc_ctrl.loop import Plant
    from fastscc_ctrl.optimize import optimize_gains
    from fastscc_ctrl.synthesis import SynthesisResult, SynthesisSpec

    section = _controller_files_section()
    named = (set(re.findall(r"``([A-Za-z_][\w.]*?)``", section)) | set(gainmap._HEADER.values())
             | set(gainmap._HEADER))
    assert ".. fastscc-fits-header::" in section
    rng = np.random.default_rng(0)
    y = np.cumsum(rng.standard_normal((1024, 2, 2)), axis=0) * 0.05 + rng.standard_normal((1024, 2, 2))
    gm = optimize_gains(y, Plant(0.004, 0.001), controller="leaky",
                        optical_gain=np.array([[1.0, 0.9], [1.1, 1.0]]))
    gm = gainmap.GainMap(gm.gains, gm.leaks, gm.phase_margin_deg, gm.gain_margin, gm.flags,
                         {**gm.meta, "command": "fastscc-ctrl gains x", "nperseg": 256},
                         optical_gain=gm.optical_gain)
    gm.write(tmp_path / "g.fits")
    gm.write(tmp_path / "g.json")
    n = 4
    zeros = np.zeros(n)
    res = SynthesisResult(FilterController(np.full((n, 2), 0.2), np.tile([1.0, -1.0], (n, 1))), zeros,
                          zeros, zeros, zeros, zeros, zeros, zeros, np.zeros(n, bool), np.zeros((n, 1)),
                          Plant(0.004, 0.001), SynthesisSpec(order=1))
    prov = {"psd_method": "welch", "nperseg": 256, "n_tapers": 3, "command": "fastscc-ctrl synthesize x"}
    res.write(tmp_path / "c.fits", mode_shape=(2, 2), provenance=prov)
    res.write(tmp_path / "c.json", mode_shape=(2, 2), provenance=prov)
    found = set()
    for name in ("g.fits", "c.fits"):
        with fits.open(tmp_path / name) as hdul:
            for hdu in hdul:
                found |= {k for k in hdu.header if not _STRUCTURE.match(k)}
                if hdu.name != "PRIMARY":
                    found.add(hdu.name)
                if isinstance(hdu, fits.BinTableHDU):
                    found |= set(hdu.columns.names)
    found = {"TCOMM1" if re.fullmatch(r"TCOMM\d+", k) else k for k in found}
    for name in ("g.json", "c.json"):
        found |= set(json.loads((tmp_path / name).read_text()))
    assert {"MSHAPE", "CONTROLLERS", "LEAK", "OPTICAL_GAIN", "FALLBACK", "COMMAND"} <= found
    assert found - named == set()


def test_readme_synopses_name_every_option():
    # every long option of every sub-command (the parser's own list) appears in the README's
    # synopsis lines of that command, so the README cannot fall behind a new option
    import argparse

    from fastscc_ctrl.cli import build_parser

    readme = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = readme.split("## Command line", 1)[1].split("\n\n", 2)[1]
    synopses = {}
    for line in re.sub(r"\\\n\s+", " ", block).splitlines():
        words = line.split()
        if words[:1] == ["fastscc-ctrl"]:
            synopses[words[1]] = synopses.get(words[1], "") + " " + line
    sub = next(a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    assert set(synopses) == set(sub.choices)
    for name, parser in sub.choices.items():
        for action in parser._actions:
            for opt in action.option_strings:
                if opt.startswith("--") and opt != "--help":
                    assert re.search(re.escape(opt) + r"(?![\w-])", synopses[name]), (name, opt)
