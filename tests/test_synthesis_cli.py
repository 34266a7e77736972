"""The ``fastscc-ctrl synthesize`` command: JSON contract, written files, bad input."""

import json

import control
import numpy as np
import pytest

from fastscc_ctrl.cli import main
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop
from fastscc_ctrl.synthesis import read_controllers
from fastscc_ctrl.loop import Plant

TS, DELAY = 0.004, 0.001
KEYS = {"b", "a", "predicted_cost", "integrator_cost", "modulus_margin"}


@pytest.fixture(scope="module")
def telemetry(tmp_path_factory):
    m = 6
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.05, m), np.linspace(3.0, 25.0, m))
    run = ModalLoop(Plant(TS, DELAY), n_sub=4).simulate(turb, 0.1, 4096, open_loop=True,
                                                 rng=np.random.default_rng(5))
    path = tmp_path_factory.mktemp("tel") / "ol.npy"
    np.save(path, run.measurements)
    return path


@pytest.mark.parametrize("method", ["youla", "auto"])
def test_json_and_files_agree_and_pass_independent_checks(telemetry, tmp_path, capsys, method):
    out = tmp_path / "c.fits"
    argv = ["synthesize", str(telemetry), "--ts", str(TS), "--delay", str(DELAY), "--order", "6",
            "--method", method, "--out", str(out), "--json", "--report", str(tmp_path / "rep")]
    assert main(argv) == 0
    d = json.loads(capsys.readouterr().out)
    assert d["n_modes"] == 6 and d["order"] == 6 and len(d["modes"]) == 6
    assert all(KEYS <= set(m) for m in d["modes"])
    if method == "youla":  # the FIR never loses to its own integrator on the measured PSD
        assert all(m["predicted_cost"] <= m["integrator_cost"] for m in d["modes"])
        assert {m["method"] for m in d["modes"]} <= {"youla", "integrator"} and "limit_total" not in d
    else:  # a model per mode, its limit and what the written controller leaves on it
        assert {m["method"] for m in d["modes"]} <= {"lqg", "youla", "integrator"}
        assert sum(d["methods"].values()) == 6
        assert d["limit_total"] == pytest.approx(sum(m["limit"] for m in d["modes"]))
        assert all(m["model_cost"] >= m["limit"] * (1 - 1e-9) for m in d["modes"])
        det = [m for m in d["modes"] if m["model_cost_se"] < m["model_cost"]]
        assert d["n_determined"] == len(det)
        assert d["model_cost_determined"] == pytest.approx(sum(m["model_cost"] for m in det))
        from astropy.io import fits

        with fits.open(out) as hdul:
            table = hdul["CONTROLLERS"].data
            assert [t.strip() for t in table["METHOD"]] == [m["method"] for m in d["modes"]]
            np.testing.assert_allclose(table["LIMIT"], [m["limit"] for m in d["modes"]])
    ctrl, meta = read_controllers(out)
    assert meta["ts"] == TS and meta["delay"] == DELAY and meta["mode_shape"] == (6,)
    np.testing.assert_array_equal(ctrl.b, [m["b"] for m in d["modes"]])
    np.testing.assert_array_equal(ctrl.a, [m["a"] for m in d["modes"]])
    # from the written file: the loop's modulus margin by python-control, and its poles
    plant = control.TransferFunction([0.75, 0.25], [1, 0, 0], dt=TS)
    for i in range(6):
        loop = ctrl[i].to_control(TS) * plant
        assert control.stability_margins(loop)[2] >= 0.5 * (1 - 1e-6)
        assert np.max(np.abs(control.feedback(1, loop).poles())) < 1
        if method == "youla":  # integral action (the default): A(1) = 0, a pole of C at z = 1
            assert abs(np.sum(ctrl.a[i])) < 1e-9
    assert {p.name for p in (tmp_path / "rep").iterdir()} == {"synthesis.md", "cost_ratio.png",
                                                             "loop_shapes.png", "model_psd.png"}
    # no overwrite without --force, and the file is untouched
    before = out.read_bytes()
    assert main(argv[:-3]) == 2
    assert out.read_bytes() == before


