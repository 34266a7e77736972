"""The sweep engine: every run of a grid as an independent task, on dask.distributed.

Runs go to a ``dask.distributed`` cluster: an embedded :class:`distributed.LocalCluster` of
``workers`` single-threaded processes on this machine (the default), or an existing cluster
given by its scheduler address (``dask scheduler`` / ``dask worker``, any number of
machines). ``workers=0`` runs every task serially in this process, without dask.

The output folder is a small batch system:

- ``runs/RUN_ID.json``: one record per finished run (its parameters, seed, figures, wall
  time, worker, package version, whole configuration, and its error if it failed), written
  atomically as each result comes back; a sweep stopped halfway keeps every finished run.
- ``results.parquet``: the table of all records in the folder, one row per run (rebuilt from
  ``runs/`` at the end of every sweep).

A failed task (an exception in the simulation, or a worker lost) is a row with its error, not
the end of the sweep. A re-run into the same folder skips the runs already done (same target,
configuration, seed and package version; see :func:`~fastscc_ctrl.sweep.grid.run_id`) and
re-runs the failed ones; ``force=True`` re-runs every point of the sweep. Every run draws its
random numbers from its own seed only, so a point gives the same figures serially and on any
worker, and different grid points with the same seed share their random numbers (paired
comparisons).

The embedded cluster (:func:`local_cluster`) starts its workers without the fixed glibc trim
threshold that distributed's nanny sets by default (``MALLOC_TRIM_THRESHOLD_=65536``, meant to
hand freed memory back to the system): fixing it turns off glibc's adaptive mmap threshold, so
every large numpy temporary is mapped and unmapped again, its pages faulted in anew. A demo run
took 1.1-1.2 s with the default allocator and 2.1-2.6 s with that variable, in a process of its
own or on a worker (``python benchmarks/bench_sweep.py`` prints a run on a worker with and
without it).

dask, distributed, pandas and pyarrow are imported here only when a sweep runs (the
``sweep`` extra of the package).
"""

import contextlib
import json
import os
import re
import socket
import time
import traceback
from dataclasses import dataclass
from pathlib import Path

from .._atomic import atomic_path
from .._version import __version__
from .grid import cell_value, expand_grid, flatten, parse_grid
from .targets import get_target

__all__ = ["SweepPlan", "SweepResult", "plan_sweep", "run_sweep", "run_point", "load_table",
           "local_cluster", "RESULTS_FILE", "RUNS_DIR"]

RESULTS_FILE = "results.parquet"
RUNS_DIR = "runs"

_INSTALL_HINT = "install the sweep extra: python -m pip install 'fastscc_ctrl[sweep]'"


@dataclass(frozen=True)
class SweepPlan:
    """A checked sweep: its target, base configuration, grid, seeds and runs.

    Parameters
    ----------
    target : Target
    spec : str or None
        The target's file argument (``None`` for ``demo``).
    grid : dict
        Swept key -> tuple of values (``seed`` excluded).
    seeds : tuple of int
    points : tuple of SweepPoint
        Every run, grid points times seeds.
    """

    target: object
    spec: str | None
    grid: dict
    seeds: tuple
    points: tuple


@dataclass(frozen=True)
class SweepResult:
    """What :func:`run_sweep` did.

    Parameters
    ----------
    results : Path
        The Parquet table (every run recorded in the folder).
    table : pandas.DataFrame
        The rows of this sweep's runs, in the plan's order.
    n_runs, n_failed, n_skipped, n_executed : int
        Runs in the sweep; of them failed; skipped as already done; executed now.
    wall_s : float
        Wall time of the sweep (s).
    """

    results: Path
    table: object
    n_runs: int
    n_failed: int
    n_skipped: int
    n_executed: int
    wall_s: float


