"""Telemetry dropouts: short gaps (NaN frames or samples) repaired by linear interpolation.

A real-time computer drops frames now and then; a NaN left in a series would poison its PSD
(and is refused by :mod:`fastscc_ctrl.psd`, naming the frame and the mode). With
``--dropouts fill`` each run of missing samples of a mode, at most ``max_gap`` frames long,
is replaced by the straight line between the valid samples on either side (a run at the
start or end of the record by the nearest valid sample).

What it does to the PSD: the turbulence, correlated over many frames, is interpolated
nearly exactly at frequencies below ~1 / (2 x gap length T); white measurement noise is not:
a filled sample carries only the interpolation of its neighbours' noise, so the white-noise
floor of the PSD is lowered by about the fraction of samples filled (for isolated single
frames by 1/2 of that fraction, the interpolated value having half the noise variance), and
the high-frequency turbulence by up to the same fraction. For 1 % of the frames filled the
gains therefore move by well under 1 %; the count filled is recorded with the gain map
(NFILLED in the FITS header, ``n_filled`` in JSON) so that a record with many dropouts can
be recognised.
"""

import numpy as np

__all__ = ["fill_dropouts", "fill_series", "DEFAULT_MAX_GAP", "DROPOUT_MODES"]

#: Longest run of missing frames that is interpolated.
DEFAULT_MAX_GAP = 10
DROPOUT_MODES = ("error", "fill")


def fill_dropouts(x, max_gap=DEFAULT_MAX_GAP, name="telemetry"):
    """Replace short runs of NaN/inf along time (axis 0) by linear interpolation.

    Vectorised over modes: for every sample the index of the last valid sample at or before
    it and of the first at or after it come from running maxima / minima of the valid
    indices (numpy ``maximum.accumulate``), and the missing sample is the straight line
    between those two (Press et al., *Numerical Recipes*, 3rd ed., sec. 3.1: linear
    interpolation).

    Parameters
    ----------
    x : array_like (n_frames, ...)
        Telemetry, time on axis 0.
    max_gap : int
        Longest run of consecutive missing frames of one mode that is filled (>= 1).
    name : str
        What ``x`` is called in error messages.

    Returns
    -------
    filled : ndarray
        A float copy of ``x`` without NaN/inf (``x`` itself when nothing is missing).
    n_filled : int
        Number of samples filled.

    Raises
    ------
    ValueError
        A run longer than ``max_gap`` frames, or a mode without any valid sample.
    """
    if int(max_gap) != max_gap or max_gap < 1:
        raise ValueError(f"max_gap must be an integer >= 1 (frames), got {max_gap}")
    x = np.asarray(x)
    bad = ~np.isfinite(x)
    if not bad.any():
        return x, 0
    n = x.shape[0]
    shape = x.shape
    x2 = np.array(x, dtype=float).reshape(n, -1)
    bad2 = bad.reshape(n, -1)
    empty = bad2.all(axis=0)
    if empty.any():
        k = int(np.argmax(empty))
        raise ValueError(f"{name}: mode {_mode(k, shape)} has no valid sample to interpolate from")
    idx = np.arange(n)[:, None]
    prev = np.maximum.accumulate(np.where(bad2, -1, idx), axis=0)
    nxt = np.minimum.accumulate(np.where(bad2, n, idx)[::-1], axis=0)[::-1]
    run = np.where(bad2, np.minimum(nxt, n) - np.maximum(prev, -1) - 1, 0)  # gap length
    if run.max() > max_gap:
        t, k = np.unravel_index(np.argmax(run), run.shape)
        raise ValueError(f"{name}: a gap of {int(run[t, k])} frames (mode {_mode(int(k), shape)}, "
                         f"from frame {int(prev[t, k]) + 1}) is longer than max_gap = {max_gap}")
    cols = np.broadcast_to(np.arange(x2.shape[1]), x2.shape)
    lo = np.where(prev < 0, nxt, prev)
    hi = np.where(nxt >= n, prev, nxt)
    xlo, xhi = x2[lo, cols], x2[hi, cols]
    with np.errstate(invalid="ignore", divide="ignore"):
        frac = np.where(hi > lo, (idx - lo) / np.where(hi > lo, hi - lo, 1), 0.0)
    x2[bad2] = (xlo + frac * (xhi - xlo))[bad2]
    return x2.reshape(shape), int(bad2.sum())


def _mode(k, shape):
    idx = np.unravel_index(k, shape[1:])
    return int(idx[0]) if len(idx) == 1 else tuple(int(i) for i in idx)


def fill_series(series, max_gap=DEFAULT_MAX_GAP):
    """:func:`fill_dropouts` of a telemetry series: one array, or a (cos, sin) tuple of pairs.

    Parameters
    ----------
    series : ndarray (n_frames, ...) or tuple of them
        One series (called ``telemetry`` in messages), or Fourier pairs (``cos``, ``sin``).
    max_gap : int
        Longest run of consecutive missing frames of one mode that is filled (>= 1).

    Returns
    -------
    filled : ndarray or tuple
        The same structure without NaN/inf.
    n_filled : int
        Samples filled in all.
    """
    if not isinstance(series, tuple):
        return fill_dropouts(series, max_gap)
    names = ("cos", "sin") if len(series) == 2 else ("telemetry",) * len(series)
    filled = [fill_dropouts(x, max_gap, name) for x, name in zip(series, names)]
    return tuple(x for x, _ in filled), sum(k for _, k in filled)
