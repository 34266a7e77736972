"""Argument types and helpers shared by the sub-commands.

Every argument type raises ``argparse.ArgumentTypeError`` with the accepted range, so that
bad input becomes one line on stderr and exit code 2 (see :mod:`fastscc_ctrl.cli`).
"""

import argparse
import json
import math
import shlex
import sys

__all__ = [
    "add_common_options",
    "command_line",
    "finite_float",
    "float_in",
    "positive_float",
    "nonnegative_float",
    "unit_interval_leak",
    "positive_int",
    "nonnegative_int",
    "SEED_HELP",
    "print_json",
    "StageProgress",
    "CONTROLLER_FILES",
    "controller_file",
    "read_controller_option",
]

#: What a per-mode controller file is, in the commands' help and messages.
CONTROLLER_FILES = ("a per-mode controller file (gain map .fits/.json/.npy/.npz, or synthesised "
                    "controllers .fits/.json)")


def add_common_options(parser, json_help, report_help=None, force_help="overwrite existing output files"):
    """Add the options every sub-command shares: ``--json``, ``--report DIR``, ``--force``.

    Defined here once so that their spelling and behaviour are the same everywhere.

    Parameters
    ----------
    parser : argparse.ArgumentParser
        The sub-command's parser.
    json_help : str
        Help text of ``--json`` (what the command prints as JSON on standard output).
    report_help : str, optional
        Help text of ``--report DIR``; without it the command has no ``--report``.
    force_help : str, optional
        Help text of ``--force``; ``None`` leaves the option out.

    Returns
    -------
    argparse.ArgumentParser
        ``parser``, for chaining.
    """
    parser.add_argument("--json", action="store_true", help=json_help)
    if report_help is not None:
        parser.add_argument("--report", metavar="DIR", help=report_help)
    if force_help is not None:
        parser.add_argument("--force", action="store_true", help=force_help)
    return parser


def command_line(args):
    """The command line that produced ``args``, as a shell would take it back.

    :func:`fastscc_ctrl.cli.main` stores the argument list it was given in ``args.argv``;
    reports quote this line as their provenance. Library code never reads ``sys.argv``.

    Parameters
    ----------
    args : argparse.Namespace
        Parsed arguments of a sub-command.

    Returns
    -------
    str or None
        ``"fastscc-ctrl ..."`` with each argument shell-quoted, or ``None`` when ``args``
        was not made by :func:`~fastscc_ctrl.cli.main`.
    """
    argv = getattr(args, "argv", None)
    return None if argv is None else shlex.join(["fastscc-ctrl", *argv])


def finite_float(text):
    """Parse a finite float (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    float
        The parsed value.

    Raises
    ------
    argparse.ArgumentTypeError
        If ``text`` is not a number or not finite.
    """
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
    if not math.isfinite(value):
        raise argparse.ArgumentTypeError(f"expected a finite number, got {text!r}")
    return value


def float_in(low=-math.inf, high=math.inf, low_open=False, high_open=False, unit=""):
    """An argparse type accepting finite floats in an interval; its error names the interval.

    Parameters
    ----------
    low, high : float
        Bounds of the interval.
    low_open, high_open : bool
        Whether a bound itself is excluded.
    unit : str
        Appended to the range in the message (e.g. " deg").

    Returns
    -------
    callable
        ``parse(text) -> float``, raising ``argparse.ArgumentTypeError`` outside the interval.
    """
    lo_txt = "" if low == -math.inf else ("> " if low_open else ">= ") + f"{low:g}"
    hi_txt = "" if high == math.inf else ("< " if high_open else "<= ") + f"{high:g}"
    if lo_txt and hi_txt:
        rng = f"in {'(' if low_open else '['}{low:g}, {high:g}{')' if high_open else ']'}"
    else:
        rng = lo_txt or hi_txt

    def parse(text):
        value = finite_float(text)
        bad = (value <= low if low_open else value < low) or (value >= high if high_open else value > high)
        if bad:
            raise argparse.ArgumentTypeError(f"must be {rng}{unit}, got {text}")
        return value

    parse.__doc__ = f"Parse a finite float {rng}{unit} (argparse type)."
    return parse


def positive_float(text):
    """Parse a finite float > 0 (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    float
        The parsed value.
    """
    return _POSITIVE(text)


def nonnegative_float(text):
    """Parse a finite float >= 0 (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    float
        The parsed value.
    """
    return _NONNEGATIVE(text)


def unit_interval_leak(text):
    """Parse a leak factor in (0, 1] (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    float
        The parsed value.
    """
    return _LEAK(text)


_POSITIVE = float_in(0.0, low_open=True)
_NONNEGATIVE = float_in(0.0)
_LEAK = float_in(0.0, 1.0, low_open=True)


