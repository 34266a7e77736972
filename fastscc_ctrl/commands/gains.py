"""``fastscc-ctrl gains``: a per-mode gain map from telemetry, written for an RTC."""

import argparse
import dataclasses
import sys
import warnings
from pathlib import Path

import numpy as np

from .._atomic import check_writable
from ..gains import GainSearch
from ..loop import Plant
from ..dropouts import DEFAULT_MAX_GAP, DROPOUT_MODES
from ..optimize import DEFAULT_LEAKS, OBJECTIVES, SPECTRA, optimize_gains
from ..psd import DEFAULT_TAPERS
from ..rejection import empirical_rejection, fit_rejection
from ..sensor_noise import AffineNoise
from ..telemetry import FITS_SUFFIXES, load_mode_array, load_telemetry
from ._common import (CONTROLLER_FILES, add_common_options, command_line, float_in,
                      nonnegative_float, positive_float, positive_int, print_json,
                      read_controller_option, unit_interval_leak)

__all__ = ["add_parser", "run", "gain_or_file", "optical_gain_or_file", "delay_or_auto",
           "closed_loop_controller", "SHORT_RECORD"]

#: Records shorter than this (frames) get a warning on stderr naming the frequencies they resolve.
SHORT_RECORD = 512


def gain_or_file(text):
    """A closed-loop gain: a number >= 0 or the path of a per-mode controller file (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    float or str
        The gain, or the path of the file (a gain map or synthesised controllers, read by
        :func:`~fastscc_ctrl.commands._common.read_controller_option`).
    """
    try:
        value = float(text)
    except ValueError:
        if not Path(text).is_file():
            raise argparse.ArgumentTypeError(f"expected a gain >= 0 or {CONTROLLER_FILES}, "
                                             f"got {text!r}")
        return text
    if not np.isfinite(value) or value < 0:
        raise argparse.ArgumentTypeError(f"must be a finite gain >= 0, got {text}")
    return value


def optical_gain_or_file(text):
    """An optical gain: a number > 0 or the path of a per-mode file (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    float or str
        The optical gain, or the file's path.
    """
    try:
        value = float(text)
    except ValueError:
        if not Path(text).is_file():
            raise argparse.ArgumentTypeError(f"expected an optical gain > 0 or a file of them, got {text!r}")
        return text
    if not np.isfinite(value) or value <= 0:
        raise argparse.ArgumentTypeError(f"must be a finite optical gain > 0, got {text}")
    return value


def closed_loop_controller(path, option, leak, mode_shape, ts):
    """The controller of a closed-loop record from a per-mode controller file.

    Parameters
    ----------
    path : str
        A gain map or synthesised controllers.
    option : str
        The option that named the file (in messages).
    leak : float
        The ``--closed-loop-leak`` given (default 1): the leak of an integrator map's loop;
        a leaky map has its own leaks, and a filter controller none.
    mode_shape : tuple of int
        The telemetry's mode layout, which the file's must be.
    ts : float
        The telemetry's frame period (s), which the file's TS (if any) must be.

    Returns
    -------
    LinearController
        In the mode layout: the file's integrators (with ``leak``), leaky integrators or
        filter controllers.
    """
    cf = read_controller_option(path, option, mode_shape, ts)
    if cf.control == "filter" and leak != 1.0:
        raise ValueError(f"--closed-loop-leak applies to integrator gains, not to the filter "
                         f"controllers of {option} {path}")
    if cf.control == "integrator" and leak != 1.0:
        from ..controllers import LeakyIntegrator

        return LeakyIntegrator(cf.controller.gain, leak)
    return cf.controller


def delay_or_auto(text):
    """A delay >= 0 (s) or ``auto`` (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    float or str
        The delay (s), or ``"auto"``.
    """
    return "auto" if text == "auto" else nonnegative_float(text)


