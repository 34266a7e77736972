"""Staged writing of a report folder: all files or none.

Files are written into a temporary folder beside the target and moved in only when the whole
report has been produced, so a failure leaves no partial report; an existing file is kept
unless ``force``.
"""

import os
import shutil
import tempfile
from contextlib import contextmanager
from pathlib import Path

from .._atomic import OutputExistsError

__all__ = ["staged_dir", "check_report_dir", "save_figure", "legend_below"]


@contextmanager
def staged_dir(out_dir, names, force=False):
    """Yield a temporary folder; on success move ``names`` from it into ``out_dir``.

    On failure nothing is moved, and ``out_dir`` is removed again if this call created it.

    Parameters
    ----------
    out_dir : str or Path
        The report folder (created if missing).
    names : iterable of str
        Files the report will hold; checked before any work is done.
    force : bool
        Replace existing files of the same names.

    Yields
    ------
    Path
        The staging folder to write ``names`` into.
    """
    out_dir = Path(out_dir)
    names = list(names)
    check_report_dir(out_dir, names, force)
    created = not out_dir.exists()
    out_dir.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(dir=out_dir, prefix=".staging-"))
    done = False
    try:
        yield tmp
        missing = [n for n in names if not (tmp / n).exists()]
        if missing:
            raise RuntimeError(f"report did not produce {missing}")
        for n in names:
            os.replace(tmp / n, out_dir / n)
        done = True
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
        if created and not done:
            shutil.rmtree(out_dir, ignore_errors=True)  # the folder was ours and holds nothing


def check_report_dir(out_dir, names, force=False):
    """Raise if ``out_dir`` is not a folder or (without ``force``) already holds one of ``names``.

    Creates nothing: call it before expensive work to fail early.

    Parameters
    ----------
    out_dir : str or Path
        The report folder (it need not exist).
    names : iterable of str
        Files the report will hold.
    force : bool
        Existing files of those names may be replaced.

    Raises
    ------
    ValueError
        If ``out_dir`` exists and is not a folder.
    OutputExistsError
        If one of ``names`` exists and ``force`` is false (a ``FileExistsError``).
    """
    out_dir = Path(out_dir)
    if out_dir.exists() and not out_dir.is_dir():
        raise ValueError(f"report: {out_dir} exists and is not a folder")
    if not force:
        taken = [n for n in names if (out_dir / n).exists()]
        if taken:
            raise OutputExistsError(out_dir / taken[0])


def legend_below(fig):
    """Gather the legends of a figure's axes into one legend under the axes.

    Inside the axes a legend hides curves wherever it is put; below them it hides none. A label
    drawn in several panels (a reference curve repeated beside each group) is listed once.
    Idempotent: legends already drawn (on the axes or the figure) are replaced.

    Parameters
    ----------
    fig : matplotlib.figure.Figure

    Returns
    -------
    matplotlib.legend.Legend
    """
    handles, labels = [], []
    for ax in fig.axes:
        for h, lab in zip(*ax.get_legend_handles_labels()):
            if lab not in labels:
                handles.append(h)
                labels.append(lab)
        if ax.get_legend() is not None:
            ax.get_legend().remove()
    for old in list(fig.legends):
        old.remove()
    return fig.legend(handles, labels, loc="upper center", bbox_to_anchor=(0.5, 0.0), ncol=2,
                      fontsize=8)


def save_figure(fig, path):
    """Save a figure as PNG with a tight bounding box (nothing clipped).

    Parameters
    ----------
    fig : matplotlib.figure.Figure
        The figure.
    path : str or Path
        Output file (``.png``).
    """
    fig.savefig(path, dpi=120, bbox_inches="tight")