def plan_sweep(target_name, spec=None, grid=(), n_seeds=None):
    """Check a sweep and list its runs; nothing runs yet.

    Parameters
    ----------
    target_name : str
        ``demo`` or ``simulate`` (:func:`~fastscc_ctrl.sweep.targets.available_targets`).
    spec : str, optional
        The target's file argument (the CONFIG.toml of ``simulate``).
    grid : sequence of str
        ``KEY=V1,V2,...`` specifications (:func:`~fastscc_ctrl.sweep.grid.parse_grid`).
    n_seeds : int, optional
        Run every point with seeds 1, ..., ``n_seeds``. Without it (and without a ``seed``
        key in ``grid``) every point runs once with the target's default seed.

    Returns
    -------
    SweepPlan

    Raises
    ------
    ValueError
        One line naming the bad argument: unknown target, unknown key, a value of the wrong
        type or out of the configuration's range.
    """
    target = get_target(target_name)
    if n_seeds is not None and (isinstance(n_seeds, bool) or int(n_seeds) != n_seeds
                                or n_seeds < 1):
        raise ValueError(f"--seeds must be an integer >= 1, got {n_seeds!r}")
    base = target.load(spec)
    seed_values = None if n_seeds is None else tuple(range(1, int(n_seeds) + 1))
    parsed, seeds = parse_grid(grid, target.to_dict(base), seed_values)
    seeds = seeds or (target.default_seed,)
    points = expand_grid(target, base, parsed, seeds, __version__)
    return SweepPlan(target, None if spec is None else str(spec), parsed, tuple(seeds),
                     tuple(points))


def run_point(target_name, config, seed, run_id="", params=None, version=None):
    """Run one point and return its record; an exception becomes the record's error.

    This is the task a worker runs; called in-process it is the serial run of the point.

    Parameters
    ----------
    target_name : str
    config : object
        The target's configuration at the point.
    seed : int
    run_id : str, optional
        The run's identity (copied into the record).
    params : dict, optional
        The swept keys at the point (copied into the record).
    version : str, optional
        The package version the plan was made with (default: this process's); a worker
        running another version records an error instead of figures that would be filed
        under the wrong identity.

    Returns
    -------
    dict
        ``run_id``, ``target``, ``params``, ``seed``, ``figures`` (flattened; lists stored as
        JSON text), ``error`` (``None`` or ``"Type: message"``), ``traceback``, ``wall_s``,
        ``worker`` (``host:pid``), ``version``.
    """
    record = {"run_id": run_id, "target": target_name, "params": dict(params or {}),
              "seed": int(seed), "figures": {}, "error": None, "traceback": None,
              "worker": f"{socket.gethostname()}:{os.getpid()}", "version": __version__}
    t0 = time.perf_counter()
    try:
        if version is not None and version != __version__:
            raise RuntimeError(f"worker has fastscc_ctrl {__version__}, the sweep {version}")
        figures = get_target(target_name).run(config, int(seed))
        record["figures"] = {k: _cell(v) for k, v in flatten(figures).items()}
    except Exception as exc:  # recorded in the row: a failed run does not end the sweep
        record["error"] = _one_line(exc)
        record["traceback"] = traceback.format_exc()
    record["wall_s"] = time.perf_counter() - t0
    return record


def local_cluster(n_workers):
    """The embedded cluster of :func:`run_sweep`, which callers may also start and keep warm.

    ``n_workers`` single-threaded processes on this machine, on the loopback interface, without
    the nanny's fixed trim threshold (module docstring: the workers get neither distributed's
    ``MALLOC_TRIM_THRESHOLD_`` nor one this process's environment holds), and with this process's
    environment left as it was: the nanny writes its workers' variables
    (``OMP_NUM_THREADS=1`` and the like) into its parent's environment before it spawns them,
    which would otherwise leave the caller's own FFTs and kernels on one thread. Pass its
    ``scheduler_address`` as ``scheduler`` to sweep on it; close it (it is a context manager) when
    done. A worker the nanny restarts later writes those variables into this process again.

    Parameters
    ----------
    n_workers : int
        Worker processes (>= 1).

    Returns
    -------
    distributed.LocalCluster

    Raises
    ------
    ValueError
        ``n_workers`` is not an integer >= 1.
    """
    if isinstance(n_workers, bool) or not isinstance(n_workers, int) or n_workers < 1:
        raise ValueError(f"n_workers must be an integer >= 1, got {n_workers!r}")
    _require("distributed")
    import logging

    import dask
    from distributed import LocalCluster

    environ = dict(dask.config.get("distributed.nanny.pre-spawn-environ", {}))
    environ.pop("MALLOC_TRIM_THRESHOLD_", None)
    with _environ_kept(), dask.config.set({"distributed.nanny.pre-spawn-environ": environ}):
        os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)  # not inherited by the workers either
        return LocalCluster(n_workers=n_workers, threads_per_worker=1, processes=True, host="127.0.0.1",
                            dashboard_address="127.0.0.1:0",  # a free port, not the shared 8787
                            silence_logs=logging.ERROR)


