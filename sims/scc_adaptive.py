"""Adaptive gains (and controllers) in the SCC closed loop: convergence from g = 0.2 and tracking.

The paper's SCC set-up (``sims/configs/paper.toml``) after its 2,000-frame open loop runs 12
blocks of 512 frames (2.05 s each) with the loops closed in lockstep: integrators adapted
after every block (:class:`fastscc_ctrl.adaptive.GainAdapter`, from g = 0.2), controllers
re-synthesised after every block (:class:`fastscc_ctrl.adaptive.ControllerAdapter`), the
fixed open-loop-optimised map and g = 1.1. The wind doubles at block 4, the star is 1.5 mag
fainter from block 8 (:class:`fastscc_ctrl.studies.adaptive.AdaptiveScenario`'s defaults;
49 s of frozen flow, within the 51 s the largest screen covers at 10 m/s). Writes
``reports/adaptive/scc/`` (README.md, adaptive_scc.png, results.json); refuses to replace
an existing report without ``--force``.

Usage::

    python sims/scc_adaptive.py [--out reports/adaptive/scc] [--seed 1] [--quick] [--force]

About ten minutes on 2 cores (``--quick``: the 16 x 16-actuator configuration, 9 blocks of
256 frames, under a minute).
"""

import argparse
import json
import sys
from pathlib import Path

from fastscc_ctrl.report._files import check_report_dir
from fastscc_ctrl.report.scc_adaptive import REPORT_FILES, write_scc_adaptive_report
from fastscc_ctrl.studies.adaptive import AdaptiveScenario, simulate_adaptive
from fastscc_ctrl.studies.closed_loop import SimulationConfig

CONFIGS = Path(__file__).resolve().parent / "configs"


def main(argv=None):
    """Run the scenario and write the report.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default: ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code.
    """
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="reports/adaptive/scc", help="report folder")
    p.add_argument("--seed", type=int, default=1, help="random seed, >= 0")
    p.add_argument("--quick", action="store_true", help="the small configuration (sims/configs/quick.toml)")
    p.add_argument("--force", action="store_true", help="replace an existing report")
    p.add_argument("--summary-only", action="store_true",
                   help="only redraw the figure and README from the report's results.json")
    args = p.parse_args(argv)
    if args.seed < 0:
        sys.stderr.write(f"--seed must be an integer >= 0, got {args.seed}\n")
        return 2
    if args.summary_only:
        source = Path(args.out) / "results.json"
        if not source.is_file():
            sys.stderr.write(f"sims/scc_adaptive.py: --summary-only needs {source} (a report folder this script "
                             "wrote), not found\n")
            return 2
        result = json.loads(source.read_text())
        write_scc_adaptive_report(args.out, result, _command(args, result["seed"]), force=True,
                                  setup=_setup(args))
        sys.stdout.write(f"rewrote {Path(args.out) / 'README.md'}\n")
        return 0
    try:
        check_report_dir(args.out, REPORT_FILES, args.force)
    except (FileExistsError, ValueError) as exc:
        from fastscc_ctrl._atomic import OutputExistsError

        if isinstance(exc, OutputExistsError):  # its own text names force=True, for Python callers
            exc = f"{exc.path} exists; pass --force to overwrite it"
        sys.stderr.write(f"sims/scc_adaptive.py: {exc}\n")
        return 2
    if args.quick:
        config = SimulationConfig.from_toml(CONFIGS / "quick.toml")
        scenario = AdaptiveScenario(block_frames=256, n_blocks=9, nperseg=64, wind_change_block=3,
                                    star_change_block=6, controllers=True)
    else:
        config = SimulationConfig.from_toml(CONFIGS / "paper.toml")
        scenario = AdaptiveScenario(controllers=True)
    result = simulate_adaptive(config, scenario, args.seed, progress=True)
    write_scc_adaptive_report(args.out, result, _command(args, args.seed), force=args.force, setup=_setup(args))
    sys.stdout.write(f"wrote {Path(args.out) / 'README.md'} ({result['wall_s']:.0f} s)\n")
    return 0


def _setup(args):
    """The configuration file the run uses, as the report names it."""
    return "sims/configs/quick.toml" if args.quick else "sims/configs/paper.toml"


def _command(args, seed):
    """The command line that makes the report (its provenance line)."""
    return ("python sims/scc_adaptive.py" + (" --quick" if args.quick else "")
            + (f" --seed {seed}" if seed != 1 else "") + " --force")


if __name__ == "__main__":
    sys.exit(main())
