"""Regenerate ``reports/demo/``: the demo's report for the default seed.

Run from the repository root:

    python sims/demo_report.py --force

Equivalent to ``fastscc-ctrl demo --out reports/demo --seed 1``; without ``--force``
existing report files are kept and the script exits with code 2.
"""

import argparse
import sys

from fastscc_ctrl.cli import main

__all__ = []

OUT = "reports/demo"

if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=OUT, help=f"report folder (default {OUT}, from the repository root)")
    p.add_argument("--seed", type=int, default=1, help="random seed, >= 0 (default 1)")
    p.add_argument("--force", action="store_true", help="overwrite existing report files")
    a = p.parse_args()
    argv = ["demo", "--out", a.out, "--seed", str(a.seed)] + (["--force"] if a.force else [])
    sys.exit(main(argv))
