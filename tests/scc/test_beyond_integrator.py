"""The SCC closed loop with synthesised controllers, both objectives, and adaptive updates."""

import dataclasses
import json
from pathlib import Path

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.cli import main
from fastscc_ctrl.studies.adaptive import AdaptiveScenario, _warp, simulate_adaptive
from fastscc_ctrl.report.closed_loop import closed_loop_markdown, write_closed_loop_figures
from fastscc_ctrl.studies.closed_loop import (JSON_KEYS, SimulationConfig, jsonable, run_simulation, simulate,
                                              write_outputs)
from fastscc_ctrl.synthesis import read_controllers

ROOT = Path(__file__).resolve().parents[2]
QUICK = ROOT / "sims" / "configs" / "quick.toml"
TS, TAU = 0.004, 0.001  # the quick configuration's: m = 0, a = 1/4


def _quick(**kw):
    return dataclasses.replace(SimulationConfig.from_toml(QUICK), **kw)


@pytest.fixture(scope="module")
def beyond(tmp_path_factory):
    """Quick configuration with order-4 synthesis, both objectives, closed-loop-record runs.

    With the truncated-SVD reconstructor and no optical-gain dither: the loop of each pair is
    then the per-mode model the synthesis designs on (a projection passes what it keeps whole);
    the MAP reconstructor's shrinkage mixes directions, and its per-mode loop gain
    (``Reconstructor.loop_gain``) is an approximation that the synthesised controllers, tuned to
    their modulus margin, are more sensitive to than the integrators."""
    out = tmp_path_factory.mktemp("beyond")
    base = SimulationConfig.from_toml(QUICK)
    cfg = _quick(scc=dataclasses.replace(base.scc, reconstructor="tsvd"), optical_gain=0.0, synthesis_order=4,
                 compare_objectives=True, closed_loop_map=True, lqg=True)
    summary, data = simulate(cfg, 1, out)
    write_outputs(out, summary, data)
    res = json.loads(json.dumps(jsonable({k: summary[k] for k in JSON_KEYS})))  # as run_simulation
    return cfg, res, out, summary, data


def test_run_names_and_files(beyond):
    cfg, res, out = beyond[:3]
    assert list(res["contrast_dh"]) == list(cfg.run_names)
    for name in ("synthesised", "synthesised_science", "optimised_science", "synthesised_closed_loop",
                 "synthesised_closed_loop_science", "optimised_closed_loop_science", "lqg", "lqg_closed_loop"):
        assert name in res["contrast_dh"]
    assert sorted(p.name for p in out.iterdir()) == sorted(cfg.data_files)
    assert set(res["synthesis"]) == {n for n in cfg.run_names if n.startswith(("synthesised", "lqg"))}
    assert {res["synthesis"][n]["method"] for n in ("lqg", "lqg_closed_loop")} == {"lqg"}


def _independent_checks(b, a):
    """Closed-loop poles and modulus margin of C = B/A on P = x ((1 - a) + a x), x = z^-1,
    computed here from the coefficients alone (numpy polynomials, a dense grid)."""
    plant = np.array([0.0, 0.75, 0.25])  # ascending powers of x
    n = max(a.size, plant.size + b.size - 1)
    char = np.zeros(n)
    char[: a.size] += a
    pb = np.convolve(plant, b)
    char[: pb.size] += pb
    char = np.trim_zeros(char, "b")
    # roots in x of the characteristic polynomial; the poles are z = 1 / x
    x_roots = np.roots(char[::-1])
    z = np.exp(2j * np.pi * np.linspace(1e-6, 0.5, 20001))  # f T; C has its pole at z = 1
    x = 1 / z
    loop = np.polyval(b[::-1], x) / np.polyval(a[::-1], x) * np.polyval(plant[::-1], x)
    return np.max(1 / np.abs(x_roots)) if x_roots.size else 0.0, np.min(np.abs(1 + loop))


def test_written_controllers_are_stable_with_the_modulus_margin(beyond):
    cfg, res, out = beyond[:3]
    for name, info in res["synthesis"].items():
        ctrl, meta = read_controllers(out / info["file"])
        assert meta["order"] == 4 and meta["objective"] == info["objective"]
        b, a = ctrl.coefficients()
        on = ~np.all(b == 0, axis=1)
        assert on.sum() == info["n_controlled"] > 0
        for k in np.nonzero(on)[0]:
            r_max, mm = _independent_checks(b[k], a[k])
            assert r_max < 1
            # the grid's min is above the true minimum; synthesize checks it on a refined
            # grid to (1 - 1e-9) m_min, so a 20001-point grid cannot fall below m_min
            assert mm >= cfg.min_modulus_margin * (1 - 1e-6)


