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

The default estimator of the gain optimisation is :func:`multitaper_psd`, which resolves
each mode's loop bandwidth down to the record's own resolution 1/(N T): Welch's 256-frame
segments (0.98 Hz at 250 Hz) cannot see the power of slow modes, whose optimal gains are
~0.01 (loop bandwidths of ~0.4 Hz). :func:`mode_psd` picks the estimator and returns a
:class:`Spectrum` (frequencies, density, quadrature weights, degrees of freedom).
"""

from dataclasses import dataclass

import numpy as np
import scipy.fft

from ._psd_kernels import detrended_rows, taper_band_power
from ._threads import n_threads

__all__ = ["welch_psd", "multitaper_psd", "psd_frequencies", "check_series", "mode_psd", "Spectrum",
           "welch_dof", "DEFAULT_TAPERS", "DEFAULT_BAND_RATIO"]


def psd_frequencies(ts, nperseg=256):
    """Frequencies (Hz) of :func:`welch_psd`: k / (nperseg ts), k = 1 .. nperseg // 2.

    Parameters
    ----------
    ts : float
        Frame period (s).
    nperseg : int
        Welch segment length (frames).

    Returns
    -------
    ndarray (nperseg // 2,)
        The frequencies (Hz), DC left out.
    """
    return np.arange(1, nperseg // 2 + 1) / (nperseg * ts)


def check_series(x, nperseg, name="telemetry", finite=True):
    """Validate a (n_frames, ...) series for PSD estimation; raise ValueError naming the problem.

    ``finite=False`` skips the scan for NaN/inf (a full pass over the data):
    :func:`welch_psd` detects them more cheaply from the detrend's sums.

    Parameters
    ----------
    x : array_like (n_frames, ...)
        The series.
    nperseg : int
        Welch segment length (frames): even, >= 8, at most n_frames.
    name : str
        What the series is, for the messages.
    finite : bool
        Also refuse NaN and infinities.

    Returns
    -------
    ndarray
        ``x`` as an array.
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
                         "record more frames or lower nperseg")
    return x


def _check_finite(x, name):
    bad = ~np.isfinite(x)
    if bad.any():
        idx = [int(i) for i in np.unravel_index(np.argmax(bad), x.shape)]
        mode = idx[1] if len(idx) == 2 else tuple(idx[1:])
        raise ValueError(f"{name} contains NaN or inf values ({int(bad.sum())} of them, first at "
                         f"frame {idx[0]}, mode {mode}); dropouts='fill' "
                         "interpolates short gaps")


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
    import scipy.signal  # here: importing scipy.signal (and scipy.stats with it) takes ~1.5 s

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
    workers = n_threads()
    for s in starts:  # a loop over segments (n_frames / step of them), vectorised over modes
        if detrend:
            np.add(c0, c1 * (s + 0.5 * (nperseg - 1)), out=level, casting="same_kind")
        if detrend and exact_level:
            np.subtract(x2[s:s + nperseg], level, out=buf)
            np.multiply(buf, w[:, None], out=seg, casting="same_kind")
        else:
            np.multiply(x2[s:s + nperseg], w[:, None], out=seg, casting="same_kind")
        spec = scipy.fft.rfft(seg, axis=0, workers=workers)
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


DEFAULT_TAPERS = 3  #: sine tapers of :func:`multitaper_psd` (tests/test_psd_truth.py)
DEFAULT_BAND_RATIO = 0.05  #: relative width of its log-frequency bands
_MIN_FRAMES = 16
_BLOCK = 256  # modes per FFT block: zero-padded rows and spectra of ~8 MB each at 4,096 frames


