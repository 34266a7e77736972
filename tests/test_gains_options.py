"""Options of the gain optimisation: optical gain, dropouts, amplitude pairs; the rejection fit
with masked maps, failed fits refused, the vectorised start-up grid."""

import subprocess
import sys

import numpy as np
import pytest
import scipy.signal
from numpy.testing import assert_allclose

from fastscc_ctrl.dropouts import fill_dropouts
from fastscc_ctrl.optimize import optimize_gains
from fastscc_ctrl.loop import Plant

TS, TAU = 0.004, 0.001


def _ar1(rng, n, poles, noise):
    w = rng.standard_normal((n + 3000, np.size(poles))) * np.sqrt(1 - np.asarray(poles) ** 2)
    phi = np.stack([scipy.signal.lfilter([1.0], [1.0, -p], w[:, j]) for j, p in enumerate(poles)], axis=1)[3000:]
    return phi, phi + np.asarray(noise) * rng.standard_normal(phi.shape)


def test_optical_gain_scales_the_map_not_the_loop():
    # y = G phi + n: the minimiser of J(k) = integral PSD |H_rej(k)|^2 does not depend on the
    # PSD's scale, so the loop gain k is what the data say; the map holds g = k / G, and the
    # margins (of the loop) are the same: an identity, per mode too
    rng = np.random.default_rng(1)
    _, y = _ar1(rng, 3000, np.linspace(0.9, 0.995, 12), np.geomspace(0.05, 2, 12))
    ref = optimize_gains(y, Plant(TS, TAU))
    og = np.linspace(0.5, 2.0, 12)
    gm = optimize_gains(y, Plant(TS, TAU), optical_gain=og)
    assert_allclose(gm.gains * og, ref.gains, rtol=1e-12)
    assert_allclose(gm.phase_margin_deg, ref.phase_margin_deg, rtol=1e-12)
    assert_allclose(gm.optical_gain, og) and gm.meta["optical_gain"] == pytest.approx(np.median(og))
    one = optimize_gains(y, Plant(TS, TAU), optical_gain=0.8)
    assert_allclose(one.gains * 0.8, ref.gains, rtol=1e-12) and one.optical_gain is None
    with pytest.raises(ValueError, match="optical gain"):
        optimize_gains(y, Plant(TS, TAU), optical_gain=-1.0)


def test_optical_gain_rebuilds_closed_loop_with_the_loop_gain():
    # a closed loop of controller gain g_cl on a sensor of optical gain G runs at loop gain
    # G g_cl: telemetry from a ModalLoop of gain k_cl = G g_cl gives the same loop gains
    # whether given as (g_cl, G) or (k_cl, 1)
    from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop

    turb = FrozenFlowTurbulence(np.ones(6), np.linspace(1, 10, 6))
    k_cl, G = 0.6, 1.5
    run = ModalLoop(Plant(TS, TAU), np.full(6, k_cl)).simulate(turb, 0.1, 2048, rng=np.random.default_rng(2))
    a = optimize_gains(run.measurements, Plant(TS, TAU), closed_loop_gain=k_cl)
    b = optimize_gains(run.measurements, Plant(TS, TAU), closed_loop_gain=k_cl / G, optical_gain=G)
    assert_allclose(b.gains * G, a.gains, rtol=1e-9)


def test_fill_dropouts_interpolates_and_counts():
    x = np.cumsum(np.ones((50, 3)), axis=0) * np.array([1.0, -2.0, 0.5])
    y = x.copy()
    y[[4, 20, 21, 22], 0] = np.nan
    y[0, 1] = np.inf  # at the start: the nearest valid sample
    y[49, 2] = np.nan  # at the end
    filled, n = fill_dropouts(y)
    assert n == 6
    assert_allclose(filled[:, 0], x[:, 0])  # a straight line is interpolated exactly
    assert filled[0, 1] == x[1, 1] and filled[49, 2] == x[48, 2]
    with pytest.raises(ValueError, match=r"gap of 3 frames \(mode 0, from frame 20\).*max_gap = 2"):
        fill_dropouts(y, max_gap=2)


def test_dropouts_error_names_the_option_and_fill_barely_moves_the_gains():
    rng = np.random.default_rng(5)
    _, y = _ar1(rng, 4000, np.full(20, 0.98), np.geomspace(0.05, 1.0, 20))
    bad = y.copy()
    drop = rng.choice(4000, 40, replace=False)  # 1 % of the frames, isolated
    bad[drop, 7] = np.nan
    with pytest.raises(ValueError, match=r"frame \d+, mode 7.*dropouts='fill'"):
        optimize_gains(bad, Plant(TS, TAU))
    ref = optimize_gains(y, Plant(TS, TAU))
    gm = optimize_gains(bad, Plant(TS, TAU), dropouts="fill")
    assert gm.meta["n_filled"] == 40
    # an interpolated sample keeps the turbulence (correlated over ~50 frames) and half the
    # noise variance: mode 7's white floor falls by ~ 1 % x 1/2, which moves its gain by a
    # fraction of that (gain ~ sqrt(turbulence / noise) for these modes): well under 2 %
    assert abs(gm.gains[7] / ref.gains[7] - 1) < 0.02
    assert_allclose(np.delete(gm.gains, 7), np.delete(ref.gains, 7), rtol=1e-12)


