"""How many threads the package's own parallel kernels use (FFT workers, compiled loops).

The CPUs this process may run on, or fewer where the environment says so:
``OMP_NUM_THREADS`` (the convention BLAS libraries follow, and what a ``dask.distributed``
nanny sets to 1 in each worker process, so that workers sharing a machine do not each start
a thread per CPU) or ``NUMBA_NUM_THREADS``.

The compiled kernels' OpenMP workers sleep as soon as a kernel ends (``OMP_WAIT_POLICY=PASSIVE``,
set by :func:`compiled_threads` before numba starts its pool, unless the environment already says
otherwise): GNU OpenMP's default keeps them spinning for a while after each parallel loop, and
where there are no more cores than threads the spinning workers take the cores from the FFT and
BLAS threads that run next. Measured on two cores, the multitaper PSD of 1,024 modes x 2,000
frames (kernel, FFT, kernel per block of modes) took 36-40 ms spinning and 25 ms passive
(``python benchmarks/bench_gains.py``); a kernel's results do not depend on it.
"""

import os

import numba

__all__ = ["n_threads", "compiled_threads"]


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

    Returns
    -------
    int
    """
    # read once, when the OpenMP runtime loads (numba's first parallel launch): module docstring
    os.environ.setdefault("OMP_WAIT_POLICY", "PASSIVE")
    n = min(n_threads(), numba.config.NUMBA_NUM_THREADS)
    numba.set_num_threads(n)
    return n