def run_sweep(plan, out, scheduler=None, workers=None, force=False, progress=False):
    """Run a planned sweep into the folder ``out`` (module docstring).

    Parameters
    ----------
    plan : SweepPlan
    out : str or Path
        Output folder (created). A folder that holds other files but no sweep is refused
        unless ``force``.
    scheduler : str, optional
        Address of an existing dask scheduler (``tcp://host:port``).
    workers : int, optional
        Worker processes of the embedded LocalCluster (default: the CPUs available, at most
        one per task); 0 runs serially in this process. Not with ``scheduler``.
    force : bool
        Re-run the runs already done.
    progress : bool
        Show a progress bar over the tasks on stderr.

    Returns
    -------
    SweepResult

    Raises
    ------
    ValueError
        For ``workers`` with ``scheduler``, a negative ``workers``, a cluster without workers
        or with another package version, dask or pandas/pyarrow missing.
    FileExistsError
        For a folder holding files of something else (without ``force``).
    OSError
        For a scheduler that cannot be reached, a local cluster that does not start.
    """
    t0 = time.perf_counter()
    if scheduler is not None and workers is not None:
        raise ValueError("--workers starts a local cluster; it cannot be combined with --scheduler")
    if scheduler is not None:
        _check_address(scheduler)
    if workers is not None and (isinstance(workers, bool) or int(workers) != workers
                                or workers < 0):
        raise ValueError(f"--workers must be an integer >= 0, got {workers!r}")
    _require("pandas", "pyarrow")  # the table must be writable before any task runs
    out = Path(out)
    _check_out(out, force)
    runs_dir = out / RUNS_DIR
    done = {} if force else _read_records(runs_dir)
    todo = [p for p in plan.points if not _is_done(done.get(p.run_id))]
    n_skipped = len(plan.points) - len(todo)

    bar = _progress_bar(len(todo), progress)
    n_failed_now = 0

    def record(rec, point):
        nonlocal n_failed_now
        rec["config"] = point.config_dict
        runs_dir.mkdir(parents=True, exist_ok=True)  # only now: a failed start leaves no folder
        with atomic_path(runs_dir / f"{rec['run_id']}.json", force=True) as tmp:
            tmp.write_text(json.dumps(rec, indent=1))
        bar.update(1)
        if rec["error"] is not None:
            n_failed_now += 1
            bar.set_postfix_str(f"{n_failed_now} failed")

    try:
        if todo and workers == 0:
            for p in todo:
                record(run_point(plan.target.name, p.config, p.seed, p.run_id, p.params), p)
        elif todo:
            _run_on_dask(plan, todo, record, scheduler, workers)
    finally:
        bar.close()
        records = _read_records(runs_dir)
        if records:  # every finished run, also when the sweep was stopped halfway
            mine = [p.run_id for p in plan.points if p.run_id in records]  # this sweep first
            _write_table({r: records[r] for r in mine + sorted(set(records) - set(mine))},
                        out / RESULTS_FILE)
    table_path = out / RESULTS_FILE
    rows = [records[p.run_id] for p in plan.points]
    table = _table(rows)
    return SweepResult(table_path, table, len(rows), sum(r["error"] is not None for r in rows),
                       n_skipped, len(todo), time.perf_counter() - t0)


