"""Atomic file writes: write to a temporary file in the target folder, then rename.

A reader never sees a half-written file, and an existing file is only replaced when the
caller says so (``force=True``), so a user's file is never lost by accident.
"""

import os
import tempfile
from contextlib import contextmanager
from pathlib import Path

__all__ = ["atomic_path", "check_writable", "OutputExistsError"]


class OutputExistsError(FileExistsError):
    """An output exists and may not be replaced (``force=False``).

    The command line reports it as "PATH exists; pass --force to overwrite it".

    Parameters
    ----------
    path : str or Path
        The existing output.
    """

    def __init__(self, path):
        self.path = Path(path)
        super().__init__(f"{self.path} exists; pass force=True to overwrite it")


def check_writable(path, force=False):
    """Raise if ``path`` cannot be written: it is a folder, or it exists and ``force`` is false.

    Parameters
    ----------
    path : str or Path
        Output file.
    force : bool
        Allow replacing an existing file.

    Raises
    ------
    IsADirectoryError
        If ``path`` is a folder.
    OutputExistsError
        If ``path`` exists and ``force`` is false.
    """
    path = Path(path)
    if path.is_dir():
        raise IsADirectoryError(f"{path} is a folder; name an output file")
    if path.exists() and not force:
        raise OutputExistsError(path)


@contextmanager
def atomic_path(path, force=False):
    """Yield a temporary path beside ``path``; rename it onto ``path`` on success.

    Parameters
    ----------
    path : str or Path
        Final output file.
    force : bool
        Allow replacing an existing file.

    Yields
    ------
    Path
        Temporary file to write to (same folder and suffix as ``path``). On any exception
        it is removed and ``path`` is left untouched.
    """
    path = Path(path)
    check_writable(path, force)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.", suffix=path.suffix)
    os.close(fd)
    tmp = Path(tmp)
    try:
        yield tmp
        # mkstemp makes the file private (0600); give it the permissions of an ordinary file
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    finally:
        if tmp.exists():
            tmp.unlink()
