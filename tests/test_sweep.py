"""Parameter sweeps on dask.distributed: grid checking, LocalCluster rows against serial runs,
failed tasks, resume, run identity, the report, an existing scheduler.

The demo points are small (16 x 16 DM, 512 frames: ~0.4 s a run) so that the sweeps take
seconds; clusters listen on the loopback address only.
"""

import contextlib
import io
import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from fastscc_ctrl.cli import main
from fastscc_ctrl.demo import DemoConfig
from fastscc_ctrl.sweep import available_targets, load_table, plan_sweep, run_point, run_sweep
from fastscc_ctrl.sweep.grid import parse_grid, run_id

pytest.importorskip("distributed")

SMALL = ["--grid", "n_actuators=16", "--grid", "n_open=512", "--grid", "n_closed=512"]
# iwa_lod = 50 lambda/D leaves no mode outside the inner working angle of a 16 x 16 DM: the
# configuration is valid, but the run fails in the gain optimisation ("no mode to control"),
# which is how a task fails at run time, on its worker.
GRID = ["--grid", "delay=0.001,0.002", "--grid", "iwa_lod=1,50", *SMALL, "--seeds", "2"]
FIGURES = ("residual_variance.g0.2", "residual_variance.g1.1", "residual_variance.optimised",
           "residual_variance_within_frame.optimised", "open_loop_variance", "delay_fit_s")


def _run(argv):
    out, err = io.StringIO(), io.StringIO()
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        code = main(argv)
    return code, out.getvalue(), err.getvalue()


def _config(row):
    return DemoConfig(n_actuators=16, n_open=512, n_closed=512, delay=float(row["delay"]),
                      iwa_lod=float(row["iwa_lod"]))


@pytest.fixture(scope="module")
def cluster_sweep(tmp_path_factory):
    out = tmp_path_factory.mktemp("sweep") / "s"
    code, stdout, err = _run(["sweep", "demo", *GRID, "--workers", "2", "--out", str(out),
                              "--json"])
    return out, code, json.loads(stdout), err


@pytest.mark.slow  # a cluster of worker processes
def test_json_summary_and_exit_code(cluster_sweep):
    out, code, info, err = cluster_sweep
    assert set(info) >= {"n_runs", "n_failed", "results", "wall_s"}
    assert info["n_runs"] == 2 * 2 * 2  # delays x iwa values x seeds
    assert info["n_failed"] == 4        # every iwa_lod = 50 run
    assert info["results"] == str(out / "results.parquet")
    assert code == 1 and "4 of 8 runs failed" in err  # failures are reported, not fatal


@pytest.mark.slow  # a cluster of worker processes
def test_worker_rows_equal_serial_runs(cluster_sweep):
    out, *_ = cluster_sweep
    table = load_table(out)
    ok = table[table["error"].isna()]
    assert len(ok) == 4
    # the rows were computed in other processes (the cluster's workers)
    assert not ok["worker"].str.endswith(f":{os.getpid()}").any()
    for _, row in ok.iterrows():
        serial = run_point("demo", _config(row), int(row["seed"]))
        assert serial["error"] is None
        # same code, configuration and seed: numpy's Generator streams are bitwise
        # reproducible, so the figures are identical, not merely close
        for name in FIGURES:
            assert serial["figures"][name] == row[name], name
    # ... and the seed matters, so the equality above is not that of constants
    a, b = (ok[(ok["delay"] == 0.001) & (ok["seed"] == s)].iloc[0] for s in (1, 2))
    assert a["residual_variance.optimised"] != b["residual_variance.optimised"]


@pytest.mark.slow  # a cluster of worker processes
def test_failed_runs_are_rows_with_their_error(cluster_sweep):
    out, *_ = cluster_sweep
    table = load_table(out)
    bad = table[table["iwa_lod"] == 50]
    assert len(bad) == 4
    assert bad["error"].str.contains("no mode to control").all()
    assert bad["residual_variance.optimised"].isna().all()
    assert table.loc[table["iwa_lod"] == 1, "error"].isna().all()


