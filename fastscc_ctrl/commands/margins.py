"""``fastscc-ctrl margins``: stability and margins of integrator / leaky loops, or of every
mode's loop of a per-mode controller file (``--controllers FILE``)."""

import sys

import numpy as np

from ..controllers import as_controller
from ..gainmap import FLAG_LOW_SNR, FLAG_MARGIN_BOUND, FLAG_MASKED, FLAG_NO_SIGNAL, FLAG_SWITCHED_OFF
from ..loop import DEFAULT_MODEL, LoopModel, Plant
from ..margins import margins
from ._common import (add_common_options, command_line, controller_file, nonnegative_float,
                      positive_float, print_json, read_controller_option, unit_interval_leak)

__all__ = ["add_parser", "run", "build_loops", "loop_records", "file_loops", "file_records",
           "NOT_MARGINS_WHEN_UNSTABLE", "DEFAULTS"]

#: Record fields that are not stability margins of an unstable loop (shown as null / "—").
NOT_MARGINS_WHEN_UNSTABLE = ("phase_margin_deg", "delay_margin_s", "modulus_margin", "modulus_margin_hz")
#: The loops without ``--controllers``: the paper's case.
DEFAULTS = {"ts": 0.004, "delay": 0.001, "gain": (0.2, 1.1), "model": "both"}
#: Names of the gain-map FLAGS bits in the ``--controllers`` summary.
_FLAG_NAMES = ((FLAG_MASKED, "masked"), (FLAG_LOW_SNR, "low SNR"), (FLAG_NO_SIGNAL, "no signal"),
               (FLAG_SWITCHED_OFF, "switched off"), (FLAG_MARGIN_BOUND, "margin-bounded"))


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
        "g = 0.2 and 1.1, both models). With --controllers FILE: every mode's loop of a gain "
        "map or of synthesised controllers, at the file's TS, DELAY and MODEL unless given.")
    p.add_argument("--ts", type=positive_float,
                   help="frame period T_s (s), > 0 (default 0.004, or the --controllers file's TS)")
    p.add_argument("--delay", type=nonnegative_float,
                   help="loop delay tau (s), >= 0 (default 0.001, or the --controllers file's DELAY)")
    p.add_argument("--gain", type=nonnegative_float, nargs="+",
                   help="one or more loop gains, >= 0 (default 0.2 1.1; not with --controllers)")
    p.add_argument("--leak", type=unit_interval_leak, default=None,
                   help="leak factor in (0, 1] (default: pure integrator; not with --controllers)")
    p.add_argument("--model", choices=("hybrid", "discrete", "both"),
                   help="loop model: hybrid (the paper's), discrete (exact sampled loop) or both "
                   "(default both; with --controllers the file's MODEL)")
    p.add_argument("--controllers", type=controller_file, metavar="FILE",
                   help="the margins of every mode's loop of a per-mode controller file: a gain "
                   "map (.fits, .json, .npy, .npz) or synthesised controllers (.fits, .json); "
                   "the gains as stored (controller gains, without the file's optical gain)")
    add_common_options(p, json_help="print a JSON list, one object per (model, gain), or per "
                       "(model, mode) with --controllers",
                       report_help="write DIR/margins.md with figures (not with --controllers)",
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
    model = args.model or DEFAULTS["model"]
    models = ("hybrid", "discrete") if model == "both" else (model,)
    gain = DEFAULTS["gain"] if args.gain is None else args.gain
    ts = DEFAULTS["ts"] if args.ts is None else args.ts
    delay = DEFAULTS["delay"] if args.delay is None else args.delay
    ctrl = as_controller(np.asarray(gain, dtype=float), args.leak)
    return [LoopModel(Plant(ts, delay, model), ctrl) for model in models]


def file_loops(args):
    """The controller file of ``--controllers`` and one LoopModel of its modes per model.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed ``margins`` arguments (``controllers``, ``ts``, ``delay``, ``model``; ``gain``
        and ``leak`` must be unset).

    Returns
    -------
    cf : fastscc_ctrl.controller_file.ControllerFile
        The file read.
    loops : list of LoopModel
        One loop per model, its controller in the file's mode layout; T_s and tau are the
        file's unless ``--ts`` / ``--delay`` are given, the model the file's MODEL unless
        ``--model`` is.

    Raises
    ------
    ValueError
        With ``--gain`` or ``--leak``, or without a frame period or delay in the file or
        on the command line.
    """
    if args.gain is not None or args.leak is not None:
        raise ValueError("--gain and --leak set integrator loops; with --controllers the "
                         "controllers are the file's")
    cf = read_controller_option(args.controllers, "--controllers")
    plant = cf.plant
    ts = args.ts if args.ts is not None else (plant.ts if plant else None)
    if ts is None:
        raise ValueError(f"--ts: {args.controllers} records no frame period (TS); pass --ts (s, > 0)")
    delay = args.delay if args.delay is not None else (plant.delay if plant else None)
    if delay is None:
        raise ValueError(f"--delay: {args.controllers} records no loop delay (DELAY); pass --delay "
                         "(s, >= 0)")
    model = args.model or (plant.model if plant else DEFAULT_MODEL)
    models = ("hybrid", "discrete") if model == "both" else (model,)
    return cf, [LoopModel(Plant(ts, delay, m), cf.controller) for m in models]


def file_records(cf, loops):
    """Margin records of every (model, mode) of a controller file, as ``--json`` prints them.

    Parameters
    ----------
    cf : fastscc_ctrl.controller_file.ControllerFile
        The file read.
    loops : list of LoopModel
        As from :func:`file_loops`.

    Returns
    -------
    list of dict
        Per loop, in the C order of the mode layout: :func:`loop_records` with ``mode`` (the
        index in the mode layout) and the file's ``flags`` (gain maps: FLAGS) or
        ``fallback`` (synthesised controllers: FALLBACK) of that mode.
    """
    shape = cf.mode_shape
    key = "fallback" if cf.flags.dtype == bool else "flags"
    flags = cf.flags.ravel().tolist()
    out = []
    for loop in loops:
        for i, r in enumerate(loop_records([loop])):
            out.append({"model": r.pop("model"), "mode": [int(k) for k in np.unravel_index(i, shape)],
                        **r, key: flags[i]})
    return out


def _worst(records, on, name, pick):
    """'value [i,j]' of the smallest (pick=min) or largest finite ``name`` over ``on``."""
    vals = [(r[name], r["mode"]) for r, keep in zip(records, on) if keep and r[name] is not None]
    if not vals:
        return "-"
    v, mode = pick(vals, key=lambda t: t[0])
    return f"{v:.4g} [{','.join(map(str, mode))}]"


def _print_file_summary(cf, loops, records, stream):
    n = int(np.prod(cf.mode_shape))
    on = cf.controlled.ravel().tolist()
    kind = {"integrator": "integrators", "leaky": "leaky integrators",
            "filter": "filter controllers"}[cf.control]
    head = (f"{cf.path}: {n} modes in the layout {cf.mode_shape}, {kind}, {sum(on)} controlled; "
            f"T_s = {loops[0].ts * 1e3:g} ms, tau = {loops[0].delay * 1e3:g} ms")
    if cf.flags.dtype == bool:
        head += f"; {int(cf.flags.sum())} fallback"
    else:
        counts = [f"{int(np.count_nonzero(cf.flags & bit))} {name}" for bit, name in _FLAG_NAMES
                  if np.any(cf.flags & bit)]
        head += f"; flags: {', '.join(counts)}" if counts else ""
    stream.write(head + "\n")
    cols = ("model", "modes", "controlled", "stable", "min_phase_margin_deg", "min_gain_margin",
            "min_modulus_margin", "max_noise_gain")
    stream.write("  ".join(cols) + "\n")
    unstable = []
    for k, loop in enumerate(loops):
        recs = records[k * n:(k + 1) * n]
        stable = [r["stable"] for r in recs]
        unstable += [(loop.model, r["mode"]) for r in recs if not r["stable"]]
        stream.write("  ".join([loop.model, str(n), str(sum(on)), str(sum(s for s, o in zip(stable, on) if o)),
                                _worst(recs, on, "phase_margin_deg", min), _worst(recs, on, "gain_margin", min),
                                _worst(recs, on, "modulus_margin", min), _worst(recs, on, "noise_gain", max)])
                     + "\n")
    if unstable:
        shown = ", ".join(f"{m} [{','.join(map(str, i))}]" for m, i in unstable[:8])
        stream.write(f"unstable loops: {len(unstable)} ({shown}{', ...' if len(unstable) > 8 else ''}); "
                     "no phase, delay or modulus margin for them\n")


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
    if args.controllers:
        if args.report:
            raise ValueError("--report: not with --controllers (one curve per mode); use --json")
        cf, loops = file_loops(args)
        records = file_records(cf, loops)
        og = cf.meta.get("optical_gain", 1.0)
        if "optical_gain_map" in cf.meta or og != 1.0:
            sys.stderr.write(f"fastscc-ctrl margins: note: {args.controllers} records an optical "
                             f"gain (OPTGAIN {og:g}{', per mode' if 'optical_gain_map' in cf.meta else ''}); "
                             "these are the margins of its controller gains as stored, without it\n")
        if args.json:
            print_json(records)
        else:
            _print_file_summary(cf, loops, records, sys.stdout)
        return 0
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