@dataclass(frozen=True)
class Spectrum:
    """A PSD estimate of many modes with what its integral and its uncertainty need.

    Parameters
    ----------
    f : ndarray (K,)
        Frequencies (Hz) of the bands, increasing, in [0, f_n].
    psd : ndarray (K, ...)
        One-sided PSD (units^2/Hz) of each mode (any layout after axis 0).
    weights : ndarray (K,)
        Quadrature weights (Hz): the integral of PSD x h over 0..f_n is
        ``weights @ (psd * h)``; they sum to f_n (Welch: f_n - df / 2, its DC half-bin
        being dropped).
    dof : ndarray (K,)
        Equivalent chi-square degrees of freedom of each band's estimate.
    method : str
        ``"multitaper"`` or ``"welch"``.
    resolution_hz : float
        Frequency resolution of the underlying estimate (Hz).
    """

    f: np.ndarray
    psd: np.ndarray
    weights: np.ndarray
    dof: np.ndarray
    method: str
    resolution_hz: float

    def __post_init__(self):
        k = np.shape(self.f)[0]
        if np.shape(self.psd)[0] != k or np.shape(self.weights) != (k,) or np.shape(self.dof) != (k,):
            raise ValueError("f, psd, weights and dof must have the same length along axis 0")

    def with_psd(self, psd):
        """The same bands and weights with another density (e.g. a pseudo open-loop one).

        Parameters
        ----------
        psd : ndarray (K, ...)
            The new density on the same frequencies.

        Returns
        -------
        Spectrum
            A new spectrum.
        """
        return Spectrum(self.f, psd, self.weights, self.dof, self.method, self.resolution_hz)

    def flat(self):
        """The density as (K, n_modes), modes in C order.

        Returns
        -------
        ndarray (K, n_modes)
            :attr:`psd` reshaped.
        """
        return np.asarray(self.psd).reshape(self.f.size, -1)


def welch_dof(n_segments):
    """Chi-square degrees of freedom of a Hann, 50 %-overlap Welch estimate.

    nu = 2 n_s / (1 + 2 (1 - 1/n_s) rho^2), with rho = 1/6 the correlation of two Hann
    windows overlapping by half (Percival & Walden 1993, *Spectral Analysis for Physical
    Applications*, eq. 292b).

    Parameters
    ----------
    n_segments : int
        Number of segments averaged.

    Returns
    -------
    float
    """
    ns = float(n_segments)
    return 2 * ns / (1 + 2 * (1 - 1 / ns) / 36.0)


def _sine_taper_dft(padded, n, n_tapers):
    """The K sine tapers' DFTs X_k(f_m), f_m = m / ((n + 1) T) <= f_n, of each column.

    ``padded`` is (2 (n + 1), n_cols): each series in its first n samples, zeros after.
    The tapers v_k(t) = sqrt(2/(n+1)) sin(pi k (t+1) / (n+1)), t = 0..n-1, are orthonormal;
    with Y(j) the DFT of the series on the grid j / (2 (n+1) T) (one zero-padded FFT),
    sum_t v_k(t) x_t e^{-2 pi i f_m t T} = sqrt(2/(n+1)) [e^{i th} Y(2m-k) - e^{-i th} Y(2m+k)] / 2i,
    th = pi k / (n+1) (Riedel & Sidorenko 1995), so up to a unit phase
    X_k = sqrt(1/(2(n+1))) (Y(2m-k) - e^{-2 i th} Y(2m+k)), with Y(-j) = conj Y(j) and
    Y(n+1+j) = conj Y(n+1-j). (:func:`fastscc_ctrl._psd_kernels.taper_band_power` forms the
    same sums for the modes, compiled, straight into bands.)

    Returns
    -------
    ndarray (K, n_out, n_cols) of complex
    """
    y = scipy.fft.rfft(padded, axis=0)  # indices 0 .. n+1
    n_out = (n + 1) // 2 + 1
    j_max = 2 * (n_out - 1)
    beyond = j_max + n_tapers - (n + 1)
    pieces = [np.conj(y[n_tapers:0:-1]), y]
    if beyond > 0:
        pieces.append(np.conj(y[n:n - beyond:-1]))
    e = np.concatenate(pieces, axis=0)  # e[n_tapers + i] = Y(i)
    norm = np.sqrt(1.0 / (2 * (n + 1)))
    return np.stack([norm * (e[n_tapers - k:n_tapers - k + j_max + 1:2]
                             - np.exp(-2j * np.pi * k / (n + 1)) * e[n_tapers + k:n_tapers + k + j_max + 1:2])
                     for k in range(1, n_tapers + 1)])