@pytest.mark.slow  # a cluster of worker processes
def test_report_has_tradeoff_figures_and_failures(cluster_sweep):
    out, *_ = cluster_sweep
    text = (out / "README.md").read_text()
    for key in ("delay", "iwa_lod"):
        assert (out / f"tradeoff_{key}.png").stat().st_size > 0
        assert f"(tradeoff_{key}.png)" in text
    assert "## Failed runs" in text and text.count("no mode to control") == 4
    # the summary table: mean and standard deviation over the seeds of each point
    table = load_table(out)
    pt = table[(table["delay"] == 0.002) & (table["iwa_lod"] == 1)]["residual_variance.optimised"]
    assert len(pt) == 2
    assert f"| 0.002 | 1 | 2/2 | " in text and f"{pt.mean():.4g} ± {pt.std(ddof=1):.2g}" in text


@pytest.mark.slow  # a cluster of worker processes
def test_tradeoff_figure_has_a_line_per_controller(cluster_sweep):
    from fastscc_ctrl.report.sweep import figure_tradeoff
    from fastscc_ctrl.sweep.targets import get_target

    out, *_ = cluster_sweep
    grid = {"delay": (0.001, 0.002), "iwa_lod": (1.0, 50.0)}
    fig = figure_tradeoff(load_table(out), "delay", grid, get_target("demo").plots)
    axes = fig.axes
    assert len(axes) == 2 * 2  # (frame-averaged, within-frame) x (iwa_lod = 1, 50)
    labels = {t.get_text() for t in fig.legends[0].get_texts()}
    assert labels == {"g = 0.2", "g = 1.1", "optimised", "open loop", "every run failed here"}
    assert [t.get_text() for t in axes[1].texts] == ["no successful run"]  # iwa_lod = 50
    assert len(axes[0].texts) == 0  # iwa_lod = 1: every run succeeded


@pytest.mark.slow  # a cluster of worker processes
def test_resume_skips_done_runs_and_retries_failed(cluster_sweep):
    out, *_ = cluster_sweep
    table = load_table(out)
    done = table.loc[table["error"].isna(), "run_id"]
    before = {r: (out / "runs" / f"{r}.json").read_bytes() for r in done}
    code, stdout, _ = _run(["sweep", "demo", *GRID, "--workers", "0", "--out", str(out),
                            "--json"])
    info = json.loads(stdout)
    assert code == 1 and info["n_runs"] == 8 and info["n_skipped"] == 4
    assert {r: (out / "runs" / f"{r}.json").read_bytes() for r in done} == before
    assert len(load_table(out)) == 8  # the failed runs were re-run in place, not duplicated


def test_run_identity():
    cfg = DemoConfig().to_dict()
    base = run_id("demo", cfg, 1, "1.0")
    assert base == run_id("demo", dict(reversed(list(cfg.items()))), 1, "1.0")  # key order
    assert base != run_id("demo", cfg, 2, "1.0")
    assert base != run_id("demo", cfg, 1, "1.1")
    assert base != run_id("demo", dict(cfg, delay=0.002), 1, "1.0")
    assert base != run_id("simulate", cfg, 1, "1.0")


def test_worker_of_another_version_records_an_error():
    rec = run_point("demo", DemoConfig(), 1, version="0.0.0-other")
    assert rec["figures"] == {} and "worker has fastscc_ctrl" in rec["error"]


def test_new_package_version_reruns(tmp_path, monkeypatch):
    import fastscc_ctrl.sweep.engine as engine

    grid = ["delay=0.001", "iwa_lod=1", "n_actuators=16", "n_open=512", "n_closed=512"]
    first = run_sweep(plan_sweep("demo", grid=grid), tmp_path, workers=0)
    again = run_sweep(plan_sweep("demo", grid=grid), tmp_path, workers=0)
    assert (first.n_executed, again.n_skipped, again.n_executed) == (1, 1, 0)
    monkeypatch.setattr(engine, "__version__", "999")
    newer = run_sweep(plan_sweep("demo", grid=grid), tmp_path, workers=0)
    assert (newer.n_skipped, newer.n_executed, newer.n_failed) == (0, 1, 0)
    assert sorted(load_table(tmp_path)["version"]) == sorted([first.table["version"][0], "999"])


