"""``fastscc-ctrl synthesize``: per-mode controllers beyond the integrator, from telemetry."""

import argparse
import sys

import numpy as np

from .._atomic import check_writable
from ..controllers import Integrator
from ..design import METHODS, design_controllers
from ..loop import LoopModel, Plant
from ..science import spectra_from_telemetry
from ..psd import DEFAULT_TAPERS
from ..spectra import Estimator
from ..synthesis import SynthesisSpec
from ..dropouts import DEFAULT_MAX_GAP, DROPOUT_MODES, fill_series
from ..telemetry import FITS_SUFFIXES, load_telemetry
from ._common import (add_common_options, command_line, float_in, nonnegative_float,
                      positive_float, positive_int, print_json)
from .gains import closed_loop_controller, gain_or_file

__all__ = ["add_parser", "run", "order_type"]


def order_type(text):
    """Parse the FIR order, an integer in [1, 256] (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    int
    """
    value = positive_int(text)
    if value > 256:
        raise argparse.ArgumentTypeError(f"must be an integer in [1, 256], got {text}")
    return value


def add_parser(subparsers):
    """Add the ``synthesize`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From the top-level parser (:func:`fastscc_ctrl.cli.build_parser`).
    """
    p = subparsers.add_parser(
        "synthesize", help="a controller per mode beyond the integrator (LQG, Youla) from telemetry",
        description="Per mode, from the telemetry: LQG (the Kalman controller of the mode's "
        "maximum-likelihood AR(1)/AR(2) + noise model, which reaches the model's limit) or "
        "Youla synthesis (C = Q / (1 - P Q), Q = Q_0 + FIR(order), minimising paper eq. 2 or "
        "the within-frame residual on the measured PSD), or the optimal integrator; every "
        "loop meets the modulus margin. --method auto (default): LQG where the fitted model "
        "explains the record (Bartlett's cumulative-periodogram test), Youla where not, kept "
        "only where better by more than its standard error. Writes b, a of C(z) in powers of "
        "z^-1, each loop checked stable with its margins first.")
    p.add_argument("telemetry", help="open-loop (or closed-loop, GAIN > 0) telemetry: .npy, .npz, FITS")
    p.add_argument("--ts", type=positive_float, help="frame period (s), > 0 (or TS in the file)")
    p.add_argument("--delay", type=nonnegative_float, help="loop delay (s), >= 0 (or DELAY in the file)")
    p.add_argument("--method", choices=METHODS, default="auto",
                   help="lqg: the fitted model's Kalman controller everywhere; youla: the FIR "
                   "synthesis on the measured PSD; auto (default): LQG where the model passes "
                   "the cumulative-periodogram test, Youla where not (with --objective science: "
                   "Youla; lqg minimises the frame residual only)")
    p.add_argument("--order", type=order_type, default=8,
                   help="FIR taps of the Youla parameter, an integer in [1, 256] (default 8)")
    p.add_argument("--min-modulus-margin", type=float_in(0.0, 1.0, low_open=True, high_open=True),
                   default=0.5, help="required modulus margin min|1 + H_OL|, in (0, 1) (default "
                   "0.5: gain margin >= 2, phase margin >= 29 deg)")
    p.add_argument("--max-noise-gain", type=positive_float,
                   help="optional bound on |H_n(f)| on the grid, > 0")
    p.add_argument("--no-integral-action", action="store_true",
                   help="let the optimum drop the integrator's pole at z = 1 (by default "
                   "H_rej(0) = 0 is kept: static aberrations are always corrected)")
    p.add_argument("--objective", choices=("frame", "science"), default="frame",
                   help="frame-averaged residual (paper eq. 2, default) or within-frame residual "
                   "(science image)")
    p.add_argument("--nperseg", type=positive_int,
                   help="Welch PSD with this segment length (frames, even, >= 8; 256: the "
                   "paper's); default: whole-record sine multitaper, the package's estimator")
    p.add_argument("--tapers", type=positive_int, default=DEFAULT_TAPERS,
                   help=f"sine tapers of the multitaper PSD, in [1, 64] (default {DEFAULT_TAPERS})")
    p.add_argument("--closed-loop-gain", type=gain_or_file, metavar="G|FILE",
                   help="the telemetry is closed-loop with this integrator gain, or with the "
                   "controllers of a per-mode controller file (gain map, or synthesised "
                   "controllers) in its mode layout (default: the file's GAIN if > 0, else open "
                   "loop); rebuilt into pseudo open loop")
    p.add_argument("--dropouts", choices=DROPOUT_MODES, default="error",
                   help="NaN/inf samples: an error (default) or 'fill': gaps of at most --max-gap "
                   "frames interpolated linearly (as gains does)")
    p.add_argument("--max-gap", type=positive_int, default=DEFAULT_MAX_GAP,
                   help=f"longest gap --dropouts fill repairs (frames, default {DEFAULT_MAX_GAP})")
    p.add_argument("--out", help="controllers: .fits (table) or .json")
    add_common_options(p, json_help="print a JSON object: n_modes, order, methods, limit_total, "
                       "model_cost_total, modes (b, a, method, predicted_cost, integrator_cost, "
                       "limit, model_cost, model_cost_se, model, modulus_margin, ...)",
                       report_help="write DIR/synthesis.md with figures",
                       force_help="overwrite existing output files")
    p.set_defaults(func=run)


