"""Benchmark of fastscc_ctrl.modal.ModalLoop.simulate: 10^3 modes x 10^4 frames.

Baseline, run in the same process: the same simulation done mode by mode with
``scipy.signal.lfilter`` (per mode: spectral synthesis of that mode's fine-grid turbulence,
frame statistics, the closed loop as one lfilter of U(z) = g / (1 - l z^-1 + g P(z)) on
phibar + n, then the same outputs), on 100 modes and scaled up x10. Before timing, the
baseline's loop is checked to reproduce the vectorised simulator's residuals on the same
turbulence to 1e-9.

A second baseline, a naive per-mode, per-frame Python loop (the same turbulence synthesis per
mode, then the frame statistics and controller in scalar Python), runs on 5 modes and is
scaled up x200.

Usage: ``python benchmarks/bench_modal.py [--repeats 5]``. Prints median wall times (s).
"""

import argparse
import time

import numpy as np
import scipy.fft
import scipy.signal

from fastscc_ctrl.loop import Plant
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop, TimeSeriesTurbulence

TS, DELAY, N_MODES, N_FRAMES = 0.004, 0.001, 1000, 10000


def _loop_filter(g, l, m, a):
    den = np.zeros(m + 3)
    den[0], den[1] = 1.0, -l
    den[1 + m] += g * (1 - a)
    den[2 + m] += g * a
    return [g], den


