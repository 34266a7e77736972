"""Per-mode controller files: one reader for gain maps and synthesised controllers.

Round trips (writer -> file -> :func:`read_controller_file` -> the same controllers, plant
and flags), the core keys both writers share, the reader's loop against the original loop's
margins, files of the former layout (``tests/data/old_format``, written by the writers of
commit 3bc7caa, see its ``make_files.py``), bad files, and the simulators that take a file.
"""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from astropy.io import fits
from numpy.testing import assert_allclose, assert_array_equal

from fastscc_ctrl.controller_file import CORE_KEYS, ControllerFile, read_controller_file
from fastscc_ctrl.controllers import FilterController, Integrator, LeakyIntegrator
from fastscc_ctrl.gainmap import GainMap
from fastscc_ctrl.loop import LoopModel, Plant
from fastscc_ctrl.margins import margins
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop
from fastscc_ctrl.modal.simulate import as_mode_controller
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.science import spectra_from_telemetry
from fastscc_ctrl.synthesis import SynthesisSpec, read_controllers, synthesize

OLD = Path(__file__).resolve().parent / "data" / "old_format"
PLANT = Plant(0.004, 0.0013)
CORE_JSON = {key for key, _ in CORE_KEYS.values()}  # ts, delay, model, controller, mode_shape, ...
MARGIN_FIELDS = ("stable", "phase_margin_deg", "gain_margin", "modulus_margin", "delay_margin_s",
                 "noise_gain", "max_stable_scale")


@pytest.fixture(scope="module")
def record():
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.1, 6), np.linspace(3.0, 20.0, 6))
    return ModalLoop(PLANT, n_sub=4).simulate(turb, 0.1, 2048, open_loop=True,
                                              rng=np.random.default_rng(3)).measurements


@pytest.fixture(scope="module")
def leaky_map(record):
    return optimize_gains(record.reshape(-1, 2, 3), PLANT, controller="leaky")


@pytest.fixture(scope="module")
def integrator_map(record):
    og = np.array([[1.0, 0.8, 1.2], [0.9, 1.1, 1.0]])  # a per-mode optical gain
    return optimize_gains(record.reshape(-1, 2, 3), PLANT, optical_gain=og)


@pytest.fixture(scope="module")
def synthesised(record):
    return synthesize(spectra_from_telemetry(record[:, :4], PLANT), SynthesisSpec(order=3))


def _same_margins(a, b, shape):
    for name in MARGIN_FIELDS:
        x, y = np.asarray(getattr(a, name)), np.asarray(getattr(b, name))
        assert x.shape == y.shape == shape, name
        assert_array_equal(x, y, err_msg=name)


# --- round trips ----------------------------------------------------------------------------

@pytest.mark.parametrize("name", ["g.fits", "g.json"])
def test_leaky_map_round_trip(leaky_map, tmp_path, name):
    cf = read_controller_file(leaky_map.write(tmp_path / name))
    expect = LeakyIntegrator(leaky_map.gains, leaky_map.leaks)
    assert isinstance(cf.controller, LeakyIntegrator)
    assert (cf.controller == expect) is True
    assert cf.controller != LeakyIntegrator(leaky_map.gains, np.ones((2, 3)))
    assert cf.control == "leaky" and cf.mode_shape == (2, 3)
    assert cf.plant == PLANT == leaky_map.plant
    assert cf.flags.dtype == np.uint8
    assert_array_equal(cf.flags, leaky_map.flags)
    for key in ("version", "date", "objective", "psd_method", "n_tapers", "gain_max", "model"):
        assert cf.meta[key] == leaky_map.meta[key], key
    assert cf.meta["format"] == name.rsplit(".", 1)[1]


