"""Thread counts and the compiled kernels' OpenMP workers (:mod:`fastscc_ctrl._threads`)."""

import os
import subprocess
import sys

import pytest

_PROBE = """
import ctypes, os, sys
import numba
from fastscc_ctrl._threads import compiled_threads
compiled_threads()
print(os.environ.get("OMP_WAIT_POLICY"))
print(numba.threading_layer())
sys.stdout.flush()
if numba.threading_layer() == "omp":
    ctypes.CDLL("libgomp.so.1").omp_display_env(0)  # what the runtime runs with, on stderr
"""


@pytest.mark.parametrize("policy", [None, "active"])
def test_pool_starts_passive_and_leaves_the_environment_as_it_was(policy):
    # a fresh process: the OpenMP runtime reads OMP_WAIT_POLICY once, as numba's pool starts
    env = {k: v for k, v in os.environ.items() if k not in ("OMP_WAIT_POLICY", "GOMP_SPINCOUNT")}
    if policy is not None:
        env["OMP_WAIT_POLICY"] = policy
    out = subprocess.run([sys.executable, "-c", _PROBE], env=env, capture_output=True, text=True, check=True)
    seen, layer = out.stdout.split()[:2]
    assert seen == str(policy)  # the variable taken out again, or the user's kept
    if layer != "omp":
        pytest.skip(f"numba's threading layer is {layer}, not OpenMP")
    expected = "PASSIVE" if policy is None else "ACTIVE"
    assert f"OMP_WAIT_POLICY = '{expected}'" in out.stderr


def test_parallel_map_keeps_order_runs_nested_maps_and_raises():
    import threading

    from fastscc_ctrl._threads import parallel_map

    seen = set()

    def square(x):
        seen.add(threading.current_thread().name)
        return x * x

    assert parallel_map(square, range(50), 2) == [x * x for x in range(50)]
    assert any(name.startswith("fastscc_ctrl") for name in seen)  # the pool's threads did the work
    # a task that maps again runs its own map (a pool of two whose tasks wait on it would hang)
    nested = parallel_map(lambda x: parallel_map(lambda y: (x, y), range(3), 2), range(4), 2)
    assert nested == [[(x, y) for y in range(3)] for x in range(4)]
    assert parallel_map(square, [], 2) == []

    def fail(x):
        if x == 3:
            raise KeyError(x)
        return x

    with pytest.raises(KeyError):
        parallel_map(fail, range(6), 2)


@pytest.mark.parametrize("bad", [0, -1, 1.5, True, "2", None])
def test_check_threads_refuses_a_bad_count(bad):
    from fastscc_ctrl._threads import check_threads

    with pytest.raises(ValueError, match=r"threads must be an integer >= 1"):
        check_threads(bad)


@pytest.mark.filterwarnings("ignore:.*fork.*:DeprecationWarning")  # Python >= 3.12 warns of threads
def test_parallel_map_in_a_forked_child():
    # a child forked after the parent's pool ran has none of its threads: it must start its own
    # (the parent's pool, copied with idle threads that do not exist there, would never run a task)
    import multiprocessing

    from fastscc_ctrl._threads import parallel_map

    assert parallel_map(abs, range(-4, 4), 2) == [4, 3, 2, 1, 0, 1, 2, 3]
    ctx = multiprocessing.get_context("fork")
    with ctx.Pool(1) as pool:
        result = pool.apply_async(parallel_map, (abs, range(-4, 4), 2)).get(timeout=60)
    assert result == [4, 3, 2, 1, 0, 1, 2, 3]
