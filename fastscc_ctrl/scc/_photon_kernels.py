"""Compiled kernels of the photon noise (numba): the detector's cumulative mean count, and the
photons placed on it.

:func:`fastscc_ctrl.scc.photometry.add_photon_noise` draws a Poisson field as a Poisson number of
photons, each on a pixel drawn with probability proportional to its mean: :func:`cumulative_counts`
forms the running sum of the pixels' mean counts (negative intensities, which the optics' rounding
can leave, count as zero; a NaN or an infinity makes the total NaN), and :func:`place_photons` walks it once beside the photons' sorted
positions on [0, total), counting the photons that fall in each pixel's interval.
"""

import numba
import numpy as np

__all__ = ["cumulative_counts", "place_photons"]


@numba.njit(cache=True)
def _cumulative(image, scale, out):  # pragma: no cover - compiled
    total = 0.0
    finite = True
    for p in range(image.size):
        v = image[p]
        if v > 0.0:
            total += v * scale
        elif not v <= 0.0:  # NaN
            finite = False
        out[p] = total
    return total if finite and total < np.inf else np.nan


@numba.njit(cache=True)
def _place(cum, positions, counts):  # pragma: no cover - compiled
    n, n_pix = positions.size, cum.size
    j = 0
    for p in range(n_pix):
        edge = cum[p]
        start = j
        while j < n and positions[j] < edge:
            j += 1
        counts[p] = j - start
    if j < n:  # positions rounded up to the total itself: the last pixel with a positive mean
        p = n_pix - 1
        while p > 0 and cum[p] == cum[p - 1]:
            p -= 1
        counts[p] += n - j


def cumulative_counts(image, scale):
    """Running sum of ``max(image, 0) * scale`` over the flattened image, and its total.

    Parameters
    ----------
    image : ndarray of float64
        Contiguous; any shape (flattened in C order).
    scale : float
        Photons per unit of ``image``.

    Returns
    -------
    cum : ndarray (image.size,) of float64
    total : float
        ``cum[-1]`` (0 for an empty image); NaN where the image holds NaN or infinity.
    """
    flat = np.ascontiguousarray(image, dtype=np.float64).reshape(-1)
    cum = np.empty(flat.size)
    return cum, float(_cumulative(flat, float(scale), cum))


def place_photons(cum, positions):
    """Photons per pixel: how many sorted ``positions`` fall in each ``[cum[p-1], cum[p])``.

    Parameters
    ----------
    cum : ndarray (n_pix,) of float64
        From :func:`cumulative_counts` (non-decreasing).
    positions : ndarray of float64
        Sorted, in [0, cum[-1]]; one reaching ``cum[-1]`` (rounding) goes to the last pixel
        with a positive mean.

    Returns
    -------
    ndarray (n_pix,) of int64
    """
    counts = np.empty(cum.size, dtype=np.int64)
    _place(cum, np.ascontiguousarray(positions, dtype=np.float64), counts)
    return counts
