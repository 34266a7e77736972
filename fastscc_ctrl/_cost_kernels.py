"""Compiled kernel of the gain optimiser (numba): J'(g) and J''(g) of every mode in one pass.

For the integrator's rejection |H_rej(f; g)|^2 = a / (a + 2 g b + g^2 c)
(:func:`fastscc_ctrl.gains.rejection_coefficients`) and the modes' weighted PSDs
pw = w P a, with q = b + g c and D = a + g (b + q):

    J'(g)  = -2 sum_k pw_k q_k / D_k^2,
    J''(g) =    sum_k pw_k (8 q_k^2 / D_k - 2 c_k) / D_k^2

(:func:`fastscc_ctrl.gains.minimize_cost`'s Newton polish), each mode at its own gain,
threads over the modes, each mode's bands contiguous.
"""

import numba
import numpy as np

from ._threads import compiled_threads

__all__ = ["cost_derivatives"]


@numba.njit(parallel=True, cache=True)
def _derivatives(pwt, a, b, c, g, d1, d2):  # pragma: no cover - compiled
    n_modes, n_bands = pwt.shape
    for m in numba.prange(n_modes):
        gm = g[m]
        s1 = 0.0
        s2 = 0.0
        for k in range(n_bands):
            q = b[k] + gm * c[k]
            inv = 1.0 / (a[k] + gm * (b[k] + q))
            t = pwt[m, k] * inv * inv
            s1 += t * q
            s2 += t * (8.0 * q * q * inv - 2.0 * c[k])
        d1[m] = -2.0 * s1
        d2[m] = s2


def cost_derivatives(pwt, coeffs, g):
    """J'(g) and J''(g) of every mode at its gain (module docstring).

    Parameters
    ----------
    pwt : ndarray (M, K) of float64, C order
        Each mode's w P a over the bands.
    coeffs : tuple of ndarray (K,)
        a, b, c of :func:`fastscc_ctrl.gains.rejection_coefficients`.
    g : ndarray (M,)
        The gains.

    Returns
    -------
    d1, d2 : ndarray (M,)
    """
    a, b, c = (np.ascontiguousarray(v, dtype=float) for v in coeffs)
    d1, d2 = np.empty(pwt.shape[0]), np.empty(pwt.shape[0])
    compiled_threads()
    _derivatives(pwt, a, b, c, np.ascontiguousarray(g, dtype=float), d1, d2)
    return d1, d2
