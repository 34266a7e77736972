"""``fastscc-ctrl simulate``: the FAST closed loop on the SCC simulator (paper figures 5 and 6)."""

import sys
from pathlib import Path

from ._common import SEED_HELP, add_common_options, command_line, nonnegative_int, positive_int, print_json

__all__ = ["add_parser", "run", "output_files"]


def add_parser(subparsers):
    """Add the ``simulate`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From the top-level parser.
    """
    p = subparsers.add_parser(
        "simulate",
        help="closed-loop SCC simulation: calibration, open-loop telemetry, gain map, closed loops",
        description="Daytime calibration -> open loop (telemetry FITS) -> gain map (as 'fastscc-ctrl gains') "
        "-> closed loops with the constant gains and the optimised map beside the open loop -> 5-sigma "
        "contrasts and photon-noise limits. With --out DIR: DIR/README.md with figures, results.json, "
        "telemetry.fits, the gain maps and images.npz. Progress bars on stderr.",
    )
    p.add_argument("config", metavar="CONFIG.toml",
                   help="simulation parameters (sims/configs/paper.toml, sims/configs/quick.toml)")
    p.add_argument("--out", metavar="DIR", help="write the report and data files into DIR")
    p.add_argument("--seed", type=nonnegative_int, default=1, help=SEED_HELP)
    p.add_argument("--threads", type=positive_int, metavar="N",
                   help="threads for the images, photon noise and reconstructions of a frame's loops, an "
                   "integer >= 1 (default: the CPUs this process may use, or OMP_NUM_THREADS where set); the results do "
                   "not depend on it")
    add_common_options(p, json_help="print the results as one JSON object (contrast_dh, photon_noise_limit, "
                       "n_frames, wall_s, ...)", force_help="overwrite existing files in --out")
    p.set_defaults(func=run)


def output_files(config):
    """Files ``simulate --out`` writes for a configuration.

    Parameters
    ----------
    config : SimulationConfig

    Returns
    -------
    list of str
    """
    from ..report.closed_loop import report_files

    return list(report_files(config)) + list(config.data_files)


def run(args):
    """Run the simulation, print the summary, write the report (all files or none).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments.

    Returns
    -------
    int
        0 on success.
    """
    from ..studies.closed_loop import JSON_KEYS, SimulationConfig, jsonable, simulate, write_outputs

    config = SimulationConfig.from_toml(args.config)
    if args.out:
        from ..report._files import check_report_dir, staged_dir
        from ..report.closed_loop import closed_loop_markdown, write_closed_loop_figures

        names = output_files(config)
        check_report_dir(args.out, names, args.force)  # before any work
        with staged_dir(args.out, names, args.force) as tmp:
            summary, data = simulate(config, args.seed, tmp, progress=True, threads=args.threads)
            write_outputs(tmp, summary, data)
            write_closed_loop_figures(tmp, summary, data, config)
            (tmp / "README.md").write_text(closed_loop_markdown(summary, config, command_line(args),
                                                               data["load_average"]))
    else:
        summary, _ = simulate(config, args.seed, None, progress=True, threads=args.threads)
    summary = jsonable(summary)
    if args.json:
        print_json({k: summary[k] for k in JSON_KEYS})
    else:
        c, lim = summary["contrast_dh"], summary["photon_noise_limit"]
        for name in c:
            sys.stdout.write(f"{name:22s} 5-sigma contrast {c[name]:.3e}   photon-noise limit {lim[name]:.3e}\n")
        where = f"; wrote {Path(args.out) / 'README.md'}" if args.out else ""
        sys.stdout.write(f"wall time {summary['wall_s']:.1f} s{where}\n")
    return 0
