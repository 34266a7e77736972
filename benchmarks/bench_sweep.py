"""Benchmark of fastscc_ctrl.sweep: a demo sweep on a LocalCluster against the serial loop.

The sweep: ``--points`` values of the delay (1 to 2 ms), the demo's default configuration
otherwise (32 x 32 DM, 2,000 + 3 x 2,000 frames), one seed. Baseline, run in the same process:
the same runs one after the other in this process (``workers=0``, no dask), with every thread
pool of the machine, and once more with one thread (BLAS, FFT and compiled kernels, as a worker
runs): the first is what a sweep must beat, the second separates what the workers lose to each
other (a run on a worker against the same single-threaded run alone) from what the serial loop
gains from its threads (its kernels already use every CPU). Then the same
sweep on an embedded ``LocalCluster`` with ``--workers`` single-threaded processes, timed twice:
the whole call (cluster start-up included, what ``fastscc-ctrl sweep`` costs) and the tasks
alone (a second sweep through ``--scheduler`` on a cluster whose workers have imported the
package already), and the warm sweep once more on a cluster with distributed's own worker
environment, whose fixed glibc trim threshold :func:`fastscc_ctrl.sweep.local_cluster` leaves out
(:mod:`fastscc_ctrl.sweep.engine`). Every cluster row is
checked to equal its serial row before the timings are printed.

Usage: ``python benchmarks/bench_sweep.py [--points 8] [--workers 2]``. Prints wall times (s),
the speed-ups over the serial baseline, the machine's CPUs and load average (other jobs
on the CPUs take the workers' share: on a busy machine the speed-up falls below 1), and the
machine's own capacity: the speed-up of ``--workers`` copies of a fixed single-threaded
probe run at once over one alone, the ceiling of any sweep here (on a virtual machine whose
CPUs share physical cores it is well below the CPU count), for a pure-Python probe and for a
memory-bound numpy one (the processes then share the memory's bandwidth as well).
"""

import argparse
import contextlib
import importlib
import logging
import os
import tempfile
import time
from pathlib import Path

import numpy as np
from threadpoolctl import threadpool_limits

from fastscc_ctrl.sweep import local_cluster, plan_sweep, run_sweep

FIGURES = ("residual_variance.optimised", "residual_variance.g1.1", "delay_fit_s")


def _timed(plan, out, **kw):
    t0 = time.perf_counter()
    res = run_sweep(plan, out, **kw)
    return time.perf_counter() - t0, res


def _warm_sweep(cluster, plan, out):
    """The sweep timed on ``cluster`` once its workers have imported the package."""
    from distributed import Client

    with Client(cluster, set_as_default=False) as client:
        client.run(importlib.import_module, "fastscc_ctrl.sweep.targets")
        client.run(importlib.import_module, "fastscc_ctrl.demo")
    return _timed(plan, out, scheduler=cluster.scheduler_address)


@contextlib.contextmanager
def _one_thread():
    """BLAS, FFT workers and compiled kernels on one thread, as in a worker (its nanny's
    ``OMP_NUM_THREADS=1``, which the package's thread counts read at each call)."""
    old = os.environ.get("OMP_NUM_THREADS")
    os.environ["OMP_NUM_THREADS"] = "1"
    try:
        with threadpool_limits(1):
            yield
    finally:
        if old is None:
            del os.environ["OMP_NUM_THREADS"]
        else:
            os.environ["OMP_NUM_THREADS"] = old


def _check(a, b):
    for name in FIGURES:
        if not np.array_equal(a.table[name].to_numpy(), b.table[name].to_numpy()):
            raise SystemExit(f"cluster rows differ from the serial rows in {name}")


def _probe(_=None):
    """A fixed single-threaded CPU load (pure Python): its wall time in seconds."""
    t0 = time.perf_counter()
    s = 0
    for i in range(3_000_000):
        s += i * i
    return time.perf_counter() - t0


def _memory_probe(_=None):
    """A fixed single-threaded memory-bound load (numpy streams over 64 MB arrays): its wall time."""
    a = np.ones(8_000_000)
    b = np.empty_like(a)
    t0 = time.perf_counter()
    for _ in range(20):
        np.multiply(a, 1.0001, out=b)
        np.add(b, a, out=a)
    return time.perf_counter() - t0


