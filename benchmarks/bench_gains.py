"""Benchmark: telemetry array -> gain map, vectorised, against a per-mode loop.

Run from the repository root:  python benchmarks/bench_gains.py [--n-baseline 24]

Cases: 1,024 modes x 2,000 frames (the paper's) and 16,384 modes x 4,096 frames (a
128 x 128 DM), float32 telemetry. Telemetry: AR(1) turbulence plus white noise whose level varies over the modes.
Ours: :func:`fastscc_ctrl.optimize_gains` with its defaults (whole-record sine-multitaper PSD
in log-frequency bands, discrete model, bound from the margins, optimisation, switch-off
test, the margin check of every mode), median of ``--repeats`` runs, cold (the plant's
margin-limited bound and phase crossovers computed anew) and warm (a second map for the same
plant: they are cached), beside the time to read the data once from a ``.npy`` file. Baseline, per mode:
scipy detrend, the same K sine tapers applied one by one (``scipy.fft.rfft`` of each tapered
series on the same frequency grid) and the same bands, a python-control FRD of the unit-gain
discrete loop, and ``scipy.optimize.minimize_scalar`` (bounded) on J(g) with H_rej from
``control.feedback``; timed on ``--n-baseline`` modes and scaled per mode. The gains of those
modes (those left on) are compared. The PSDs alone are also timed against that scipy route
run on all modes at once, and against the paper's Welch estimate (ours). Last, the start-up
grid search of :func:`fastscc_ctrl.rejection.fit_rejection` on 1,000 modes of distinct gains,
vectorised, against the one-evaluation-per-grid-point loop it replaced.
"""

import argparse
import os
import tempfile
import time

import control
import numpy as np
import scipy.optimize
import scipy.signal

from fastscc_ctrl.gains import cost_curves, rejection_coefficients
from fastscc_ctrl.margins import _margin_limited_gains, margin_limited_gain
from fastscc_ctrl.crossings import _phase_crossings_cached
from fastscc_ctrl.loop import LoopModel, Plant
from fastscc_ctrl.controllers import Integrator
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.psd import DEFAULT_TAPERS, _fast_record, _log_bands, DEFAULT_BAND_RATIO, welch_psd

__all__ = []

TS, TAU = 0.004, 0.001


def telemetry(n_frames, n_modes, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n_frames, n_modes), dtype=np.float32)
    phi = scipy.signal.lfilter([0.2], [1.0, -0.98], x, axis=0).astype(np.float32)
    noise = np.geomspace(0.05, 5.0, n_modes).astype(np.float32)
    return phi + noise * rng.standard_normal((n_frames, n_modes), dtype=np.float32)


def scipy_multitaper(y, k_tap=DEFAULT_TAPERS):
    """The default PSD the plain way (any number of modes): detrend, K tapered FFTs, the mean's
    loss undone, the removed ramp's power in band 0, bands (fastscc_ctrl.psd.multitaper_psd)."""
    n = _fast_record(y.shape[0])
    y = y[y.shape[0] - n:].astype(float)
    t = np.arange(n)
    slope = np.polyfit(t, y, 1)[0]
    y = scipy.signal.detrend(y, axis=0)
    n_out = (n + 1) // 2 + 1
    acc, lost = 0.0, 0.0
    for k in range(1, k_tap + 1):
        v = np.sqrt(2 / (n + 1)) * np.sin(np.pi * k * (t + 1) / (n + 1))
        acc = acc + np.abs(scipy.fft.rfft(v[:, None] * y, 2 * (n + 1), axis=0)[:2 * n_out:2]) ** 2
        lost = lost + np.abs(scipy.fft.rfft(v / np.sqrt(n), 2 * (n + 1))[:2 * n_out:2]) ** 2 / k_tap
    factor = 1 - lost
    psd = 2 * TS * acc / k_tap / np.where(factor > 0.5, factor, 1.0)[:, None]
    df = 1 / ((n + 1) * TS)
    f = np.arange(n_out) * df
    f[0] = df / 4
    w = np.full(n_out, df)
    w[0] = df / 2
    if n % 2:
        w[-1] = df / 2
    psd[0] = slope ** 2 * np.sum((t - t.mean()) ** 2) / n / w[0]
    starts = _log_bands(n_out, DEFAULT_BAND_RATIO)
    wb = np.add.reduceat(w, starts)
    return (np.add.reduceat(f * w, starts) / wb, np.add.reduceat(psd * w[:, None], starts, axis=0) / wb[:, None], wb)


def baseline_mode(y, g_hi):
    f, p, w = scipy_multitaper(y[:, None])
    p = p[:, 0]
    unit = LoopModel(TS, TAU, Integrator(1.0), "discrete").h_ol(f)
    frd = control.FrequencyResponseData(unit, 2 * np.pi * f)

    def cost(g):
        rej = control.feedback(1, g * frd)
        return float(np.sum(w * p * np.abs(rej.frdata[0, 0]) ** 2))

    return scipy.optimize.minimize_scalar(cost, bounds=(1e-4, g_hi), method="bounded",
                                          options={"xatol": 1e-7}).x


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return np.median(times)