def add_parser(subparsers):
    """Add the ``gains`` sub-command.

    Parameters
    ----------
    subparsers : argparse._SubParsersAction
        From the top-level parser (:func:`fastscc_ctrl.cli.build_parser`).
    """
    p = subparsers.add_parser(
        "gains", help="optimise a gain per mode from telemetry and write a gain map",
        description="Gerard et al. 2018 sec. 3.2.1: per-mode PSD (linear detrend; whole-record "
        "sine multitaper, or Welch/Hann 50 % overlap with --nperseg), gain minimising the "
        "integral of PSD |H_rej|^2 within the margins, gain map for an RTC.")
    p.add_argument("telemetry", help=".npy, .npz (coeffs, or cos and sin) or FITS")
    p.add_argument("--ts", type=positive_float, help="frame period (s), > 0 (or TS in the file)")
    p.add_argument("--delay", type=delay_or_auto,
                   help="loop delay (s), >= 0, or 'auto' (fit from --fit-open-loop/--fit-closed-loop)")
    p.add_argument("--model", choices=("discrete", "hybrid"), default="discrete",
                   help="loop model of the cost (default discrete, in which eq. 2 is the true "
                   "frame-averaged residual; hybrid: the paper's); the margins are checked in both")
    p.add_argument("--controller", choices=("integrator", "leaky"), default="integrator",
                   help="integrator g/(1 - z^-1) (default), or leaky g/(1 - l z^-1) with the leak "
                   "chosen per mode")
    p.add_argument("--objective", choices=OBJECTIVES, default="frame",
                   help="what the gains minimise: the frame-averaged residual the telemetry "
                   "sees (paper eq. 2, default) or the within-frame residual the science camera "
                   "integrates (exact sampled loop, power-law PSD model above Nyquist)")
    p.add_argument("--spectrum", choices=SPECTRA, default="measured",
                   help="minimise eq. 2 on the measured PSD (default) or exactly on each mode's "
                   "maximum-likelihood AR(1)/AR(2) + noise model (frame objective; 15-50x slower, "
                   "reports/lqg)")
    p.add_argument("--nperseg", type=positive_int,
                   help="Welch PSD with this segment length (frames; 256: the paper's); default: "
                   "whole-record sine multitaper, which resolves slow modes")
    p.add_argument("--tapers", type=positive_int, default=DEFAULT_TAPERS,
                   help=f"sine tapers of the multitaper PSD, >= 1 (default {DEFAULT_TAPERS})")
    p.add_argument("--combine", choices=("sum", "amplitude"), default="sum",
                   help="PSD of a cos/sin pair: PSD(cos)+PSD(sin), or PSD of the amplitude")
    p.add_argument("--gain-max", type=positive_float, help="upper gain bound (default: from the margins)")
    p.add_argument("--gain-min", type=positive_float, default=GainSearch.gain_min,
                   help=f"lower loop-gain bound, > 0 (default {GainSearch.gain_min:g})")
    p.add_argument("--min-improvement", type=float_in(0.0, 1.0, high_open=True),
                   default=GainSearch.min_improvement,
                   help="switch a mode off (gain 0) unless control lowers its measured variance by "
                   f"this fraction, in [0, 1) (default {GainSearch.min_improvement:g})")
    p.add_argument("--optical-gain", type=optical_gain_or_file, default=1.0, metavar="G|FILE",
                   help="optical gain of the sensor, > 0, or a per-mode file (e.g. from a "
                   "calibration, or the gain scale that 'rejection' fits); loop gain = optical "
                   "gain x the map's gain (default 1)")
    p.add_argument("--dropouts", choices=DROPOUT_MODES, default="error",
                   help="NaN/inf samples: an error (default) or 'fill': gaps of at most --max-gap "
                   "frames interpolated linearly (count in the FITS header and JSON)")
    p.add_argument("--max-gap", type=positive_int, default=DEFAULT_MAX_GAP,
                   help=f"longest gap --dropouts fill repairs (frames, default {DEFAULT_MAX_GAP})")
    p.add_argument("--min-gain-margin", type=float_in(1.0), default=2.0, help="required gain margin, >= 1")
    p.add_argument("--min-phase-margin", type=float_in(0.0, 90.0, high_open=True, unit=" deg"), default=30.0,
                   help="required phase margin (deg), in [0, 90)")
    p.add_argument("--closed-loop-gain", type=gain_or_file, metavar="G|FILE",
                   help="telemetry is closed-loop with this gain, or with the controllers of a "
                   "per-mode controller file (gain map, or synthesised controllers) in its mode "
                   "layout; default: the file's GAIN if > 0, else open loop")
    p.add_argument("--closed-loop-leak", type=unit_interval_leak, default=1.0,
                   help="leak of that loop, in (0, 1] (a leaky map's own leaks win; not with "
                   "filter controllers)")
    p.add_argument("--commands", metavar="FILE", help="recorded DM commands of the closed loop")
    p.add_argument("--pol-method", choices=("time", "psd"), default="time",
                   help="pseudo open-loop without commands: time-domain rebuild (default) or "
                   "PSD_CL/|H_rej|^2")
    p.add_argument("--mask", metavar="FILE", help="boolean mode layout, True = not controlled")
    p.add_argument("--noise-law", metavar="FILE",
                   help="the sensor's noise as a law of the residual (.npz: floor, coupling; e.g. the "
                        "noise_law.npz of simulate): each gain for the noise its own loop will have")
    p.add_argument("--fit-open-loop", metavar="OL", help="open-loop record for --delay auto")
    p.add_argument("--fit-closed-loop", metavar="CL", help="closed-loop record for --delay auto")
    p.add_argument("--fit-gain", type=positive_float, help="gain of the --fit-closed-loop record, > 0")
    p.add_argument("--max-delay", type=positive_float, help="--delay auto search bound (s), > 0 (default 10 ts)")
    p.add_argument("--constant", type=positive_float, metavar="G",
                   help="no search: gain G (> 0) on every mode it helps, 0 where the switch-off test "
                        "says it would not lower the variance (a constant-gain loop's modal filter)")
    p.add_argument("--out", required=True, help="gain map: .fits, .npy or .json")
    add_common_options(p, json_help="print a JSON summary", report_help="write DIR/gains.md with figures",
                       force_help="overwrite existing output files")
    p.set_defaults(func=run)


