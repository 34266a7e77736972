"""Package hygiene: every module declares __all__ and documents what it exports."""

import importlib
import inspect
import pkgutil

import pytest

import fastscc_ctrl

MODULES = sorted(m.name for m in pkgutil.walk_packages(fastscc_ctrl.__path__, "fastscc_ctrl."))


@pytest.mark.parametrize("name", MODULES)
def test_module_has_all_and_docstrings(name):
    mod = importlib.import_module(name)
    assert mod.__doc__, f"{name} has no module docstring"
    assert hasattr(mod, "__all__"), f"{name} has no __all__"
    for attr in mod.__all__:
        obj = getattr(mod, attr)
        if inspect.isfunction(obj) or inspect.isclass(obj):
            assert obj.__doc__, f"{name}.{attr} has no docstring"


def test_import_has_no_side_effects_on_matplotlib():
    import matplotlib

    before = dict(matplotlib.rcParams)
    for name in MODULES:
        importlib.import_module(name)
    assert dict(matplotlib.rcParams) == before


def test_thread_count_follows_the_environment(monkeypatch):
    # a dask nanny sets OMP_NUM_THREADS=1 in its workers: the package's FFTs and compiled
    # kernels must then run one thread each, not one per CPU
    import os

    from fastscc_ctrl._threads import n_threads

    cpus = len(os.sched_getaffinity(0))
    monkeypatch.delenv("OMP_NUM_THREADS", raising=False)
    monkeypatch.delenv("NUMBA_NUM_THREADS", raising=False)
    assert n_threads() == cpus
    monkeypatch.setenv("OMP_NUM_THREADS", "1")
    assert n_threads() == 1
    monkeypatch.setenv("OMP_NUM_THREADS", "not a number")  # ignored, as BLAS libraries do
    assert n_threads() == cpus
