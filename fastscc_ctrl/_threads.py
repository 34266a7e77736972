"""How many threads the package's own parallel kernels use (FFT workers, compiled loops).

The CPUs this process may run on, or fewer where the environment says so:
``OMP_NUM_THREADS`` (the convention BLAS libraries follow, and what a ``dask.distributed``
nanny sets to 1 in each worker process, so that workers sharing a machine do not each start
a thread per CPU) or ``NUMBA_NUM_THREADS``.

The compiled kernels' OpenMP workers sleep as soon as a kernel ends: GNU OpenMP's default keeps
them spinning for a while after each parallel loop, and where there are no more cores than
threads the spinning workers take the cores from the FFT and BLAS threads that run next. The
first :func:`compiled_threads` starts numba's pool with ``OMP_WAIT_POLICY=PASSIVE`` in the
environment (which the OpenMP runtime reads once, as it loads) and takes the variable out again,
so nothing else in the process or its children sees it. It does not apply where the environment
sets ``OMP_WAIT_POLICY`` or ``GOMP_SPINCOUNT`` (the user's choice is kept: ``active`` restores the
spinning), or where another library loaded the OpenMP runtime first. On two cores the multitaper
PSD of 1,024 modes x 2,000 frames (kernel, FFT, kernel per block of modes) took 27-28 ms passive
against 40 ms with ``OMP_WAIT_POLICY=active`` (``python benchmarks/bench_gains.py``); a very short
kernel pays the workers' wake-up instead (tens of us a call); a kernel's results do not depend on
it.

:func:`parallel_map` runs independent items of work on a shared pool of threads: for work that
releases the interpreter's lock (BLAS products, numpy's element-wise loops, FFTs, compiled
kernels declared ``nogil``), e.g. the frames of a batch of SCC images, each computed exactly as
it would be alone, so that its result does not depend on the number of threads.
"""

import concurrent.futures
import functools
import numbers
import os
import threading

import numba

__all__ = ["n_threads", "compiled_threads", "parallel_map", "check_threads"]


def n_threads():
    """Threads for the package's FFTs and compiled kernels (module docstring).

    Returns
    -------
    int
        At least 1.
    """
    n = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    for var in ("OMP_NUM_THREADS", "NUMBA_NUM_THREADS"):
        value = os.environ.get(var, "")
        if value.isdigit() and int(value) > 0:
            n = min(n, int(value))
    return max(1, n)


def compiled_threads():
    """Set the compiled kernels' thread count (numba's, at most its pool) and return it.

    The first call starts numba's pool with its OpenMP workers passive (module docstring).

    Returns
    -------
    int
    """
    n = min(n_threads(), numba.config.NUMBA_NUM_THREADS)
    global _POOL_STARTED
    if _POOL_STARTED:
        numba.set_num_threads(n)
        return n
    with _POOL_LOCK:
        keep = any(var in os.environ for var in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT"))
        if not keep:
            os.environ["OMP_WAIT_POLICY"] = "PASSIVE"
        try:
            numba.set_num_threads(n)  # starts the pool: the OpenMP runtime reads its environment
        finally:
            if not keep:
                os.environ.pop("OMP_WAIT_POLICY", None)
        _POOL_STARTED = True
    return n


_POOL_LOCK = threading.Lock()
_POOL_STARTED = False


def check_threads(threads, name="threads"):
    """Validate a thread count.

    Parameters
    ----------
    threads : int
        Threads, >= 1.
    name : str
        What the caller calls it, for the error message.

    Returns
    -------
    int

    Raises
    ------
    ValueError
        Not an integer >= 1.
    """
    if isinstance(threads, bool) or not isinstance(threads, (int, numbers.Integral)) or threads < 1:
        raise ValueError(f"{name} must be an integer >= 1, got {threads!r}")
    return int(threads)


def parallel_map(fn, items, threads):
    """``[fn(x) for x in items]``, the items shared among up to ``threads`` threads.

    The threads are a pool kept for the process (one per thread count asked for, started on
    first use; a process forked from one that has a pool starts its own). Serial with one
    thread or one item, and inside a task of a pool: a task that maps again runs its own map
    (no nesting, no deadlock).

    Parameters
    ----------
    fn : callable
        Called once per item; it should release the interpreter's lock for most of its time
        (module docstring), or the threads only take turns.
    items : iterable
    threads : int
        Threads at most (>= 1).

    Returns
    -------
    list
        The results in the order of ``items``; where items raise, the exception of the first
        of them in that order is raised.

    Notes
    -----
    Meant for work whose matrix products run on one BLAS thread (``threadpoolctl``'s limit, as
    the SCC studies set it). With an OpenBLAS built on OpenMP that limit holds for the thread
    that set it only, so each of these threads could start BLAS threads of its own: slower,
    never different.
    """
    items = list(items)
    threads = check_threads(threads)
    if threads == 1 or len(items) <= 1 or getattr(_LOCAL, "in_pool", False):
        return [fn(x) for x in items]
    with _POOLS_LOCK:
        pool = _pool(os.getpid(), threads)
    return list(pool.map(fn, items))


def _mark_pool_thread():
    _LOCAL.in_pool = True


@functools.lru_cache(maxsize=None)
def _pool(pid, n):
    # keyed by the process too: a forked child has none of its parent's threads, so it starts its own
    return concurrent.futures.ThreadPoolExecutor(n, thread_name_prefix="fastscc_ctrl",
                                                 initializer=_mark_pool_thread)


_LOCAL = threading.local()
_POOLS_LOCK = threading.Lock()