def _fit_delay(args, ts):
    if not (args.fit_open_loop and args.fit_closed_loop and args.fit_gain is not None):
        raise ValueError("--delay auto needs --fit-open-loop, --fit-closed-loop and --fit-gain")
    ol, cl = load_telemetry(args.fit_open_loop), load_telemetry(args.fit_closed_loop)
    f, ratio, _ = empirical_rejection(ol.series, cl.series, ts, args.nperseg or 256, args.combine)
    return fit_rejection(f, ratio, ts, args.fit_gain, max_delay=args.max_delay).delay_s


def run(args):
    """Run the gain optimisation; nothing is written unless every check passes.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments (with ``argv``, set by :func:`fastscc_ctrl.cli.main`).

    Returns
    -------
    int
        Exit code, 0 on success.
    """
    if not args.out.lower().endswith(FITS_SUFFIXES + (".npy", ".json")):
        raise ValueError(f"--out must end in .fits, .npy or .json, got {args.out!r}")
    if args.controller == "leaky" and args.out.lower().endswith(".npy"):
        raise ValueError(f"--out {args.out!r}: a .npy file holds the gains alone and would drop "
                         "the leaks of a leaky-integrator map; use .fits or .json")
    check_writable(args.out, args.force)
    tel = load_telemetry(args.telemetry)
    ts = args.ts if args.ts is not None else tel.ts
    if ts is None:
        raise ValueError("--ts: the frame period is required (> 0 s) and the file has no TS")
    if not ts > 0:
        raise ValueError(f"--ts: the file's TS is {ts}, must be > 0 (s); pass --ts")
    delay = args.delay if args.delay is not None else tel.delay
    if delay is None:
        raise ValueError("--delay: the loop delay is required (>= 0 s, or 'auto')")
    if delay != "auto" and not delay >= 0:
        raise ValueError(f"--delay: the file's DELAY is {delay}, must be >= 0 (s); pass --delay")
    delay_fit = None
    if delay == "auto":
        delay = delay_fit = _fit_delay(args, ts)
    mask = None
    if args.mask:
        mask = load_mode_array(args.mask, "mask")
        if mask.dtype != bool and not np.isin(mask, (0, 1)).all():
            raise ValueError("--mask must be boolean (0/1), True = not controlled")
    g_cl, l_cl = args.closed_loop_gain, args.closed_loop_leak
    if g_cl is None and tel.gain:  # the file says it was recorded in closed loop
        g_cl = tel.gain
    if isinstance(g_cl, str):  # any per-mode controller (optimize_gains takes a LinearController)
        g_cl = closed_loop_controller(g_cl, "--closed-loop-gain", l_cl, tel.mode_shape, ts)
    commands = None
    if args.commands:
        if g_cl is None:
            raise ValueError("--commands needs --closed-loop-gain (the telemetry is then closed-loop)")
        cmd = load_telemetry(args.commands)
        commands = cmd.series
    noise = None
    if args.noise_law:
        noise = AffineNoise.read(args.noise_law)
        n_modes = int(np.prod(tel.mode_shape))
        if noise.n_modes != n_modes:
            raise ValueError(f"--noise-law {args.noise_law}: holds {noise.n_modes} modes, the telemetry "
                             f"{n_modes} (its mode layout {tuple(tel.mode_shape)} flattened)")
        if args.objective != "frame" or args.spectrum != "measured":
            raise ValueError("--noise-law needs --objective frame and --spectrum measured")
    if args.constant is not None and (args.controller != "integrator" or args.objective != "frame"
                                      or args.spectrum != "measured"):
        raise ValueError("--constant needs --controller integrator, --objective frame and --spectrum measured")
    optical = args.optical_gain
    if isinstance(optical, str):
        optical = np.asarray(load_mode_array(optical, "optical gain"), dtype=float)
    search = GainSearch(args.gain_max, args.gain_min, args.min_gain_margin, args.min_phase_margin,
                        min_improvement=args.min_improvement)
    with warnings.catch_warnings(record=True) as caught:  # each warning: one line on stderr
        warnings.simplefilter("always", UserWarning)
        gm = optimize_gains(tel.series, Plant(ts, delay, args.model), args.controller, args.nperseg,
                            args.combine, search, DEFAULT_LEAKS, g_cl, l_cl, commands,
                            args.pol_method, mask, objective=args.objective, n_tapers=args.tapers,
                            optical_gain=optical, dropouts=args.dropouts, max_gap=args.max_gap,
                            spectrum=args.spectrum, noise=noise, constant=args.constant)
    if command_line(args):  # provenance: the COMMAND of the file
        gm = dataclasses.replace(gm, meta={**gm.meta, "command": command_line(args)})
    for w in caught:
        sys.stderr.write(f"fastscc-ctrl gains: warning: {w.message}\n")
    if tel.n_frames < SHORT_RECORD:
        # a multitaper of K sine tapers smooths over (K + 1) / (2 N T); Welch segments resolve 1 / (n T)
        res = (args.tapers + 1) / (2 * tel.n_frames * ts) if args.nperseg is None else 1 / (args.nperseg * ts)
        sys.stderr.write(f"fastscc-ctrl gains: warning: {tel.n_frames} frames ({tel.n_frames * ts:.3g} s) resolve "
                         f"no frequency below {1 / (tel.n_frames * ts):.3g} Hz and smooth the PSD over {res:.3g} Hz; "
                         f"gains from so short a record are coarse (>= {SHORT_RECORD} frames advised)\n")
    if args.report:  # the report first: a failure there leaves no gain map behind
        from ..report.gains import write_gains_report

        write_gains_report(gm, args.report, force=args.force,
                           command=command_line(args))
    gm.write(args.out, force=args.force)
    if args.json:
        d = gm.to_dict()
        print_json({"n_modes": int(np.size(gm.gains)), "n_frames": gm.meta["n_frames"],
                    "path": gm.meta["path"], "objective": args.objective, "out": str(args.out), "model": gm.meta["model"],
                    "controller": gm.meta["controller"], "ts": ts, "delay": delay,
                    "delay_fit_s": delay_fit, "gain_max": gm.meta["gain_max"],
                    "n_low_snr": int(gm.low_snr.sum()), "n_masked": int(gm.masked.sum()),
                    "n_switched_off": int(gm.switched_off.sum()),
                    "n_margin_bounded": int(gm.margin_bounded.sum()),
                    "n_filled": gm.meta["n_filled"], "psd_method": gm.meta["psd_method"],
                    "optical_gain": gm.meta["optical_gain"] if gm.optical_gain is None else d["optical_gain_map"],
                    "mode_shape": d["mode_shape"], "gains": d["gains"], "leaks": d["leaks"],
                    "phase_margin_deg": d["phase_margin_deg"], "gain_margin": d["gain_margin"]})
    else:
        on = gm.controlled
        span = f"gains {np.min(gm.gains[on]):.4g} .. {np.max(gm.gains[on]):.4g}" if on.any() else "no gain > 0"
        filled = f", {gm.meta['n_filled']} samples filled" if gm.meta["n_filled"] else ""
        sys.stdout.write(f"wrote {args.out}: {np.size(gm.gains)} modes ({int(on.sum())} controlled, "
                         f"{int(gm.switched_off.sum())} switched off, {int(gm.low_snr.sum())} low-SNR, "
                         f"{int(gm.margin_bounded.sum())} margin-bounded), {span}, "
                         f"path: {gm.meta['path']}{filled}\n")
    return 0