def _pair_residual(g, pole, noise, n_f=4000):
    """True residual of a cos/sin pair (each AR(1) of unit variance plus white noise)."""
    from fastscc_ctrl.gains import rejection_coefficients

    f = (np.arange(n_f) + 0.5) * (0.5 / TS) / n_f
    a, b, c = rejection_coefficients(Plant(TS, TAU, "discrete"), f)
    s_phi = 2 * TS * (1 - pole ** 2)[:, None] / np.abs(1 - pole[:, None] * np.exp(-2j * np.pi * f * TS)) ** 2
    g = np.asarray(g)[:, None]
    d = a + 2 * g * b + g * g * c
    per = (np.sum(s_phi * a / d, axis=1) + 2 * TS * noise ** 2 * np.sum(g * g * c / d, axis=1)) * (0.5 / TS) / n_f
    return 2 * per


def test_amplitude_pairs_warn_and_lose_against_the_sum():
    # the amplitude shows an SNR 0.43 x the pair's or less (Rayleigh statistics,
    # fastscc_ctrl.optimize): the faint modes' gains come out too low and their true residual
    # is higher than with the summed PSD
    rng = np.random.default_rng(8)
    pole, noise = np.full(16, 0.97), np.geomspace(0.3, 3.0, 16)  # SNR 11 .. 0.11 per component
    _, c = _ar1(rng, 4000, pole, noise)
    _, s = _ar1(rng, 4000, pole, noise)
    g_sum = optimize_gains((c, s), Plant(TS, TAU))
    with pytest.warns(UserWarning, match="amplitude"):
        g_amp = optimize_gains((c, s), Plant(TS, TAU), combine="amplitude")
    faint = noise >= 1.0
    assert np.all(g_amp.gains[faint] < g_sum.gains[faint])
    r_sum, r_amp = _pair_residual(g_sum.gains, pole, noise), _pair_residual(g_amp.gains, pole, noise)
    assert r_amp[faint].sum() > 1.1 * r_sum[faint].sum()


def test_rejection_grid_start_equals_brute_force():
    from fastscc_ctrl.rejection import _grid_start, model_rejection_db

    rng = np.random.default_rng(0)
    f = np.arange(1, 129) / (256 * TS)
    g = rng.uniform(0.2, 1.0, 30)
    l = np.where(np.arange(30) % 2, 1.0, 0.97)
    data = model_rejection_db(Plant(TS, 0.0013), f, 1.3 * g, l) + rng.normal(0, 1, (30, f.size))
    taus, scales = np.linspace(0, 0.01, 21), np.geomspace(0.5, 2, 9)
    best = min((np.sum((data - model_rejection_db(Plant(TS, t), f, s * g, l)) ** 2), t, s)
               for t in taus for s in scales)
    assert _grid_start(data, f, TS, g, l, "discrete", taus, scales) == pytest.approx(best[1:], rel=1e-12)


def _cli(*args):
    return subprocess.run([sys.executable, "-m", "fastscc_ctrl.cli", *args], capture_output=True, text=True)


def test_rejection_cli_masked_map_and_failed_fit(tmp_path):
    from fastscc_ctrl.gainmap import GainMap
    from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop

    turb = FrozenFlowTurbulence(np.ones(40), np.linspace(1, 10, 40))
    gains = np.where(np.arange(40) < 5, 0.0, 0.5)  # 5 masked modes, as in every demo map
    ol = ModalLoop(Plant(TS, TAU)).simulate(turb, 0.05, 2048, open_loop=True, rng=np.random.default_rng(1))
    cl = ModalLoop(Plant(TS, TAU), gains).simulate(turb, 0.05, 2048, rng=np.random.default_rng(2))
    np.save(tmp_path / "ol.npy", ol.measurements)
    np.save(tmp_path / "cl.npy", cl.measurements)
    GainMap(gains, flags=(gains == 0).astype(np.uint8)).write(tmp_path / "map.json")
    base = ["rejection", "--open-loop", str(tmp_path / "ol.npy"), "--ts", str(TS)]
    r = _cli(*base, "--closed-loop", str(tmp_path / "cl.npy"), "--gain", str(tmp_path / "map.json"))
    assert r.returncode == 0, r.stderr
    assert "35 of 40 modes fitted" in r.stdout
    delay_ms = float(r.stdout.split("fitted delay ")[1].split(" ms")[0])
    assert abs(delay_ms / (TAU * 1e3) - 1) < 0.05
    # the same record as open and closed loop: no rejection to fit, refused in one line
    r = _cli(*base, "--closed-loop", str(tmp_path / "ol.npy"), "--gain", "0.5")
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1
    assert "fit" in r.stderr and "Traceback" not in r.stderr