def run(args):
    """Synthesise, check and write the controllers; nothing is written unless all pass.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments (with ``argv``, set by :func:`fastscc_ctrl.cli.main`).

    Returns
    -------
    int
        Exit code, 0 on success.
    """
    if args.out is not None:
        if not args.out.lower().endswith(FITS_SUFFIXES[:3] + (".json",)):
            raise ValueError(f"--out must end in .fits or .json, got {args.out!r}")
        check_writable(args.out, args.force)
    if args.report:
        from ..report._files import check_report_dir
        from ..report.synthesis import REPORT_FILES

        check_report_dir(args.report, REPORT_FILES, args.force)
    tel = load_telemetry(args.telemetry)
    series = fill_series(tel.series, args.max_gap)[0] if args.dropouts == "fill" else tel.series
    ts = args.ts if args.ts is not None else tel.ts
    if ts is None or not ts > 0:
        raise ValueError("--ts: the frame period is required (> 0 s) and the file has none")
    delay = args.delay if args.delay is not None else tel.delay
    if delay is None or not delay >= 0:
        raise ValueError("--delay: the loop delay is required (>= 0 s) and the file has none")
    if args.nperseg is not None and (args.nperseg % 2 or args.nperseg < 8 or args.nperseg > tel.n_frames):
        raise ValueError(f"--nperseg must be an even number in [8, {tel.n_frames}] (the record's "
                         f"frames), got {args.nperseg}")
    if not 1 <= args.tapers <= 64:
        raise ValueError(f"--tapers must be in [1, 64], got {args.tapers}")
    g_cl = args.closed_loop_gain if args.closed_loop_gain is not None else (tel.gain or None)
    plant = Plant(ts, delay)
    if isinstance(g_cl, str):  # any per-mode controller of a file
        recorded = LoopModel(plant, closed_loop_controller(g_cl, "--closed-loop-gain", 1.0,
                                                           tel.mode_shape, ts))
    else:
        recorded = LoopModel(plant, Integrator(g_cl)) if g_cl else plant
    estimator = Estimator(args.nperseg, args.tapers)
    spectra = spectra_from_telemetry(series, recorded, estimator=estimator)
    spec = SynthesisSpec(args.order, args.min_modulus_margin, args.max_noise_gain,
                         args.objective, integral_action=not args.no_integral_action)
    result = design_controllers(series, recorded, spectra, spec, args.method)
    # every loop checked before anything is written (synthesize falls back to the integrator
    # for a mode that fails, so a failure here is a bug, never a silent bad file)
    active = np.any(result.controller.b != 0, axis=1)
    bad = active & ~(result.modulus_margin >= spec.min_modulus_margin * (1 - 1e-9))
    if bad.any():
        raise ValueError(f"{int(bad.sum())} synthesised loops fail the modulus margin "
                         f"{spec.min_modulus_margin} (e.g. mode {int(np.argmax(bad))})")
    if args.report:
        from ..report.synthesis import write_synthesis_report

        write_synthesis_report(result, spectra, args.report, force=args.force,
                               command=command_line(args))
    if args.out is not None:
        result.write(args.out, force=args.force, mode_shape=tel.mode_shape,
                     provenance={"psd_method": estimator.method, "nperseg": estimator.nperseg,
                                 "n_tapers": estimator.n_tapers if estimator.nperseg is None else None,
                                 "command": command_line(args)})
    if args.json:
        d = result.to_dict()
        d.update(mode_shape=list(tel.mode_shape), out=args.out, estimator=estimator.to_dict(),
                 solve_s_per_mode=result.timing["solve_s_per_mode"])
        print_json(d)
    else:
        gain = 1 - np.sum(result.predicted_cost) / np.sum(result.integrator_cost)
        counts = ", ".join(f"{k} {int(np.sum(result.method == k))}" for k in ("lqg", "youla", "integrator", "off")
                           if np.any(result.method == k))
        limit = ""
        if result.limit is not None:
            det = result.determined
            limit = (f"; on the fitted models {np.sum(result.model_cost):.4g} +- "
                     f"{np.sqrt(np.sum(result.model_cost_se ** 2)):.2g} against the limit "
                     f"{np.sum(result.limit):.4g} ({np.sum(result.model_cost) / np.sum(result.limit):.3f} x; "
                     f"{int(det.sum())} modes whose model determines the prediction: "
                     f"{np.sum(result.model_cost[det]):.4g} against {np.sum(result.limit[det]):.4g})")
        sys.stdout.write(
            f"{result.n_modes} modes ({counts}), objective {spec.objective}: summed predicted cost "
            f"{np.sum(result.predicted_cost):.4g} on the measured PSD against {np.sum(result.integrator_cost):.4g} "
            f"for the optimal integrators ({100 * gain:.1f} % lower){limit}; min modulus margin "
            f"{np.min(result.modulus_margin):.3f}" + (f"; wrote {args.out}" if args.out else "") + "\n")
    return 0