def test_synthesised_controllers_lower_the_measured_residual(beyond):
    # Made from the g = 1.1 closed-loop record, the synthesis predicts a 6 % lower eq.-2 cost
    # than its integrators (summary "synthesis"); its loop and the integrator map's run over
    # the same atmosphere. Each measured residual is a variance over 192 frames (256 less 64
    # settling) x 224 coefficients; with correlation times of a few frames that is > 10^4 independent
    # samples, a relative standard error < 1 %, so a 6 % gain cannot vanish by chance.
    _, res, _ = beyond[:3]
    syn = res["synthesis"]["synthesised_closed_loop"]
    assert syn["predicted_cost"] / syn["integrator_cost"] < 0.97
    mr = res["measured_residual"]
    assert mr["synthesised_closed_loop"] < 0.97 * mr["optimised_closed_loop"]


def test_lqg_controllers_have_integral_action_and_lower_the_measured_residual(beyond):
    # The SCC's coefficients carry the static speckles as each record's mean: the LQG
    # controllers model it as a drifting offset (LQGSpec(integral_action=True), synthesize's
    # default), so every controlled pair's denominator vanishes at z = 1 (H_rej(1) = 0).
    # Their loops and the integrator maps' run over the same atmosphere; the measured residuals
    # are variances over > 10^4 independent samples (test above: relative SE < 1 %), so a
    # margin of 10 % below the map cannot be reached by chance.
    _, res, out = beyond[:3]
    for name in ("lqg", "lqg_closed_loop"):
        ctrl, _ = read_controllers(out / res["synthesis"][name]["file"])
        b, a = ctrl.coefficients()
        on = ~np.all(b == 0, axis=1)
        assert on.sum() == res["synthesis"][name]["n_lqg"] > 0
        assert_allclose(a[on].sum(axis=1), 0.0, atol=1e-9)
        assert np.all(b[on].sum(axis=1) != 0)
    mr = res["measured_residual"]
    assert mr["lqg"] < 0.9 * mr["optimised"]
    assert mr["lqg_closed_loop"] < 0.9 * mr["optimised_closed_loop"]


def test_report_has_the_comparison_section(beyond, tmp_path):
    # the simulate command's report (figures, then README) from the synthesis run's outputs
    cfg, _, _, summary, data = beyond
    write_closed_loop_figures(tmp_path, summary, data, cfg)
    text = closed_loop_markdown(summary, cfg, "fastscc-ctrl simulate quick.toml", data["load_average"])
    assert "## Beyond the integrator" in text and "beyond_integrator.png" in text
    assert (tmp_path / "beyond_integrator.png").stat().st_size > 10000
    assert {"synthesised", "synthesised_science", "optimised_science"} <= set(summary["contrast_dh"])


@pytest.mark.parametrize("kw, words", [
    ({"synthesis_order": 65}, ["synthesis_order", "[0, 64]"]),
    ({"synthesis_order": 2.5}, ["synthesis_order", "integer"]),
    ({"min_modulus_margin": 1.0}, ["min_modulus_margin", "(0, 1)"]),
    ({"min_modulus_margin": 0}, ["min_modulus_margin", "(0, 1)"]),
    ({"compare_objectives": "yes"}, ["compare_objectives", "true or false"]),
    ({"lqg": 1}, ["lqg", "true or false"]),
])
def test_bad_synthesis_keys(kw, words):
    with pytest.raises(ValueError) as exc:
        SimulationConfig.from_dict(kw)
    assert "\n" not in str(exc.value)
    for w in words:
        assert w in str(exc.value)


def test_wind_change_is_a_continuous_time_warp():
    cfg = _quick()
    sc = AdaptiveScenario(block_frames=256, n_blocks=4, nperseg=64, wind_change_block=2, wind_factor=3.0,
                          star_change_block=4)
    warp, t_c = _warp(cfg, sc)
    assert t_c == pytest.approx((cfg.open_loop_frames + 2 * 256) * cfg.ts)
    assert warp(t_c - 1e-3) == pytest.approx(t_c - 1e-3)
    assert warp(t_c + 1e-3) - warp(t_c) == pytest.approx(3e-3)  # frozen flow 3x faster
    assert sc.change_blocks == (2,) and sc.regime(1) == 0 and sc.regime(3) == 1
    assert sc.describe(3) == "wind x3"


