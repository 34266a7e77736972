"""The ``fastscc-ctrl`` console script (also ``python -m fastscc_ctrl``).

Bad input (a ``ValueError``, an existing output file without ``--force``, an unreadable
file) is reported as one line on stderr with exit code 2 and no traceback. Ctrl-C ends the
command with exit code 130 and one line on stderr; output files are written atomically, so
none is left half-written. Output into a closed pipe (``... --json | head -1``) ends quietly
with exit code 0. The argument list given to :func:`main` (by default ``sys.argv[1:]``, read
here and nowhere else) is the provenance line quoted in reports.
"""

import argparse
import importlib
import os
import re
import sys

from ._atomic import OutputExistsError
from ._version import __version__

__all__ = ["main", "build_parser", "COMMANDS"]

#: Sub-command name -> module under :mod:`fastscc_ctrl.commands` that defines ``add_parser``.
COMMANDS = {
    "margins": "margins",
    "gains": "gains",
    "rejection": "rejection",
    "demo": "demo",
    "calibrate": "calibrate",
    "simulate": "simulate",
    "sweep": "sweep",
    "synthesize": "synthesize",
}


class _OneLineParser(argparse.ArgumentParser):
    """ArgumentParser whose errors are one line on stderr and exit code 2."""

    def error(self, message):
        sys.stderr.write(f"{self.prog}: error: {message}\n")
        sys.exit(2)


DESCRIPTION = (
    "Stability margins, per-mode gain maps from telemetry and loop simulations for a "
    "focal-plane (self-coherent camera) wavefront control loop (Gerard et al. 2018, sec. 3). "
    "Run 'fastscc-ctrl COMMAND --help' for a command's options.")


def build_parser():
    """Build the top-level parser with every available sub-command.

    Returns
    -------
    argparse.ArgumentParser
        The ``fastscc-ctrl`` parser; each sub-command sets ``func`` in the parsed namespace.
    """
    parser = _OneLineParser(prog="fastscc-ctrl", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"%(prog)s {__version__}",
                        help="print the package version and exit")
    sub = parser.add_subparsers(dest="command", required=True, parser_class=_OneLineParser)
    for name, module in COMMANDS.items():
        try:
            mod = importlib.import_module(f"fastscc_ctrl.commands.{module}")
        except ModuleNotFoundError as exc:
            if exc.name != f"fastscc_ctrl.commands.{module}":
                raise
            continue  # sub-command not built yet
        mod.add_parser(sub)
    return parser


def _silence_stdout():
    """Point the standard-output descriptor at the null device (after a broken pipe).

    Python flushes ``sys.stdout`` again at exit; without this, that flush into the closed
    pipe prints an "Exception ignored" message.
    """
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (AttributeError, OSError, ValueError):  # no real descriptor (e.g. captured output)
        pass


def main(argv=None):
    """Run the console script.

    Parameters
    ----------
    argv : sequence of str, optional
        The arguments after the program name; default ``sys.argv[1:]``. Passed down to the
        sub-command as ``args.argv`` (reports quote it as the command that made them).

    Returns
    -------
    int
        Exit code: 0 on success (also when standard output is a pipe closed early), 2 for
        bad input, 130 when interrupted (Ctrl-C).
    """
    argv = list(sys.argv[1:] if argv is None else argv)
    parser = build_parser()
    args = None
    try:
        args = parser.parse_args(argv)
        args.argv = tuple(argv)
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a closed pipe shows up here, inside the handlers below
        return code
    except BrokenPipeError:  # the reader went away (``| head``): nothing more to say
        _silence_stdout()
        return 0
    except KeyboardInterrupt:
        sys.stderr.write(f"{_prog(args)}: interrupted\n")
        return 130
    except OutputExistsError as exc:  # the library says force=True; here it is an option
        sys.stderr.write(f"{_prog(args)}: error: {exc.path} exists; pass --force to overwrite it\n")
        return 2
    except (ValueError, OSError) as exc:  # bad input, unreadable or existing files
        sys.stderr.write(f"{_prog(args)}: error: {as_options(str(exc))}\n")
        return 2


#: The library's argument names in its messages and the command-line options that set them.
OPTION_OF = {
    "dropouts='fill'": "--dropouts fill",
    "search.gain_max": "--gain-max",
    "search.min_gain_margin": "--min-gain-margin",
    "search.min_phase_margin": "--min-phase-margin",
    "max_gap": "--max-gap",
    "max_delay": "--max-delay",
    "nperseg": "--nperseg",
    "spectrum='model'": "--spectrum model",
    "objective='frame'": "--objective frame",
    "method='lqg'": "--method lqg",
    "method='youla'": "--method youla",
}


def as_options(message):
    """A library error message in the command line's words: argument names become options.

    Parameters
    ----------
    message : str
        The text of a ``ValueError`` raised below the command layer, which names arguments.

    Returns
    -------
    str

    Examples
    --------
    >>> as_options("record more frames or lower nperseg")
    'record more frames or lower --nperseg'
    """
    for name, option in OPTION_OF.items():
        message = re.sub(r"(?<![\w.'-])" + re.escape(name) + r"(?![\w'])", option, message)
    return message


def _prog(args):
    """``fastscc-ctrl COMMAND`` for messages (``fastscc-ctrl`` before parsing is done)."""
    command = getattr(args, "command", None)
    return "fastscc-ctrl" + (f" {command}" if command else "")


if __name__ == "__main__":
    sys.exit(main())
