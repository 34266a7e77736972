"""Contrast: 5-sigma (standard deviation) contrast over the dark hole and contrast curves.

As G18 (Gerard et al. 2018, AJ 156, 106, section 3) and this paper's section 3.1:
contrast is 5 x the standard deviation of the image intensity over a region, divided by
the peak of the unocculted (off-axis) PSF. Curves use annuli out to 22 lambda/D inside
the square dark hole, so beyond its half-width (16 lambda/D) only its corners count.
"""

import numpy as np

__all__ = ["dark_hole_mask", "contrast_5sigma", "contrast_annular", "contrast_floor_fitted", "contrast_curve",
           "photon_noise_limit"]


def dark_hole_mask(u, size, half=True, inner=0.0):
    """Boolean mask of the square dark hole on the detector grid.

    Parameters
    ----------
    u : ndarray, shape (n,)
        Detector pixel coordinates (lambda/D), same along y.
    size : float
        Half-width of the square (lambda/D).
    half : bool
        Keep only x > 0 (the half dark hole of a single DM with amplitude errors).
    inner : float
        Exclude radii <= inner (lambda/D), e.g. the effective IWA.

    Returns
    -------
    ndarray of bool, shape (n, n)
    """
    x = u[None, :]
    y = u[:, None]
    m = (np.abs(x) <= size) & (np.abs(y) <= size) & (np.hypot(x, y) > inner)
    if half:
        m &= x > 0
    return m


def contrast_5sigma(image, peak, mask):
    """``5 std(image[mask]) / peak``.

    Parameters
    ----------
    image : ndarray
        Intensity.
    peak : float
        Peak of the unocculted PSF, same units.
    mask : ndarray of bool
        Region.

    Returns
    -------
    float
    """
    if not mask.any():
        raise ValueError("mask must select at least one pixel")
    return float(5 * np.std(image[mask]) / peak)


def contrast_annular(image, u, peak, mask, width=1.0):
    """5-sigma contrast over a region with the standard deviation taken in annuli (G18).

    G18's contrast curves (section 3) take the standard deviation in annuli of ``width``
    lambda/D; pooled over a region, that is ``5 sqrt(sum_a n_a var_a / sum_a n_a) / peak``
    (n_a pixels and variance var_a of the region in annulus a): the rms about each
    annulus's own mean. Unlike :func:`contrast_5sigma` it leaves out any radial profile,
    e.g. the slope of the reference pinhole's PSF across the dark hole.

    Parameters
    ----------
    image : ndarray, shape (..., n, n)
        Intensity (leading axes: several images).
    u : ndarray, shape (n,)
        Pixel coordinates (lambda/D).
    peak : float
        Unocculted PSF peak.
    mask : ndarray of bool, shape (n, n)
        Region (e.g. :func:`dark_hole_mask`).
    width : float
        Annulus width (lambda/D), > 0.

    Returns
    -------
    float or ndarray, shape (...)
    """
    if not mask.any():
        raise ValueError("mask must select at least one pixel")
    if not width > 0:
        raise ValueError(f"width must be > 0 (lambda/D), got {width}")
    r = np.hypot(u[None, :], u[:, None])[mask]
    ring = np.floor(r / width).astype(np.intp)
    ring = np.unique(ring, return_inverse=True)[1].ravel()
    counts = np.bincount(ring)
    x = np.asarray(image, dtype=float)[..., mask]
    flat = x.reshape(-1, x.shape[-1])
    means = np.stack([np.bincount(ring, row, counts.size) for row in flat]) / counts
    resid = flat - means[:, ring]
    out = 5 * np.sqrt(np.mean(resid**2, axis=-1)) / peak
    return float(out[0]) if x.ndim == 1 else out.reshape(x.shape[:-1])


