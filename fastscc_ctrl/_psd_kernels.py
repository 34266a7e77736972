"""Compiled kernels of the multitaper PSD (numba): the detrended, transposed block and the
tapers' band powers.

:func:`fastscc_ctrl.psd.multitaper_psd` transforms blocks of modes, each mode a contiguous,
zero-padded row (a real FFT along the last axis runs ~2.7x faster than along the first of
a (frames, modes) array). :func:`detrended_rows` writes that block from the (frames, modes)
telemetry with each mode's mean and ramp removed, in tiles of 16 columns x 64 frames (one
cache line of the input per frame, a tile in L1; 4x faster than a column at a time).
:func:`taper_band_power` forms, from each row's zero-padded DFT Y, the sine tapers' spectra X_k(f_m) = Y(2m - k) - exp(-2 i pi k / (n + 1)) Y(2m + k) (Riedel &
Sidorenko 1995; the derivation in :func:`fastscc_ctrl.psd._sine_taper_dft`), their powers
summed over k and weighted per bin, and adds them into the bins' log-frequency bands, in one
pass over the DFT.
"""

import numba
import numpy as np

from ._threads import compiled_threads

__all__ = ["detrended_rows", "taper_band_power"]

_TILE_COLS, _TILE_FRAMES = 16, 64  # a tile: one 64-byte line of float32 input per frame, in L1


@numba.njit(parallel=True, cache=True)
def _detrend(x, first, c0, c1, t, out):  # pragma: no cover - compiled
    n, m = out.shape[1], out.shape[0]
    n_ti = (n + _TILE_FRAMES - 1) // _TILE_FRAMES
    n_tj = (m + _TILE_COLS - 1) // _TILE_COLS
    for tile in numba.prange(n_ti * n_tj):
        j0 = (tile % n_tj) * _TILE_COLS
        i0 = (tile // n_tj) * _TILE_FRAMES
        i1 = min(i0 + _TILE_FRAMES, n)
        for j in range(j0, min(j0 + _TILE_COLS, m)):
            col = first + j
            level, slope = c0[col], c1[col]
            for i in range(i0, i1):
                out[j, i] = (x[i, col] - level) - t[i] * slope


@numba.njit(cache=True, inline="always")
def _power(a, b, cr, ci):  # pragma: no cover - compiled
    # |a - (cr + i ci) b|^2
    xr = a.real - (cr * b.real - ci * b.imag)
    xi = a.imag - (cr * b.imag + ci * b.real)
    return xr * xr + xi * xi


@numba.njit(cache=True)
def _taper_power(row, n, mm, k, cr, ci):  # pragma: no cover - compiled
    # |Y(2m - k) - e^{-2 i pi k/(n+1)} Y(2m + k)|^2 with a real row's symmetries
    i1 = 2 * mm - k
    a = np.conj(row[-i1]) if i1 < 0 else row[i1]
    i2 = 2 * mm + k
    b = row[i2] if i2 <= n + 1 else np.conj(row[2 * (n + 1) - i2])
    return _power(a, b, cr, ci)


@numba.njit(parallel=True, cache=True)
def _bands(y, n, phase, band_of, bin_w, out):  # pragma: no cover - compiled
    rows = y.shape[0]
    n_out = bin_w.shape[0]
    n_tapers = phase.shape[0]
    for j in numba.prange(rows):
        row = y[j]
        s = np.zeros(n_out)  # each bin's power, summed over the tapers in order k = 1 .. K
        for k in range(1, n_tapers + 1):
            cr, ci = phase[k - 1].real, phase[k - 1].imag
            lo = min((k + 1) // 2, n_out)  # from here 2m - k >= 0 ...
            hi = max(lo, min(n_out, (n + 1 - k) // 2 + 1))  # ... and up to here 2m + k <= n + 1
            for mm in range(lo):
                s[mm] += _taper_power(row, n, mm, k, cr, ci)
            for mm in range(lo, hi):  # no reflection: a plain strided loop
                s[mm] += _power(row[2 * mm - k], row[2 * mm + k], cr, ci)
            for mm in range(hi, n_out):
                s[mm] += _taper_power(row, n, mm, k, cr, ci)
        band = band_of[0]
        acc = 0.0  # the current band's sum (bands are runs of consecutive bins)
        for mm in range(n_out):
            if band_of[mm] != band:
                out[j, band] += acc
                band, acc = band_of[mm], 0.0
            acc += s[mm] * bin_w[mm]
        out[j, band] += acc


def detrended_rows(x, first, c0, c1, t, out):
    """``out[j, i] = x[i, first + j] - c0[first + j] - t[i] c1[first + j]`` for i < out's width.

    Parameters
    ----------
    x : ndarray (n_frames, n_modes)
        The telemetry (float32 or float64, C order).
    first : int
        The block's first mode.
    c0, c1 : ndarray (n_modes,) of float64
        Each mode's mean and slope (per frame).
    t : ndarray (n_frames,) of float64
        Frame times about their mean.
    out : ndarray (m, n) of the working precision
        Written in place: row j is mode ``first + j``'s first n detrended frames (the
        subtraction in float64, then rounded to ``out``'s precision).
    """
    compiled_threads()
    _detrend(x, first, c0, c1, t, out)


def taper_band_power(y, n, n_tapers, band_of, bin_w, out):
    """Add each row's sine-taper power, weighted per bin, into its bands.

    ``out[j, band_of[m]] += bin_w[m] sum_{k=1..K} |Y_j(2m - k) - e^{-2 i pi k/(n+1)} Y_j(2m + k)|^2``,
    with Y_j(-i) = conj Y_j(i) and Y_j(n + 1 + i) = conj Y_j(n + 1 - i) (a real row's DFT).

    Parameters
    ----------
    y : ndarray (m, n + 2) of complex
        Real FFT of each zero-padded row of length 2 (n + 1).
    n : int
        Record length (frames).
    n_tapers : int
        Tapers K.
    band_of : ndarray (n_out,) of int64
        The band of each output bin m = 0 .. n_out - 1.
    bin_w : ndarray (n_out,) of float64
        Each bin's factor (normalisation x quadrature weight x the mean's correction).
    out : ndarray (m, n_bands) of float64
        Accumulated in place.
    """
    phase = np.exp(-2j * np.pi * np.arange(1, n_tapers + 1) / (n + 1))
    compiled_threads()
    _bands(y, n, phase, band_of, bin_w, out)
