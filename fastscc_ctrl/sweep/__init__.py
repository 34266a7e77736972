"""Parameter sweeps of the simulators on dask.distributed.

:func:`plan_sweep` checks a grid against a target (:mod:`~fastscc_ctrl.sweep.targets`) and
lists its runs; :func:`run_sweep` runs them on an embedded ``LocalCluster``, an existing
cluster or serially, into a folder with one record per run and a Parquet table
(:mod:`~fastscc_ctrl.sweep.engine`). Importing this package imports neither dask nor pandas.
"""

from .engine import SweepPlan, SweepResult, load_table, local_cluster, plan_sweep, run_point, run_sweep
from .targets import available_targets, get_target

__all__ = ["SweepPlan", "SweepResult", "plan_sweep", "run_sweep", "run_point", "load_table",
           "local_cluster", "available_targets", "get_target"]
