"""Cost of one adaptive update (what an RTC calls once per block), vectorised against per mode.

Telemetry: one block of closed-loop measurements of Fourier pairs (cosine and sine), recorded
with integrators of gain 0.2 in the modal simulator on frozen-flow turbulence plus white noise
whose level varies over the modes, and the recorded commands. Ours:
:meth:`fastscc_ctrl.adaptive.GainAdapter.update` on all pairs at once (pseudo open loop from the
commands, Welch PSDs, the optimum, the damped step, the margin check). Baseline, same process:
the same update called for one pair at a time (the loop an RTC would write around a per-mode
tool), timed on ``--n-baseline`` pairs and scaled per pair. The new gains of those pairs are
compared. Prints the time per update, the time per pair, and the ratio; then, for scale, one
:meth:`fastscc_ctrl.adaptive.ControllerAdapter.update` (order-8 re-synthesis of every pair; its
own baseline is ``benchmarks/bench_synthesis.py``'s).

    python benchmarks/bench_adaptive.py [--pairs 472] [--frames 2048] [--n-baseline 24]
"""

import argparse
import time

import numpy as np

from fastscc_ctrl.adaptive import AdaptiveConfig, ControllerAdapter, GainAdapter
from fastscc_ctrl.controllers import Integrator
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop
from fastscc_ctrl.loop import Plant

TS, DELAY = 0.004, 0.001


def block(n_pairs, n_frames, seed=0):
    """(cos, sin) measurements and commands of one closed-loop block at g = 0.2."""
    rng = np.random.default_rng(seed)
    knee = np.geomspace(0.5, 20.0, n_pairs)
    turb = FrozenFlowTurbulence(np.ones(2 * n_pairs), np.r_[knee, knee])
    noise = np.r_[np.geomspace(0.05, 3.0, n_pairs)] * np.ones(2)[:, None]
    run = ModalLoop(Plant(TS, DELAY), Integrator(np.full(2 * n_pairs, 0.2))).simulate(turb, noise.ravel(), n_frames, rng=rng)
    y, u = run.measurements, run.commands
    return (y[:, :n_pairs], y[:, n_pairs:]), (u[:, :n_pairs], u[:, n_pairs:])


def main():
    """Time the update both ways and print the ratio."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=472, help="Fourier pairs (the demo's dark hole: 472)")
    ap.add_argument("--frames", type=int, default=2048, help="frames per block")
    ap.add_argument("--n-baseline", type=int, default=24, help="pairs timed one at a time")
    ap.add_argument("--repeats", type=int, default=3, help="timed repeats of the vectorised update")
    a = ap.parse_args()
    meas, cmds = block(a.pairs, a.frames)
    adapter = GainAdapter(Plant(TS, DELAY), AdaptiveConfig(update_every=a.frames, nperseg=256))
    state = adapter.initial_state(np.full(a.pairs, 0.2))
    adapter.update(state, meas, cmds)  # warm-up (caches of the margin search)
    times = []
    for _ in range(a.repeats):
        t0 = time.perf_counter()
        new = adapter.update(state, meas, cmds)
        times.append(time.perf_counter() - t0)
    ours = float(np.median(times))
    nb = min(a.n_baseline, a.pairs)
    t0 = time.perf_counter()
    base_gains = []
    for i in range(nb):
        one = adapter.initial_state(np.full(1, 0.2))
        sl = slice(i, i + 1)
        base_gains.append(adapter.update(one, (meas[0][:, sl], meas[1][:, sl]), (cmds[0][:, sl], cmds[1][:, sl])).gains[0])
    per_pair = (time.perf_counter() - t0) / nb
    diff = np.max(np.abs(np.array(base_gains) - new.gains[:nb]))
    print(f"GainAdapter.update, {a.pairs} pairs x {a.frames} frames: {1e3 * ours:.1f} ms per update "
          f"({1e6 * ours / a.pairs:.0f} us per pair)")
    print(f"baseline, one pair at a time ({nb} pairs timed): {1e3 * per_pair:.1f} ms per pair -> "
          f"{per_pair * a.pairs:.2f} s per update")
    print(f"ratio baseline / ours: {per_pair * a.pairs / ours:.0f}x; largest gain difference {diff:.2e}")
    c_adapter = ControllerAdapter(Plant(TS, DELAY), nperseg=256)
    c_state = c_adapter.initial_state(np.full(a.pairs, 0.2))
    t0 = time.perf_counter()
    c_adapter.update(c_state, meas, cmds)
    t_c = time.perf_counter() - t0
    print(f"ControllerAdapter.update (order 8), same block: {t_c:.2f} s per update ({1e3 * t_c / a.pairs:.1f} ms per pair)")


if __name__ == "__main__":
    main()
