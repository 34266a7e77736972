"""The ``gains`` and ``rejection`` commands: formats, JSON, bad input leaves no file."""

import json
import subprocess
import sys

import numpy as np
import pytest
import scipy.signal
from astropy.io import fits

from fastscc_ctrl.cli import main
from fastscc_ctrl.gainmap import GainMap
from fastscc_ctrl.loop import Plant

TS, TAU = 0.004, 0.001


def _telemetry(n=1024, shape=(4, 5), seed=0):
    rng = np.random.default_rng(seed)
    phi = scipy.signal.lfilter([1.0], [1.0, -0.98], 0.2 * rng.standard_normal((n,) + shape), axis=0)
    noise = np.linspace(0.05, 3, int(np.prod(shape))).reshape(shape)
    return phi + noise * rng.standard_normal((n,) + shape)


@pytest.fixture(scope="module")
def files(tmp_path_factory):
    d = tmp_path_factory.mktemp("tel")
    y = _telemetry()
    np.save(d / "ol.npy", y)
    np.savez(d / "ol.npz", coeffs=y, ts=TS, delay=TAU)
    np.savez(d / "pair.npz", cos=y, sin=_telemetry(seed=1), ts=TS, delay=TAU)
    hdr = fits.Header({"TS": TS, "DELAY": TAU})
    fits.PrimaryHDU(y, hdr).writeto(d / "ol.fits")
    return d


def test_formats_give_the_same_gains(files, tmp_path, capsys):
    outs = []
    for name, extra in (("ol.npy", ["--ts", str(TS), "--delay", str(TAU)]), ("ol.npz", []),
                        ("ol.fits", [])):
        out = tmp_path / f"{name}.json"
        assert main(["gains", str(files / name), *extra, "--out", str(out), "--json"]) == 0
        summary = json.loads(capsys.readouterr().out)
        assert summary["n_modes"] == 20 and summary["n_frames"] == 1024
        assert summary["path"] == "open-loop" and len(summary["gains"]) == 20
        outs.append(GainMap.read(out).gains)
    np.testing.assert_allclose(outs[0], outs[1])
    np.testing.assert_allclose(outs[0], outs[2])
    assert outs[0].shape == (4, 5)


def test_pairs_and_report(files, tmp_path, capsys):
    # --combine amplitude optimises on the PSD of sqrt(cos^2 + sin^2) (paper sec. 3.2.1
    # step 2): the same map as for a single series holding that amplitude
    out, rep = tmp_path / "g.fits", tmp_path / "rep"
    assert main(["gains", str(files / "pair.npz"), "--out", str(out), "--report", str(rep),
                 "--combine", "amplitude"]) == 0
    assert fits.getheader(out)["COMBINE"] == "amplitude"
    assert {p.name for p in rep.iterdir()} >= {"gains.md", "gain_map.png", "cost_curves.png"}
    with np.load(files / "pair.npz") as z:
        np.save(tmp_path / "amp.npy", np.hypot(z["cos"], z["sin"]))
    amp = tmp_path / "amp.fits"
    assert main(["gains", str(tmp_path / "amp.npy"), "--ts", str(TS), "--delay", str(TAU),
                 "--out", str(amp)]) == 0
    np.testing.assert_allclose(GainMap.read(out).gains, GainMap.read(amp).gains, rtol=1e-12)
    # and --combine sum (the default) is another map: the option is not ignored
    assert main(["gains", str(files / "pair.npz"), "--out", str(tmp_path / "s.fits")]) == 0
    assert not np.allclose(GainMap.read(tmp_path / "s.fits").gains, GainMap.read(out).gains)