def test_interrupted_sweep_keeps_its_finished_runs(tmp_path, monkeypatch):
    import fastscc_ctrl.sweep.engine as engine

    plan = plan_sweep("demo", grid=["delay=0.001,0.002", "iwa_lod=1", "n_actuators=16",
                                    "n_open=512", "n_closed=512"])
    real, calls = engine.run_point, []

    def ctrl_c_on_second_run(*args, **kwargs):
        calls.append(args)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*args, **kwargs)

    monkeypatch.setattr(engine, "run_point", ctrl_c_on_second_run)
    with pytest.raises(KeyboardInterrupt):
        run_sweep(plan, tmp_path, workers=0)
    assert list(load_table(tmp_path)["run_id"]) == [plan.points[0].run_id]
    monkeypatch.setattr(engine, "run_point", real)
    resumed = run_sweep(plan, tmp_path, workers=0)
    assert (resumed.n_skipped, resumed.n_executed, resumed.n_failed) == (1, 1, 0)


def test_force_reruns_everything(tmp_path):
    grid = ["delay=0.001", "iwa_lod=1", "n_actuators=16", "n_open=512", "n_closed=512"]
    run_sweep(plan_sweep("demo", grid=grid), tmp_path, workers=0)
    forced = run_sweep(plan_sweep("demo", grid=grid), tmp_path, workers=0, force=True)
    assert forced.n_skipped == 0 and forced.n_executed == 1


@pytest.mark.parametrize("grid, word", [
    (["--grid", "dleay=0.001"], "dleay"),            # unknown key
    (["--grid", "delay=abc"], "delay=abc"),          # not a number
    (["--grid", "delay=-0.001"], "delay"),           # out of the field's range
    (["--grid", "n_open=100"], "n_open"),            # below one Welch segment
    (["--grid", "n_actuators=2.5"], "n_actuators"),  # not an integer
    (["--grid", "model=exact"], "model"),            # not a loop model
    (["--grid", "delay=0.001", "--grid", "delay=0.002"], "delay"),  # key twice
    (["--grid", "delay=0.001,0.001"], "delay"),      # value twice
    (["--grid", "delay"], "delay"),                  # no values
    (["--seeds", "2", "--grid", "seed=1,2"], "seed"),  # seeds given twice
])
def test_bad_grid_is_one_line_exit_2_before_any_task(tmp_path, grid, word):
    out = tmp_path / "s"
    code, stdout, err = _run(["sweep", "demo", *grid, "--workers", "0", "--out", str(out)])
    assert code == 2 and stdout == ""
    assert err.count("\n") == 1 and word in err
    assert not out.exists()


def test_bad_command_lines(tmp_path):
    out = tmp_path / "s"
    for argv, word in ((["sweep", "nosuch"], "nosuch"),
                       (["sweep", "demo", "--scheduler", "tcp://127.0.0.1:1", "--workers", "2"],
                        "--scheduler"),
                       (["sweep", "missing.toml"], "missing.toml")):
        code, _, err = _run([*argv, "--out", str(out)])
        assert code == 2 and err.count("\n") == 1 and word in err, argv
        assert not out.exists()


def test_folder_of_something_else_is_refused(tmp_path):
    (tmp_path / "notes.txt").write_text("mine")
    code, _, err = _run(["sweep", "demo", *SMALL, "--workers", "0", "--out", str(tmp_path)])
    assert code == 2 and "--force" in err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["notes.txt"]


