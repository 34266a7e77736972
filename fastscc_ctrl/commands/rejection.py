"""``fastscc-ctrl rejection``: empirical |H_rej|^2 from open- and closed-loop telemetry."""

import sys

import numpy as np

from ..psd import welch_dof
from ..rejection import empirical_rejection, fit_rejection
from ..telemetry import load_telemetry
from ._common import (add_common_options, command_line, nonnegative_float, positive_float, positive_int,
                      print_json, read_controller_option, unit_interval_leak)
from .gains import gain_or_file

__all__ = ["add_parser", "run"]


def add_parser(subparsers):
    """Add the ``rejection`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From the top-level parser (:func:`fastscc_ctrl.cli.build_parser`).
    """
    p = subparsers.add_parser(
        "rejection", help="empirical rejection PSD_CL/PSD_OL and a fit of the loop delay",
        description="Gerard et al. 2018 eq. 3: |H_rej|^2 = PSD_CL/PSD_OL per mode and its median; "
        "least-squares fit (on the log) of the delay and a gain scale.")
    p.add_argument("--open-loop", required=True, metavar="OL", help="open-loop telemetry")
    p.add_argument("--closed-loop", required=True, metavar="CL", help="closed-loop telemetry")
    p.add_argument("--gain", type=gain_or_file, metavar="G|FILE",
                   help="closed-loop gain, or an integrator or leaky-integrator gain map (a "
                   "per-mode controller file; the fit has no filter controllers); default the "
                   "closed-loop file's GAIN")
    p.add_argument("--leak", type=unit_interval_leak, default=1.0,
                   help="closed-loop leak, in (0, 1] (a leaky map's own leaks win)")
    p.add_argument("--ts", type=positive_float, help="frame period (s), > 0 (or TS in the file)")
    p.add_argument("--delay", type=nonnegative_float, help="nominal delay (s), shown beside the fit")
    p.add_argument("--model", choices=("discrete", "hybrid"), default="discrete",
                   help="model fitted (discrete: exact for frame-sampled telemetry)")
    p.add_argument("--no-gain-scale", action="store_true", help="fit the delay only")
    p.add_argument("--max-delay", type=positive_float, help="delay search bound (s), > 0 (default 10 ts)")
    p.add_argument("--nperseg", type=positive_int, default=256,
                   help="Welch segment length (frames), >= 1 (default 256)")
    p.add_argument("--combine", choices=("sum", "amplitude"), default="sum",
                   help="PSD of a cos/sin pair: PSD(cos)+PSD(sin) (default), or PSD of the amplitude")
    add_common_options(p, json_help="print the fit and the median rejection curve as one JSON object",
                       report_help="write DIR/rejection.md with a figure",
                       force_help="overwrite existing report files")
    p.set_defaults(func=run)


def run(args):
    """Estimate, fit, print (and report).

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments (with ``argv``, set by :func:`fastscc_ctrl.cli.main`).

    Returns
    -------
    int
        Exit code, 0 on success.
    """
    ol, cl = load_telemetry(args.open_loop), load_telemetry(args.closed_loop)
    if ol.mode_shape != cl.mode_shape or isinstance(ol.series, tuple) != isinstance(cl.series, tuple):
        raise ValueError(f"--closed-loop {args.closed_loop} holds {_layout(cl)}, --open-loop {args.open_loop} "
                         f"{_layout(ol)}: give two records of the same modes")
    ts = args.ts or ol.ts or cl.ts
    if ts is None:
        raise ValueError("--ts: the frame period is required (> 0 s) and the files have no TS")
    gain, leak = (args.gain if args.gain is not None else cl.gain), args.leak
    if gain is None:
        raise ValueError("--gain: the closed-loop gain is required and the file has no GAIN")
    if not isinstance(gain, str) and not gain > 0:
        raise ValueError(f"--gain must be > 0 (a closed loop), got {gain}")
    if isinstance(gain, str):
        cf = read_controller_option(gain, "--gain", cl.mode_shape, ts)
        if cf.control == "filter":
            raise ValueError(f"--gain {gain}: holds filter controllers (CONTROL = filter); the "
                             "rejection fit models integrator and leaky-integrator loops only: give "
                             "a gain or a gain map")
        leak = leak if cf.control == "integrator" else cf.controller.leak
        gain = np.asarray(cf.controller.gain, dtype=float)
        gain, leak = np.ravel(gain), np.ravel(np.broadcast_to(leak, np.shape(gain)))
    f, ratio, median = empirical_rejection(ol.series, cl.series, ts, args.nperseg, args.combine)
    if ol.ts and cl.ts and abs(ol.ts / cl.ts - 1) > 1e-9:
        raise ValueError(f"open- and closed-loop files have different TS ({ol.ts} and {cl.ts} s)")
    n_seg = (min(ol.n_frames, cl.n_frames) - args.nperseg) // (args.nperseg // 2) + 1
    fit = fit_rejection(f, ratio, ts, gain, leak, args.model, not args.no_gain_scale, args.max_delay,
                        dof=welch_dof(n_seg))
    out = {"ts": ts, "gain": gain if np.ndim(gain) == 0 else "map", "model": args.model,
           "delay_fit_s": fit.delay_s, "gain_scale": fit.gain_scale,
           "residual_db": fit.residual_db, "residual_db_modes": fit.residual_db_modes,
           "robust_residual_db": fit.robust_residual_db,
           "expected_residual_db": fit.expected_residual_db, "n_modes_fitted": fit.n_modes,
           "delay_nominal_s": args.delay, "n_modes": int(ratio.shape[1]),
           "frequencies_hz": f, "rejection_median": median}
    if args.report:
        from ..report.rejection import write_rejection_report

        write_rejection_report(f, ratio, fit, ts, gain, leak, args.report, args.delay,
                               force=args.force, command=command_line(args))
    if args.json:
        print_json(out)
    else:
        sys.stdout.write(f"fitted delay {fit.delay_s * 1e3:.4f} ms, gain scale {fit.gain_scale:.4f}, "
                         f"residual {fit.residual_db:.3f} dB rms, {fit.robust_residual_db:.3f} dB robust "
                         f"(median curve; {fit.expected_residual_db:.3f} dB expected from estimation "
                         "noise), "
                         f"{fit.residual_db_modes:.3f} dB (per mode), {fit.n_modes} of "
                         f"{ratio.shape[1]} modes fitted (gain > 0)\n")
    return 0


def _layout(tel):
    """A record's modes in words, for the mismatch message."""
    return f"{'(cos, sin) pairs' if isinstance(tel.series, tuple) else 'modes'} {tel.mode_shape}"