def _sampled_loop(n=2048, n_modes=12, gain=0.5, seed=3):
    """Open- and closed-loop records of the same AR(1) turbulence and noise, and the commands.

    An independent few-line simulation of the exact sampled loop (docs/loop_models.rst, discrete model)
    at tau = T/4 (m = 0, a = 1/4): y_k = phi_k + n_k - d_k, d_k = (1 - a) u_{k-1} + a u_{k-2},
    u_k = u_{k-1} + g y_k; open loop: y_k = phi_k + n_k.
    """
    rng = np.random.default_rng(seed)
    poles = np.linspace(0.9, 0.995, n_modes)
    w = rng.standard_normal((n, n_modes)) * np.sqrt(1 - poles**2)
    phi = np.stack([scipy.signal.lfilter([1.0], [1.0, -p], w[:, j]) for j, p in enumerate(poles)], axis=1)
    ol = phi + np.linspace(0.02, 1.0, n_modes) * rng.standard_normal((n, n_modes))
    a = TAU / TS
    y, u = np.zeros_like(ol), np.zeros_like(ol)
    for k in range(n):
        d = (1 - a) * (u[k - 1] if k >= 1 else 0) + a * (u[k - 2] if k >= 2 else 0)
        y[k] = ol[k] - d
        u[k] = (u[k - 1] if k >= 1 else 0) + gain * y[k]
    return ol, y, u


def _gains_json(*argv):
    import contextlib
    import io

    buf = io.StringIO()
    with contextlib.redirect_stdout(buf):
        assert main(["gains", *argv, "--ts", str(TS), "--delay", str(TAU), "--json"]) == 0
    return json.loads(buf.getvalue())


@pytest.fixture(scope="module")
def loop_files(tmp_path_factory):
    d = tmp_path_factory.mktemp("loop")
    ol, y, u = _sampled_loop()
    np.save(d / "ol.npy", ol)
    np.save(d / "ol_from2.npy", ol[2:])
    np.save(d / "cl.npy", y)
    np.save(d / "u.npy", u)
    return d


def test_closed_loop_paths_against_the_open_loop_truth(loop_files, tmp_path):
    # Time-domain pseudo open loop: y_k + (DM average over frame k) is exactly phi_k + n_k,
    # the open-loop record of the same turbulence and noise, so the gain map equals the one
    # optimised on the open-loop record (recorded commands: frames from m + 2 = 2 on).
    d = loop_files
    truth = np.array(_gains_json(str(d / "ol.npy"), "--out", str(tmp_path / "t.json"))["gains"])
    truth2 = np.array(_gains_json(str(d / "ol_from2.npy"), "--out", str(tmp_path / "t2.json"))["gains"])
    cmd = _gains_json(str(d / "cl.npy"), "--closed-loop-gain", "0.5", "--commands", str(d / "u.npy"),
                      "--out", str(tmp_path / "c.json"))
    assert cmd["path"] == "pseudo-open-loop (time domain, recorded DM commands)"
    np.testing.assert_allclose(cmd["gains"], truth2, rtol=1e-9)
    rebuilt = _gains_json(str(d / "cl.npy"), "--closed-loop-gain", "0.5", "--out", str(tmp_path / "r.json"))
    assert rebuilt["path"].startswith("pseudo-open-loop (time domain, DM commands rebuilt")
    np.testing.assert_allclose(rebuilt["gains"], truth, rtol=1e-9)
    # a wrong closed-loop gain rebuilds the wrong commands: another map
    wrong = _gains_json(str(d / "cl.npy"), "--closed-loop-gain", "0.3", "--out", str(tmp_path / "w.json"))
    assert np.max(np.abs(np.array(wrong["gains"]) / truth - 1)) > 0.05


def test_psd_pseudo_open_loop_is_the_library_estimate(loop_files, tmp_path):
    # --pol-method psd: PSD_CL / max(|H_rej|^2, floor), the library's estimate, then the
    # same minimiser; a different map from the (exact) time-domain route
    from fastscc_ctrl.optimize import optimize_gains

    d = loop_files
    got = _gains_json(str(d / "cl.npy"), "--closed-loop-gain", "0.5", "--pol-method", "psd",
                      "--out", str(tmp_path / "p.json"))
    assert got["path"] == "pseudo-open-loop (PSD_CL / |H_rej|^2, floored)"
    ref = optimize_gains(np.load(d / "cl.npy"), Plant(TS, TAU), closed_loop_gain=0.5, pol_method="psd")
    np.testing.assert_allclose(got["gains"], ref.gains, rtol=1e-12)
    truth = optimize_gains(np.load(d / "ol.npy"), Plant(TS, TAU))
    assert not np.allclose(got["gains"], truth.gains, rtol=1e-3)