def positive_int(text):
    """Parse an integer >= 1 (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    int
        The parsed value.
    """
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer, got {text!r}") from None
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {text}")
    return value


def nonnegative_int(text):
    """Parse an integer >= 0 (argparse type), e.g. a random seed.

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    int
        The parsed value.
    """
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer >= 0, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be an integer >= 0, got {text}")
    return value


def controller_file(text):
    """Parse the path of an existing per-mode controller file (argparse type).

    Parameters
    ----------
    text : str
        The command-line text.

    Returns
    -------
    str
        The path (its content is read by :func:`read_controller_option`).

    Raises
    ------
    argparse.ArgumentTypeError
        If there is no such file.
    """
    from pathlib import Path

    if not Path(text).is_file():
        raise argparse.ArgumentTypeError(f"expected {CONTROLLER_FILES}, no such file: {text!r}")
    return text


def read_controller_option(path, option, mode_shape=None, ts=None):
    """Read the per-mode controller file given to ``option``; every error names the option.

    Parameters
    ----------
    path : str
        The file (:func:`fastscc_ctrl.controller_file.read_controller_file`).
    option : str
        The option that named it, e.g. ``"--closed-loop-gain"``.
    mode_shape : tuple of int, optional
        The mode layout the controllers must have (the telemetry's).
    ts : float, optional
        The frame period (s) the file's TS, if it has one, must equal.

    Returns
    -------
    fastscc_ctrl.controller_file.ControllerFile

    Raises
    ------
    ValueError
        An unreadable file, or one of another mode layout or frame period.
    """
    from ..controller_file import read_controller_file

    try:
        cf = read_controller_file(path)
    except (ValueError, OSError) as exc:
        raise ValueError(f"{option}: {exc}") from None  # the reader says what it accepts
    if mode_shape is not None and cf.mode_shape != tuple(mode_shape):
        raise ValueError(f"{option} {path}: its mode layout {cf.mode_shape} is not the telemetry's "
                         f"{tuple(mode_shape)}")
    if ts is not None and cf.plant is not None and not math.isclose(cf.plant.ts, ts, rel_tol=1e-9):
        raise ValueError(f"{option} {path}: its frame period TS = {cf.plant.ts:g} s is not the "
                         f"telemetry's {ts:g} s")
    return cf


#: Help text of every ``--seed`` option: one rule for all commands (any integer >= 0).
SEED_HELP = "seed of numpy.random.default_rng, an integer >= 0 (default %(default)s)"


class StageProgress:
    """Progress of a command's stages on standard error (never on standard output).

    On a terminal each stage gets a tqdm bar; otherwise (a log file, a pipe) one line is
    written when a stage begins, so a long run is never silent. Use as a context manager and
    call it as ``progress(stage, done, total)``.

    Parameters
    ----------
    prog : str
        Prefix of the lines and bars, e.g. ``"fastscc-ctrl calibrate"``.
    stream : file-like, optional
        Default ``sys.stderr``.
    """

    def __init__(self, prog, stream=None):
        self.prog = prog
        self.stream = stream or sys.stderr
        self._stage, self._bar = None, None

    def __call__(self, stage, done, total):
        """Report ``done`` of ``total`` steps of ``stage``.

        Parameters
        ----------
        stage : str
            Name of the current stage; a new name starts a new bar or line.
        done, total : int
            Steps done so far and in all.
        """
        if stage != self._stage:
            self.close()
            self._stage = stage
            if self.stream.isatty():
                from tqdm import tqdm

                self._bar = tqdm(total=total, desc=f"{self.prog}: {stage}", file=self.stream, leave=False)
            else:
                self.stream.write(f"{self.prog}: {stage} ({total} steps)\n" if total > 1
                                  else f"{self.prog}: {stage}\n")
                self.stream.flush()
        if self._bar is not None:
            self._bar.n = done
            self._bar.refresh()

    def close(self):
        """End the current bar, if any."""
        if self._bar is not None:
            self._bar.close()
            self._bar = None

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self.close()
        return False


def _jsonable(value):
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: _jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [_jsonable(v) for v in value]
    if hasattr(value, "item") and getattr(value, "ndim", 1) == 0:
        return _jsonable(value.item())
    if hasattr(value, "tolist"):
        return _jsonable(value.tolist())
    return value


def print_json(obj, stream=None):
    """Print ``obj`` as JSON; NaN/inf and numpy scalars become null/plain numbers.

    Parameters
    ----------
    obj : dict, list or scalar
        What to print (numpy arrays become lists).
    stream : file-like, optional
        Where to print; default ``sys.stdout``.
    """
    json.dump(_jsonable(obj), stream or sys.stdout, indent=2)
    (stream or sys.stdout).write("\n")
