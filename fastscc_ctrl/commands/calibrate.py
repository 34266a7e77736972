"""``fastscc-ctrl calibrate``: the paper's figure 4 experiment (daytime SCC calibration)."""

import sys
from pathlib import Path

import numpy as np

from ._common import (SEED_HELP, StageProgress, add_common_options, command_line, nonnegative_int,
                      positive_int, print_json)

__all__ = ["add_parser", "run", "JSON_KEYS"]

#: Keys printed by ``--json`` (more, documented in the report, follow them).
JSON_KEYS = (
    "fringe_visibility",
    "pinhole_to_pupil_intensity",
    "contrast_before",
    "contrast_after",
    "contrast_after_pinhole_blocked",
    "contrast_after_amplitude_fpm",
    "n_modes",
    "calibration_s",
    "frame_ms",
    "reconstruct_us",
)


def add_parser(subparsers):
    """Add the ``calibrate`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From the top-level parser (:func:`fastscc_ctrl.cli.build_parser`).
    """
    p = subparsers.add_parser(
        "calibrate",
        help="SCC daytime calibration and one static correction (paper figure 4)",
        description="Fringe visibility, pinhole-to-pupil intensity, calibration with 5 nm "
        "sine/cosine probes, one correction of the static aberration; the same with the "
        "pinhole blocked and with an opaque mask. No photon noise. About 15-20 s with the "
        "default configuration on 2 cores.",
    )
    p.add_argument("config", nargs="?", metavar="CONFIG.toml",
                   help="SCCConfig parameters (top level or an [scc] table); default: the paper's set-up")
    p.add_argument("--seed", type=nonnegative_int, default=1, help="static aberrations: " + SEED_HELP)
    p.add_argument("--timing-frames", type=positive_int, default=1000,
                   help="frames for the median real-time latency, >= 1")
    add_common_options(p, json_help="print the results as one JSON object",
                       report_help="write DIR/calibration.md with figures",
                       force_help="overwrite existing report files")
    p.set_defaults(func=run)


def run(args):
    """Run the experiment, print the results, optionally write the report.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments (with ``argv``, set by :func:`fastscc_ctrl.cli.main`).

    Returns
    -------
    int
        Exit code, 0 on success.
    """
    from ..scc.config import SCCConfig, load_config
    from ..studies.calibration import figure4_experiment

    if args.config is not None:
        path = Path(args.config)
        if not path.is_file():
            raise FileNotFoundError(f"CONFIG {path}: no such file")
        config = load_config(path)
    else:
        config = SCCConfig()
    if args.report:
        from ..report.calibration import REPORT_FILES, check_report_dir

        check_report_dir(args.report, REPORT_FILES, args.force)
    with StageProgress("fastscc-ctrl calibrate") as progress:  # on standard error
        summary, data = figure4_experiment(config, np.random.default_rng(args.seed), args.timing_frames,
                                           progress=progress)
    if args.report:
        from ..report.calibration import write_calibration_report

        write_calibration_report(args.report, config, summary, data, force=args.force,
                                 command=command_line(args))
    if args.json:
        print_json({k: summary[k] for k in JSON_KEYS} | {k: v for k, v in summary.items() if k not in JSON_KEYS})
    else:
        for k, v in summary.items():
            sys.stdout.write(f"{k:46s} {v:.6g}\n" if isinstance(v, float) else f"{k:46s} {v}\n")
    return 0