def test_leaky_controller_map(loop_files, tmp_path):
    # --controller leaky: a (gain, leak) pair per mode, leaks on the grid, the FITS map holds
    # both, every pair meets the required margins (gain margin 2, phase margin 30 deg) in both
    # loop models (recomputed here with fastscc_ctrl.margins), and it is the library's optimum
    import fastscc_ctrl as fc
    from fastscc_ctrl.optimize import DEFAULT_LEAKS, optimize_gains

    d = loop_files
    out = tmp_path / "leaky.fits"
    got = _gains_json(str(d / "ol.npy"), "--controller", "leaky", "--out", str(out))
    gm = GainMap.read(out)
    np.testing.assert_array_equal(gm.gains, got["gains"])
    np.testing.assert_array_equal(gm.leaks, got["leaks"])
    assert set(np.round(gm.leaks, 10)) <= set(DEFAULT_LEAKS) and np.any(gm.leaks < 1)
    for model in ("hybrid", "discrete"):
        m = fc.margins(fc.LoopModel(TS, TAU, fc.LeakyIntegrator(gm.gains, gm.leaks), model))
        assert np.all(m.stable)
        assert np.all(m.gain_margin >= 2.0 * (1 - 1e-6))
        assert np.all(m.phase_margin_deg >= 30.0 - 1e-6)
    ref = optimize_gains(np.load(d / "ol.npy"), Plant(TS, TAU), controller="leaky")
    np.testing.assert_allclose(gm.gains, ref.gains, rtol=1e-12)
    np.testing.assert_allclose(gm.leaks, ref.leaks, rtol=1e-12)


def _run(*argv):
    return subprocess.run([sys.executable, "-m", "fastscc_ctrl.cli", *argv], capture_output=True,
                          text=True)


@pytest.mark.parametrize("case", ["nan", "short", "onedim", "no_ts", "unstable", "mask", "ts"])
def test_bad_input_one_line_no_file(case, files, tmp_path, run_cli):
    # In process (the console script's exit code and streams, tests/conftest.py); the
    # installed script is run end to end in test_bad_input_through_the_console_script.
    y = _telemetry()
    tel = tmp_path / "t.npy"
    args = ["--ts", str(TS), "--delay", str(TAU)]
    if case == "nan":
        y[10, 1, 1] = np.nan
    elif case == "short":
        y = y[:10]
    elif case == "onedim":
        y = y[:, 0, 0]
    elif case == "no_ts":
        args = ["--delay", str(TAU)]
    elif case == "unstable":
        args += ["--closed-loop-gain", "4.5"]  # the sampled (discrete) loop is unstable above 4
    elif case == "mask":
        np.save(tmp_path / "m.npy", np.zeros((5, 4), bool))
        args += ["--mask", str(tmp_path / "m.npy")]
    elif case == "ts":
        args = ["--ts", "-0.004", "--delay", str(TAU)]
    np.save(tel, y)
    out = tmp_path / "g.fits"
    r = run_cli("gains", tel, *args, "--out", out)
    assert r.code == 2, r.err
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.err
    expect = {"nan": "NaN", "short": "too few", "onedim": "1-d", "no_ts": "--ts",
              "unstable": "unstable", "mask": "mask", "ts": "--ts"}[case]
    assert expect in lines[0]
    assert not out.exists()


