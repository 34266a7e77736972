"""Design of the SCC mask's Gaussian bump: fringe visibility over (FWHM, amplitude).

The paper (section 3.1) maximised fringe visibility (section 2.2) over the bump's FWHM
and amplitude for its APLC and found 2.4 lambda/D and 2.8 um. This module maps fringe
visibility on a grid of both and refines the best grid point with a bounded Nelder-Mead
search (Nelder & Mead 1965; scipy ``minimize``), in this simulator's model.
"""

from dataclasses import dataclass

import numpy as np
from scipy.optimize import minimize

from .sensing import fringe_visibility

__all__ = ["BumpOptimum", "optimize_bump", "check_bump_grids", "grid_optimum", "refine_bump_optimum"]


@dataclass(frozen=True)
class BumpOptimum:
    """Result of :func:`optimize_bump`.

    Parameters
    ----------
    fwhm : ndarray, shape (n_f,)
        Grid of FWHM (lambda_0/D).
    amplitude : ndarray, shape (n_a,)
        Grid of peak OPD (m).
    visibility : ndarray, shape (n_a, n_f)
        Fringe visibility on the grid.
    best_fwhm, best_amplitude, best_visibility : float
        Refined optimum.
    """

    fwhm: np.ndarray
    amplitude: np.ndarray
    visibility: np.ndarray
    best_fwhm: float
    best_amplitude: float
    best_visibility: float

    def to_dict(self):
        """Plain-dict form (lists), e.g. for JSON.

        Returns
        -------
        dict
            Field name -> value, arrays as lists.
        """
        return {
            "fwhm": self.fwhm.tolist(),
            "amplitude": self.amplitude.tolist(),
            "visibility": self.visibility.tolist(),
            "best_fwhm": self.best_fwhm,
            "best_amplitude": self.best_amplitude,
            "best_visibility": self.best_visibility,
        }


def optimize_bump(system, fwhm, amplitude, refine=True):
    """Map fringe visibility over bump FWHM and amplitude, then refine the best point.

    Parameters
    ----------
    system : SCCSystem
        SCC system (its static aberrations are kept; no photon noise).
    fwhm : array_like
        FWHM grid (lambda_0/D), each > 0.
    amplitude : array_like
        Amplitude grid (m OPD), each >= 0.
    refine : bool
        Refine with Nelder-Mead inside the grid's bounds.

    Returns
    -------
    BumpOptimum
    """
    fwhm, amplitude = check_bump_grids(fwhm, amplitude)

    def fv(f, a):
        v = system.variant(bump_fwhm=float(f), bump_amplitude=float(a))
        return fringe_visibility(v.image(), v.optics)

    vis = np.array([[fv(f, a) for f in fwhm] for a in amplitude])
    best = refine_bump_optimum(fv, fwhm, amplitude, vis, maxfev=60) if refine else grid_optimum(fwhm, amplitude, vis)
    return BumpOptimum(fwhm, amplitude, vis, *best)


def check_bump_grids(fwhm, amplitude):
    """Validate the bump grids: >= 2 FWHM values > 0 (lambda/D), >= 2 amplitudes >= 0 (m).

    Parameters
    ----------
    fwhm, amplitude : array_like
        Grids.

    Returns
    -------
    fwhm, amplitude : ndarray of float
    """
    fwhm = np.asarray(fwhm, dtype=float)
    amplitude = np.asarray(amplitude, dtype=float)
    if fwhm.size < 2 or np.any(fwhm <= 0):
        raise ValueError("fwhm must hold >= 2 values, each > 0 (lambda/D)")
    if amplitude.size < 2 or np.any(amplitude < 0):
        raise ValueError("amplitude must hold >= 2 values, each >= 0 (m)")
    return fwhm, amplitude


def grid_optimum(fwhm, amplitude, vis):
    """Best grid point ``(fwhm, amplitude, visibility)`` of ``vis[i_amplitude, j_fwhm]``.

    Parameters
    ----------
    fwhm, amplitude : ndarray
        Grids.
    vis : ndarray, shape (amplitude.size, fwhm.size)
        Fringe visibility on the grid.

    Returns
    -------
    tuple of float
    """
    ia, jf = np.unravel_index(np.argmax(vis), vis.shape)
    return float(fwhm[jf]), float(amplitude[ia]), float(vis[ia, jf])


def refine_bump_optimum(fv, fwhm, amplitude, vis, maxfev=60):
    """Refine the best grid point with a bounded Nelder-Mead search (Nelder & Mead 1965).

    Parameters
    ----------
    fv : callable
        ``fv(fwhm, amplitude)``: fringe visibility at one point (lambda/D, m).
    fwhm, amplitude : ndarray
        Grids (their ranges bound the search).
    vis : ndarray, shape (amplitude.size, fwhm.size)
        Fringe visibility on the grid.
    maxfev : int
        Evaluations allowed.

    Returns
    -------
    tuple of float
        ``(fwhm, amplitude, visibility)``: the search's end point if better than the grid's.
    """
    best = grid_optimum(fwhm, amplitude, vis)
    scale = np.array([1.0, 1e-6])  # search in (lambda/D, um)
    bounds = [(fwhm.min(), fwhm.max()), (amplitude.min() / 1e-6, amplitude.max() / 1e-6)]
    res = minimize(
        lambda p: -fv(*(p * scale)),
        np.array([best[0], best[1] / 1e-6]),
        method="Nelder-Mead",
        bounds=bounds,
        options={"xatol": 1e-3, "fatol": 1e-5, "maxfev": maxfev},
    )
    if -res.fun > best[2]:
        best = (float(res.x[0]), float(res.x[1] * 1e-6), float(-res.fun))
    return best
