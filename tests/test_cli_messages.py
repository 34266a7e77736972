"""Error messages name the option or file and say what is accepted; outputs do not mislead."""

import numpy as np
import pytest
from astropy.io import fits

from fastscc_ctrl.cli import main

TS, TAU = 0.004, 0.001


def _err(capsys, argv):
    assert main(argv) == 2
    cap = capsys.readouterr()
    lines = cap.err.splitlines()
    assert len(lines) == 1 and cap.out == "", cap.err
    return lines[0]


@pytest.fixture
def ol(tmp_path):
    # bright, slow modes (AR(1), pole 0.995, 1 % noise): their optimum is the gain bound
    import scipy.signal

    rng = np.random.default_rng(0)
    y = scipy.signal.lfilter([1.0], [1.0, -0.995], rng.standard_normal((1024, 4)), axis=0)
    path = tmp_path / "ol.npy"
    np.save(path, y + 0.01 * rng.standard_normal(y.shape))
    return path


def test_negative_fits_gain_names_the_file_and_keyword(tmp_path, capsys):
    path = tmp_path / "cl.fits"
    fits.PrimaryHDU(np.zeros((512, 3)), fits.Header({"TS": TS, "DELAY": TAU, "GAIN": -1.0})).writeto(path)
    msg = _err(capsys, ["gains", str(path), "--out", str(tmp_path / "g.json")])
    assert str(path) in msg and "GAIN" in msg and ">= 0" in msg


def test_unstable_gain_bound_says_unstable_not_nan(ol, tmp_path, capsys):
    # g = 5 exceeds the discrete limit 4 at tau = T/4: no phase margin to quote (eq. 2 puts
    # the bright modes on the bound; the science objective stops below it)
    msg = _err(capsys, ["gains", str(ol), "--ts", str(TS), "--delay", str(TAU), "--gain-max", "5",
                        "--objective", "frame", "--out", str(tmp_path / "g.json")])
    assert "unstable" in msg and "nan" not in msg and "--gain-max" in msg


def test_existing_output_names_the_option_only(ol, tmp_path, capsys):
    out = tmp_path / "g.json"
    out.write_text("keep")
    msg = _err(capsys, ["gains", str(ol), "--ts", str(TS), "--delay", str(TAU), "--out", str(out)])
    assert msg.endswith(f"{out} exists; pass --force to overwrite it") and "force=True" not in msg
    assert out.read_text() == "keep"
    # the library says how a Python caller overrides it
    from fastscc_ctrl._atomic import OutputExistsError, check_writable

    with pytest.raises(OutputExistsError, match="force=True"):
        check_writable(out)


def test_output_that_is_a_folder(ol, tmp_path, capsys):
    folder = tmp_path / "maps.fits"
    folder.mkdir()
    msg = _err(capsys, ["gains", str(ol), "--ts", str(TS), "--delay", str(TAU), "--out", str(folder)])
    assert f"{folder} is a folder" in msg and ".maps" not in msg  # no temporary file name
    assert list(folder.iterdir()) == []


def test_telemetry_that_is_a_folder(tmp_path, capsys):
    msg = _err(capsys, ["gains", str(tmp_path), "--ts", str(TS), "--delay", str(TAU),
                        "--out", str(tmp_path / "g.json")])
    assert "is a folder" in msg and "no such file" not in msg


def test_calibrate_config_that_is_not_toml(ol, capsys):
    msg = _err(capsys, ["calibrate", str(ol)])
    assert str(ol) in msg and "not a TOML file" in msg and "codec" not in msg


def test_dark_hole_beyond_the_dm_is_refused(tmp_path, capsys):
    # a 16-actuator DM controls spatial frequencies up to 8 lambda/D; the default 16 lambda/D
    # dark hole would leave half of it uncorrectable
    cfg = tmp_path / "a16.toml"
    cfg.write_text("n_actuators = 16\n")
    msg = _err(capsys, ["calibrate", str(cfg)])
    assert str(cfg) in msg and "dark_hole_size" in msg and "n_actuators / 2 = 8" in msg


@pytest.mark.parametrize("argv, name", [(["demo", "--seed", "-1"], "--seed"),
                                        (["calibrate", "--seed", "x"], "--seed"),
                                        (["margins", "--leak", "0"], "--leak")])
def test_bad_option_values_name_the_option_and_range(argv, name, capsys):
    with pytest.raises(SystemExit) as exc:
        main(argv)
    assert exc.value.code == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and name in err and (">= 0" in err or "(0, 1]" in err)


def test_unstable_loop_shows_no_phase_margin(capsys):
    # tau = 4 s: both loops unstable; a "phase margin" of their frequency response would read
    # as a comfortable margin. The gain margin stays: below 1, the factor to stability.
    assert main(["margins", "--delay", "4"]) == 0
    out = capsys.readouterr().out.splitlines()
    head = out[0].split()
    rows = [dict(zip(head, line.split())) for line in out[1:5]]
    assert all(r["stable"] == "False" and r["phase_margin_deg"] == "-" for r in rows)
    assert all(float(r["gain_margin"]) < 1 for r in rows)
    assert "null" not in "\n".join(out) and out[-1].startswith("unstable loops:")


def test_synthesize_fills_dropouts_it_recommends(tmp_path, capsys):
    """The NaN message recommends --dropouts fill, and synthesize accepts it."""
    rng = np.random.default_rng(1)
    y = rng.standard_normal((600, 3))
    y[10, 1] = np.nan
    path = tmp_path / "nan.npy"
    np.save(path, y)
    argv = ["synthesize", str(path), "--ts", str(TS), "--delay", str(TAU), "--out", str(tmp_path / "c.json")]
    msg = _err(capsys, argv)
    assert "--dropouts fill" in msg and "frame 10, mode 1" in msg
    assert main(argv + ["--dropouts", "fill"]) == 0 and (tmp_path / "c.json").is_file()


def test_rejection_mismatch_names_both_files(tmp_path, capsys):
    rng = np.random.default_rng(2)
    a, b = tmp_path / "a.npy", tmp_path / "b.npy"
    np.save(a, rng.standard_normal((600, 4)))
    np.save(b, rng.standard_normal((600, 5)))
    msg = _err(capsys, ["rejection", "--open-loop", str(a), "--closed-loop", str(b), "--ts", str(TS),
                        "--delay", str(TAU), "--gain", "0.5"])
    assert str(a) in msg and str(b) in msg and "(4,)" in msg and "(5,)" in msg


def test_gains_warns_on_a_short_record(tmp_path, capsys):
    from fastscc_ctrl.commands.gains import SHORT_RECORD

    path = tmp_path / "short.npy"
    np.save(path, np.random.default_rng(3).standard_normal((100, 2)))
    assert main(["gains", str(path), "--ts", str(TS), "--delay", str(TAU), "--out", str(tmp_path / "g.json")]) == 0
    err = capsys.readouterr().err
    # 100 frames of 4 ms: nothing below 1 / (100 x 4 ms) = 2.5 Hz
    assert "warning: 100 frames" in err and "2.5 Hz" in err and str(SHORT_RECORD) in err


def test_sweep_scheduler_typo_is_refused_before_connecting(tmp_path, capsys):
    msg = _err(capsys, ["sweep", "demo", "--grid", "delay=0.001", "--scheduler", "notaurl", "--out", str(tmp_path / "s")])
    assert "--scheduler notaurl" in msg and "HOST:PORT" in msg and "cannot connect" not in msg
    assert not (tmp_path / "s").exists()