def test_bad_input_through_the_console_script(tmp_path):
    # End to end: the installed ``fastscc-ctrl`` script (``sys.exit(main())``) in its own
    # process exits with 2, one line on stderr naming the problem, nothing on stdout, no file.
    import sysconfig
    from pathlib import Path

    script = Path(sysconfig.get_path("scripts")) / "fastscc-ctrl"
    assert script.exists(), f"{script}: the package's console script is not installed"
    y = _telemetry()
    y[10, 1, 1] = np.nan
    np.save(tmp_path / "t.npy", y)
    out = tmp_path / "g.fits"
    r = subprocess.run([str(script), "gains", str(tmp_path / "t.npy"), "--ts", str(TS),
                        "--delay", str(TAU), "--out", str(out)], capture_output=True, text=True)
    assert r.returncode == 2, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and "NaN" in lines[0] and "Traceback" not in r.stderr
    assert lines[0].startswith("fastscc-ctrl gains: error:") and r.stdout == ""
    assert not out.exists()


def test_existing_output_needs_force(files, tmp_path, run_cli):
    out = tmp_path / "g.npy"
    out.write_bytes(b"keep me")
    r = run_cli("gains", files / "ol.npz", "--out", out)
    assert r.code == 2 and "--force" in r.err
    assert out.read_bytes() == b"keep me"
    assert run_cli("gains", files / "ol.npz", "--out", out, "--force").code == 0
    assert np.load(out).shape == (4, 5)


def test_rejection_command(tmp_path, capsys):
    from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop

    turb = FrozenFlowTurbulence(np.ones(50), np.full(50, 8.0))
    ol = ModalLoop(Plant(TS, TAU)).simulate(turb, 0.02, 2048, open_loop=True, rng=np.random.default_rng(1))
    cl = ModalLoop(Plant(TS, TAU), np.full(50, 0.8)).simulate(turb, 0.02, 2048, rng=np.random.default_rng(2))
    np.save(tmp_path / "ol.npy", ol.measurements)
    np.savez(tmp_path / "cl.npz", coeffs=cl.measurements, ts=TS, gain=0.8)
    rep = tmp_path / "rep"
    assert main(["rejection", "--open-loop", str(tmp_path / "ol.npy"), "--closed-loop",
                 str(tmp_path / "cl.npz"), "--delay", str(TAU), "--json",  # gain from the file
                 "--report", str(rep)]) == 0
    out = json.loads(capsys.readouterr().out)
    assert abs(out["delay_fit_s"] / TAU - 1) < 0.05 and out["n_modes"] == 50
    assert len(out["rejection_median"]) == 128
    assert {p.name for p in rep.iterdir()} == {"rejection.md", "rejection.png"}
    # gains --delay auto uses that fit
    assert main(["gains", str(tmp_path / "ol.npy"), "--ts", str(TS), "--delay", "auto",
                 "--fit-open-loop", str(tmp_path / "ol.npy"), "--fit-closed-loop",
                 str(tmp_path / "cl.npz"), "--fit-gain", "0.8", "--out", str(tmp_path / "g.json"),
                 "--json"]) == 0
    g = json.loads(capsys.readouterr().out)
    assert abs(g["delay_fit_s"] / TAU - 1) < 0.05 and g["delay"] == g["delay_fit_s"]
    # a record whose file carries GAIN > 0 is taken as closed-loop telemetry
    assert main(["gains", str(tmp_path / "cl.npz"), "--delay", str(TAU),
                 "--out", str(tmp_path / "g2.json"), "--json"]) == 0
    g2 = json.loads(capsys.readouterr().out)
    assert g2["path"].startswith("pseudo-open-loop")
    assert np.median(np.abs(np.array(g2["gains"]) - np.array(g["gains"]))) < 0.01


def test_no_mode_to_control_writes_nothing(tmp_path, run_cli):
    np.save(tmp_path / "zero.npy", np.zeros((512, 4)))
    out = tmp_path / "g.json"
    r = run_cli("gains", tmp_path / "zero.npy", "--ts", TS, "--delay", TAU, "--out", out)
    assert r.code == 2 and "no mode to control" in r.err and len(r.err.splitlines()) == 1
    assert not out.exists()


