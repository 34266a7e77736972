"""Progress on standard error that is never silent: a tqdm bar on a terminal, lines in a log.

On a terminal :func:`progress_bar` is a tqdm bar; otherwise (a log file, a pipe) it writes
one line when it starts, one every ``interval`` seconds with the count, the rate and the time
left, and one when it ends (none when an error or an interrupt ends it: those report
themselves), so a run of minutes in a log file tells what it is doing.
"""

import sys
import time

__all__ = ["progress_bar", "LineProgress"]


class LineProgress:
    """A progress counter that writes lines (the non-terminal form of :func:`progress_bar`).

    Parameters
    ----------
    total : int
        Steps to come.
    desc : str
        Label of the lines.
    unit : str
        Name of a step (``"frame"``, ``"run"``).
    stream : file-like
        Where the lines go.
    interval : float
        Seconds between two progress lines.
    """

    def __init__(self, total, desc, unit, stream, interval=30.0):
        self.total, self.desc, self.unit, self.stream, self.interval = int(total), desc, unit, stream, interval
        self.n = 0
        self.postfix = ""
        self._t0 = self._last = time.monotonic()
        self._write(f"{desc}: {self.total} {unit}s to go")

    def _write(self, text):
        self.stream.write(text + "\n")
        self.stream.flush()

    def update(self, n=1):
        """Count ``n`` more steps; a line if ``interval`` seconds have passed since the last.

        Parameters
        ----------
        n : int
        """
        self.n += n
        now = time.monotonic()
        if now - self._last >= self.interval and self.n < self.total:
            self._last = now
            rate = self.n / max(now - self._t0, 1e-9)
            left = (self.total - self.n) / rate if rate > 0 else float("inf")
            self._write(f"{self.desc}: {self.n}/{self.total} {self.unit}s ({100 * self.n / max(self.total, 1):.0f} %), "
                        f"{rate:.3g} {self.unit}s/s, about {left:.0f} s left" + (f"; {self.postfix}" if self.postfix else ""))

    def set_postfix_str(self, text):
        """Text added to the next lines (tqdm's method of the same name).

        Parameters
        ----------
        text : str
        """
        self.postfix = text

    def close(self):
        """Write the closing line (once)."""
        if self.stream is not None:
            self._write(f"{self.desc}: {self.n}/{self.total} {self.unit}s in {time.monotonic() - self._t0:.1f} s"
                        + (f"; {self.postfix}" if self.postfix else ""))
            self.stream = None

    def __enter__(self):
        return self

    def __exit__(self, kind, *exc):
        if kind is None:
            self.close()
        else:  # an error or an interrupt reports itself: no closing line
            self.stream = None
        return False


def progress_bar(total, desc, unit="step", stream=None, interval=30.0):
    """A tqdm bar on a terminal, a :class:`LineProgress` otherwise.

    Parameters
    ----------
    total : int
        Steps to come.
    desc : str
        Label.
    unit : str
        Name of a step.
    stream : file-like, optional
        Default ``sys.stderr``.
    interval : float
        Seconds between two progress lines when ``stream`` is not a terminal.

    Returns
    -------
    tqdm.tqdm or LineProgress
        Both have ``update(n)``, ``set_postfix_str(text)``, ``close()`` and are context managers.
    """
    stream = stream or sys.stderr
    isatty = getattr(stream, "isatty", None)
    if isatty is not None and isatty():
        from tqdm import tqdm

        return tqdm(total=total, desc=desc, unit=unit, file=stream, leave=False, mininterval=0.5)
    return LineProgress(total, desc, unit, stream, interval)
