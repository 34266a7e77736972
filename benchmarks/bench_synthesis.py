"""Speed of the per-mode controller synthesis: one DPP problem re-solved, against a fresh one.

Baseline (same process, same modes, same solver): build a new cvxpy problem with the mode's
numbers as constants and solve it, for every mode. Ours: :func:`fastscc_ctrl.synthesis.synthesize`'s
path, one parametrised problem compiled once and re-solved per mode. Prints the medians per
mode, the ratio, the largest difference of the taps, and the vectorised set-up time (optimal
integrators and quadratic forms of all modes).

    python benchmarks/bench_synthesis.py [--modes 64] [--order 8]
"""

import argparse
import time

import cvxpy as cp
import numpy as np

from fastscc_ctrl.loop import Plant
from fastscc_ctrl.modal import FrozenFlowTurbulence
from fastscc_ctrl.science import ScienceSpectra
from fastscc_ctrl.synthesis import (SynthesisSpec, YoulaProblem, _scaled_factors, _toeplitz_terms,
                                    best_integrators)

TS, DELAY = 0.004, 0.001


def fresh_solve(chol, lin, r0, f, spec):
    """The baseline: a new problem with constants, solved once."""
    n = spec.order
    x = cp.Variable(n)
    zinv = np.exp(-2j * np.pi * f * TS)
    pa = Plant(TS, DELAY).response(f)[:, None] * zinv[:, None] ** np.arange(n)
    rej = cp.vstack([r0.real - pa.real @ x, r0.imag - pa.imag @ x])
    cons = [cp.norm(rej, 2, axis=0) <= 1 / spec.min_modulus_margin]
    if spec.integral_action:
        cons.append(cp.sum(x) == 0)
    cp.Problem(cp.Minimize(cp.sum_squares(chol @ x - lin)), cons).solve(solver=cp.CLARABEL)
    return x.value


def main():
    """Run the benchmark and print its table."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--modes", type=int, default=64)
    ap.add_argument("--order", type=int, default=8)
    args = ap.parse_args()
    m = args.modes
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.02, m), np.linspace(2.0, 30.0, m))
    sp = ScienceSpectra.from_psd(turb.psd, Plant(TS, DELAY), 2 * 0.01 * TS, n_freq=512, n_alias=16)
    spec = SynthesisSpec(order=args.order)
    cost = sp.cost(spec.objective)
    t0 = time.perf_counter()
    g0, _, j0 = best_integrators(cost, spec)
    q0 = g0[:, None] / (1 - np.exp(-2j * np.pi * cost.f * TS) + g0[:, None] * cost.plant_response())
    chol, lin = _scaled_factors(*_toeplitz_terms(cost, q0, spec.order), np.abs(j0))
    setup = time.perf_counter() - t0

    t0 = time.perf_counter()
    prob = YoulaProblem(Plant(TS, DELAY), spec)
    f = prob.f_constraint
    zinv = np.exp(-2j * np.pi * f * TS)
    r0 = (1 - zinv) / (1 - zinv + g0[:, None] * Plant(TS, DELAY).response(f))
    prob.solve_one(chol[0], lin[0], r0[0])  # the first solve compiles the DPP problem
    compile_s = time.perf_counter() - t0
    ours, base, diff = [], [], 0.0
    for i in range(m):  # the benchmark times each mode's solve
        t = time.perf_counter()
        a = prob.solve_one(chol[i], lin[i], r0[i])
        ours.append(time.perf_counter() - t)
        t = time.perf_counter()
        b = fresh_solve(chol[i], lin[i], r0[i], f, spec)
        base.append(time.perf_counter() - t)
        diff = max(diff, float(np.max(np.abs(a - b))))
    mo, mb = np.median(ours), np.median(base)
    print(f"{m} modes, order {spec.order}, {f.size} constraint frequencies, Clarabel")
    print(f"set-up (integrators + quadratic forms, all modes, vectorised): {1e3 * setup:.1f} ms")
    print(f"parametrised problem: build + first solve (compiles) {1e3 * compile_s:.1f} ms, "
          f"then {1e3 * mo:.2f} ms per mode (median)")
    print(f"fresh problem per mode (baseline): {1e3 * mb:.2f} ms per mode (median)")
    print(f"ratio baseline / ours: {mb / mo:.2f}x; largest tap difference {diff:.2e}")


if __name__ == "__main__":
    main()