def test_closed_loop_stability_is_judged_on_the_sampled_loop(tmp_path):
    # g = 3 at tau = 1 ms: unstable in the hybrid model (2.53) but a stable sampled loop (4.0);
    # the telemetry is real, so its gain is checked with the discrete model
    from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop

    turb = FrozenFlowTurbulence(np.ones(8), np.full(8, 5.0))
    cl = ModalLoop(Plant(TS, TAU), np.full(8, 3.0)).simulate(turb, 0.05, 1024, rng=np.random.default_rng(0))
    np.save(tmp_path / "cl.npy", cl.measurements)
    out = tmp_path / "g.json"
    r = _run("gains", str(tmp_path / "cl.npy"), "--ts", str(TS), "--delay", str(TAU),
             "--closed-loop-gain", "3", "--out", str(out))
    assert r.returncode == 0, r.stderr
    from fastscc_ctrl.margins import margin_limited_gain

    bound = min(margin_limited_gain(Plant(TS, TAU, m), 1.0) for m in ("discrete", "hybrid"))
    assert GainMap.read(out).gains.max() <= bound * (1 + 1e-9)  # the new map respects the margins


def test_fits_need_a_positive_gain_and_a_delay_within_bounds(tmp_path, run_cli):
    from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop

    turb = FrozenFlowTurbulence(np.ones(40), np.full(40, 8.0))
    delay = 16 * TS
    ol = ModalLoop(Plant(TS, delay)).simulate(turb, 0.02, 2048, open_loop=True, rng=np.random.default_rng(1))
    cl = ModalLoop(Plant(TS, delay), np.full(40, 0.1)).simulate(turb, 0.02, 2048, rng=np.random.default_rng(2))
    np.save(tmp_path / "ol.npy", ol.measurements)
    np.save(tmp_path / "cl.npy", cl.measurements)
    base = ["rejection", "--open-loop", str(tmp_path / "ol.npy"), "--closed-loop",
            str(tmp_path / "cl.npy"), "--ts", str(TS)]
    r = run_cli(*base, "--gain", "0")
    assert r.code == 2 and "--gain must be > 0" in r.err
    # a delay beyond the search bound is an error, not a silent bound value
    r = run_cli(*base, "--gain", "0.1", "--max-delay", 10 * TS)
    assert r.code == 2 and "search bound" in r.err
    r = _run(*base, "--gain", "0.1", "--max-delay", str(24 * TS), "--json")
    assert r.returncode == 0, r.stderr
    assert abs(json.loads(r.stdout)["delay_fit_s"] / delay - 1) < 0.05


def test_output_file_is_world_readable(files, tmp_path):
    import os
    import stat

    out = tmp_path / "g.fits"
    assert main(["gains", str(files / "ol.npz"), "--out", str(out)]) == 0
    umask = os.umask(0)
    os.umask(umask)
    assert stat.S_IMODE(out.stat().st_mode) == 0o666 & ~umask


# --- --closed-loop-gain FILE / rejection --gain FILE: any per-mode controller file -----------

