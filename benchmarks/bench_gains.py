"""Benchmark: telemetry array -> gain map, vectorised, against a per-mode loop.

Run from the repository root:  python benchmarks/bench_gains.py [--n-baseline 24]

Cases: 1,024 modes x 2,000 frames (the paper's) and 16,384 modes x 4,096 frames (a
128 x 128 DM). Telemetry: AR(1) turbulence plus white noise whose level varies over the modes.
Ours: :func:`fastscc_ctrl.optimize_gains` (PSDs, bound from the margins, optimisation, the
margin check of every mode), median of ``--repeats`` runs. Baseline, per mode: scipy detrend +
Welch, a python-control FRD of the unit-gain loop, and ``scipy.optimize.minimize_scalar``
(bounded) on J(g) with H_rej from ``control.feedback``; timed on ``--n-baseline`` modes and
scaled per mode. The gains of those modes are compared.
"""

import argparse
import time

import control
import numpy as np
import scipy.optimize
import scipy.signal

from fastscc_ctrl.gains import cost_curves, rejection_coefficients
from fastscc_ctrl.margins import margin_limited_gain
from fastscc_ctrl.margins import _phase_crossings_cached
from fastscc_ctrl.loop import LoopModel
from fastscc_ctrl.controllers import Integrator
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.psd import welch_psd

__all__ = []

TS, TAU = 0.004, 0.001


def telemetry(n_frames, n_modes, seed=0):
    rng = np.random.default_rng(seed)
    x = rng.standard_normal((n_frames, n_modes), dtype=np.float32)
    phi = scipy.signal.lfilter([0.2], [1.0, -0.98], x, axis=0).astype(np.float32)
    noise = np.geomspace(0.05, 5.0, n_modes).astype(np.float32)
    return phi + noise * rng.standard_normal((n_frames, n_modes), dtype=np.float32)


def baseline_mode(y, g_hi):
    f, p = scipy.signal.welch(scipy.signal.detrend(y), fs=1 / TS, nperseg=256, detrend=False)
    f, p = f[1:], p[1:]
    p[-1] *= 2
    w = np.full(f.size, f[0])
    w[-1] /= 2
    unit = LoopModel(TS, TAU, Integrator(1.0)).h_ol(f)
    frd = control.FrequencyResponseData(unit, 2 * np.pi * f)

    def cost(g):
        rej = control.feedback(1, g * frd)
        return float(np.sum(w * p * np.abs(rej.frdata[0, 0]) ** 2))

    return scipy.optimize.minimize_scalar(cost, bounds=(1e-3, g_hi), method="bounded",
                                          options={"xatol": 1e-6}).x


def median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return np.median(times)


def run(n_frames, n_modes, n_baseline, repeats):
    y = telemetry(n_frames, n_modes)
    t_psd = median_time(lambda: welch_psd(y, TS), repeats)
    t_scipy = median_time(lambda: scipy.signal.welch(scipy.signal.detrend(y, axis=0), fs=1 / TS,
                                                     nperseg=256, axis=0, detrend=False), repeats)
    print(f"{n_modes:6d} modes x {n_frames} frames: PSDs {t_psd * 1e3:.1f} ms against scipy "
          f"detrend + welch {t_scipy * 1e3:.1f} ms ({t_scipy / t_psd:.1f}x)")
    times = []
    for _ in range(repeats):
        _phase_crossings_cached.cache_clear()  # each run starts cold
        t0 = time.perf_counter()
        gm = optimize_gains(y, TS, TAU)
        times.append(time.perf_counter() - t0)
    ours = np.median(times)
    g_hi = margin_limited_gain(TS, TAU)
    pick = np.linspace(0, n_modes - 1, n_baseline).astype(int)
    t0 = time.perf_counter()
    ref = np.array([baseline_mode(y[:, k].astype(float), g_hi) for k in pick])
    per_mode = (time.perf_counter() - t0) / n_baseline
    dg = np.abs(ref - gm.gains[pick])
    # bounded Brent never lands exactly on a bound: where the optimum is the lower bound it
    # stops a little inside, at a higher J; those modes are counted, not compared
    f, psd = gm.diagnostics["f"], gm.diagnostics["psd"][:, pick]
    coeffs = rejection_coefficients(f, TS, TAU, "hybrid")
    j_ref = np.array([cost_curves(f, psd[:, [i]], [ref[i]], coeffs)[0, 0] for i in range(n_baseline)])
    ours_lower = gm.diagnostics["cost"][pick] < j_ref * (1 - 1e-9)
    print(f"{n_modes:6d} modes x {n_frames} frames: gain map {ours * 1e3:8.1f} ms (median of {repeats}); "
          f"per-mode loop {per_mode * 1e3:.1f} ms/mode -> {per_mode * n_modes:.1f} s; "
          f"ratio {per_mode * n_modes / ours:6.0f}x")
    print(f"      gains on {n_baseline} modes: max |dg| = {dg[~ours_lower].max():.1e}; "
          f"{ours_lower.sum()} modes where the baseline stopped short of the lower bound "
          f"with a higher J")


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-baseline", type=int, default=24)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    run(2000, 1024, a.n_baseline, a.repeats)
    run(4096, 16384, a.n_baseline, max(1, a.repeats // 2))