@pytest.mark.parametrize("name", ["g.fits", "g.json", "g.npy", "g.npz"])
def test_integrator_map_round_trip(integrator_map, tmp_path, name):
    path = tmp_path / name
    if name.endswith(".npz"):  # a bare gains array (the .npz a user saves)
        np.savez(path, gains=integrator_map.gains)
    else:
        integrator_map.write(path)
    cf = read_controller_file(path)
    assert isinstance(cf.controller, Integrator)
    # the stored gains are controller gains; the optical gain stays in meta
    assert (cf.controller == Integrator(integrator_map.gains)) is True
    assert not np.allclose(cf.controller.gain, integrator_map.gains * integrator_map.optical_gain)
    if name.endswith((".npy", ".npz")):  # gains alone: no plant, no flags
        assert cf.plant is None and not cf.flags.any()
        with pytest.raises(ValueError, match="records no frame period"):
            cf.loop()
        assert cf.loop(PLANT) == LoopModel(PLANT, Integrator(integrator_map.gains))
    else:
        assert cf.plant == PLANT
        assert_array_equal(cf.flags, integrator_map.flags)
        assert_array_equal(cf.meta["optical_gain_map"], integrator_map.optical_gain)


@pytest.mark.parametrize("name", ["c.fits", "c.json"])
def test_synthesised_round_trip(synthesised, tmp_path, name):
    path = tmp_path / name
    synthesised.write(path, mode_shape=(2, 2),
                      provenance={"psd_method": "multitaper", "n_tapers": 5, "command": "fastscc-ctrl x"})
    cf = read_controller_file(path)
    b, a = synthesised.controller.coefficients()
    expect = FilterController(b.reshape(2, 2, -1), a.reshape(2, 2, -1))
    assert isinstance(cf.controller, FilterController)
    assert (cf.controller == expect) is True
    assert cf.control == "filter" and cf.mode_shape == (2, 2)
    assert cf.plant == synthesised.plant
    assert cf.flags.dtype == bool
    assert_array_equal(cf.flags, synthesised.fallback.reshape(2, 2))
    assert cf.meta["order"] == 3 and cf.meta["objective"] == "frame"
    assert cf.meta["min_modulus_margin"] == 0.5 and cf.meta["n_constraint"] == 128
    assert cf.meta["psd_method"] == "multitaper" and cf.meta["n_tapers"] == 5
    assert cf.meta["command"] == "fastscc-ctrl x" and "nperseg" not in cf.meta
    # the flat reader of the synthesis module gives the same controllers
    flat, meta = read_controllers(path)
    assert (flat == synthesised.controller) is True and meta["mode_shape"] == (2, 2)


def test_both_writers_write_the_core_keys(leaky_map, synthesised, tmp_path):
    g = fits.getheader(leaky_map.write(tmp_path / "g.fits"))
    synthesised.write(tmp_path / "c.fits", mode_shape=(4,))
    c0, c1 = fits.getheader(tmp_path / "c.fits", 0), fits.getheader(tmp_path / "c.fits", "CONTROLLERS")
    for hdr in (g, c0, c1):
        assert set(CORE_KEYS) <= set(hdr)
    assert (g["CONTROL"], c0["CONTROL"], c1["CONTROL"]) == ("leaky", "filter", "filter")
    assert (g["MSHAPE"], c0["MSHAPE"]) == ("2,3", "4")
    assert g["MODEL"] == c0["MODEL"] == "discrete" and g["TS"] == c0["TS"] == 0.004
    leaky_map.write(tmp_path / "g.json")
    synthesised.write(tmp_path / "c.json", mode_shape=(4,))
    for name in ("g.json", "c.json"):
        d = json.loads((tmp_path / name).read_text())
        assert CORE_JSON <= set(d), name
        assert d["controller"] == ("leaky" if name == "g.json" else "filter")
    # a map of bare gains gets CONTROL, MSHAPE, VERSION and DATE (TS and DELAY are unknown)
    bare = fits.getheader(GainMap(np.ones(3), flags=np.zeros(3, np.uint8)).write(tmp_path / "b.fits"))
    assert {"CONTROL", "MSHAPE", "VERSION", "DATE"} <= set(bare) and "TS" not in bare
    assert bare["CONTROL"] == "integrator"


