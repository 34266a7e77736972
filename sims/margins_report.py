"""Regenerate ``reports/margins/``: the stability and margin report for the paper's case.

Gerard et al. 2018 section 3.2.1: T_s = 4 ms, tau = 1 ms, integrator gains 0.2 and 1.1, both
loop models. Run from the repository root:

    python sims/margins_report.py --force

Without ``--force`` existing report files are kept and the script exits with code 2.
"""

import argparse
import sys

from fastscc_ctrl.cli import main

__all__ = []

OUT = "reports/margins"


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default=OUT, help=f"report folder (default {OUT}, from the repository root)")
    p.add_argument("--force", action="store_true", help="overwrite existing report files")
    a = p.parse_args()
    argv = ["margins", "--ts", "0.004", "--delay", "0.001", "--gain", "0.2", "1.1",
            "--model", "both", "--report", a.out] + (["--force"] if a.force else [])
    sys.exit(main(argv))
