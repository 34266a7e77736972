"""Regenerate ``reports/closed_loop/`` (the paper's figures 5 and 6) for the paper configuration.

Runs ``fastscc-ctrl simulate sims/configs/paper.toml --out reports/closed_loop`` (seed 1):
calibration, 2,000 open-loop frames, the telemetry FITS file, the gain maps, 2 s closed loops
with g = 0.2, g = 1.1 and the optimised maps beside the open loop, the report; then the same
without static aberrations (``sims/configs/paper_no_static.toml``) into
``reports/closed_loop/no_static/``. Refuses to overwrite an existing report unless
``--force`` is given (all files or none).

Usage::

    python sims/scc_closed_loop.py [--out reports/closed_loop] [--seed 1] [--force] [--only-paper]

Each configuration takes a few minutes of CPU time (its report says how many).
"""

import argparse
import sys
from pathlib import Path

from fastscc_ctrl.cli import main as cli_main

PAPER = Path(__file__).resolve().parent / "configs" / "paper.toml"
NO_STATIC = PAPER.with_name("paper_no_static.toml")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="reports/closed_loop", help="report folder")
    p.add_argument("--seed", type=int, default=1, help="random seed, >= 0")
    p.add_argument("--force", action="store_true", help="overwrite an existing report")
    p.add_argument("--only-paper", action="store_true", help="skip the run without static aberrations")
    args = p.parse_args(argv)
    runs = [(PAPER, Path(args.out))]
    if not args.only_paper:
        runs.append((NO_STATIC, Path(args.out) / "no_static"))
    for config, out in runs:
        config = config.relative_to(Path.cwd()) if config.is_relative_to(Path.cwd()) else config
        code = cli_main(["simulate", str(config), "--out", str(out), "--seed", str(args.seed)]
                        + (["--force"] if args.force else []))
        if code:
            return code
    return 0


if __name__ == "__main__":
    sys.exit(main())