def baseline(turb, gains, sigma, n_frames, n_sub, rng, fine=None):
    """Per-mode Python loop with scipy.signal.lfilter; returns (residual, residual_ms)."""
    m, a = (Plant(TS, DELAY).m, Plant(TS, DELAY).a)
    n = n_frames * n_sub
    dt = TS / n_sub
    f = np.arange(n // 2 + 1) / (n * dt)
    q = int(np.floor(a * n_sub + 1e-9))
    w_part = np.zeros(n_sub)
    w_part[:q] = 1.0
    w_part[q] = a * n_sub - q
    res, res_ms = [], []
    for j in range(len(gains)):
        if fine is None:
            one = FrozenFlowTurbulence(turb.rms[j], turb.knee_hz[j])
            amp = np.sqrt(one.psd_fine(f, TS, n_sub)) * n * np.sqrt(0.25 / (n * dt))
            spec = amp * (rng.standard_normal(f.size) + 1j * rng.standard_normal(f.size))
            spec[[0, -1]] = spec[[0, -1]].real * np.sqrt(2)
            x = scipy.fft.irfft(spec, n=n).reshape(n_frames, n_sub)
        else:
            x = fine[:, j].astype(float).reshape(n_frames, n_sub)
        phibar = x.mean(axis=1)
        var_w = np.mean(x**2, axis=1) - phibar**2
        a_dev = x @ ((w_part - a) / n_sub)
        noise = sigma[j] * rng.standard_normal(n_frames)
        b, den = _loop_filter(gains[j], 1.0, m, a)
        u = np.r_[np.zeros(m + 2), scipy.signal.lfilter(b, den, phibar + noise)]
        u_new, u_old = u[1:n_frames + 1], u[:n_frames]
        r = phibar - (1 - a) * u_new - a * u_old
        step = u_new - u_old
        res.append(r)
        res_ms.append(r**2 + var_w + 2 * step * a_dev + a * (1 - a) * step**2)
    return np.array(res).T, np.array(res_ms).T


def naive(turb, gains, sigma, n_frames, n_sub, rng):
    """Per-mode, per-frame scalar Python loop; returns (residual, residual_ms)."""
    m, a = (Plant(TS, DELAY).m, Plant(TS, DELAY).a)
    q = int(np.floor(a * n_sub + 1e-9))
    r = a * n_sub - q
    res, res_ms = [], []
    for j in range(len(gains)):
        one = FrozenFlowTurbulence(turb.rms[j], turb.knee_hz[j])
        x = one.sample(n_frames, TS, n_sub, 1, rng)[:, 0].astype(float).tolist()
        noise = (sigma[j] * rng.standard_normal(n_frames)).tolist()
        u = [0.0] * (m + 2)
        rj, mj = [], []
        for k in range(n_frames):
            xs = x[k * n_sub:(k + 1) * n_sub]
            pb = sum(xs) / n_sub
            var_w = sum(v * v for v in xs) / n_sub - pb * pb
            a_dev = (sum(xs[:q]) + (r * xs[q] if r else 0.0)) / n_sub - a * pb
            u_new, u_old = u[-1 - m], u[-2 - m]
            rk = pb - (1 - a) * u_new - a * u_old
            step = u_new - u_old
            rj.append(rk)
            mj.append(rk * rk + var_w + 2 * step * a_dev + a * (1 - a) * step * step)
            u.append(u[-1] + gains[j] * (rk + noise[k]))
        res.append(rj)
        res_ms.append(mj)
    return np.array(res).T, np.array(res_ms).T


def _median_time(fn, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), times


def main():
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeats", type=int, default=5)
    args = parser.parse_args()

    rng = np.random.default_rng(0)
    sep = np.linspace(1.0, 16.0, N_MODES)
    turb = FrozenFlowTurbulence(1.0 / sep, 10.0 * sep / 8.0)
    gains = np.linspace(0.1, 1.5, N_MODES)
    sigma = np.full(N_MODES, 0.05)

    # Equivalence of the baseline's loop with the simulator on the same turbulence.
    fine = FrozenFlowTurbulence(turb.rms[:8], turb.knee_hz[:8]).sample(2000, TS, 4, 8, rng)
    ref = ModalLoop(Plant(TS, DELAY), gains[:8], n_sub=4).simulate(TimeSeriesTurbulence(fine))
    b_res, b_ms = baseline(None, gains[:8], np.zeros(8), 2000, 4, rng, fine=fine)
    assert np.allclose(b_res, ref.residual, atol=1e-9)
    assert np.allclose(b_ms, ref.residual_ms, atol=1e-9)
    n_res, n_ms = naive(FrozenFlowTurbulence(turb.rms[:2], turb.knee_hz[:2]), gains[:2],
                        np.zeros(2), 300, 4, np.random.default_rng(3))
    ref = ModalLoop(Plant(TS, DELAY), gains[:1], n_sub=4).simulate(
        FrozenFlowTurbulence(turb.rms[:1], turb.knee_hz[:1]), 0.0, 300,
        rng=np.random.default_rng(3))
    # Same float32 samples; the simulator sums them in float32 (rounding ~1e-7).
    assert np.allclose(n_res[:, 0], ref.residual[:, 0], atol=1e-6)

    print(f"ModalLoop.simulate, {N_MODES} modes x {N_FRAMES} frames, T = {TS} s, tau = {DELAY} s,"
          f" frozen-flow turbulence, noise on; median of {args.repeats}")
    for n_sub in (2, 4):
        loop = ModalLoop(Plant(TS, DELAY), gains, n_sub=n_sub)
        t0 = time.perf_counter()
        loop.simulate(turb, sigma, N_FRAMES, rng=rng)
        first = time.perf_counter() - t0
        med, times = _median_time(lambda: loop.simulate(turb, sigma, N_FRAMES, rng=rng), args.repeats)
        n_base = 100
        base, _ = _median_time(
            lambda: baseline(FrozenFlowTurbulence(turb.rms[:n_base], turb.knee_hz[:n_base]),
                             gains[:n_base], sigma[:n_base], N_FRAMES, n_sub, rng),
            max(1, args.repeats // 2))
        base_full = base * N_MODES / n_base
        n_naive = 5
        slow, _ = _median_time(
            lambda: naive(turb, gains[:n_naive], sigma[:n_naive], N_FRAMES, n_sub, rng), 1)
        slow_full = slow * N_MODES / n_naive
        print(f"  n_sub = {n_sub}: median {med:.3f} s (runs {', '.join(f'{t:.2f}' for t in times)};"
              f" first call {first:.2f} s)\n"
              f"    lfilter-per-mode baseline {base:.3f} s for {n_base} modes -> {base_full:.2f} s"
              f" scaled to {N_MODES}: speed-up x{base_full / med:.1f}\n"
              f"    naive Python loop {slow:.2f} s for {n_naive} modes -> {slow_full:.0f} s scaled"
              f" to {N_MODES}: speed-up x{slow_full / med:.0f}")


if __name__ == "__main__":
    main()
