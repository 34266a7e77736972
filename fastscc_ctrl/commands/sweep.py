"""``fastscc-ctrl sweep``: a parameter sweep of a simulator on dask.distributed.

Every grid point (times every seed) is one independent task, run on an embedded
``LocalCluster`` (``--workers`` processes, the default), an existing cluster (``--scheduler
tcp://host:port``) or serially (``--workers 0``). Results go to ``DIR/results.parquet`` (one
row per run) and a report ``DIR/README.md`` with trade-off figures; see
:mod:`fastscc_ctrl.sweep`. The whole grid is checked before any task starts.
"""

import sys
from pathlib import Path

from ._common import add_common_options, command_line, nonnegative_int, positive_int, print_json

__all__ = ["add_parser", "run"]


def add_parser(subparsers):
    """Add the ``sweep`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        The sub-command group of the ``fastscc-ctrl`` parser.
    """
    p = subparsers.add_parser(
        "sweep", help="run a simulator over a parameter grid on dask.distributed",
        description="Run TARGET at every point of a grid (Cartesian product of the --grid "
        "values, times the seeds), each run an independent task on dask.distributed; write "
        "DIR/results.parquet (one row per run: parameters, seed, figures, wall time, error) "
        "and DIR/README.md with trade-off figures. A failed run is recorded, not fatal (exit "
        "code 1 when any failed). Re-running into the same DIR skips the runs already done "
        "(same target, configuration, seed and package version) and re-runs failed ones.")
    p.add_argument("target", metavar="TARGET",
                   help="'demo' (keys: the fields of fastscc_ctrl.demo.DemoConfig, e.g. delay, "
                   "wind_speed, snr_at_1) or 'simulate CONFIG.toml' (keys: the SCC and loop keys "
                   "of the file, without their [scc]/[loop] table: delay, gains, n_actuators, "
                   "...); a CONFIG.toml alone means simulate")
    p.add_argument("config", nargs="?", metavar="CONFIG.toml",
                   help="configuration file of the simulate target")
    p.add_argument("--grid", action="append", default=[], metavar="KEY=V1,V2",
                   help="values of one configuration key (repeat for more keys; a tuple's "
                   "elements separated by '/'); 'seed=1,2,3' sets the seeds")
    p.add_argument("--seeds", type=positive_int, metavar="N",
                   help="run every point with seeds 1..N (default: the target's seed, 1)")
    p.add_argument("--scheduler", metavar="ADDR",
                   help="address of a running dask scheduler (tcp://host:port); default: "
                   "start a LocalCluster on this machine")
    p.add_argument("--workers", type=nonnegative_int, metavar="N",
                   help="worker processes of the local cluster (default: the CPUs, at most "
                   "one per run); 0 runs serially in this process")
    p.add_argument("--out", required=True, metavar="DIR", help="sweep folder (created)")
    add_common_options(p, json_help="print n_runs, n_failed, n_skipped, results (the "
                       "table's path), report and wall_s as JSON",
                       force_help="re-run the runs already done; also write into a folder "
                       "that holds other files")
    p.set_defaults(func=run)


def _target(args):
    """(target name, file) from the TARGET and CONFIG.toml arguments."""
    if args.target.endswith(".toml"):
        if args.config is not None:
            raise ValueError(f"TARGET {args.target}: give 'simulate CONFIG.toml' or a CONFIG.toml "
                             "alone, not two files")
        return "simulate", args.target
    return args.target, args.config


def run(args):
    """Check the grid, run the sweep with a progress bar on stderr, write table and report.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``sweep`` arguments.

    Returns
    -------
    int
        0 when every run succeeded, 1 when some failed (they are in the table).
    """
    from ..report.sweep import write_sweep_report
    from ..sweep import plan_sweep, run_sweep

    name, spec = _target(args)
    if spec is not None and not Path(spec).is_file():
        raise FileNotFoundError(f"{spec}: no such configuration file")
    plan = plan_sweep(name, spec, args.grid, args.seeds)  # every point checked here
    res = run_sweep(plan, args.out, scheduler=args.scheduler, workers=args.workers,
                    force=args.force, progress=True)
    out = Path(args.out)
    label = name + (f" {spec}" if spec else "")
    write_sweep_report(res.table, out, plan.grid, plan.seeds, plan.target.plots, label,
                       res.results, command=command_line(args), n_skipped=res.n_skipped,
                       wall_s=res.wall_s)
    if args.json:
        print_json({"n_runs": res.n_runs, "n_failed": res.n_failed, "n_skipped": res.n_skipped,
                    "results": str(res.results), "report": str(out / "README.md"),
                    "wall_s": res.wall_s})
    else:
        sys.stdout.write(f"wrote {res.results} and {out / 'README.md'}: {res.n_runs} runs, "
                         f"{res.n_failed} failed, {res.n_skipped} skipped as done, "
                         f"{res.wall_s:.1f} s\n")
    if res.n_failed:
        sys.stderr.write(f"fastscc-ctrl sweep: {res.n_failed} of {res.n_runs} runs failed; "
                         f"their errors are in the 'error' column of {res.results}\n")
    return 1 if res.n_failed else 0
