"""Welch PSDs: agreement with scipy, normalisation, an analytic AR(1) spectrum, bad input."""

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from fastscc_ctrl.psd import psd_frequencies, welch_psd

TS = 0.004


def test_matches_scipy_detrend_then_welch():
    rng = np.random.default_rng(3)
    t = np.arange(2000)[:, None]
    x = rng.standard_normal((2000, 40)).cumsum(axis=0) * 0.1 + 3e-3 * t + rng.standard_normal((2000, 40))
    f, p = welch_psd(x, TS, dtype=np.float64)
    fs, ps = scipy.signal.welch(scipy.signal.detrend(x, axis=0), fs=1 / TS, nperseg=256, axis=0,
                                detrend=False)
    ps = ps[1:]
    ps[-1] *= 2  # scipy leaves the Nyquist bin of an even segment undoubled; we do not
    assert_allclose(f, fs[1:])
    assert_allclose(p, ps, rtol=1e-10)
    _, p32 = welch_psd(x, TS)  # float32 working precision
    assert_allclose(p32, ps, rtol=1e-4)
    # with the trapezoid weights (half at Nyquist) the integral is scipy's sum times df
    from fastscc_ctrl.gains import psd_weights
    assert_allclose(psd_weights(f) @ p, ps[:-1].sum(axis=0) * f[0] + ps[-1] * f[0] / 2, rtol=1e-10)


def test_mode_layout_preserved_and_frequencies():
    x = np.random.default_rng(0).standard_normal((600, 3, 5))
    f, p = welch_psd(x, TS, nperseg=128)
    assert p.shape == (64, 3, 5)
    assert_allclose(f, psd_frequencies(TS, 128))
    assert f[-1] == pytest.approx(0.5 / TS)


def test_white_noise_level_and_ar1_shape():
    # White noise of variance s^2 has the one-sided density 2 s^2 T. Each Welch bin averages
    # 15 half-overlapping Hann segments (2048 frames, step 128); the overlap leaves ~0.95 x 15
    # independent ones, so one mode's relative standard error is ~1/sqrt(14) ~ 0.27; the mean
    # over 400 independent modes has ~0.013, so 5 % is a ~4 sigma bound per bin.
    rng = np.random.default_rng(1)
    n, m, s, a = 2048, 400, 1.3, 0.6
    f, p = welch_psd(s * rng.standard_normal((n, m)), TS)
    assert_allclose(p.mean(axis=1), 2 * s * s * TS, rtol=0.05)
    # AR(1) x_k = a x_{k-1} + e_k: one-sided PSD 2 T s^2 / |1 - a exp(-2 pi i f T)|^2
    x = scipy.signal.lfilter([1.0], [1.0, -a], s * rng.standard_normal((n, m)), axis=0)
    f, p = welch_psd(x, TS)
    theory = 2 * TS * s * s / np.abs(1 - a * np.exp(-2j * np.pi * f * TS)) ** 2
    assert_allclose(p.mean(axis=1), theory, rtol=0.05)


@pytest.mark.parametrize("x, match", [
    (np.zeros(500), "1-d"), (np.zeros((100, 4)), "fewer than nperseg"),
    (np.where(np.eye(300, 4) > 0, np.nan, 0.0), "NaN"), (np.full((300, 2), np.inf), "NaN or inf")])
def test_bad_series(x, match):
    with pytest.raises(ValueError, match=match):
        welch_psd(x, TS)


def test_large_offset_does_not_swamp_float32():
    # A red process of std ~2 on an offset of 1000 (a flat DM map, say) with a drift: float32
    # holds the offset to ~6e-5, more than the high-frequency amplitude; the level is removed
    # in float64 before the cast, so the float32 PSD matches the float64 one to rounding.
    rng = np.random.default_rng(7)
    x = scipy.signal.lfilter([1.0], [1.0, -0.9], rng.standard_normal((2048, 20)), axis=0)
    x += 1000.0 + 0.01 * np.arange(2048)[:, None]
    _, p32 = welch_psd(x, TS)
    _, p64 = welch_psd(x, TS, dtype=np.float64)
    assert_allclose(p32, p64, rtol=1e-4)


def test_lines_have_no_signal():
    # constant and ramp series: after the detrend only rounding is left, returned as zero
    x = np.empty((1024, 3))
    x[:, 0] = 7.25
    x[:, 1] = 2.0 + 0.3 * np.arange(1024)
    x[:, 2] = np.random.default_rng(0).standard_normal(1024)
    for dtype in (np.float64, np.float32):
        _, p = welch_psd(x.astype(dtype), TS)
        assert np.all(p[:, :2] == 0) and np.all(p[:, 2] > 0)


