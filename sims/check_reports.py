"""Check that every committed report still comes out of its command, digit for digit.

Each report under ``reports/`` names the command that made it. This script runs those
commands on a clean checkout of the current commit (a temporary ``git worktree``, so the
committed reports are never touched and a script that writes a fixed folder writes it there)
and compares every Markdown file of each report folder with the committed one, number by
number. What a rerun cannot reproduce is left out of the comparison, and only that: the
wall and CPU times (numbers followed by a time unit, lines that speak of wall time, CPU time
or the load average, and the rows of a section or table about run times), and the dates.
Everything else, every residual, contrast, gain, margin and count, must be equal.

Usage::

    python sims/check_reports.py [--only demo,gains] [--list] [--keep]

``--list`` prints the reports, their commands and their run times (on this 2-core machine;
the quick ones measured by this script, the others from their scripts' docstrings and their
reports' own wall times, or "not timed");
without ``--only`` the quick ones run (a few minutes in all), with
``--only all`` every report (hours: the SCC studies). Exit status 0 when every report
checked is reproduced, 1 when one is not (its differing lines are printed), 2 on bad input.
``tests/test_reports_reproduce.py`` runs the comparison on the README's main job (the demo).
"""

import argparse
import os
import re
import subprocess
import sys
import tempfile
from pathlib import Path

__all__ = ["REPORTS", "QUICK", "differences", "comparable"]

ROOT = Path(__file__).resolve().parents[1]

#: report folder -> (command, as quoted in the report, run from the repository root; its time here)
REPORTS = {
    "demo": ("fastscc-ctrl demo --out reports/demo --seed 1 --force", "20 s"),
    "gains": ("python sims/gains_report.py --force", "35 s"),
    "margins": ("python sims/margins_report.py --force", "15 s"),
    "synthesis": ("python sims/synthesis_report.py --force", "1-2 min"),
    "fpm": ("python sims/fpm_study.py --force", "2-4 min"),
    "estimators": ("python sims/estimator_study.py --force", "not timed"),
    "lqg": ("python sims/lqg_study.py --force", "not timed"),
    "modal_verification": ("python sims/modal_verification.py --force", "not timed"),
    "adaptive": ("python sims/adaptive_report.py --force", "7 min"),
    "calibration": ("python sims/scc_calibration.py --force", "3 min"),
    "closed_loop": ("python sims/scc_closed_loop.py --force --jobs 2", "~3-4 min"),
    "fig6": ("python sims/fig6_study.py --force", "~40 min"),
    "closed_loop/magnitudes": ("python sims/scc_magnitudes.py --force --jobs 2", "~11 min"),
    "synthesis/scc": ("python sims/scc_synthesis.py --force", "~9 min"),
    "adaptive/scc": ("python sims/scc_adaptive.py --force", "~10 min"),
}
QUICK = ("demo", "gains", "margins", "synthesis", "fpm")

_UNIT = r"(?:s|ms|µs|us|min|minutes?|seconds?|h|s/run|s per run)"
_TIMED = re.compile(r"[-+]?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?\s*" + _UNIT + r"(?![A-Za-z])")
_TIME_WORDS = re.compile(r"wall|cpu time|load average|run time|per conic solve|\bdate\b", re.I)
_NUMBER = re.compile(r"[-+]?\d[\d,]*(?:\.\d+)?(?:e[-+]?\d+)?", re.I)


def comparable(text):
    """The lines of a Markdown report with what a rerun cannot reproduce masked (module
    docstring): a list of (line number, line with its time-like numbers replaced by ``<t>``),
    lines entirely about run times dropped.

    Parameters
    ----------
    text : str
        The report.

    Returns
    -------
    list of (int, str)
    """
    out, timing_section, timing_table = [], False, False
    for i, line in enumerate(text.splitlines(), 1):
        if line.startswith("#"):
            timing_section = bool(_TIME_WORDS.search(line) or re.search(r"\btimes?\b", line, re.I))
        if line.startswith("|"):
            if not timing_table and ("wall" in line.lower() or re.search(r"\btime", line, re.I)):
                timing_table = True  # a table about run times: its header names them
        else:
            timing_table = False
        if timing_section or timing_table or _TIME_WORDS.search(line):
            continue
        out.append((i, _TIMED.sub("<t>", line)))
    return out


def differences(committed, regenerated):
    """The comparable lines that differ between two versions of a report (:func:`comparable`).

    Parameters
    ----------
    committed, regenerated : str
        The two texts.

    Returns
    -------
    list of str
        One entry per differing line (both versions); empty when the reports agree.
    """
    a, b = comparable(committed), comparable(regenerated)
    diffs = [f"line {ia}: {la!r}\n   now: {lb!r}" for (ia, la), (_, lb) in zip(a, b) if la != lb]
    if len(a) != len(b):
        diffs.append(f"{len(a)} comparable lines committed, {len(b)} regenerated")
    return diffs


def _check(name, tree):
    """Run report ``name``'s command in ``tree`` and compare its Markdown files with the repository's."""
    command, _ = REPORTS[name]
    env = dict(os.environ, PYTHONPATH=str(tree) + os.pathsep + os.environ.get("PYTHONPATH", ""))
    argv = command.split()
    if argv[0] == "fastscc-ctrl":
        argv = [sys.executable, "-m", "fastscc_ctrl"] + argv[1:]
    elif argv[0] == "python":
        argv[0] = sys.executable
    run = subprocess.run(argv, cwd=tree, env=env, capture_output=True, text=True)
    if run.returncode != 0:
        return [f"`{command}` exited {run.returncode}: {run.stderr.strip().splitlines()[-1:]}"]
    found = []
    for md in sorted((ROOT / "reports" / name).rglob("*.md")):
        new = tree / md.relative_to(ROOT)
        if not new.is_file():
            found.append(f"{md.relative_to(ROOT)}: not written by the command")
            continue
        found += [f"{md.relative_to(ROOT)} {d}" for d in differences(md.read_text(), new.read_text())]
    return found


def main(argv=None):
    """Run the check (module docstring); returns the exit status."""
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--only", default=None, help="comma-separated report folders, or 'all' (default: the quick ones)")
    p.add_argument("--list", action="store_true", help="print the reports, their commands and run times")
    p.add_argument("--keep", action="store_true", help="keep the temporary checkout (its path is printed)")
    a = p.parse_args(argv)
    if a.list:
        for name, (command, took) in REPORTS.items():
            print(f"{name:20s} {took:>8s}  {command}{'  (quick)' if name in QUICK else ''}")
        return 0
    names = list(REPORTS) if a.only == "all" else (a.only.split(",") if a.only else list(QUICK))
    bad = [n for n in names if n not in REPORTS]
    if bad:
        sys.stderr.write(f"sims/check_reports.py: --only: unknown report {bad[0]!r}; one of {', '.join(REPORTS)} or 'all'\n")
        return 2
    tree = Path(tempfile.mkdtemp(prefix="check_reports_")) / "tree"
    subprocess.run(["git", "-C", str(ROOT), "worktree", "add", "--detach", "-q", str(tree), "HEAD"], check=True)
    failed = 0
    try:
        for name in names:
            diffs = _check(name, tree)
            print(f"{name:20s} {'reproduced' if not diffs else f'{len(diffs)} differences'}", flush=True)
            for d in diffs[:20]:
                print("   " + d)
            failed += bool(diffs)
    finally:
        if a.keep:
            print(f"kept {tree}")
        else:
            subprocess.run(["git", "-C", str(ROOT), "worktree", "remove", "--force", str(tree)], check=False)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
