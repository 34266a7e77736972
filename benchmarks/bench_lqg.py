"""Speed of identification + LQG: every mode at once, against one mode at a time.

Telemetry: half AR(1) modes (poles 0.9-0.999), half damped oscillators (frozen-flow lines),
SNR 0.1-100, unit variance. Ours: :func:`fastscc_ctrl.identify.fit_ar_noise` and
:func:`fastscc_ctrl.lqg.lqg_controllers` on all modes (vectorised over modes; the likelihood's
recursion and the Riccati doubling compiled, :mod:`fastscc_ctrl._compiled`). Baseline (same
process, same code): the same two calls one mode at a time, on ``--baseline-modes`` modes,
scaled to all modes. Prints both times, their ratio, the first call's extra time (the compiled
kernels loaded from numba's cache) and the largest difference between the two paths'
controllers.

    python benchmarks/bench_lqg.py [--modes 1024] [--frames 2000] [--baseline-modes 32]
    python benchmarks/bench_lqg.py --modes 16384 --frames 4096
"""

import argparse
import time

import numpy as np
import scipy.signal

from fastscc_ctrl.identify import ARNoiseModel, fit_ar_noise
from fastscc_ctrl.loop import Plant
from fastscc_ctrl.lqg import lqg_controllers

PLANT = Plant(0.004, 0.001)


def telemetry(m, n, seed=0):
    """Records of m modes, n frames (module docstring), float64."""
    rng = np.random.default_rng(seed)
    half = m // 2
    pole = 1 - np.geomspace(0.1, 0.001, half)
    rho = 1 - np.geomspace(0.05, 0.003, m - half)
    w0 = rng.uniform(0.05, 2.5, m - half)
    coef = np.zeros((m, 2))
    coef[:half, 0] = pole
    coef[half:] = np.stack([2 * rho * np.cos(w0), -rho ** 2], axis=1)
    q = 1 / ARNoiseModel(coef, 1.0, 0.0).variance()
    y = np.empty((n, m))
    for lo in range(0, m, 1024):  # the generator, by blocks of modes (one filter per mode)
        for j in range(lo, min(lo + 1024, m)):
            w = rng.standard_normal(n + 2000) * np.sqrt(q[j])
            y[:, j] = scipy.signal.lfilter([1.0], np.r_[1.0, -coef[j]], w)[2000:]
    return y + rng.standard_normal((n, m)) * np.sqrt(10 ** rng.uniform(-2, 1, m))


def main():
    """Run the benchmark and print its lines."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", type=int, default=1024)
    ap.add_argument("--frames", type=int, default=2000)
    ap.add_argument("--baseline-modes", type=int, default=32)
    args = ap.parse_args()
    y = telemetry(args.modes, args.frames)
    t0 = time.perf_counter()  # the first call of the process: numba's kernels loaded from its cache
    lqg_controllers(fit_ar_noise(y[:, :8]), PLANT)
    t_load = time.perf_counter() - t0
    t0 = time.perf_counter()
    fit = fit_ar_noise(y)
    t_fit = time.perf_counter() - t0
    res = lqg_controllers(fit, PLANT)
    t_all = time.perf_counter() - t0
    pick = np.linspace(0, args.modes - 1, min(args.baseline_modes, args.modes)).astype(int)
    t0 = time.perf_counter()
    diffs = []
    for j in pick:  # the baseline: one mode at a time
        one = lqg_controllers(fit_ar_noise(y[:, j:j + 1]), PLANT)
        b1, _ = one.controller.coefficients()
        b, _ = res.controller[j:j + 1].coefficients()
        nb = min(b.shape[1], b1.shape[1])
        diffs.append(np.max(np.abs(b1[:, :nb] - b[:, :nb])))
    t_base = (time.perf_counter() - t0) * args.modes / pick.size
    print(f"{args.modes} modes x {args.frames} frames: identification {t_fit:.2f} s, + LQG "
          f"{t_all - t_fit:.2f} s, total {t_all:.2f} s (+ {t_load:.2f} s for the first call of a process, "
          f"8 modes: the compiled kernels loaded); one mode at a time (from {pick.size} modes) "
          f"{t_base:.1f} s; ratio {t_base / t_all:.1f}x; largest controller difference "
          f"{max(diffs):.2g}; orders {np.bincount(fit.order, minlength=3)[1:].tolist()}")


if __name__ == "__main__":
    main()