def test_leaky_map_refuses_npy_on_the_command_line(tmp_path):
    rng = np.random.default_rng(3)
    _, y = _ar1(rng, 2048, np.full(4, 0.95), np.full(4, 0.3))
    np.save(tmp_path / "t.npy", y)
    out = tmp_path / "x.npy"
    r = _cli("gains", str(tmp_path / "t.npy"), "--ts", str(TS), "--delay", str(TAU),
             "--controller", "leaky", "--out", str(out))
    assert r.returncode == 2 and "leaks" in r.stderr and not out.exists()


def test_gendron_lena_identity_holds_in_the_discrete_model_only():
    # integral_0^{f_n} (|H_rej|^2 - |H_n|^2) df = f_n for every stable gain in the discrete
    # model (the sum of the squared noise impulse response minus that of the rejection,
    # Parseval; Gendron & Lena 1994), so J(g) = E[residual] + sigma_n^2; the hybrid model
    # drifts (0.70 at tau = 0 near its bound)
    from fastscc_ctrl.gains import rejection_coefficients

    n_f = 200000
    f = (np.arange(n_f) + 0.5) * (0.5 / TS) / n_f
    for delay in (0.0, TAU):
        g = np.array([0.05, 0.5, 0.9])
        a, b, c = (v[:, None] for v in rejection_coefficients(Plant(TS, delay, "discrete"), f))
        d = a + 2 * g * b + g * g * c
        ident = np.mean((a - g * g * c) / d, axis=0)  # (1 / f_n) integral
        assert_allclose(ident, 1.0, atol=1e-4)
    a, b, c = (v[:, None] for v in rejection_coefficients(Plant(TS, 0.0, "hybrid"), f))
    g = np.array([0.5, 1.9])
    d = a + 2 * g * b + g * g * c
    drift = np.mean((a - g * g * c) / d, axis=0)
    assert drift[0] < 0.97 and drift[1] < 0.8  # not a constant: biased for noisy modes


def test_cli_dropouts_and_optical_gain_file(tmp_path):
    import json

    from astropy.io import fits

    rng = np.random.default_rng(11)
    _, y = _ar1(rng, 2048, np.full(6, 0.97), np.full(6, 0.3))
    y[100, 2] = np.nan
    y[500:503, 4] = np.nan
    np.save(tmp_path / "t.npy", y)
    np.save(tmp_path / "og.npy", np.linspace(0.5, 1.5, 6))
    base = ["gains", str(tmp_path / "t.npy"), "--ts", str(TS), "--delay", str(TAU)]
    r = _cli(*base, "--out", str(tmp_path / "a.fits"))
    assert r.returncode == 2 and "--dropouts fill" in r.stderr and "frame 100, mode 2" in r.stderr
    assert not (tmp_path / "a.fits").exists()
    r = _cli(*base, "--dropouts", "fill", "--optical-gain", str(tmp_path / "og.npy"),
             "--out", str(tmp_path / "a.fits"), "--json")
    assert r.returncode == 0, r.stderr
    out = json.loads(r.stdout)
    assert out["n_filled"] == 4 and out["optical_gain"] == pytest.approx(list(np.linspace(0.5, 1.5, 6)))
    with fits.open(tmp_path / "a.fits") as hdul:
        assert hdul[0].header["NFILLED"] == 4 and hdul[0].header["OPTGAIN"] == pytest.approx(1.0)
        assert_allclose(hdul["OPTICAL_GAIN"].data, np.linspace(0.5, 1.5, 6))


def test_cli_amplitude_warns_in_one_line(tmp_path):
    rng = np.random.default_rng(4)
    _, c = _ar1(rng, 1024, np.full(4, 0.95), np.full(4, 0.5))
    _, s = _ar1(rng, 1024, np.full(4, 0.95), np.full(4, 0.5))
    np.savez(tmp_path / "pair.npz", cos=c, sin=s)
    r = _cli("gains", str(tmp_path / "pair.npz"), "--ts", str(TS), "--delay", str(TAU),
             "--combine", "amplitude", "--out", str(tmp_path / "g.json"))
    assert r.returncode == 0, r.stderr
    lines = r.stderr.strip().splitlines()
    assert len(lines) == 1 and lines[0].startswith("fastscc-ctrl gains: warning:") and "amplitude" in lines[0]