def test_grid_values_take_the_field_types():
    base = DemoConfig().to_dict()
    grid, seeds = parse_grid(["n_sub=2,8", "constant_gains=0.1/0.5,1/2", "model=discrete",
                              "seed=3,4"], base)
    assert grid == {"n_sub": (2, 8), "constant_gains": ((0.1, 0.5), (1.0, 2.0)),
                    "model": ("discrete",)}
    assert seeds == (3, 4)
    plan = plan_sweep("demo", grid=["n_sub=2,8", "delay=0.001,0.002,0.003"], n_seeds=2)
    assert len(plan.points) == 2 * 3 * 2 and plan.seeds == (1, 2)
    assert len({p.run_id for p in plan.points}) == len(plan.points)
    assert [p.config.delay for p in plan.points[:6:2]] == [0.001, 0.002, 0.003]  # last key fastest


@pytest.fixture(scope="module")
def cluster():
    """An existing 2-worker cluster on the loopback address (what ``dask scheduler`` and
    ``dask worker`` would start)."""
    from distributed import LocalCluster

    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address="127.0.0.1:0") as lc:
        yield lc.scheduler_address


def test_tuple_valued_key_in_table_and_report(tmp_path):
    from fastscc_ctrl.report.sweep import write_sweep_report

    plan = plan_sweep("demo", grid=["constant_gains=0.2/1.1,0.5/1.5", "iwa_lod=1",
                                    "n_actuators=16", "n_open=512", "n_closed=512"])
    res = run_sweep(plan, tmp_path, workers=0)
    assert list(res.table["constant_gains"]) == ["0.2/1.1", "0.5/1.5"]
    # each point ran its own constant gains: g0.5 exists in the second row only
    assert np.isnan(res.table["residual_variance.g0.5"][0])
    assert np.isfinite(res.table["residual_variance.g0.5"][1])
    write_sweep_report(res.table, tmp_path, plan.grid, plan.seeds, plan.target.plots, "demo",
                       res.results)
    assert "| 0.5/1.5 | 1/1 |" in (tmp_path / "README.md").read_text()


@pytest.mark.slow  # a cluster of worker processes
def test_existing_scheduler(tmp_path, cluster):
    code, stdout, _ = _run(["sweep", "demo", "--grid", "delay=0.0015", "--grid", "iwa_lod=1",
                            *SMALL, "--scheduler", cluster, "--out", str(tmp_path), "--json"])
    assert code == 0 and json.loads(stdout)["n_failed"] == 0
    row = load_table(tmp_path).iloc[0]
    serial = run_point("demo", _config({"delay": 0.0015, "iwa_lod": 1}), 1)
    assert np.array_equal([row[f] for f in FIGURES], [serial["figures"][f] for f in FIGURES])


@pytest.mark.slow  # a cluster of worker processes
def test_embedded_cluster_workers_keep_the_default_allocator(monkeypatch):
    # distributed's nanny fixes glibc's trim threshold (MALLOC_TRIM_THRESHOLD_=65536), which
    # turns off its adaptive mmap threshold and doubled a demo run's time; the embedded
    # cluster's workers start without it (even where this process has it), with the rest of the
    # nanny's environment (one thread each, the user's own keys), and this process's environment
    # is left as it was (the nanny writes its workers' variables into its parent)
    import dask
    from distributed import Client

    from fastscc_ctrl.sweep import local_cluster

    for name in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        monkeypatch.delenv(name, raising=False)
    monkeypatch.setenv("MALLOC_TRIM_THRESHOLD_", "65536")
    spawn = {**dask.config.get("distributed.nanny.pre-spawn-environ"), "FASTSCC_TEST_KEY": "kept"}
    with dask.config.set({"distributed.nanny.pre-spawn-environ": spawn}):
        with local_cluster(1) as lc, Client(lc, set_as_default=False) as client:
            env = list(client.run(lambda: dict(os.environ)).values())[0]
            parent = dict(os.environ)
    assert "MALLOC_TRIM_THRESHOLD_" not in env
    assert env["OMP_NUM_THREADS"] == "1" and env["OPENBLAS_NUM_THREADS"] == "1"
    assert env["FASTSCC_TEST_KEY"] == "kept"
    assert "OMP_NUM_THREADS" not in parent and "FASTSCC_TEST_KEY" not in parent
    assert parent["MALLOC_TRIM_THRESHOLD_"] == "65536"
    with pytest.raises(ValueError, match="n_workers must be an integer >= 1"):
        local_cluster(0)