def test_reader_loops_have_the_margins_of_the_original_loops(leaky_map, synthesised, tmp_path):
    cf = read_controller_file(leaky_map.write(tmp_path / "g.fits"))
    original = LoopModel(leaky_map.plant, LeakyIntegrator(leaky_map.gains, leaky_map.leaks))
    _same_margins(margins(cf.loop()), margins(original), (2, 3))
    # and those the map stored (computed by optimize_gains, optical gain 1)
    mar = margins(cf.loop())
    assert_allclose(mar.phase_margin_deg, leaky_map.phase_margin_deg, rtol=1e-12)
    assert_allclose(mar.gain_margin, leaky_map.gain_margin, rtol=1e-12)
    synthesised.write(tmp_path / "c.json", mode_shape=(2, 2))
    cf = read_controller_file(tmp_path / "c.json")
    original = LoopModel(synthesised.plant, synthesised.controller)
    ref = margins(original)
    got = margins(cf.loop())
    for name in MARGIN_FIELDS:
        assert_array_equal(np.asarray(getattr(got, name)).ravel(), np.asarray(getattr(ref, name)), err_msg=name)
    assert_allclose(got.modulus_margin.ravel(), synthesised.modulus_margin, rtol=1e-12)
    assert np.all(got.modulus_margin >= 0.5 * (1 - 1e-9))


def test_controller_file_equality_is_a_bool(leaky_map, tmp_path):
    a = read_controller_file(leaky_map.write(tmp_path / "g.fits"))
    b = read_controller_file(leaky_map.write(tmp_path / "g.json"))
    assert (a == a) is True
    assert (a == dataclasses.replace(a, path=None)) is True  # the path is not compared
    assert (a == b) is False  # meta differs: format
    assert (a == dataclasses.replace(b, meta=a.meta)) is True
    assert (a == dataclasses.replace(a, flags=a.flags | 2)) is False
    assert (a == dataclasses.replace(a, plant=None)) is False


# --- files of the former layout -------------------------------------------------------------

def test_old_gain_maps_read():
    fits_cf, json_cf = (read_controller_file(OLD / f"gain_map_leaky.{s}") for s in ("fits", "json"))
    for cf in (fits_cf, json_cf):
        assert cf.control == "leaky" and cf.mode_shape == (2, 3)
        assert cf.plant == PLANT and cf.meta["version"] == "0.1.0"
    assert (fits_cf.controller == json_cf.controller) is True
    assert_array_equal(fits_cf.meta["optical_gain_map"], json_cf.meta["optical_gain_map"])
    # the map stored the margins of the loop gain G g; the reader gives g, G in meta
    og = fits_cf.meta["optical_gain_map"]
    loop = LoopModel(fits_cf.plant, LeakyIntegrator(og * fits_cf.controller.gain, fits_cf.controller.leak))
    stored = GainMap.read(OLD / "gain_map_leaky.fits")
    assert_allclose(margins(loop).phase_margin_deg, stored.phase_margin_deg, rtol=1e-12)
    assert not np.allclose(margins(fits_cf.loop()).phase_margin_deg, stored.phase_margin_deg)
    bare = read_controller_file(OLD / "gain_map_bare.fits")
    assert bare.plant is None and bare.control == "integrator" and bare.mode_shape == (3,)
    assert (bare.controller == Integrator(np.array([0.5, 0.0, 1.2]))) is True
    assert bare.flags.tolist() == [0, 1, 0] and bare.controlled.tolist() == [True, False, True]