def test_closed_loop_controllers_from_any_controller_file(loop_files, tmp_path, write_controllers):
    # The record of cl.npy was taken with the integrator g = 0.5 (_sampled_loop). Its pseudo
    # open loop is exactly the open-loop record whatever file describes that controller: a gain
    # map of 0.5, or synthesised controllers (b, a) of the same C(z), also written as
    # 0.5 (1 - 0.3 z^-1) / ((1 - z^-1)(1 - 0.3 z^-1)), which is no integrator in form
    from fastscc_ctrl.controllers import FilterController

    d = loop_files
    truth = np.array(_gains_json(str(d / "ol.npy"), "--out", str(tmp_path / "t.json"))["gains"])
    GainMap(np.full(12, 0.5), flags=np.zeros(12, np.uint8),
            meta={"ts": TS, "delay": TAU}).write(tmp_path / "map.fits")
    b = np.tile([0.5, -0.15], (12, 1))
    a = np.tile(np.convolve([1.0, -1.0], [1.0, -0.3]), (12, 1))
    assert FilterController(b, a).integrator_form() is None
    write_controllers(tmp_path / "c.json", FilterController(b, a), Plant(TS, TAU))
    write_controllers(tmp_path / "c.fits", FilterController(np.full((12, 1), 0.5), np.tile([1.0, -1.0], (12, 1))),
                      Plant(TS, TAU))
    for name in ("map.fits", "c.json", "c.fits"):
        got = _gains_json(str(d / "cl.npy"), "--closed-loop-gain", str(tmp_path / name),
                          "--out", str(tmp_path / f"{name}.out.json"))
        assert got["path"].startswith("pseudo-open-loop (time domain"), name
        np.testing.assert_allclose(got["gains"], truth, rtol=1e-9, err_msg=name)
    # a file of another controller rebuilds other commands: another map
    GainMap(np.full(12, 0.3), flags=np.zeros(12, np.uint8)).write(tmp_path / "wrong.npy")
    wrong = _gains_json(str(d / "cl.npy"), "--closed-loop-gain", str(tmp_path / "wrong.npy"),
                        "--out", str(tmp_path / "w.json"))
    assert np.max(np.abs(np.array(wrong["gains"]) / truth - 1)) > 0.05
    # the map written records the command that made it
    assert GainMap.read(tmp_path / "w.json").meta["command"].startswith("fastscc-ctrl gains ")


@pytest.mark.parametrize("case, words", [
    ("layout", ["--closed-loop-gain", "mode layout (3, 4)", "(12,)"]),
    ("ts", ["--closed-loop-gain", "TS = 0.002 s"]),
    ("leak", ["--closed-loop-leak", "filter controllers"]),
    ("suffix", ["--closed-loop-gain", "'.txt'"]),
    ("missing", ["--closed-loop-gain", "no/such.fits"]),
])
def test_closed_loop_controller_file_bad_input(case, words, loop_files, tmp_path, run_cli, write_controllers):
    from fastscc_ctrl.controllers import FilterController

    ctrl = FilterController(np.full((12, 1), 0.5), np.tile([1.0, -1.0], (12, 1)))
    path, extra = tmp_path / "c.json", []
    if case == "layout":
        write_controllers(path, ctrl, Plant(TS, TAU), (3, 4))
    elif case == "ts":
        write_controllers(path, ctrl, Plant(0.002, TAU))
    elif case == "leak":
        write_controllers(path, ctrl, Plant(TS, TAU))
        extra = ["--closed-loop-leak", "0.99"]
    elif case == "suffix":
        path = tmp_path / "c.txt"
        path.write_text("0.5")
    elif case == "missing":
        path = "no/such.fits"
    out = tmp_path / "g.json"
    r = run_cli("gains", loop_files / "cl.npy", "--ts", TS, "--delay", TAU, "--closed-loop-gain", path,
                *extra, "--out", out)
    assert r.code == 2
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and "Traceback" not in r.err and r.out == ""
    assert all(w in lines[0] for w in words), lines[0]
    assert not out.exists()


