"""Compiled kernel of the photon noise (numba): Poisson counts by inversion, one uniform variate
per pixel.

:func:`fastscc_ctrl.scc.photometry.add_photon_noise` draws one uniform U_p on [0, 1) per pixel and
:func:`invert_counts` turns it into the pixel's count, the least k with U_p < F(k; lambda_p), F
the Poisson distribution function. A pixel with U_p < 1 - lambda_p has no photon (F(0) =
exp(-lambda_p) > 1 - lambda_p), decided without an exponential: that is almost every pixel
behind a coronagraph. The rest are inverted by the recursion
p_k = p_{k-1} lambda / k from p_0 = exp(-lambda) (Devroye 1986, *Non-Uniform Random Variate
Generation*, section X.3.2). A count is a non-decreasing function of its pixel's mean for a
fixed variate, so two nearly equal images given the same stream get nearly the same counts
(the common random numbers of paired loops and sweeps). Pixels of mean above :data:`INVERSION_LIMIT`
are listed for the caller, which draws them with ``Generator.poisson``. The kernel releases the
interpreter's lock: the loops of a closed-loop frame draw their noise on threads at once.
"""

import math

import numba
import numpy as np

__all__ = ["invert_counts", "INVERSION_LIMIT"]

#: Mean counts above this are not inverted (the recursion's cost grows with the mean).
INVERSION_LIMIT = 30.0


@numba.njit(cache=True, nogil=True)
def _invert(image, scale, u, limit, counts, bright):  # pragma: no cover - compiled
    n_bright = 0
    finite = True
    for p in range(image.size):
        v = image[p]
        counts[p] = 0
        if not v > 0.0:
            if not v <= 0.0:  # NaN
                finite = False
            continue
        if v == np.inf:
            finite = False
            continue
        lam = v * scale
        if not lam <= limit:  # a bright pixel: the caller's
            bright[n_bright] = p
            n_bright += 1
            continue
        up = u[p]
        if up < 1.0 - lam:
            continue
        pk = math.exp(-lam)
        cdf = pk
        k = 0
        k_max = int(lam + 40.0 * math.sqrt(lam) + 40.0)  # beyond: F = 1 to rounding
        while up >= cdf and k < k_max:
            k += 1
            pk *= lam / k
            cdf += pk
        counts[p] = k
    return n_bright if finite else -1


def invert_counts(image, scale, uniforms, limit=INVERSION_LIMIT):
    """Poisson counts of means ``max(image, 0) * scale`` from one uniform variate per pixel.

    Parameters
    ----------
    image : ndarray of float64
        Any shape (flattened in C order).
    scale : float
        Photons per unit of ``image``.
    uniforms : ndarray of float64
        One variate on [0, 1) per pixel, ``image.size`` of them.
    limit : float
        Means above it are left to the caller.

    Returns
    -------
    counts : ndarray (image.size,) of int64
        0 at the pixels returned in ``bright``.
    bright : ndarray of intp or None
        The flat indices of the pixels of mean above ``limit``; None where the image holds NaN
        or infinity.
    """
    flat = np.ascontiguousarray(image, dtype=np.float64).reshape(-1)
    counts = np.empty(flat.size, dtype=np.int64)
    bright = np.empty(flat.size, dtype=np.intp)
    n = _invert(flat, float(scale), np.ascontiguousarray(uniforms, dtype=np.float64), float(limit),
                counts, bright)
    return counts, (None if n < 0 else bright[:n])