def load_table(path):
    """Read a sweep's Parquet table.

    Parameters
    ----------
    path : str or Path
        ``results.parquet`` or the sweep folder holding it.

    Returns
    -------
    pandas.DataFrame
    """
    import pandas as pd

    path = Path(path)
    return pd.read_parquet(path / RESULTS_FILE if path.is_dir() else path)


def _write_table(records, path):
    """Write records (:func:`run_point` dicts, by run id) as the Parquet table, atomically.

    Parameters
    ----------
    records : dict
        Run id -> record.
    path : Path
        The table file (replaced).

    Returns
    -------
    Path
        ``path``.
    """
    table = _table(list(records.values()))
    with atomic_path(path, force=True) as tmp:
        table.to_parquet(tmp, index=False)
    return Path(path)


# --- internals --------------------------------------------------------------------------

def _run_on_dask(plan, todo, record, scheduler, workers):
    """Submit ``todo`` to a dask cluster and ``record`` each result as it comes back."""
    _require("distributed")
    from distributed import Client, as_completed

    cluster = None
    with _environ_kept():  # a worker the nanny restarts writes its variables here again
        try:
            if scheduler is None:
                n = workers or min(len(todo), len(os.sched_getaffinity(0)))
                try:
                    cluster = local_cluster(n)
                except Exception as exc:  # e.g. worker processes that cannot start
                    raise OSError(f"--workers {n}: the local cluster did not start "
                                  f"({_one_line(exc)}); --workers 0 runs serially") from None
                client = Client(cluster, set_as_default=False)
            else:
                client = _connect(Client, scheduler)
            with client:
                futures = {client.submit(run_point, plan.target.name, p.config, p.seed, p.run_id,
                                         p.params, __version__, key=f"fastscc-sweep-{p.run_id}",
                                         pure=False): p for p in todo}
                try:
                    for fut in as_completed(list(futures), loop=client.loop):
                        p = futures[fut]
                        if fut.status == "finished":
                            rec = fut.result()
                        else:  # the task never returned: worker lost, cancelled, unpicklable
                            rec = _lost(plan.target.name, p, fut.exception())
                        fut.release()
                        record(rec, p)
                finally:
                    client.cancel(list(futures))
        finally:
            if cluster is not None:
                cluster.close()


_ADDRESS = re.compile(r"^((tcp|tls|ws|wss|ucx)://)?(\[[0-9a-fA-F:]+\]|[A-Za-z0-9_.-]+):[0-9]{1,5}$|^inproc://\S+$")


def _check_address(address):
    """Refuse at once what cannot be a scheduler address (a typo would wait for a timeout)."""
    if not isinstance(address, str) or not _ADDRESS.match(address.strip()):
        raise ValueError(f"--scheduler {address}: not a scheduler address; give [tcp://]HOST:PORT, "
                         "e.g. tcp://127.0.0.1:8786 (what `dask scheduler` prints)")


def _connect(Client, address):
    """Connect to an existing scheduler; check it has workers running this package version."""
    try:
        client = Client(address, timeout="10s", set_as_default=False)
    except (OSError, TimeoutError, RuntimeError) as exc:
        raise OSError(f"--scheduler {address}: cannot connect ({_one_line(exc)})") from None
    except ValueError as exc:
        raise ValueError(f"--scheduler {address}: {exc}") from None
    try:
        client.wait_for_workers(1, timeout=30)
    except TimeoutError:
        client.close()
        raise ValueError(f"--scheduler {address}: no worker connected within 30 s "
                         "(start some with: dask worker ADDRESS)") from None
    try:
        versions = client.run(_package_version)
    except Exception as exc:  # the workers cannot import this package
        client.close()
        raise ValueError(f"--scheduler {address}: the workers cannot run fastscc_ctrl "
                         f"({_one_line(exc)}); install it where they run") from None
    other = {w: v for w, v in versions.items() if v != __version__}
    if other:
        client.close()
        w, v = next(iter(other.items()))
        raise ValueError(f"--scheduler {address}: worker {w} has fastscc_ctrl {v}, this "
                         f"command {__version__}; install the same version everywhere")
    return client


