"""Benchmark: margins of 1,000 gains in one vectorised call vs control.stability_margins.

Run from the repository root:  python benchmarks/bench_margins.py [--n-baseline 12]

Also prints, on the same 1,000 loops, the general path (the integrators written as
``FilterController([g], [1, -1])``, bracketed and bisected without the integrators' closed
forms) against the integrators' fast path, and the general path on 1,000 second-order
controllers (an integrator with an extra pole), whose margins have no fast path.

The baseline calls ``control.stability_margins`` once per loop on the python-control object
of the same loop (a 20,000-point FRD to Nyquist for the hybrid model, the exact discrete
TransferFunction for the discrete one). The baseline is slow (about a second per hybrid
loop), so it is timed on ``--n-baseline`` of the 1,000 loops; medians are per loop. The
margins of those loops are compared (phase margin in deg, gain and modulus margin relative).
"""

import argparse
import time

import control
import numpy as np

from fastscc_ctrl.controllers import FilterController, Integrator
from fastscc_ctrl.loop import LoopModel
from fastscc_ctrl.margins import margins

__all__ = []


def run(model, n_gains, n_baseline, repeats):
    ts, delay = 0.004, 0.001
    gains = np.linspace(0.05, 2.4, n_gains)
    loop = LoopModel(ts, delay, Integrator(gains), model)
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        m = margins(loop)
        times.append(time.perf_counter() - t0)
    ours = np.median(times) / n_gains
    pick = np.linspace(0, n_gains - 1, n_baseline).astype(int)
    base_t, dpm, dgm, dsm = [], [], [], []
    for k in pick:
        sys = LoopModel(ts, delay, Integrator(gains[k]), model).to_control(n=20000)
        t0 = time.perf_counter()
        gm, pm, sm, *_ = control.stability_margins(sys)
        base_t.append(time.perf_counter() - t0)
        dpm.append(abs(pm - m.phase_margin_deg[k]))
        dgm.append(abs(gm / m.gain_margin[k] - 1))
        dsm.append(abs(sm / m.modulus_margin[k] - 1))
    base = np.median(base_t)
    print(f"{model:8s}: ours {ours * 1e6:9.1f} us/loop ({np.median(times) * 1e3:.0f} ms for "
          f"{n_gains} gains); control.stability_margins {base * 1e3:9.1f} ms/loop (median of "
          f"{n_baseline}); ratio {base / ours:8.0f}x")
    print(f"          agreement on those loops: max |dPM| = {max(dpm):.2e} deg, "
          f"max |dGM|/GM = {max(dgm):.2e}, max |dMM|/MM = {max(dsm):.2e}")
    general = LoopModel(ts, delay, FilterController(gains[:, None], [1.0, -1.0]), model)
    t_gen = _median_time(lambda: margins(general), repeats) / n_gains
    print(f"          general path on the same loops {t_gen * 1e6:9.1f} us/loop: the fast path "
          f"is {t_gen / ours:.1f}x faster")
    second = LoopModel(ts, delay, FilterController(
        gains[:, None] * 0.5, np.convolve([1.0, -1.0], [1.0, -0.5])), model)
    t_2 = _median_time(lambda: margins(second), repeats) / n_gains
    print(f"          second-order controllers (general path) {t_2 * 1e6:9.1f} us/loop")


def _median_time(func, repeats):
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        func()
        times.append(time.perf_counter() - t0)
    return np.median(times)


if __name__ == "__main__":
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--n-gains", type=int, default=1000)
    p.add_argument("--n-baseline", type=int, default=12)
    p.add_argument("--repeats", type=int, default=5)
    a = p.parse_args()
    for model in ("hybrid", "discrete"):
        run(model, a.n_gains, a.n_baseline, a.repeats)