def test_old_synthesised_controllers_read():
    fits_cf, json_cf = (read_controller_file(OLD / f"controllers.{s}") for s in ("fits", "json"))
    for cf in (fits_cf, json_cf):
        assert cf.control == "filter" and cf.mode_shape == (2, 2) and cf.plant == PLANT
        assert cf.meta["order"] == 3 and "date" not in cf.meta  # the old files had no DATE
    assert (fits_cf.controller == json_cf.controller) is True
    # the table's MOD_MARGIN column (the writer's own margins) is the reader's loop's, mode
    # for mode in C order of the layout
    with fits.open(OLD / "controllers.fits") as hdul:
        stored = np.array(hdul["CONTROLLERS"].data["MOD_MARGIN"])
    assert_allclose(margins(fits_cf.loop()).modulus_margin.ravel(), stored, rtol=1e-12)
    ctrl, meta = read_controllers(OLD / "controllers.fits")  # the former reader's contract
    assert ctrl.shape == (4,) and meta == {"ts": 0.004, "delay": 0.0013, "order": 3, "objective": "frame",
                                           "min_modulus_margin": 0.5, "mode_shape": (2, 2)}


# --- bad files ------------------------------------------------------------------------------

def _edit_header(path, hdu=0, **cards):
    with fits.open(path, mode="update") as hdul:
        for k, v in cards.items():
            hdul[hdu].header[k] = v


@pytest.mark.parametrize("case, words", [
    ("suffix", ["a per-mode controller file", ".txt"]),
    ("missing", ["no such file"]),
    ("json_list", ["not a gain map or controllers file"]),
    ("json_other", ["not a gain map ('gains') or synthesised controllers ('modes')"]),
    ("json_broken", ["not valid JSON"]),
    ("json_incomplete", ["not a complete gain map or controllers file"]),
    ("fits_empty", ["no image in the primary HDU"]),
    ("mshape", ["MSHAPE", "disagrees"]),
    ("leaky_without_leak", ["CONTROL = 'leaky'", "no LEAK"]),
    ("rows", ["do not fill the mode layout (3, 3)"]),
    ("control", ["CONTROL = 'leaky' beside a table"]),
])
def test_bad_files_raise_one_message_naming_the_file(case, words, leaky_map, synthesised, tmp_path):
    path = tmp_path / "f.json"
    if case == "suffix":
        path = tmp_path / "f.txt"
        path.write_text("0.5")
    elif case == "missing":
        path = tmp_path / "none.fits"
    elif case == "json_list":
        path.write_text("[1, 2]")
    elif case == "json_other":
        path.write_text('{"coeffs": [1]}')
    elif case == "json_broken":
        path.write_text('{"gains": ')
    elif case == "json_incomplete":
        path.write_text('{"modes": [{"b": [0.5]}]}')
    elif case == "fits_empty":
        path = tmp_path / "f.fits"
        fits.HDUList([fits.PrimaryHDU(), fits.ImageHDU(np.ones(3), name="COS")]).writeto(path)
    elif case == "mshape":
        path = leaky_map.write(tmp_path / "f.fits")
        _edit_header(path, MSHAPE="3,2")
    elif case == "leaky_without_leak":
        path = GainMap(np.ones(3), flags=np.zeros(3, np.uint8)).write(tmp_path / "f.fits")
        _edit_header(path, CONTROL="leaky")
    elif case == "rows":
        path = synthesised.write(tmp_path / "f.fits", mode_shape=(4,))
        _edit_header(path, "CONTROLLERS", MSHAPE="3,3")
    elif case == "control":
        path = synthesised.write(tmp_path / "f.fits", mode_shape=(4,))
        _edit_header(path, "CONTROLLERS", CONTROL="leaky")
    with pytest.raises((ValueError, FileNotFoundError)) as info:
        read_controller_file(path)
    msg = str(info.value)
    assert str(path) in msg and "\n" not in msg, msg
    assert all(w in msg for w in words), msg


def test_each_former_reader_names_the_other_kind(leaky_map, synthesised, tmp_path):
    synthesised.write(tmp_path / "c.fits")
    synthesised.write(tmp_path / "c.json")
    for name in ("c.fits", "c.json"):
        with pytest.raises(ValueError, match="synthesised controllers .* not a gain map"):
            GainMap.read(tmp_path / name)
    with pytest.raises(ValueError, match="a gain map .*not synthesised controllers"):
        read_controllers(leaky_map.write(tmp_path / "g.fits"))