def _package_version():
    """The fastscc_ctrl version installed where this runs (a worker)."""
    return __version__


def _lost(target_name, point, exc):
    """The record of a task that never returned a record of its own."""
    return {"run_id": point.run_id, "target": target_name, "params": dict(point.params),
            "seed": point.seed, "figures": {}, "error": _one_line(exc) if exc else "task lost",
            "traceback": None, "worker": None, "version": __version__, "wall_s": None}


def _one_line(exc):
    text = " ".join(str(exc).split())
    return f"{type(exc).__name__}: {text}" if text else type(exc).__name__


def _cell(value):
    """A figure as a table cell: numbers and text as they are, anything else as JSON text."""
    if value is None or isinstance(value, (bool, int, float, str)):
        return value
    if hasattr(value, "item") and getattr(value, "ndim", 1) == 0:  # numpy scalar
        return value.item()
    if hasattr(value, "tolist"):
        value = value.tolist()
    return json.dumps(value)


def _is_done(record):
    return record is not None and record.get("error") is None


def _read_records(runs_dir):
    """Every record in ``runs_dir``, by run id (unreadable files are skipped: re-run)."""
    records = {}
    if runs_dir.is_dir():
        for f in sorted(runs_dir.glob("*.json")):
            try:
                rec = json.loads(f.read_text())
            except (OSError, ValueError):
                continue
            if isinstance(rec, dict) and rec.get("run_id") == f.stem:
                records[f.stem] = rec
    return records


def _check_out(out, force):
    """Refuse an output path that is a file, or a folder of something else (without force)."""
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out {out}: exists and is not a folder")
    if force or not out.is_dir():
        return
    is_sweep = (out / RUNS_DIR).is_dir() or (out / RESULTS_FILE).exists()
    others = [f.name for f in out.iterdir() if not f.name.startswith(".")]
    if others and not is_sweep:
        raise FileExistsError(f"--out {out}: folder holds other files ({others[0]}) and no "
                              "sweep; choose another folder or pass --force")


def _table(records):
    """Records -> DataFrame: ids, parameters, seed, figures, then the bookkeeping columns."""
    import pandas as pd

    rows = []
    for rec in records:
        row = {"run_id": rec["run_id"], "target": rec["target"]}
        row.update({k: cell_value(v) for k, v in rec["params"].items()})
        row["seed"] = rec["seed"]
        for k, v in rec["figures"].items():  # a figure named like a parameter gets a prefix
            row[f"figure.{k}" if k in row else k] = v
        row.update(error=rec["error"], wall_s=rec["wall_s"], worker=rec["worker"],
                   version=rec["version"], traceback=rec["traceback"])
        if "config" in rec:
            row["config"] = json.dumps(rec["config"], sort_keys=True)
        rows.append(row)
    return pd.DataFrame(rows)


@contextlib.contextmanager
def _environ_kept():
    """Restore this process's environment on exit: the variables a dask nanny writes into its
    parent before it spawns a worker (its ``pre-spawn-environ``, ``MALLOC_TRIM_THRESHOLD_``)."""
    import dask

    names = set(dask.config.get("distributed.nanny.pre-spawn-environ", {})) | {"MALLOC_TRIM_THRESHOLD_"}
    saved = {name: os.environ.get(name) for name in names}
    try:
        yield
    finally:
        for name, value in saved.items():
            if value is None:
                os.environ.pop(name, None)
            else:
                os.environ[name] = value


def _require(*modules):
    for name in modules:
        try:
            __import__(name)
        except ModuleNotFoundError:
            raise ValueError(f"sweep needs {name}: {_INSTALL_HINT}") from None


class _NoBar:
    n = 0

    def update(self, k):
        self.n += k

    def set_postfix_str(self, text):
        pass

    def close(self):
        pass


def _progress_bar(total, show):
    if not show:
        return _NoBar()
    from .._progress import progress_bar

    return progress_bar(total, "fastscc-ctrl sweep", "run")