def test_rejection_gain_from_a_controller_file(tmp_path, run_cli, write_controllers):
    # a uniform gain map gives the fit of that gain; filter controllers: one line, exit 2
    from fastscc_ctrl.controllers import FilterController
    from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop

    turb = FrozenFlowTurbulence(np.ones(50), np.full(50, 8.0))
    ol = ModalLoop(Plant(TS, TAU)).simulate(turb, 0.02, 2048, open_loop=True, rng=np.random.default_rng(1))
    cl = ModalLoop(Plant(TS, TAU), np.full(50, 0.8)).simulate(turb, 0.02, 2048, rng=np.random.default_rng(2))
    np.save(tmp_path / "ol.npy", ol.measurements)
    np.save(tmp_path / "cl.npy", cl.measurements)
    GainMap(np.full(50, 0.8), flags=np.zeros(50, np.uint8), meta={"ts": TS, "delay": TAU}).write(
        tmp_path / "map.fits")
    base = ["rejection", "--open-loop", tmp_path / "ol.npy", "--closed-loop", tmp_path / "cl.npy",
            "--ts", TS, "--json"]
    by_number = run_cli(*base, "--gain", "0.8")
    by_map = run_cli(*base, "--gain", tmp_path / "map.fits")
    assert by_number.code == by_map.code == 0, by_map.err
    a, b = json.loads(by_number.out), json.loads(by_map.out)
    assert b["gain"] == "map" and a["gain"] == 0.8
    assert b["delay_fit_s"] == pytest.approx(a["delay_fit_s"], rel=1e-9)
    assert abs(b["delay_fit_s"] / TAU - 1) < 0.05
    write_controllers(tmp_path / "c.fits", FilterController(np.full((50, 1), 0.8), np.tile([1.0, -1.0], (50, 1))),
                      Plant(TS, TAU))
    r = run_cli(*base, "--gain", tmp_path / "c.fits")
    assert r.code == 2 and r.out == ""
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and "--gain" in lines[0] and "filter controllers" in lines[0]


def test_model_spectrum_needs_the_frame_objective(tmp_path, run_cli):
    # one line naming both options, exit 2, no gain map written
    rng = np.random.default_rng(0)
    np.save(tmp_path / "ol.npy", rng.standard_normal((512, 3)))
    out = tmp_path / "g.fits"
    r = run_cli("gains", tmp_path / "ol.npy", "--ts", "0.004", "--delay", "0.001", "--spectrum", "model",
                "--objective", "science", "--out", out)
    assert r.code == 2 and "Traceback" not in r.err
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and "--spectrum model" in lines[0] and "--objective frame" in lines[0]
    assert not out.exists()


def test_constant_gain_map_is_the_library_filter(files, tmp_path):
    # ``--constant G``: the library's filtered constant gain, written with CONSTANT in the header
    from fastscc_ctrl.optimize import optimize_gains

    from fastscc_ctrl.report.gains import pick_bright_faint

    out, rep = tmp_path / "c.fits", tmp_path / "rep"
    assert main(["gains", str(files / "ol.npz"), "--constant", "1.1", "--out", str(out), "--report", str(rep)]) == 0
    gm = GainMap.read(out)
    ref = optimize_gains(np.load(files / "ol.npy"), Plant(TS, TAU), constant=1.1)
    # the report says what the map is, and its examples are a kept mode and a filtered one
    text = (rep / "gains.md").read_text()
    assert "constant gain 1.1, no search" in text and "not predicted to lower the residual" in text
    bright, faint = pick_bright_faint(ref)
    assert ref.gains.flat[bright] == 1.1 and ref.gains.flat[faint] == 0.0
    np.testing.assert_array_equal(gm.gains, ref.gains)
    assert fits.getheader(out)["CONSTANT"] == 1.1
    # the telemetry's noise grows along the modes: the faintest are filtered, the brightest kept
    assert set(np.unique(gm.gains)) == {0.0, 1.1}
    assert gm.gains.flat[0] == 1.1 and gm.gains.flat[-1] == 0.0


@pytest.mark.parametrize("args, words", [
    (["--constant", "0"], "--constant"),
    (["--constant", "1", "--controller", "leaky"], "--constant needs --controller integrator"),
    (["--constant", "5"], "unstable"),
])
def test_constant_gain_bad_input(args, words, files, tmp_path, run_cli):
    out = tmp_path / "c.fits"
    r = run_cli("gains", files / "ol.npz", *args, "--out", out)
    assert r.code == 2, r.err
    lines = r.err.strip().splitlines()
    assert len(lines) == 1 and words in lines[0] and "Traceback" not in r.err
    assert not out.exists()