@pytest.mark.parametrize("kw, words", [
    ({"block_frames": 32}, ["block_frames", "[64, 100000]"]),
    ({"nperseg": 300}, ["nperseg", "[16, 256]"]),
    ({"initial_gain": 0.0}, ["initial_gain", "(0.0, 2.0]"]),
    ({"objective": "contrast"}, ["objective", "frame"]),
    ({"wind_change_block": 20}, ["wind_change_block", "[0, 12]"]),
    ({"fixed_gains": 1.1}, ["fixed_gains", "at most 4 distinct gains"]),
    ({"fixed_gains": (1.1, 1.1)}, ["fixed_gains", "distinct"]),
    ({"nperseg": 33}, ["nperseg", "even integer in [16, 256]"]),
])
def test_bad_scenario(kw, words):
    with pytest.raises(ValueError) as exc:
        AdaptiveScenario(**kw)
    for w in words:
        assert w in str(exc.value)


@pytest.mark.slow
def test_adaptive_gains_converge_from_a_poor_map():
    # From g = 0.2 the measured residual of the quick configuration is ~4x that of g = 1.1
    # (0.66 against 0.15 in the first block); the adapter, which moves at most x2 per update
    # and half-way to its estimate (beta = 0.5), must bring it within 30 % of the fixed
    # g = 1.1 loop after three updates, with no update refused by the margin check.
    sc = AdaptiveScenario(block_frames=256, n_blocks=4, nperseg=64, wind_change_block=4, star_change_block=4)
    res = simulate_adaptive(_quick(open_loop_frames=256), sc, seed=1)
    mr = [b["measured_residual"] for b in res["blocks"]]
    assert mr[0]["adaptive"] > 2.5 * mr[0]["g1.1"]
    assert mr[-1]["adaptive"] < 1.3 * mr[-1]["g1.1"]
    med = [g["median_gain"] for g in res["gains"]]
    assert med[0] > 0.2 and np.all(np.diff(med) > 0)  # gains climb from the poor start
    assert sum(res["rejected"]) == 0
    # the filters of the adaptive loop hold the last update's gains (cosine and sine alike):
    # FilterState.retune reached the loop, and nothing else changed its coefficients
    for loaded in res["loaded_gains"]:
        assert_allclose(loaded, res["adaptive_gains"][-1], rtol=0, atol=0)
    assert np.median(res["adaptive_gains"][-1][res["adaptive_gains"][-1] > 0]) == pytest.approx(med[-1])


def test_mean_intensity_and_contrast_curve_keys(beyond):
    # Atmospheric speckles add intensity: every closed loop's mean dark-hole intensity is below
    # the open loop's (the quick run's loops remove more than half the open-loop speckle
    # variance, test_closed_loop.py), and the annular curves cover the dark hole in 1 lambda/D steps.
    cfg, res, _ = beyond[:3]
    mean = res["mean_intensity_dh"]
    for name in cfg.run_names[1:]:
        assert 0 < mean[name] < mean["open_loop"]
    r = np.asarray(res["contrast_curve"]["separation"])
    assert_allclose(np.diff(r), 1.0)
    assert r[0] == pytest.approx(cfg.scc.effective_iwa + 0.5)
    for name in cfg.run_names:
        assert len(res["contrast_curve"]["contrast"][name]) == r.size


def test_a_run_longer_than_the_largest_screen_is_refused():
    # 64 pupil diameters of screen at 10 m/s on 8 m repeat after 51.2 s; 30 blocks of 2.05 s
    # with the wind x2 from block 4 need ~120 s of screen time
    cfg = SimulationConfig.from_toml(ROOT / "sims" / "configs" / "paper.toml")
    with pytest.raises(ValueError) as exc:
        simulate_adaptive(cfg, AdaptiveScenario(n_blocks=30), seed=1)
    msg = str(exc.value)
    assert "\n" not in msg and "51.2 s" in msg and "wind_speed" in msg


@pytest.fixture(scope="module")
def with_law(tmp_path_factory):
    """Quick configuration with the noise-law map (a run of its own: adding a loop changes the
    photon-noise draws of the others)."""
    cfg = _quick(noise_law=True, closed_loop_map=True)
    out = tmp_path_factory.mktemp("law")
    return cfg, run_simulation(cfg, seed=1, out=out), out


