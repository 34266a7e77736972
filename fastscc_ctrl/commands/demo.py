"""``fastscc-ctrl demo``: the whole job on the paper's defaults, written as a report."""

import sys
from pathlib import Path

from ._common import SEED_HELP, add_common_options, command_line, nonnegative_int, print_json

__all__ = ["add_parser", "run"]

_STEPS = ("margins", "open-loop telemetry", "gain map", "closed loop", "closed loop",
          "closed loop", "empirical rejection", "report")


def add_parser(subparsers):
    """Add the ``demo`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From the top-level parser (:func:`fastscc_ctrl.cli.build_parser`).
    """
    p = subparsers.add_parser(
        "demo", help="run the whole FAST gain-optimisation job on built-in defaults",
        description="Margins -> open-loop telemetry -> gain map (FITS) -> closed loops with "
        "g = 0.2, 1.1 and the map -> residuals -> empirical rejection with a delay fit; "
        "writes DIR/README.md with figures.")
    p.add_argument("--out", default="fastscc_demo", help="report folder (default ./fastscc_demo)")
    p.add_argument("--seed", type=nonnegative_int, default=1, help=SEED_HELP)
    add_common_options(p, json_help="print a JSON summary", force_help="overwrite an existing report")
    p.set_defaults(func=run)


def run(args):
    """Run the demo with a progress bar on stderr and write the report.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments (with ``argv``, set by :func:`fastscc_ctrl.cli.main`).

    Returns
    -------
    int
        Exit code, 0 on success.
    """
    from .._progress import progress_bar
    from ..demo import run_demo
    from ..report._files import check_report_dir
    from ..report.demo import DEMO_FILES, write_demo_report

    out = Path(args.out)
    check_report_dir(out, DEMO_FILES, args.force)  # refuse an existing report before any work
    with progress_bar(len(_STEPS), "fastscc-ctrl demo", "step") as bar:  # a bar, or lines in a log
        def step(label):
            bar.set_postfix_str(label)
            bar.update(1)

        result = run_demo(seed=args.seed, progress=step)
        info = write_demo_report(result, out, force=args.force,
                                 command=command_line(args))
        step("report")
    if args.json:
        print_json(info)
    else:
        rv = info["residual_variance"]
        sys.stdout.write(f"wrote {out / 'README.md'}: residual variance (nm^2/mode) "
                         + ", ".join(f"{k} {v:.3f}" for k, v in rv.items())
                         + (f"; delay fit {info['delay_fit_s'] * 1e3:.4f} ms\n"
                            if info["delay_fit_s"] is not None
                            else f"; no delay fit ({info['rejection_error']})\n"))
    return 0
