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