@pytest.mark.parametrize("extra, name", [
    (["--order", "0"], "--order"), (["--order", "2.5"], "--order"),
    (["--min-modulus-margin", "1"], "--min-modulus-margin"), (["--ts", "-1"], "--ts"),
    (["--objective", "contrast"], "--objective"), (["--nperseg", "7"], "--nperseg"),
    (["--out", "c.txt"], "--out"), (["--method", "h2"], "--method"),
    (["--method", "lqg", "--objective", "science"], "--method lqg")])
def test_bad_input_is_one_line_exit_2_and_no_file(telemetry, tmp_path, extra, name, run_cli, monkeypatch):
    # In process (the console script's exit code and streams, tests/conftest.py), from
    # tmp_path so that the relative "c.txt" would land there.
    monkeypatch.chdir(tmp_path)
    args = ["synthesize", str(telemetry), "--ts", str(TS), "--delay", str(DELAY)]
    if "--out" not in extra:
        extra = extra + ["--out", str(tmp_path / "c.json")]
    r = run_cli(*args, *extra)
    assert r.code == 2
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and name in lines[0] and "Traceback" not in r.err
    assert not (tmp_path / "c.json").exists() and not (tmp_path / "c.txt").exists()


def test_closed_loop_record_gives_the_open_loop_result(telemetry, tmp_path, capsys):
    # A closed-loop record (GAIN in the file) of the same turbulence and noise (same seed) is
    # turned into pseudo open-loop data exactly (commands rebuilt from a flat start, as the
    # simulator starts): the controllers equal those from the open-loop record, to the
    # float32 rounding of the simulator's outputs propagated through the solver (1e-4)
    m = 6
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.05, m), np.linspace(3.0, 25.0, m))
    run = ModalLoop(Plant(TS, DELAY), np.full(m, 0.4), n_sub=4).simulate(turb, 0.1, 4096,
                                                                  rng=np.random.default_rng(5))
    np.savez(tmp_path / "cl.npz", coeffs=run.measurements, ts=TS, delay=DELAY, gain=0.4)
    out = []
    for path in (telemetry, tmp_path / "cl.npz"):
        assert main(["synthesize", str(path), "--ts", str(TS), "--delay", str(DELAY),
                     "--order", "4", "--json"]) == 0
        out.append(json.loads(capsys.readouterr().out))
    for a, b in zip(out[0]["modes"], out[1]["modes"]):
        np.testing.assert_allclose(b["b"], a["b"], atol=1e-4)
        np.testing.assert_allclose(b["predicted_cost"], a["predicted_cost"], rtol=1e-4)


@pytest.mark.parametrize("method, atol, rtol", [("youla", 1e-5, 1e-6), ("auto", 1e-3, 1e-4)])
def test_fourier_pairs_share_one_controller(telemetry, tmp_path, capsys, method, atol, rtol):
    # a (cos, sin) pair file: one controller per pair from the summed PSD (Youla) or from one
    # model fitted to both records (LQG). With the same record as cosine and sine the PSD
    # doubles and so does the log-likelihood, and the optimum of a cost or likelihood scaled
    # by 2 is the same: the controllers equal those of the single record, to the solver's
    # tolerance (the likelihood's iterations stop when a step gains < 1e-4 in log L, which
    # leaves the parameters ~1e-4 relative from the maximum)
    y = np.load(telemetry)
    np.savez(tmp_path / "pairs.npz", cos=y, sin=y)
    out = []
    for path in (telemetry, tmp_path / "pairs.npz"):
        assert main(["synthesize", str(path), "--ts", str(TS), "--delay", str(DELAY),
                     "--order", "4", "--method", method, "--json"]) == 0
        out.append(json.loads(capsys.readouterr().out))
    assert out[1]["n_modes"] == 6 and out[1]["mode_shape"] == [6]
    # the model order may differ (BIC's penalty grows with the 2 N samples of a pair)
    same = [a.get("model_order") == b.get("model_order") and a["method"] == b["method"]
            for a, b in zip(out[0]["modes"], out[1]["modes"])]
    assert sum(same) >= 4
    for a, b in (ab for ab, s in zip(zip(out[0]["modes"], out[1]["modes"]), same) if s):
        np.testing.assert_allclose(b["b"], a["b"], atol=atol)
        np.testing.assert_allclose(b["predicted_cost"], 2 * a["predicted_cost"], rtol=rtol)