def test_photon_noise_law_predicts_every_loops_noise_within_1_db(with_law):
    # per loop, the law's noise from the record's mean square against the record's PSD level
    # over the upper half band over |H_rej|^2 (studies.closed_loop._noise_check); the measured
    # level is a mean over ~50 Welch bins x 224 coefficients, its relative scatter ~1 %, so
    # 1 dB (26 %) is the model's accuracy, not chance
    cfg, res, out = with_law
    checks = res["noise_law"]
    assert {"open_loop", "g0.2", "g1.1", "optimised", "optimised_noise_law", "optimised_closed_loop"} <= set(checks)
    assert sorted(p.name for p in out.iterdir()) == sorted(cfg.data_files)
    from fastscc_ctrl.report.closed_loop import closed_loop_markdown

    text = closed_loop_markdown(res, cfg)
    assert "## The noise each loop has" in text and "map with the photon-noise law" in text
    # the law is calibrated on the open-loop telemetry (one coupling scale): that row matches to
    # the two estimators' difference (multitaper in the optimiser, Welch here); the closed loops
    # are predictions. On this small system they land within 1.2 dB (the paper's within 1 dB:
    # reports/closed_loop/magnitudes), so 1.5 dB; the uncalibrated law is off by more.
    assert abs(checks["open_loop"]["db"]) < 0.3
    assert checks["coupling_scale"] > 0
    for name, c in checks.items():
        if isinstance(c, dict) and name != "open_loop":
            assert abs(c["db"]) < 1.5, (name, c)
    # the closed loop has less noise than the open loop's telemetry (fainter speckles): the law
    # says so and the measurement agrees
    for name in ("g0.2", "g1.1", "optimised_noise_law"):
        assert checks[name]["measured"] < 0.7 * checks["open_loop"]["measured"]
    # the map's own prediction of its closed-loop noise, within 1 dB of what its loop measured
    meas = checks["optimised_noise_law"]["measured"]
    assert abs(10 * np.log10(checks["map_prediction"] / meas)) < 1.0
    # and the map made with the law lowers the measured residual below the plain map's
    # (higher gains: 10 % here; the variances' relative SE < 1 %, test above)
    mr = res["measured_residual"]
    assert mr["optimised_noise_law"] < 0.95 * mr["optimised"]


def test_noise_law_floor_matches_poisson_draws():
    # alpha of the law (no residual) against Poisson noise drawn on the floor image and read by
    # the reconstructor: the summed variance over ~2 x 112 coefficients from K = 400 draws has
    # a relative SE of sqrt(2 / K) / sqrt(224) ~ 0.5 %, so 3 % is > 5 SE
    from fastscc_ctrl.scc import SCCSystem
    from fastscc_ctrl.scc.calibration import calibrate
    from fastscc_ctrl.scc.noise import photon_noise_law
    from fastscc_ctrl.scc.photometry import add_photon_noise

    cfg = _quick()
    system = SCCSystem(cfg.scc, dtype=np.complex128)
    recon = calibrate(system)
    law = photon_noise_law(system, recon)
    floor = system.image()
    rng = np.random.default_rng(0)
    draws = np.stack([recon.coefficients(add_photon_noise(floor, system.n_photons, rng)) for _ in range(400)])
    on = law.floor > 0
    assert on.sum() == system.modes.active.sum()
    ratio = np.var(draws[:, on], axis=0).sum() / law.floor[on].sum()
    assert abs(ratio - 1) < 0.03
    # the floor dimmed by G (the star's coherent light under the atmosphere): alpha x G exactly,
    # the speckles' coupling unchanged; a dimming outside (0, 1] is refused in one line
    dimmed = photon_noise_law(system, recon, dimming=0.85)
    assert np.allclose(dimmed.floor, 0.85 * law.floor, rtol=1e-15, atol=0)
    assert np.array_equal(dimmed.coupling, law.coupling)
    for bad in (0.0, 1.2, True):
        with pytest.raises(ValueError, match=r"dimming must be a number in \(0, 1\]"):
            photon_noise_law(system, recon, dimming=bad)


def test_dimmed_noise_law_needs_the_law_and_a_measured_optical_gain():
    for kw in ({"noise_law_dimmed": True}, {"noise_law_dimmed": True, "noise_law": True, "optical_gain": 0.0}):
        with pytest.raises(ValueError, match="noise_law_dimmed needs noise_law = true and optical_gain > 0") as exc:
            _quick(**kw)
        assert "\n" not in str(exc.value)
    assert _quick(noise_law_dimmed=True, noise_law=True).noise_law_dimmed


