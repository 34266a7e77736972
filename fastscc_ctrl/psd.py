"""Temporal power spectral densities of modal telemetry, vectorised over all modes.

The estimator of Gerard et al. 2018 section 3.2.1: a linear detrend of each whole series,
then Welch's method (Welch 1967) with a Hann window, ``nperseg`` samples per segment, 50 %
overlap, one-sided density in units^2/Hz (the integral over 0..f_n is the variance), the DC
bin dropped. Numerically identical to ``scipy.signal.welch(scipy.signal.detrend(x, axis=0),
fs=1/ts, nperseg=nperseg, axis=0, detrend=False)[1:]`` (to float32 rounding) except at
the Nyquist bin, which
scipy leaves undoubled (so that a plain sum times df is the variance) and which here is the
density like every other bin (integrate with :func:`~fastscc_ctrl.gains.psd_weights`, the
trapezoid rule that halves it). nperseg must be even.

Speed: the linear trend c0 + c1 t of each mode is not subtracted sample by sample: its value
at each segment's centre is removed in the input's precision when that is finer than the
FFTs' (so that a large offset does not swamp the float32 rounding), or else from the FFT's
bins 0-1, and its slope part analytically from the windowed FFT, X_s - c1 FFT(w (tau - tau_c));
the work on the data is then a window multiplication (plus that subtraction) and one real
FFT per segment, vectorised over all modes (scipy.fft, float32, all cores).
"""

import os

import numpy as np
import scipy.fft
import scipy.signal

__all__ = ["welch_psd", "psd_frequencies", "check_series", "mode_psd"]

_WORKERS = os.cpu_count() or 1


