"""The MAP reconstructor, its prior and its noise (fastscc_ctrl.scc.calibration, .aberrations)."""

import dataclasses

import numpy as np
import pytest
from numpy.testing import assert_allclose

from fastscc_ctrl.scc import SCCConfig, SCCSystem, calibrate
from fastscc_ctrl.scc.aberrations import FrozenFlowScreen, modal_variance, power_law_screen
from fastscc_ctrl.scc.calibration import Reconstructor, element_noise, noise_to_dm
from fastscc_ctrl.scc.optics import pupil_support
from fastscc_ctrl.scc.sensing import SideLobeSensor


def _projections(system):
    c = system.config
    modes = system.modes
    act = np.flatnonzero(modes.active)
    opd = system.dm.opd(c.probe_amplitude * modes.patterns[act])
    pupil = pupil_support(c)
    q = opd * pupil
    q = q - pupil * (q.sum(axis=(1, 2)) / pupil.sum())[:, None, None]
    return opd, pupil, q, np.einsum("kij,kij->k", q, opd)


def test_modal_variance_is_the_screens_projection_variance(small):
    system, _ = small
    c = system.config
    opd, pupil, q, norm = _projections(system)
    expected = modal_variance(c, opd, pupil)
    rng = np.random.default_rng(11)
    m = 300
    acc = np.zeros(expected.size)
    for _ in range(m):
        screen = (power_law_screen(c.n_pupil, c.atmosphere_exponent, c.atmosphere_rms, rng, pupil)
                  + power_law_screen(c.n_pupil, c.static_phase_exponent, c.static_phase_rms, rng, pupil))
        acc += (np.einsum("kij,ij->k", q, screen) / norm) ** 2
    ratio = acc / m / expected
    # Each mode's sample mean square of 300 Gaussian draws has a relative std sqrt(2 / 300) =
    # 8 %; averaged over the 224 modes (independent to first order) 0.55 %. The expectation
    # takes the rms scaling in expectation (rms^2 / E[ms], not E[rms^2 / ms]), measured at +1.5 %
    # on 400 draws; 4 % is that bias plus 4 sigma.
    assert abs(ratio.mean() - 1) < 0.04
    # per mode: within 5 sigma (40 %) of the expectation everywhere (no mode mis-scaled)
    assert np.all(np.abs(ratio - 1) < 0.45)


def test_the_frozen_flow_screen_has_a_little_less_power_at_the_controlled_modes(small):
    # modal_variance's stated approximation (its docstring): the frozen-flow screen (4 pupils
    # periodic) is normalised over the pupil with its extra low-order power, so the controlled
    # modes carry less: measured 0.90 of the pupil-periodic model on 400 draws.
    system, _ = small
    c = system.config
    opd, pupil, q, norm = _projections(system)
    expected = modal_variance(dataclasses.replace(c, static_phase_rms=0.0), opd, pupil)
    rng = np.random.default_rng(5)
    acc = np.zeros(expected.size)
    for _ in range(200):
        acc += (np.einsum("kij,ij->k", q, FrozenFlowScreen(c, rng, screen_size=4).opd(0.0)) / norm) ** 2
    ratio = (acc / 200 / expected).mean()
    assert 0.75 < ratio < 1.0


def test_element_noise_is_the_sensor_matrix_squared_times_the_image(small):
    system, _ = small
    sensor = SideLobeSensor(system.optics, dtype=np.float64)
    n_det = system.optics.n_det
    image = system.image()
    # the sensor's matrix, column by column: the vector of each unit image
    s = np.concatenate([sensor.vector(np.eye(n_det * n_det, dtype=float)[lo:lo + 512].reshape(-1, n_det, n_det))
                        for lo in range(0, n_det * n_det, 512)]).T
    exact = (s**2) @ image.ravel() / system.n_photons
    assert_allclose(element_noise(system.optics, image, system.n_photons), exact, rtol=1e-5)


def test_map_effective_rank_is_the_sum_of_filter_factors(small):
    system, recon = small
    assert recon.kind == "map"
    # trace(W R^T) = sum theta / (1 + theta) over the whitened directions (module docstring)
    act = np.flatnonzero(system.modes.active)
    noise = element_noise(system.optics, system.image(), system.n_photons)
    prior = modal_variance(system.config, system.dm.opd(system.config.probe_amplitude * system.modes.patterns[act]),
                           pupil_support(system.config))
    r = recon.references[act]
    root = np.sqrt(prior)
    theta = np.linalg.eigvalsh(root[:, None] * ((r / noise) @ r.T) * root[None, :])
    assert_allclose(recon.effective_rank, np.sum(theta / (1 + theta)), rtol=1e-8)
    assert recon.n_kept == int(np.sum(theta >= 1))
    tsvd = Reconstructor(recon.optics, recon.modes, recon.references, recon.probe_amplitude, 3e-3)
    assert tsvd.effective_rank == pytest.approx(tsvd.n_kept, abs=1e-6)  # a projection's trace


def test_map_has_the_least_bayes_risk():
    # Gaussian prior and noise: the MAP (posterior mean) has the least expected squared error of
    # all linear estimators, trace((R N^-1 R^T + S^-1)^-1); a truncated SVD at any cutoff more.
    rng = np.random.default_rng(2)
    n, m = 30, 60
    refs = rng.standard_normal((n, m)) * np.geomspace(1, 1e-3, n)[:, None]
    prior = np.geomspace(1, 4, n)
    noise = np.full(m, 1e-3)

    draws = 20000
    c = rng.standard_normal((draws, n)) * np.sqrt(prior)
    t = c @ refs + rng.standard_normal((draws, m)) * np.sqrt(noise)

    def risk(matrix):
        return np.mean(np.sum((t @ matrix.T - c) ** 2, axis=1))

    from fastscc_ctrl.scc.calibration import _map_matrix

    w_map, _ = _map_matrix(refs, np.ones(n, bool), prior, noise)
    analytic = np.trace(np.linalg.inv((refs / noise) @ refs.T + np.diag(1 / prior)))
    # the Monte Carlo risk's relative std: sum of 30 error components, ~sqrt(2 / 20000) = 1 %
    assert risk(w_map) == pytest.approx(analytic, rel=0.04)
    for cutoff in (1e-8, 1e-5, 1e-3, 1e-2):
        w = np.linalg.pinv(refs @ refs.T, rcond=cutoff, hermitian=True) @ refs
        assert risk(w) > 1.05 * analytic


def test_noise_to_dm_follows_the_flux_exactly_for_the_tsvd_and_less_for_the_map(small_config):
    # A fixed linear reconstructor passes noise of variance ~ 1 / N: 5 magnitudes fainter (100 x
    # fewer photons) is exactly 10 x the DM's noise rms. The MAP reconstructor regularises more
    # on the fainter star, so it grows by less.
    out = {}
    for kind in ("tsvd", "map"):
        for mag in (0.0, 5.0):
            system = SCCSystem(dataclasses.replace(small_config, star_magnitude=mag, reconstructor=kind))
            rec = calibrate(system)
            out[kind, mag] = noise_to_dm(rec, system.image(), system.n_photons)[0]
    assert out["tsvd", 5.0] / out["tsvd", 0.0] == pytest.approx(10.0, rel=1e-9)
    assert out["map", 5.0] / out["map", 0.0] < 0.7 * 10.0
    assert out["map", 5.0] < out["tsvd", 5.0]


def test_bad_reconstructor_name_is_refused():
    with pytest.raises(ValueError, match="reconstructor must be one of"):
        SCCConfig(reconstructor="lsq")