def _fast_record(n):
    """The longest record n' <= n whose FFT length 2 (n' + 1) is 5-smooth (fast)."""
    size = scipy.fft.prev_fast_len(2 * (n + 1), real=True)
    while size % 2:
        size = scipy.fft.prev_fast_len(size - 1, real=True)
    return size // 2 - 1


def _log_bands(n_bins, band_ratio):
    """Start indices of bands of consecutive bins, each about ``band_ratio`` x its frequency wide."""
    starts, i = [], 0
    while i < n_bins:
        starts.append(i)
        i += max(1, int(band_ratio * i))
    return np.asarray(starts)


def multitaper_psd(x, ts, n_tapers=DEFAULT_TAPERS, band_ratio=DEFAULT_BAND_RATIO, dtype=np.float32,
                   name="telemetry"):
    """Sine-multitaper PSD of the whole record, averaged into log-frequency bands.

    The estimate resolves frequencies down to the record's own 1/((N+1) T), so that a slow
    mode's loop bandwidth (~g / (2 pi T), below 0.1 Hz for g ~ 0.01 at 4 ms) is seen:

    1. a least-squares line is removed from each whole series (as for Welch);
    2. K orthogonal sine tapers over the whole record (its last N frames, N <= the number
       of frames the longest with a fast FFT length 2 (N + 1), at most ~1 % fewer) (Riedel & Sidorenko 1995, IEEE Trans.
       Signal Process. 43, 188), averaged: resolution (K + 1) / (2 (N + 1) T), leakage
       sidelobes falling as f^-4 in power, 2K degrees of freedom per bin; all K spectra
       from one zero-padded FFT per mode (:func:`_sine_taper_dft`);
    3. the mean's removal lowers the expected power of bin m of white noise by the factor
       1 - (1/K) sum_k |X_k[u0]|^2 (u0 the unit constant); each bin is divided by it where
       it exceeds 0.5 (exact for a locally white spectrum);
    4. the power below the lowest resolved frequency, the variance of the removed ramp
       (c1^2 sum (t - t_mean)^2 / N), is not dropped: it is the lowest band [0, df / 2]
       (centre df / 4, df = 1 / ((N+1) T); the tapered estimate at f = 0 of the detrended
       series, mostly the detrend's hole, is replaced by it), where for white noise its expected
       density, (sigma^2 / N) / (df / 2), is the white level 2 sigma^2 T (to 1/N); a
       constant offset is not turbulence and is not counted; the total of the estimate is
       the detrended variance plus the ramp's (to the mean-correction of step 3);
    5. bins are averaged into bands about ``band_ratio`` x f wide (single bins below
       f = df / band_ratio): fewer bands for the optimiser, more degrees of freedom, and a
       band still narrower than the loop's features (|H_rej|^2 changes by ~band_ratio^2 / 24
       within one, second order in the midpoint rule).

    Parameters
    ----------
    x : array_like (n_frames, ...)
        Time on axis 0; any mode layout after it.
    ts : float
        Frame period (s).
    n_tapers : int
        Number of sine tapers K (>= 1).
    band_ratio : float
        Relative width of the log-frequency bands, in [0, 1]; 0: every bin.
    dtype : numpy dtype
        Working precision of the FFTs.
    name : str
        What ``x`` is called in error messages.

    Returns
    -------
    Spectrum

    References
    ----------
    Riedel & Sidorenko 1995; Percival & Walden 1993, *Spectral Analysis for Physical
    Applications*, ch. 7 (multitaper estimates and their degrees of freedom).
    """
    x = np.asarray(x)
    if x.ndim < 2:
        raise ValueError(f"{name} must have shape (n_frames, n_modes) or (n_frames, ny, nx); "
                         f"got a {x.ndim}-d array")
    if not np.issubdtype(x.dtype, np.number) or np.iscomplexobj(x):
        raise ValueError(f"{name} must hold real numbers, got dtype {x.dtype}")
    if not ts > 0:
        raise ValueError(f"ts must be > 0 (s), got {ts}")
    if int(n_tapers) != n_tapers or n_tapers < 1:
        raise ValueError(f"n_tapers must be an integer >= 1, got {n_tapers}")
    if not 0 <= band_ratio <= 1:
        raise ValueError(f"band_ratio must be in [0, 1], got {band_ratio}")
    n_all, mode_shape = x.shape[0], x.shape[1:]
    if n_all < max(_MIN_FRAMES, 4 * n_tapers):
        raise ValueError(f"{name} has {n_all} frames, too few for a PSD (at least "
                         f"{max(_MIN_FRAMES, 4 * n_tapers)})")
    n = _fast_record(n_all)
    x2 = x.reshape(n_all, -1)
    if not (np.all(np.isfinite(x2[:n_all - n].sum(axis=0))) if n < n_all else True):
        _check_finite(x, name)  # a NaN in the frames left out is still an error
    x2 = x2[n_all - n:]
    if x2.dtype not in (np.float32, np.float64):  # the kernels take float32 or float64
        x2 = x2.astype(np.float64)
    work = x2.dtype
    t = np.arange(n, dtype=float) - 0.5 * (n - 1)
    with np.errstate(invalid="ignore", over="ignore"):  # NaN/inf are reported below
        c1 = (t.astype(work) @ x2) / (t @ t)
        c0 = x2.mean(axis=0, dtype=float)
    if not (np.all(np.isfinite(c0)) and np.all(np.isfinite(c1))):
        _check_finite(x, name)
    n_out = (n + 1) // 2 + 1
    # X_k of the unit-norm constant, for the mean's loss (step 3); only that loss is undone:
    # the ramp's removed power is put back whole in the lowest band (step 4)
    basis = np.zeros((2 * (n + 1), 1))
    basis[:n, 0] = 1 / np.sqrt(n)
    xb = _sine_taper_dft(basis, n, n_tapers)  # (K, n_out, 1)
    factor = 1.0 - np.mean(np.abs(xb[..., 0]) ** 2, axis=0)
    scale = np.where(factor > 0.5, 1.0 / factor, 1.0)
    starts = _log_bands(n_out, band_ratio) if band_ratio > 0 else np.arange(n_out)
    df = 1.0 / ((n + 1) * ts)
    w = np.full(n_out, df)
    w[0] = 0.5 * df
    if n % 2:  # n odd: the last bin is Nyquist, a half bin
        w[-1] = 0.5 * df
    # each bin's factor: the tapers' mean 2 T |X_k|^2 / K with X_k's 1 / (2 (n + 1)), the
    # mean's correction (step 3) and the quadrature weight, summed into its band (step 5)
    bin_f = (2.0 * ts / (2 * (n + 1) * n_tapers)) * scale * w
    band_of = np.repeat(np.arange(starts.size), np.diff(np.append(starts, n_out)))
    c0f, c1f = np.asarray(c0, dtype=float), np.asarray(c1, dtype=float)
    acc = np.zeros((x2.shape[1], starts.size))
    block = np.zeros((min(_BLOCK, x2.shape[1]), 2 * (n + 1)), dtype=dtype)  # zero padding kept
    workers = n_threads()
    for b in range(0, x2.shape[1], _BLOCK):  # blocks of modes, each row a contiguous mode
        m = min(_BLOCK, x2.shape[1] - b)
        buf = block[:m]
        # the mean and the ramp removed in float64 (a large offset must not swamp the working
        # precision), then rounded to it
        detrended_rows(x2, b, c0f, c1f, t, buf[:, :n])
        y = scipy.fft.rfft(buf, axis=-1, workers=workers)  # Y(0 .. n + 1) of each mode
        taper_band_power(y, n, n_tapers, band_of, bin_f, acc[b:b + m])
    psd = acc.T  # (bands, modes), float64 until the end
    f = np.arange(n_out) * df
    f[0] = 0.25 * df
    wb = np.add.reduceat(w, starts)
    ramp = c1 ** 2 * (t @ t) / n
    psd[0] = ramp  # band 0 is bin 0 alone, [0, df / 2]: the ramp's power
    # a mode that is a line to working precision has no signal: exactly zero
    size = np.abs(c0) + np.abs(c1) * n
    rest = psd.sum(axis=0, dtype=float) - ramp
    psd *= (rest > (64 * np.finfo(dtype).eps * size) ** 2) / wb[:, None]  # rest: a variance
    psd = psd.astype(dtype)
    fb = np.add.reduceat(f * w, starts) / wb
    nb = np.diff(np.append(starts, n_out))
    dof = 2.0 * n_tapers * np.maximum(1.0, nb / (n_tapers + 1.0))
    return Spectrum(fb, psd.reshape((starts.size,) + mode_shape), wb, dof, "multitaper",
                    0.5 * (n_tapers + 1) * df)