def test_odd_segment_length_refused():
    with pytest.raises(ValueError, match="even"):
        welch_psd(np.zeros((1000, 2)), TS, nperseg=255)


# --- the whole-record sine multitaper (the gain optimiser's default) ---------------------

def test_multitaper_matches_direct_tapered_sums_after_detrend():
    # the one-FFT evaluation (Riedel & Sidorenko 1995) against the definition: detrend, taper
    # with v_k(t) = sqrt(2/(n+1)) sin(pi k (t+1)/(n+1)), DFT at m/((n+1) T), mean of |.|^2
    from fastscc_ctrl.psd import multitaper_psd

    rng = np.random.default_rng(4)
    n, k_tap = 999, 3  # 2 (n + 1) = 2000 is a fast FFT length: no frame dropped
    x = rng.standard_normal((n, 5)).cumsum(axis=0) + 3.0 + 0.01 * np.arange(n)[:, None]
    spec = multitaper_psd(x, TS, k_tap, band_ratio=0.0, dtype=np.float64)
    t = np.arange(n)
    xd = scipy.signal.detrend(x, axis=0)
    fm = np.arange((n + 1) // 2 + 1) / ((n + 1) * TS)
    acc = 0.0
    for k in range(1, k_tap + 1):
        v = np.sqrt(2 / (n + 1)) * np.sin(np.pi * k * (t + 1) / (n + 1))
        acc = acc + np.abs(np.exp(-2j * np.pi * np.outer(fm, t) * TS) @ (v[:, None] * xd)) ** 2
    direct = 2 * TS * acc / k_tap
    # above the lowest bins the detrend correction 1 / (1 - lost) is 1 to < 1e-5 (the
    # constant's and ramp's tapered DFTs fall as 1/m^2)
    assert_allclose(spec.psd[100:], direct[100:], rtol=1e-5)
    assert np.all(spec.psd[1:100] >= direct[1:100] * (1 - 1e-9))  # only ever raised
    # the total (discrete Parseval on the (n+1)-point grid): the taper-weighted energy
    # sum_t wbar(t) xd_t^2, wbar = mean_k v_k^2, plus the removed ramp's variance (kept in
    # band 0); white noise plus a ramp, so that the mean-loss correction of the lowest bins
    # (a few 1/n of the total) stays below the 1 % tolerance
    w = rng.standard_normal((n, 5)) + 3.0 + 0.01 * t[:, None]
    spec = multitaper_psd(w, TS, k_tap, band_ratio=0.0, dtype=np.float64)
    wbar = np.mean([2 / (n + 1) * np.sin(np.pi * k * (t + 1) / (n + 1)) ** 2 for k in range(1, k_tap + 1)], axis=0)
    c1 = np.polyfit(t, w, 1)[0]
    ramp = c1 ** 2 * np.sum((t - t.mean()) ** 2) / n
    assert_allclose(spec.weights @ spec.psd, wbar @ scipy.signal.detrend(w, axis=0) ** 2 + ramp, rtol=0.01)
    assert_allclose(spec.weights.sum(), 0.5 / TS, rtol=1e-12)


@pytest.mark.parametrize("n, k_tap", [(17, 4), (18, 7), (63, 1), (64, 5), (999, 3)])
def test_taper_kernel_matches_the_definition_at_every_bin(n, k_tap):
    # the compiled band kernel (its reflected edge bins and its plain interior, each bin its own
    # band) against the tapers' DFTs formed from their definition, sum_t v_k(t) x_t e^{-2 pi i f_m t}
    from fastscc_ctrl._psd_kernels import taper_band_power

    rng = np.random.default_rng(n)
    x = rng.standard_normal((3, n))
    padded = np.zeros((3, 2 * (n + 1)))
    padded[:, :n] = x
    n_out = (n + 1) // 2 + 1
    out = np.zeros((3, n_out))
    bin_w = rng.uniform(0.5, 2.0, n_out)
    taper_band_power(np.fft.rfft(padded, axis=-1), n, k_tap, np.arange(n_out), bin_w, out)
    t = np.arange(n)
    dft = np.exp(-2j * np.pi * np.outer(np.arange(n_out), t) / (n + 1))
    power = sum(np.abs((np.sqrt(2 / (n + 1)) * np.sin(np.pi * k * (t + 1) / (n + 1)) * x) @ dft.T) ** 2
                for k in range(1, k_tap + 1))
    # the kernel's sums carry the 2 (n + 1) of X_k's normalisation (fastscc_ctrl.psd._sine_taper_dft)
    assert_allclose(out, 2 * (n + 1) * power * bin_w, rtol=1e-9, atol=1e-12 * np.max(power))


def test_multitaper_is_unbiased_for_white_noise_and_ar1():
    # white noise of variance s^2: E[PSD] = 2 s^2 T in every band from the third on (the
    # mean's loss is undone; the ramp's removed power sits in band 0, whose density is then
    # the white level too, while bands 1-2 lose that ramp's share); AR(1): the analytic
    # 2 T s^2 / |1 - a e^{-i w T}|^2.
    # Tolerance: the mean over M modes of a chi-square(nu)/nu estimate has relative sd
    # sqrt(2 / (nu M)); 5 sd of the smallest nu (2K = 6, M = 400) is 5 x 0.029 = 0.14 for
    # single bins; the bands above hold many bins (far smaller errors).
    from fastscc_ctrl.psd import multitaper_psd

    rng = np.random.default_rng(12)
    m, n = 400, 4000
    spec = multitaper_psd(rng.standard_normal((n, m)) * 0.5, TS)
    mean = spec.psd.mean(axis=1)
    tol = 5 * np.sqrt(2 / (spec.dof * m))
    assert np.all(np.abs(mean[3:] / (2 * 0.25 * TS) - 1) <= tol[3:])
    assert abs(mean[0] / (2 * 0.25 * TS) - 1) <= 5 * np.sqrt(2 / m)  # chi-square(1) ramp power
    a = 0.9
    x = scipy.signal.lfilter([1.0], [1.0, -a], rng.standard_normal((n + 2000, m)), axis=0)[2000:]
    spec = multitaper_psd(x, TS)
    true = 2 * TS / np.abs(1 - a * np.exp(-2j * np.pi * spec.f * TS)) ** 2
    mean = spec.psd.mean(axis=1)
    # above 4 resolution widths the multitaper's smoothing bias (S'' b^2 / 6) is < 1 %
    hi = spec.f > 4 * spec.resolution_hz
    assert np.all(np.abs(mean[hi] / true[hi] - 1) <= tol[hi] + 0.01)


def test_nan_message_names_frame_mode_and_the_option():
    from fastscc_ctrl.psd import multitaper_psd

    x = np.zeros((500, 3)) + np.arange(500)[:, None] ** 0.5
    x[37, 2] = np.nan
    with pytest.raises(ValueError, match=r"frame 37, mode 2.*dropouts='fill'"):
        multitaper_psd(x, TS)


def test_multitaper_line_has_no_signal():
    # a constant or a ramp (to working precision) is no turbulence: exactly zero, as Welch's
    from fastscc_ctrl.psd import multitaper_psd

    t = np.arange(3000, dtype=float)[:, None]
    x = np.hstack([np.full((3000, 1), 7.5), 3.0 + 1e-3 * t, 3.0 + 1e-3 * t + 1e-2 * np.sin(0.3 * t)])
    spec = multitaper_psd(x, TS)
    assert np.all(spec.psd[:, :2] == 0) and np.all(spec.psd[1:, 2] > 0)


def test_multitaper_bands_are_the_weighted_means_of_its_bins():
    # step 5 as an identity: each band's density is the quadrature-weighted mean of the
    # single-bin estimate over its bins (band 0, the ramp's, alone); across more than one
    # block of modes (256 per block), a (ny, nx) mode layout, float32 FFTs against float64
    from fastscc_ctrl.psd import _log_bands, multitaper_psd

    rng = np.random.default_rng(8)
    x = scipy.signal.lfilter([1.0], [1.0, -0.95], rng.standard_normal((1999, 300)), axis=0)
    bins = multitaper_psd(x, TS, band_ratio=0.0, dtype=np.float64)
    bands = multitaper_psd(x.reshape(1999, 20, 15), TS)  # dtype float32
    starts = _log_bands(bins.f.size, 0.05)
    wb = np.add.reduceat(bins.weights, starts)
    expect = np.add.reduceat(bins.psd * bins.weights[:, None], starts, axis=0) / wb[:, None]
    assert bands.psd.shape == (starts.size, 20, 15) and bands.psd.dtype == np.float32
    assert_allclose(bands.weights, wb, rtol=1e-12)
    # float32 FFTs: relative rounding ~1e-6 of each band's power
    assert_allclose(bands.flat(), expect, rtol=2e-5)