def psd_frequencies(ts, nperseg=256):
    """Frequencies (Hz) of :func:`welch_psd`: k / (nperseg ts), k = 1 .. nperseg // 2."""
    return np.arange(1, nperseg // 2 + 1) / (nperseg * ts)


def check_series(x, nperseg, name="telemetry", finite=True):
    """Validate a (n_frames, ...) series for PSD estimation; raise ValueError naming the problem.

    ``finite=False`` skips the scan for NaN/inf (a full pass over the data):
    :func:`welch_psd` detects them more cheaply from the detrend's sums.
    """
    x = np.asarray(x)
    if x.ndim < 2:
        raise ValueError(f"{name} must have shape (n_frames, n_modes) or (n_frames, ny, nx); "
                         f"got a {x.ndim}-d array")
    if not np.issubdtype(x.dtype, np.number) or np.iscomplexobj(x):
        raise ValueError(f"{name} must hold real numbers, got dtype {x.dtype}")
    if finite:
        _check_finite(x, name)
    if nperseg < 8 or nperseg % 2:
        raise ValueError(f"nperseg must be an even number >= 8, got {nperseg}")
    if x.shape[0] < nperseg:
        raise ValueError(f"{name} has {x.shape[0]} frames, fewer than nperseg = {nperseg}; "
                         "record more frames or lower --nperseg")
    return x


def _check_finite(x, name):
    bad = ~np.isfinite(x)
    if bad.any():
        idx = [int(i) for i in np.unravel_index(np.argmax(bad), x.shape)]
        mode = idx[1] if len(idx) == 2 else tuple(idx[1:])
        raise ValueError(f"{name} contains NaN or inf values ({int(bad.sum())} of them, first at "
                         f"frame {idx[0]}, mode {mode})")


def welch_psd(x, ts, nperseg=256, detrend=True, dtype=np.float32, name="telemetry"):
    """One-sided Welch PSD of every mode of a telemetry series, DC bin dropped.

    Parameters
    ----------
    x : array_like, shape (n_frames, ...)
        Time on axis 0; any mode layout after it.
    ts : float
        Frame period (s).
    nperseg : int
        Samples per segment (Hann window, 50 % overlap).
    detrend : bool
        Remove a least-squares line fitted to each whole series first.
    dtype : numpy dtype
        Working precision of the FFTs (float32 by default: ~1e-7 relative, ample for PSDs).
    name : str
        What ``x`` is called in error messages.

    Returns
    -------
    f : ndarray, shape (nperseg // 2,)
        Frequencies (Hz), from 1/(nperseg ts) to f_n.
    psd : ndarray, shape (nperseg // 2,) + x.shape[1:]
        One-sided PSD (units^2/Hz).

    References
    ----------
    Welch 1967, IEEE Trans. Audio Electroacoust. 15, 70; Gerard et al. 2018 sec. 3.2.1.
    """
    x = check_series(x, nperseg, name, finite=not detrend)
    if not ts > 0:
        raise ValueError(f"ts must be > 0 (s), got {ts}")
    n, mode_shape = x.shape[0], x.shape[1:]
    x2 = x.reshape(n, -1)
    step = nperseg // 2
    starts = np.arange(0, n - nperseg + 1, step)
    w = scipy.signal.get_window("hann", nperseg).astype(dtype)
    cdtype = np.result_type(dtype, np.complex64)
    tau = np.arange(nperseg, dtype=float) - 0.5 * (nperseg - 1)  # centred on the segment
    w0 = scipy.fft.rfft(w.astype(float))[:, None]
    w1 = scipy.fft.rfft(w * tau)[:, None].astype(cdtype)
    acc = np.zeros((nperseg // 2 + 1, x2.shape[1]), dtype=dtype)
    seg = np.empty((nperseg, x2.shape[1]), dtype=dtype)
    if detrend:
        t = np.arange(n, dtype=float)
        tc = t - t.mean()
        work = x2.dtype if x2.dtype in (np.float32, np.float64) else np.float64
        with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf are reported below
            c1 = (tc.astype(work) @ x2) / (tc @ tc)  # no float64 copy of float32 telemetry
            c0 = x2.mean(axis=0, dtype=float) - c1 * t.mean()
        if not (np.all(np.isfinite(c0)) and np.all(np.isfinite(c1))):
            _check_finite(x, name)  # a NaN or inf anywhere makes the sums non-finite
        trend1 = (c1 * w1).astype(cdtype)  # the slope about the segment centre, every segment
        level = np.empty(x2.shape[1], dtype=work)
        # Input more precise than the FFTs: remove the line's value at the segment centre in
        # the input's precision before the cast, or a large offset would swamp the float32
        # rounding. Input already in the working precision is no more exact than that
        # rounding, so the level is removed from the FFT instead (only bins 0-1 of the
        # periodic Hann window's DFT are non-zero), saving a pass over the data.
        exact_level = np.finfo(work).eps < np.finfo(dtype).eps
        n0 = int(np.max(np.nonzero(np.abs(w0[:, 0]) > 1e-9 * np.abs(w0[0, 0]))[0])) + 1
        w0 = w0[:n0].astype(cdtype)
        buf = np.empty((nperseg, x2.shape[1]), dtype=work) if exact_level else None
    for s in starts:  # a loop over segments (n_frames / step of them), vectorised over modes
        if detrend:
            np.add(c0, c1 * (s + 0.5 * (nperseg - 1)), out=level, casting="same_kind")
        if detrend and exact_level:
            np.subtract(x2[s:s + nperseg], level, out=buf)
            np.multiply(buf, w[:, None], out=seg, casting="same_kind")
        else:
            np.multiply(x2[s:s + nperseg], w[:, None], out=seg, casting="same_kind")
        spec = scipy.fft.rfft(seg, axis=0, workers=_WORKERS)
        if detrend:
            if not exact_level:
                spec[:n0] -= level.astype(dtype) * w0
            spec -= trend1
        acc += spec.real * spec.real
        acc += spec.imag * spec.imag
    if detrend:
        # A mode that is a line to working precision (constant or a ramp) has no signal:
        # its PSD is rounding noise, returned as exactly zero.
        resid = acc.sum(axis=0, dtype=float) / (starts.size * float(w.astype(float) @ w.astype(float)) * nperseg)
        size = np.abs(c0) + np.abs(c1) * n
        acc[:, resid <= (64 * np.finfo(dtype).eps * size) ** 2] = 0.0
    scale = 2.0 * ts / (float(w.astype(float) @ w.astype(float)) * starts.size)
    psd = acc[1:] * dtype(scale)  # every bin doubled, Nyquist included: a density there too
    return psd_frequencies(ts, nperseg), psd.reshape((nperseg // 2,) + mode_shape)


def mode_psd(series, ts, nperseg=256, combine="sum"):
    """PSD of each mode, or of each cosine/sine pair.

    Parameters
    ----------
    series : ndarray (n_frames, ...) or tuple (cos, sin)
    combine : {"sum", "amplitude"}
        For pairs: PSD(cos) + PSD(sin), or the PSD of sqrt(cos^2 + sin^2) (the paper's
        choice, sec. 3.2.1 step 2).

    Returns
    -------
    f : ndarray (K,)
    psd : ndarray (K, *mode_shape)
    """
    if isinstance(series, tuple):
        cos, sin = (check_series(s, nperseg, name, finite=False) for s, name in zip(series, ("cos", "sin")))
        if cos.shape != sin.shape:
            raise ValueError(f"cos and sin must have equal shapes, got {cos.shape} and {sin.shape}")
        if combine == "sum":
            f, p = welch_psd(cos, ts, nperseg, name="cos")
            return f, p + welch_psd(sin, ts, nperseg, name="sin")[1]
        if combine == "amplitude":
            check_series(cos, nperseg, "cos")
            check_series(sin, nperseg, "sin")
            return welch_psd(np.hypot(cos, sin), ts, nperseg)
        raise ValueError(f"combine must be 'sum' or 'amplitude', got {combine!r}")
    return welch_psd(series, ts, nperseg)