def _welch_spectrum(x, ts, nperseg, name):
    f, p = welch_psd(x, ts, nperseg, name=name)
    n_seg = (x.shape[0] - nperseg) // (nperseg // 2) + 1
    return Spectrum(f, p, psd_weights(f), np.full(f.size, welch_dof(n_seg)), "welch",
                    1.5 / (nperseg * ts))


def psd_weights(f):
    """Quadrature weights of the Welch bins f_k = k df, k = 1..K (half weight at Nyquist).

    Parameters
    ----------
    f : ndarray, shape (K,)
        Bin frequencies (Hz) ``k df`` for ``k = 1 .. K``, the last one at Nyquist, as
        returned by :func:`welch_psd`.

    Returns
    -------
    ndarray, shape (K,)
        ``df`` for every bin, ``df / 2`` for the Nyquist bin: ``sum(w * psd)`` is the
        trapezoid rule over 0..f_n, the DC bin excluded.
    """
    w = np.full(f.size, f[0])
    w[-1] *= 0.5
    return w


def mode_psd(series, ts, nperseg=None, combine="sum", n_tapers=DEFAULT_TAPERS,
             band_ratio=DEFAULT_BAND_RATIO):
    """PSD of each mode, or of each cosine/sine pair.

    Parameters
    ----------
    series : ndarray (n_frames, ...) or tuple (cos, sin)
    ts : float
        Frame period (s).
    nperseg : int, optional
        Welch segment length (the paper's estimator, e.g. 256); None (default): the
        whole-record multitaper estimate :func:`multitaper_psd`.
    combine : {"sum", "amplitude"}
        For pairs: PSD(cos) + PSD(sin), or the PSD of sqrt(cos^2 + sin^2) (the paper's
        choice, sec. 3.2.1 step 2; see :mod:`fastscc_ctrl.optimize` for what it does to the
        gains).
    n_tapers, band_ratio
        Of :func:`multitaper_psd`.

    Returns
    -------
    Spectrum
        ``psd`` of shape (K, *mode_shape).
    """
    if nperseg is None:
        def one(x, name="telemetry"):
            return multitaper_psd(x, ts, n_tapers, band_ratio, name=name)
    else:
        def one(x, name="telemetry"):
            check_series(x, nperseg, name, finite=False)
            return _welch_spectrum(x, ts, nperseg, name)
    if isinstance(series, tuple):
        cos, sin = (np.asarray(s) for s in series)
        if cos.shape != sin.shape:
            raise ValueError(f"cos and sin must have equal shapes, got {cos.shape} and {sin.shape}")
        if combine == "sum":
            sc, ss = one(cos, "cos"), one(sin, "sin")
            return Spectrum(sc.f, sc.psd + ss.psd, sc.weights, sc.dof + ss.dof, sc.method,
                            sc.resolution_hz)
        if combine == "amplitude":
            for part, name in ((cos, "cos"), (sin, "sin")):
                if part.ndim >= 1 and np.issubdtype(part.dtype, np.number):
                    _check_finite(part, name)
            return one(np.hypot(cos, sin))
        raise ValueError(f"combine must be 'sum' or 'amplitude', got {combine!r}")
    return one(series)