def run(n_frames, n_modes, n_baseline, repeats):
    y = telemetry(n_frames, n_modes)
    from fastscc_ctrl.psd import multitaper_psd

    t_psd = median_time(lambda: multitaper_psd(y, TS), repeats)
    t_welch = median_time(lambda: welch_psd(y, TS), repeats)
    t_scipy = median_time(lambda: scipy_multitaper(y), max(1, repeats // 2))
    print(f"{n_modes:6d} modes x {n_frames} frames: multitaper PSDs {t_psd * 1e3:.1f} ms against scipy "
          f"detrend + tapered rfft {t_scipy * 1e3:.1f} ms ({t_scipy / t_psd:.1f}x); "
          f"our Welch-256 {t_welch * 1e3:.1f} ms")
    cold, warm = [], []
    for _ in range(repeats):
        _phase_crossings_cached.cache_clear()  # cold: the plant's bounds computed anew
        _margin_limited_gains.cache_clear()
        t0 = time.perf_counter()
        gm = optimize_gains(y, Plant(TS, TAU))
        cold.append(time.perf_counter() - t0)
        t0 = time.perf_counter()  # warm: a second map for the same plant (an update, a study)
        optimize_gains(y, Plant(TS, TAU))
        warm.append(time.perf_counter() - t0)
    ours, ours_warm = np.median(cold), np.median(warm)
    with tempfile.TemporaryDirectory() as tmp:  # the time to read the data once, from a file
        path = os.path.join(tmp, "telemetry.npy")
        np.save(path, y)
        t_read = median_time(lambda: np.load(path), repeats)
    g_hi = min(margin_limited_gain(Plant(TS, TAU, m), 1.0) for m in ("discrete", "hybrid"))
    pick = np.linspace(0, n_modes - 1, n_baseline).astype(int)
    t0 = time.perf_counter()
    ref = np.array([baseline_mode(y[:, k].astype(float), g_hi) for k in pick])
    per_mode = (time.perf_counter() - t0) / n_baseline
    on = ~np.ravel(gm.switched_off)[pick]  # switched-off modes have gain 0: not compared
    dg = np.abs(ref - gm.diagnostics["loop_gains"][pick])
    # bounded Brent never lands exactly on a bound: where the optimum is the lower bound it
    # stops a little inside, at a higher J; those modes are counted, not compared
    f, psd, w = gm.diagnostics["f"], gm.diagnostics["psd"][:, pick], gm.diagnostics["weights"]
    coeffs = rejection_coefficients(Plant(TS, TAU, "discrete"), f)
    j_ref = np.array([cost_curves(f, psd[:, [i]], [ref[i]], coeffs, w)[0, 0] for i in range(n_baseline)])
    j_ours = np.array([cost_curves(f, psd[:, [i]], [gm.diagnostics["loop_gains"][pick][i]], coeffs, w)[0, 0]
                       for i in range(n_baseline)])
    ours_lower = (j_ours < j_ref * (1 - 1e-9)) | ~on
    print(f"{n_modes:6d} modes x {n_frames} frames: gain map {ours * 1e3:8.1f} ms cold, "
          f"{ours_warm * 1e3:.1f} ms warm (median of {repeats}); per-mode loop {per_mode * 1e3:.1f} "
          f"ms/mode -> {per_mode * n_modes:.1f} s; ratio {per_mode * n_modes / ours:6.0f}x; reading the "
          f"{y.nbytes / 1e6:.0f} MB of data once {t_read * 1e3:.1f} ms ({ours / t_read:.1f}x of it)")
    print(f"      gains on {n_baseline} modes: max |dg| = {dg[~ours_lower].max():.1e}; "
          f"{int((ours_lower & on).sum())} modes where the baseline stopped short of a bound "
          f"with a higher J, {int((~on).sum())} switched off")


def run_rejection(n_modes=1000, n_eval=200):
    """fit_rejection's start-up grid (T/24 x 41 scales) vectorised, against one evaluation per
    grid point (the former Python-level loop), on modes with distinct gains."""
    from fastscc_ctrl.rejection import _grid_start, model_rejection_db

    rng = np.random.default_rng(0)
    f = np.arange(1, 129) / (256 * TS)
    g = np.linspace(0.2, 1.0, n_modes)
    plant = Plant(TS, TAU, "discrete")
    data = model_rejection_db(plant, f[2:], g) + rng.normal(0, 1, (n_modes, f.size - 2))
    taus = np.linspace(0, 10 * TS, 241)
    scales = np.geomspace(0.25, 4, 41)
    t0 = time.perf_counter()
    _grid_start(data, f[2:], TS, g, np.ones(n_modes), "discrete", taus, scales)
    ours = time.perf_counter() - t0
    pairs = [(t, s) for t in taus for s in scales]
    pick = np.linspace(0, len(pairs) - 1, n_eval).astype(int)
    t0 = time.perf_counter()
    for i in pick:
        t, s = pairs[i]
        np.sum((data - model_rejection_db(Plant(TS, t, "discrete"), f[2:], s * g)) ** 2)
    loop = (time.perf_counter() - t0) / n_eval * len(pairs)
    print(f"rejection start-up grid, {n_modes} modes with distinct gains, {len(pairs)} points: "
          f"{ours:.2f} s (64 seed modes) against {loop:.1f} s for the loop over all modes "
          f"(timed on {n_eval} points); ratio {loop / ours:.0f}x")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-baseline", type=int, default=24)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    run(2000, 1024, a.n_baseline, a.repeats)
    run(4096, 16384, a.n_baseline, max(1, a.repeats // 2))
    run_rejection()