def test_closed_loop_gain_from_a_controller_file(telemetry, tmp_path, capsys, run_cli, write_controllers):
    # --closed-loop-gain FILE: the record's loop from a gain map or from synthesised controllers
    # (the same integrator, g = 0.4, as (b, a)) gives the controllers of --closed-loop-gain 0.4
    from fastscc_ctrl.controller_file import read_controller_file
    from fastscc_ctrl.controllers import FilterController
    from fastscc_ctrl.gainmap import GainMap

    m = 6
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.05, m), np.linspace(3.0, 25.0, m))
    run = ModalLoop(Plant(TS, DELAY), np.full(m, 0.4), n_sub=4).simulate(turb, 0.1, 4096,
                                                                  rng=np.random.default_rng(5))
    np.save(tmp_path / "cl.npy", run.measurements)
    GainMap(np.full(m, 0.4), flags=np.zeros(m, np.uint8), meta={"ts": TS, "delay": DELAY}).write(
        tmp_path / "map.json")
    write_controllers(tmp_path / "c.fits", FilterController(np.full((m, 1), 0.4), np.tile([1.0, -1.0], (m, 1))),
                      Plant(TS, DELAY))
    base = ["synthesize", str(tmp_path / "cl.npy"), "--ts", str(TS), "--delay", str(DELAY), "--order", "4",
            "--method", "youla"]  # a convex solve: the two records' controllers agree to 1e-9
    out = []
    for g in ("0.4", str(tmp_path / "map.json"), str(tmp_path / "c.fits")):
        assert main([*base, "--closed-loop-gain", g, "--json", "--out", str(tmp_path / f"{len(out)}.fits")]) == 0
        out.append(json.loads(capsys.readouterr().out))
    for other in out[1:]:
        for a, b in zip(out[0]["modes"], other["modes"]):
            np.testing.assert_allclose(b["b"], a["b"], rtol=1e-9, atol=1e-12)
    # the file written records its estimator and command
    cf = read_controller_file(tmp_path / "1.fits")
    assert cf.meta["psd_method"] == "multitaper" and cf.meta["n_tapers"] == out[0]["estimator"]["n_tapers"]
    assert cf.meta["command"].startswith("fastscc-ctrl synthesize ") and "map.json" in cf.meta["command"]
    # a file of another mode layout: one line, exit 2, nothing written
    GainMap(np.full((2, 3), 0.4), flags=np.zeros((2, 3), np.uint8)).write(tmp_path / "bad.json")
    r = run_cli(*base, "--closed-loop-gain", tmp_path / "bad.json", "--out", tmp_path / "x.fits")
    assert r.code == 2 and r.out == "" and not (tmp_path / "x.fits").exists()
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and "--closed-loop-gain" in lines[0] and "mode layout (2, 3)" in lines[0]
    r = run_cli(*base, "--closed-loop-gain", tmp_path / "none.fits")
    assert r.code == 2 and "--closed-loop-gain" in r.err and len(r.err.strip().splitlines()) == 1


def test_a_mode_without_signal_is_off_and_changes_nothing_else(telemetry, tmp_path, capsys):
    # real telemetry has dead modes (the SCC's coefficients outside the controlled region are 0):
    # such a mode gets no model and no controller, and every other mode's result is what it is
    # without it (each mode's fit, LQG and synthesis are its own)
    y = np.load(telemetry)
    np.save(tmp_path / "dead.npy", np.concatenate([y[:, :3], np.zeros((y.shape[0], 1)), y[:, 3:]], axis=1))
    out = []
    for path in (telemetry, tmp_path / "dead.npy"):
        assert main(["synthesize", str(path), "--ts", str(TS), "--delay", str(DELAY), "--order", "4",
                     "--json"]) == 0
        out.append(json.loads(capsys.readouterr().out))
    dead = out[1]["modes"].pop(3)
    assert dead["method"] == "off" and not any(dead["b"]) and dead["limit"] == dead["model_cost"] == 0
    assert "model" not in dead
    for a, b in zip(out[0]["modes"], out[1]["modes"]):
        assert a["method"] == b["method"] and a["model"] == b["model"]
        np.testing.assert_allclose(b["b"], a["b"], rtol=1e-10, atol=1e-12)