def capacity(n, rounds=5, probe=_probe):
    """What n processes at once get from this machine: n x (one probe alone) / (n probes at once),
    the best speed-up any n-worker sweep of such work could show here (n on n free cores); the
    median of ``rounds`` alternations (a virtual machine's speed drifts by tens of % within
    minutes)."""
    import multiprocessing

    ratios = []
    with multiprocessing.get_context("spawn").Pool(n) as pool:
        pool.map(probe, range(n))  # start-up
        for _ in range(rounds):
            alone = pool.apply(probe)
            t0 = time.perf_counter()
            pool.map(probe, range(n), chunksize=1)
            ratios.append(n * alone / (time.perf_counter() - t0))
    return float(np.median(ratios))


def main():
    """Run the benchmark (module docstring)."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--points", type=int, default=8, help="grid points (default 8)")
    ap.add_argument("--workers", type=int, default=2, help="cluster workers (default 2)")
    args = ap.parse_args()
    from distributed import LocalCluster

    load_before = os.getloadavg()[0]
    cap = capacity(args.workers)
    cap_mem = capacity(args.workers, probe=_memory_probe)
    delays = ",".join(f"{d:.6g}" for d in np.linspace(0.001, 0.002, args.points))
    plan = plan_sweep("demo", grid=[f"delay={delays}"])
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        t_serial, serial = _timed(plan, tmp / "serial", workers=0)
        with _one_thread():
            t_single, single = _timed(plan, tmp / "single", workers=0)
        t_cluster, cluster = _timed(plan, tmp / "cluster", workers=args.workers)
        _check(serial, cluster)
        with local_cluster(args.workers) as lc:
            t_warm, warm = _warm_sweep(lc, plan, tmp / "warm")
        _check(serial, warm)
        # the same warm cluster with distributed's own worker environment (its nanny's fixed
        # MALLOC_TRIM_THRESHOLD_), which local_cluster leaves out
        with LocalCluster(n_workers=args.workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                          dashboard_address="127.0.0.1:0", silence_logs=logging.ERROR) as lc:
            t_nanny, nanny = _warm_sweep(lc, plan, tmp / "nanny")
        _check(serial, nanny)
    print(f"demo sweep, {args.points} points (default demo configuration), "
          f"{args.workers} workers; {len(os.sched_getaffinity(0))} CPUs, 1-min load average "
          f"{load_before:.1f} before, {os.getloadavg()[0]:.1f} after")
    print(f"  serial in this process (baseline):       {t_serial:7.2f} s "
          f"({t_serial / args.points:.2f} s/run)")
    print(f"  serial, one thread a run:                {t_single:7.2f} s "
          f"({t_single / args.points:.2f} s/run; the threads give the serial loop {t_single / t_serial:.2f}x)")
    print(f"  LocalCluster, start-up included:         {t_cluster:7.2f} s  "
          f"speed-up {t_serial / t_cluster:.2f}x")
    print(f"  warm cluster (--scheduler), tasks only:  {t_warm:7.2f} s  "
          f"speed-up {t_serial / t_warm:.2f}x ({t_single / t_warm:.2f}x the one-thread loop)")
    print(f"  median wall time of one run: serial {serial.table['wall_s'].median():.2f} s, "
          f"one thread alone {single.table['wall_s'].median():.2f} s, "
          f"on a worker beside the others {warm.table['wall_s'].median():.2f} s")
    print(f"  warm cluster, distributed's default worker environment (MALLOC_TRIM_THRESHOLD_=65536): "
          f"{t_nanny:.2f} s, speed-up {t_serial / t_nanny:.2f}x, a run on a worker "
          f"{nanny.table['wall_s'].median():.2f} s")
    print("  rows equal to the serial ones: yes")
    print(f"  the machine's own capacity for {args.workers} single-threaded processes at once ({args.workers} x "
          f"alone / together): {cap:.2f}x for a pure-Python probe, {cap_mem:.2f}x for a memory-bound numpy probe")


if __name__ == "__main__":
    main()
