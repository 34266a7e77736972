"""``fastscc-ctrl margins``: stability and margins of integrator / leaky loops."""

import sys

import numpy as np

from ..controllers import as_controller
from ..loop import LoopModel, Plant
from ..margins import margins
from ._common import (add_common_options, command_line, nonnegative_float, positive_float,
                      print_json, unit_interval_leak)

__all__ = ["add_parser", "run", "build_loops", "loop_records", "NOT_MARGINS_WHEN_UNSTABLE"]

#: Record fields that are not stability margins of an unstable loop (shown as null / "—").
NOT_MARGINS_WHEN_UNSTABLE = ("phase_margin_deg", "delay_margin_s", "modulus_margin", "modulus_margin_hz")


def add_parser(subparsers):
    """Add the ``margins`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From the top-level parser (:func:`fastscc_ctrl.cli.build_parser`).
    """
    p = subparsers.add_parser(
        "margins", help="stability margins of integrator or leaky-integrator loops",
        description="Phase, gain, delay and modulus margins, maximum stable gain, correction "
        "bandwidth and noise gain. Defaults: the paper's case (T_s = 4 ms, tau = 1 ms, "
        "g = 0.2 and 1.1, both models).")
    p.add_argument("--ts", type=positive_float, default=0.004, help="frame period T_s (s), > 0")
    p.add_argument("--delay", type=nonnegative_float, default=0.001, help="loop delay tau (s), >= 0")
    p.add_argument("--gain", type=nonnegative_float, nargs="+", default=[0.2, 1.1],
                   help="one or more loop gains, >= 0")
    p.add_argument("--leak", type=unit_interval_leak, default=None,
                   help="leak factor in (0, 1] (default: pure integrator)")
    p.add_argument("--model", choices=("hybrid", "discrete", "both"), default="both",
                   help="loop model: hybrid (the paper's), discrete (exact sampled loop) or both "
                   "(default)")
    add_common_options(p, json_help="print a JSON list, one object per (model, gain)",
                       report_help="write DIR/margins.md with figures",
                       force_help="overwrite existing report files")
    p.set_defaults(func=run)


def build_loops(args):
    """One LoopModel (holding all gains) per requested model.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``margins`` arguments (``ts``, ``delay``, ``gain``, ``leak``, ``model``).

    Returns
    -------
    list of LoopModel
        One loop per model, each holding the vector of gains.
    """
    models = ("hybrid", "discrete") if args.model == "both" else (args.model,)
    ctrl = as_controller(np.asarray(args.gain, dtype=float), args.leak)
    return [LoopModel(Plant(args.ts, args.delay, model), ctrl) for model in models]


def loop_records(loops):
    """Margin records of every (model, gain), as printed and reported.

    For an unstable loop the phase, delay and modulus margins of its frequency response are
    not stability margins (the Nyquist curve already encircles -1), so they are ``None``; its
    gain margin (< 1) stays: the factor by which the gain must shrink for stability.

    Parameters
    ----------
    loops : list of LoopModel
        As from :func:`build_loops`.

    Returns
    -------
    list of dict
        :meth:`Margins.to_records` of each loop, in order.
    """
    records = [r for loop in loops for r in margins(loop).to_records(loop)]
    for r in records:
        if not r["stable"]:
            r.update(dict.fromkeys(NOT_MARGINS_WHEN_UNSTABLE))
    return records


def _print_table(records, stream):
    cols = [("model", "{}"), ("gain", "{:.4g}"), ("stable", "{}"), ("phase_margin_deg", "{:.3f}"),
            ("crossover_hz", "{:.3f}"), ("gain_margin", "{:.4f}"), ("gain_margin_db", "{:.3f}"),
            ("delay_margin_s", "{:.3e}"), ("modulus_margin", "{:.4f}"),
            ("max_stable_gain", "{:.4f}"), ("correction_bandwidth_hz", "{:.3f}"),
            ("noise_gain", "{:.4f}")]
    stream.write("  ".join(name for name, _ in cols) + "\n")
    for r in records:
        stream.write("  ".join("-" if r[n] is None else fmt.format(r[n]) for n, fmt in cols) + "\n")
    if not all(r["stable"] for r in records):
        stream.write("unstable loops: no phase, delay or modulus margin; a gain margin < 1 is the "
                     "factor that would make the loop stable\n")


def run(args):
    """Compute and print (or write) the margins; exit code 0 even for unstable loops.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments (with ``argv``, set by :func:`fastscc_ctrl.cli.main`).

    Returns
    -------
    int
        Exit code, 0 on success.
    """
    loops = build_loops(args)
    if args.report:
        from ..report.margins import write_margins_report

        records = write_margins_report(loops, args.report, force=args.force,
                                       command=command_line(args), records=loop_records(loops))
    else:
        records = loop_records(loops)
    if args.json:
        print_json(records)
    else:
        _print_table(records, sys.stdout)
    return 0