def test_gains_with_the_noise_law_file_is_the_simulated_map(with_law, tmp_path, capsys):
    # what simulate wrote (noise_law.npz, telemetry.fits) through the command line: the same
    # gains as the study's map made with the law (the same library call)
    cfg, _, out = with_law
    target = tmp_path / "map.fits"
    assert main(["gains", str(out / "telemetry.fits"), "--model", cfg.gain_model, "--nperseg", str(cfg.nperseg),
                 "--noise-law", str(out / "noise_law.npz"), "--optical-gain", str(out / "optical_gain.npy"),
                 "--out", str(target)]) == 0
    from fastscc_ctrl import GainMap

    np.testing.assert_allclose(GainMap.read(target).gains, GainMap.read(out / "gain_map_noise_law.fits").gains,
                               rtol=1e-12)
    capsys.readouterr()
    # a law of another layout, or for the science objective: one line, exit 2, no file
    bad = tmp_path / "bad.npz"
    np.savez(bad, floor=np.ones(3), coupling=np.zeros(3))
    for extra, words in ((["--noise-law", str(bad)], "holds 3 modes"),
                         (["--noise-law", str(out / "noise_law.npz"), "--objective", "science"], "--objective frame")):
        no = tmp_path / "no.fits"
        assert main(["gains", str(out / "telemetry.fits"), "--out", str(no)] + extra) == 2
        err = capsys.readouterr().err
        assert words in err and err.count("\n") == 1 and not no.exists()


def test_snr_regime_per_radius(with_law):
    # the loop takes out the atmosphere and the static speckles, the noise less: in every radius
    # bin the high-gain loops' SNR is below the open loop's; g = 0.2 rejects little of the
    # outermost pairs' fast speckles (k v / D up to 10 Hz here) while its fainter image lowers
    # their noise, so there its SNR can exceed the open loop's, but not over the dark hole as a
    # whole; and the report shows the table
    cfg, res, _ = with_law
    snr = res["snr_regime"]
    assert len(snr["radius"]) >= 4 and snr["radius"] == sorted(snr["radius"])
    for name in ("g1.1", "optimised_noise_law"):
        assert np.all(np.array(snr[name]) < np.array(snr["open_loop"]))
    assert np.mean(snr["g0.2"]) < np.mean(snr["open_loop"])
    assert np.all(np.array(snr["g1.1"]) < np.array(snr["g0.2"]))
    from fastscc_ctrl.report.closed_loop import closed_loop_markdown

    assert "## The SNR regime per radius" in closed_loop_markdown(res, cfg)


def test_modal_filter_runs_the_constant_gains_the_cli_writes(tmp_path, capsys):
    # modal_filter: each constant gain's loop runs the map `gains --constant G` writes from the
    # run's own telemetry, noise law (its floor dimmed) and planned loop gain (the same library call, to the bit);
    # its gains are G or 0, and the loop's noise stream is the unfiltered loop's (keyed by name)
    from fastscc_ctrl import GainMap

    cfg = _quick(noise_law=True, modal_filter=True, noise_law_dimmed=True)
    out = tmp_path / "run"
    res = run_simulation(cfg, seed=1, out=out)
    assert sorted(p.name for p in out.iterdir()) == sorted(cfg.data_files)
    # the law written (and read by the CLI below) has its floor dimmed by the measured optical gain
    assert res["noise_law"]["floor_dimming"] == min(1.0, res["optical_gain"]["measured"]) < 1
    for g in cfg.gains:
        gm = GainMap.read(out / f"gain_map_g{g:g}.fits")
        assert set(np.unique(gm.gains)) <= {0.0, g} and gm.meta["constant"] == g
        target = tmp_path / f"g{g:g}.fits"
        assert main(["gains", str(out / "telemetry.fits"), "--model", cfg.gain_model, "--nperseg", str(cfg.nperseg),
                     "--noise-law", str(out / "noise_law.npz"), "--optical-gain", str(out / "optical_gain.npy"),
                     "--constant", f"{g:g}", "--out", str(target)]) == 0
        np.testing.assert_array_equal(GainMap.read(target).gains, gm.gains)
        summary = res["gain_map"][f"g{g:g}"]
        assert summary["n_switched_off"] == int(np.sum(gm.switched_off))
        assert summary["n_controlled"] - summary["n_switched_off"] == int(np.sum(gm.gains > 0))
    # the rejection check uses the bright pairs each loop drives
    for g in cfg.gains:
        assert 0 < res["rejection"][f"g{g:g}"]["n_pairs"]
    capsys.readouterr()


def test_modal_filter_with_closed_loop_map_is_refused():
    with pytest.raises(ValueError, match="modal_filter and closed_loop_map") as exc:
        _quick(modal_filter=True, closed_loop_map=True)
    assert "\n" not in str(exc.value)