#: A tiny SCC closed loop: the quick configuration with 64 open-loop and 16 closed-loop frames.
SIM_SMALL = ["--grid", "open_loop_frames=64", "--grid", "nperseg=32", "--grid",
             "closed_loop_frames=16", "--grid", "compare_models=false", "--grid", "time_samples=2"]
SIM_FIGURES = ("contrast_dh.open_loop", "contrast_dh.g0.2", "contrast_dh.g1.1",
               "contrast_dh.optimised", "photon_noise_limit.optimised", "contrast_inner.g1.1",
               "contrast_outer.g0.2", "gain_map.optimised.max")


QUICK = str(Path(__file__).resolve().parents[1] / "sims" / "configs" / "quick.toml")


@pytest.mark.skipif(not os.path.exists(QUICK) or "simulate" not in available_targets(),
                    reason="the SCC closed loop and its quick configuration are not in this tree")
@pytest.mark.slow  # a cluster of worker processes
def test_simulate_target_rows_equal_serial_runs(tmp_path, cluster):
    code, stdout, _ = _run(["sweep", "simulate", QUICK, *SIM_SMALL,
                            "--grid", "delay=0.001,0.003", "--scheduler", cluster,
                            "--out", str(tmp_path), "--json"])
    assert code == 0 and json.loads(stdout)["n_runs"] == 2
    table = load_table(tmp_path)
    assert table["error"].isna().all()
    plan = plan_sweep("simulate", QUICK,
                      [a for a in SIM_SMALL if a != "--grid"] + ["delay=0.003"])
    serial = run_point("simulate", plan.points[0].config, 1)
    row = table[table["delay"] == 0.003].iloc[0]
    assert row["run_id"] == plan.points[0].run_id
    for name in SIM_FIGURES:  # same configuration and seed: the same numbers (see above)
        assert serial["figures"][name] == row[name], name
    # the delay reaches the simulation: the g = 1.1 loop differs between the two points
    assert table["contrast_dh.g1.1"].nunique() == 2
    assert (tmp_path / "tradeoff_delay.png").exists()


def _make_demo_kill_its_worker():
    """Replace the demo target, in this worker process only, by one that kills the process."""
    from dataclasses import replace

    from fastscc_ctrl.sweep import targets

    def die(config, seed):
        os._exit(3)

    targets.TARGETS["demo"] = replace(targets.TARGETS["demo"], run=die)
    return os.getpid()


@pytest.mark.slow  # a cluster of worker processes
def test_a_lost_worker_does_not_lose_the_run(tmp_path, cluster):
    # Both workers die at their first demo task; their nannies restart them as fresh processes
    # (without the patch), the scheduler re-submits the task, and the run completes.
    from distributed import Client

    with Client(cluster, set_as_default=False) as client:
        killed = set(client.run(_make_demo_kill_its_worker).values())
    res = run_sweep(plan_sweep("demo", grid=["delay=0.001", "iwa_lod=1", "n_actuators=16",
                                             "n_open=512", "n_closed=512"]),
                    tmp_path, scheduler=cluster)
    assert res.n_failed == 0
    assert int(res.table["worker"].iloc[0].rsplit(":", 1)[1]) not in killed


def test_package_import_does_not_import_dask_or_pandas():
    code = ("import sys, fastscc_ctrl, fastscc_ctrl.sweep, fastscc_ctrl.cli; "
            "fastscc_ctrl.cli.build_parser(); "
            "print(sorted(m for m in ('dask', 'distributed', 'pandas', 'pyarrow') "
            "if m in sys.modules))")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]"