def test_controller_file_checks_its_fields():
    with pytest.raises(ValueError, match="flags have shape"):
        ControllerFile(Integrator(np.ones(3)), PLANT, np.zeros(4, np.uint8))
    with pytest.raises(ValueError, match="plant must be a Plant"):
        ControllerFile(Integrator(np.ones(3)), 0.004)
    with pytest.raises(ValueError, match="disagrees with the Integrator"):
        ControllerFile(Integrator(np.ones(3)), meta={"controller": "leaky"})
    cf = ControllerFile(FilterController(np.ones((2, 1)), [1.0, -1.0]))
    assert cf.control == "filter" and cf.mode_shape == (2,) and cf.flags.tolist() == [0, 0]


# --- the simulators take a file -------------------------------------------------------------

def test_modal_simulator_takes_a_file_or_what_the_reader_read(synthesised, record, tmp_path):
    path = synthesised.write(tmp_path / "c.fits", mode_shape=(2, 2))
    cf = read_controller_file(path)
    flat = as_mode_controller(synthesised.controller)
    assert (as_mode_controller(path) == flat) is True
    assert (as_mode_controller(str(path)) == flat) is True
    assert (as_mode_controller(cf) == flat) is True
    turb = FrozenFlowTurbulence(np.geomspace(1.0, 0.1, 4), np.linspace(3.0, 20.0, 4))
    runs = [ModalLoop(loop).simulate(turb, 0.1, 512, rng=np.random.default_rng(9))
            for loop in (cf.loop(), LoopModel(PLANT, synthesised.controller))]
    assert_array_equal(runs[0].residual, runs[1].residual)
    assert runs[0].residual.var() < record[:512, :4].var()  # the loop corrects


def test_scc_gain_map_may_be_synthesised_controllers(tmp_path, write_controllers):
    # FilterController([0.5], [1, -1]) per pair in a controllers file is the integrator
    # g = 0.5: without photon noise (each loop draws its own) the same loop frame for frame
    # over the same atmosphere, so the same contrast to rounding
    from fastscc_ctrl.scc import SCCSystem
    from fastscc_ctrl.studies.closed_loop import SimulationConfig, run_simulation

    quick = Path(__file__).resolve().parent.parent / "sims" / "configs" / "quick.toml"
    cfg = dataclasses.replace(SimulationConfig.from_toml(quick), open_loop_frames=256, closed_loop_frames=24,
                              nperseg=64, compare_models=False, gains=(0.5,), photon_noise=False)
    shape = SCCSystem(cfg.scc).modes.pair_shape
    n = int(np.prod(shape))
    ctrl = FilterController(np.full((n, 1), 0.5), np.tile([1.0, -1.0], (n, 1)))
    plant = Plant(cfg.scc.frame_time, cfg.delay)
    write_controllers(tmp_path / "c.json", ctrl, plant, shape)
    out = run_simulation(dataclasses.replace(cfg, gain_map=str(tmp_path / "c.json")), seed=3)
    assert out["contrast_dh"]["gain_map"] == pytest.approx(out["contrast_dh"]["g0.5"], rel=1e-9)
    assert out["contrast_dh"]["gain_map"] < out["contrast_dh"]["open_loop"]
    assert "gain_map" not in out["gain_map"] and "gain_map" not in out["synthesis"]
    # another layout, or another frame period, is refused naming the key
    write_controllers(tmp_path / "flat.json", ctrl, plant, (n,))
    with pytest.raises(ValueError, match=r"gain_map .*flat.json: mode layout \(\d+,\), expected the pair layout"):
        run_simulation(dataclasses.replace(cfg, gain_map=str(tmp_path / "flat.json")), seed=3)
    write_controllers(tmp_path / "ts.json", ctrl, Plant(0.002, cfg.delay), shape)
    with pytest.raises(ValueError, match="gain_map .*TS = 0.002 s"):
        run_simulation(dataclasses.replace(cfg, gain_map=str(tmp_path / "ts.json")), seed=3)
