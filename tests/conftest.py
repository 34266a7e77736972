"""Shared fixtures: the console script run in process, the scripts of sims/ as modules; one
thread per pytest-xdist worker; the files holding slow tests collected first."""

import importlib.util
import os
import warnings
from pathlib import Path
from typing import NamedTuple

import pytest

if os.environ.get("PYTEST_XDIST_WORKER"):
    # the workers share the machine's CPUs: each runs its BLAS, FFTs and compiled kernels on
    # one thread (fastscc_ctrl._threads reads OMP_NUM_THREADS; subprocesses inherit it)
    from threadpoolctl import threadpool_limits

    os.environ["OMP_NUM_THREADS"] = "1"
    _LIMITS = threadpool_limits(limits=1)


def pytest_collection_modifyitems(items):
    """Put the files that hold a ``slow`` test first, the order otherwise kept.

    With ``--dist loadfile --no-loadscope-reorder`` (the README's test command) the workers
    take the files in this order, so they end on short files. pytest-xdist's own order (most
    tests first) left the 2-test file of the 20 s figure-6 smoke run for last while the other
    worker idled: the workers' test times were 134 s and 113 s.
    """
    slow_files = {item.path for item in items if item.get_closest_marker("slow")}
    items.sort(key=lambda item: item.path not in slow_files)


#: Categories the interpreter hides by default (outside ``__main__``); every other warning
#: it prints to stderr, once per place.
_HIDDEN = (DeprecationWarning, PendingDeprecationWarning, ImportWarning, ResourceWarning)


class CliResult(NamedTuple):
    """Exit code and captured output of one run of :func:`fastscc_ctrl.cli.main`."""

    code: int
    out: str
    err: str


@pytest.fixture
def run_cli(capsys):
    """Run ``fastscc-ctrl ARGV`` in this process, as the console script would.

    The console script is ``sys.exit(main())``: its exit code is what :func:`main` returns
    or, for argparse's own errors (and ``--help``, ``--version``), the code of the
    ``SystemExit`` it raises; both are returned here. Any other exception propagates, so a
    traceback fails the test. Standard output and error are those captured by ``capsys``
    during the call only; the warnings the interpreter would print to the script's stderr
    (with its default filters, not pytest's) are appended to ``err`` as it would print
    them, so "one line on stderr" means the same as for the script.

    Parameters
    ----------
    capsys : pytest.CaptureFixture
        pytest's capture of ``sys.stdout`` and ``sys.stderr``.

    Returns
    -------
    callable
        ``run(*argv) -> CliResult(code, out, err)``.
    """
    from fastscc_ctrl import cli

    def run(*argv):
        capsys.readouterr()  # drop what earlier calls printed
        with warnings.catch_warnings(record=True) as caught:
            warnings.resetwarnings()
            for category in _HIDDEN:
                warnings.simplefilter("ignore", category)
            try:
                code = cli.main([str(a) for a in argv])
            except SystemExit as exc:
                code = exc.code
        cap = capsys.readouterr()
        shown = "".join(warnings.formatwarning(w.message, w.category, w.filename, w.lineno, w.line)
                        for w in caught)
        return CliResult(code, cap.out, cap.err + shown)

    return run


@pytest.fixture
def write_controllers():
    """Write given controllers as ``fastscc-ctrl synthesize`` writes its file.

    Returns
    -------
    callable
        ``write(path, controller, plant, mode_shape=None) -> Path``: the controllers (a
        FilterController with one controller per mode, flat) through
        :meth:`fastscc_ctrl.synthesis.SynthesisResult.write`, the costs and margins zero.
    """
    import numpy as np

    def write(path, controller, plant, mode_shape=None):
        from fastscc_ctrl.synthesis import SynthesisResult, SynthesisSpec

        n = controller.shape[0]
        zeros = np.zeros(n)
        res = SynthesisResult(controller, zeros, zeros, zeros, zeros, zeros, zeros, zeros,
                              np.zeros(n, bool), np.zeros((n, 1)), plant, SynthesisSpec(order=1))
        return res.write(path, mode_shape=mode_shape)

    return write


@pytest.fixture
def sims_script():
    """Load a script of ``sims/`` as a module (its ``main`` and helpers), without running it.

    Returns
    -------
    callable
        ``load(name) -> module`` for ``sims/NAME.py``.
    """
    sims = Path(__file__).resolve().parents[1] / "sims"

    def load(name):
        spec = importlib.util.spec_from_file_location(f"sims_{name}", sims / f"{name}.py")
        mod = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(mod)
        return mod

    return load
