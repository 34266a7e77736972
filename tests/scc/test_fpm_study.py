"""The section-2 mask study (`fastscc_ctrl.studies.masks`, `sims/fpm_study.py --quick`, its report)."""

import json

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.report.fpm import REPORT_FILES, write_fpm_report
from fastscc_ctrl.studies.masks import (PAPER, FPMSetup, PinholeTradeoff, design_pistons, g18_config, half_crossing,
                                        oscillation_periods, run_fpm_study)


def _sims_main(sims_script, study):
    """The script's ``main`` with its study replaced by the already computed ``--quick`` one."""
    mod = sims_script("fpm_study")

    def run(quick=False):
        assert quick
        return study

    mod.run_fpm_study = run
    return mod.main


@pytest.fixture(scope="module")
def quick():
    return run_fpm_study(quick=True)


def test_oscillation_periods_of_a_sampled_sinusoid():
    # A noise-free sinusoid lies in the fitted model at its own frequency, where the explained
    # sum of squares equals the total: the maximum is there, found to the grid step
    # ((23.5 - 0.25) / 4000 ~ 0.006) before the parabolic refinement.
    x = np.linspace(0, 1, 48)
    for nu in (2.0, 2.6, 5.3):
        y = 0.2 + 0.05 * np.cos(2 * np.pi * nu * x + 0.3)
        assert abs(oscillation_periods(x, y) - nu) < 0.006


def test_half_crossing_interpolates_and_reports_no_crossing():
    x = np.linspace(0, 1, 11)
    y = np.stack([1 - x, np.ones_like(x)])
    out = half_crossing(x, y, [0.55, 0.5])
    assert_allclose(out[0], 0.45, atol=1e-12)
    assert np.isnan(out[1])


def test_design_pistons_put_the_pattern_on_one_side():
    s = FPMSetup(g18_config(n_pupil=32, fpm_sampling=8, detector_sampling=4, detector_radius=12,
                            dark_hole_size=8, effective_iwa=3.0), apodized=False)
    p = design_pistons(s)
    inside = s.mask_inside
    assert_allclose(s.mask_opd(fpm_piston=p["p1"])[inside].min(), 0, atol=1e-18)
    assert_allclose(s.mask_opd(fpm_piston=p["pm1"])[inside].max(), 0, atol=1e-18)
    assert p["p0"] == 0.0
    # the range is at most the tilt's over the mask (+-lambda_0 x separation x IWA) plus the bump
    span = p["p1"] - p["pm1"]
    tilt = 2 * s.config.wavelength * s.optics.pinhole_separation * s.config.fpm_iwa
    assert 0.9 * tilt < span <= tilt + s.config.bump_amplitude


def test_largest_pinhole_for_a_floor():
    t = PinholeTradeoff(np.array([0.05, 0.1, 0.15]), np.ones(3), np.ones(3), np.ones(3), np.ones(3),
                        np.array([1e-6, 1e-4, 1e-3]))
    assert_allclose(t.largest_for_floor(1e-5), 0.075, atol=1e-12)  # half way in log between 1e-6 and 1e-4
    assert np.isnan(t.largest_for_floor(1e-7))
    assert t.largest_for_floor(1.0) == 0.15


def test_quick_study_physics(quick):
    s = quick.summary()
    assert s["checks"] == {"piston_periodic": True, "p0_not_worse_than_pm1": True}
    # A uniform piston of one wave is invisible monochromatically: over the OPD scan of
    # 2 lambda_0 the band at centre lambda oscillates 2 lambda_0 / lambda times. A 1 % band
    # mixes periods within +-0.5 %, i.e. +-0.013 period at 0.975 um, plus the fit error (0.006):
    # 0.03 covers both.
    assert_allclose(quick.piston.periods, quick.piston.expected_periods, atol=0.03)
    # Narrow band: the designs differ by a piston only, so they are alike (paper: "similar");
    # at 20 % the one-sided designs lose more than p0 (paper figure 2b).
    v = quick.band.visibility
    assert max(v[k][0] for k in ("p1", "p0", "pm1")) < 1.05 * min(v[k][0] for k in ("p1", "p0", "pm1"))
    assert v["p0"][-1] > v["pm1"][-1] > v["p1"][-1]
    # Every surface map degrades the mask eventually: half visibility is reached inside the scan.
    assert np.all(np.isfinite(quick.surface.wfe_at_half))
    # The bump read as an OPD sends more light to the pinhole, read as a reflective surface
    # (twice the OPD) less.
    c = quick.convention
    assert c["opd"]["pinhole"] > 2 * c["none"]["pinhole"] > 2 * c["surface"]["pinhole"]
    # Nested pinholes: a larger disk collects at least the light of a smaller one.
    for t in (quick.pinhole_aplc, quick.pinhole_g18):
        assert np.all(np.diff(t.ratio) > 0)


def test_sims_script_json_and_report(quick, tmp_path, capsys, sims_script):
    main = _sims_main(sims_script, quick)
    out = tmp_path / "rep"
    assert main(["--quick", "--json", "--out", str(out)]) == 0
    s = json.loads(capsys.readouterr().out)
    assert isinstance(s["band_percent"], list) and s["band_percent"][-1] == 20.0
    assert set(s["visibility_vs_band"]) == {"p1", "p0", "pm1"}
    assert all(len(v) == len(s["band_percent"]) for v in s["visibility_vs_band"].values())
    assert abs(s["piston_periods"] - PAPER["piston_periods"]) < 0.05
    assert s["surface_wfe_at_half_visibility_nm"] > 0
    assert set(s["bump_optimum_g18"]) >= {"fwhm_lod", "amplitude_um"}
    assert sorted(p.name for p in out.iterdir()) == sorted(REPORT_FILES)
    before = (out / "README.md").read_text()
    assert "## 5. Pinhole trade-off" in before
    # An existing report is kept without --force: exit 2, one line on stderr, nothing changed.
    assert main(["--quick", "--out", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--force" in err[0]
    assert (out / "README.md").read_text() == before


def test_report_refuses_to_overwrite(quick, tmp_path):
    # one file of the report's is enough to be refused (checked before any figure is drawn), and
    # the refusal leaves it as it was; --force replaces it with the whole report
    (tmp_path / "README.md").write_text("the user's notes")
    with pytest.raises(FileExistsError):
        write_fpm_report(tmp_path, quick)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["README.md"]
    assert (tmp_path / "README.md").read_text() == "the user's notes"
    write_fpm_report(tmp_path, quick, force=True)
    assert sorted(p.name for p in tmp_path.iterdir()) == sorted(REPORT_FILES)
    assert (tmp_path / "README.md").read_text() != "the user's notes"


def test_bump_refinement_finds_the_peak_of_a_smooth_map():
    # A concave quadratic with its peak between grid points: Nelder-Mead (xatol 1e-3 in
    # (lambda/D, um)) ends within a few xatol of it, better than the best grid point.
    from fastscc_ctrl.scc.fpm_design import grid_optimum, refine_bump_optimum

    def fv(f, a):
        return 1.0 - (f - 2.3) ** 2 - (a / 1e-6 - 1.7) ** 2

    fwhm, amp = np.linspace(1, 4, 4), np.linspace(0, 3e-6, 4)
    vis = np.array([[fv(f, a) for f in fwhm] for a in amp])
    g = grid_optimum(fwhm, amp, vis)
    assert (g[0], g[1]) == (2.0, 2e-6)
    f, a, v = refine_bump_optimum(fv, fwhm, amp, vis, maxfev=200)
    assert abs(f - 2.3) < 0.01 and abs(a - 1.7e-6) < 0.01e-6 and v > g[2]