def contrast_floor_fitted(image, floor, peak, mask):
    """5-sigma contrast over a region after the floor's image is removed by least squares.

    The pinhole reference's own PSF (and the coronagraph's leak) lies under every SCC image;
    in the loop it is dimmer than without aberrations (the atmosphere lowers its Strehl ratio),
    so subtracting it as is leaves a residual of its shape. Here its amplitude is fitted over the
    region, ``a = sum(I F) / sum(F^2)``, and the contrast is ``5 std(I - a F) / peak`` over it:
    the speckles alone, the floor's radial slope removed (unlike :func:`contrast_5sigma`) and its
    azimuthal structure too (unlike :func:`contrast_annular`).

    Parameters
    ----------
    image : ndarray, shape (n, n)
        Intensity.
    floor : ndarray, shape (n, n)
        The floor's image (the system without aberrations, e.g. ``SCCSystem(config).image()``).
    peak : float
        Unocculted PSF peak.
    mask : ndarray of bool, shape (n, n)

    Returns
    -------
    contrast, amplitude : float
        The contrast and the fitted amplitude a (the floor's, and that of any light of its
        shape, such as a speckle halo that falls with radius as the floor does).
    """
    if not mask.any():
        raise ValueError("mask must select at least one pixel")
    x = np.asarray(image, dtype=float)[mask]
    f = np.asarray(floor, dtype=float)[mask]
    a = float(x @ f / (f @ f)) if np.any(f) else 0.0
    return float(5 * np.std(x - a * f) / peak), a


def photon_noise_limit(mean_image, peak, mask, n_photons):
    """5-sigma contrast of photon noise alone in a mean of frames (G18 section 4).

    With ``n`` frames of ``n_photons`` photo-electrons each and a noiseless mean image
    I (fraction of the flux per pixel), each pixel's mean has Poisson standard deviation
    ``sqrt(I / n_photons_total)`` with ``n_photons_total = n n_photons``; over the region the
    limit is ``5 sqrt(mean(I)) / sqrt(n_photons_total) / peak``.

    Parameters
    ----------
    mean_image : ndarray, shape (n, n)
        Noiseless mean image.
    peak : float
        Unocculted PSF peak (same units).
    mask : ndarray of bool
        Region.
    n_photons : float
        Photo-electrons in the whole exposure (all frames), > 0.

    Returns
    -------
    float
    """
    if not mask.any():
        raise ValueError("mask must select at least one pixel")
    return float(5 * np.sqrt(max(float(np.mean(mean_image[mask])), 0.0) / n_photons) / peak)


def contrast_curve(image, u, peak, size=16.0, half=True, r_max=22.0, width=1.0, inner=0.0):
    """5-sigma contrast in annuli of ``width`` lambda/D, inside the square dark hole.

    Parameters
    ----------
    image : ndarray, shape (n, n)
        Intensity.
    u : ndarray, shape (n,)
        Pixel coordinates (lambda/D).
    peak : float
        Unocculted PSF peak.
    size : float
        Dark-hole half-width (lambda/D); beyond it only the corners are used.
    half : bool
        Half dark hole (x > 0).
    r_max : float
        Outer radius (lambda/D), default 22 (G18, this paper section 3.1).
    width : float
        Annulus width (lambda/D).
    inner : float
        Start of the first annulus (lambda/D).

    Returns
    -------
    radius : ndarray
        Annulus centres (lambda/D).
    contrast : ndarray
        5-sigma contrast; NaN for an annulus with fewer than 2 pixels.
    """
    edges = np.arange(inner, r_max + 1e-9, width)
    dh = dark_hole_mask(u, size, half)
    r = np.hypot(u[None, :], u[:, None])
    out = np.full(edges.size - 1, np.nan)
    for i, (lo, hi) in enumerate(zip(edges[:-1], edges[1:])):
        sel = dh & (r > lo) & (r <= hi)
        if sel.sum() >= 2:
            out[i] = 5 * np.std(image[sel]) / peak
    return (edges[:-1] + edges[1:]) / 2, out
