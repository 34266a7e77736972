"""Atmosphere screens: this package's FourierAtmosphere against HCIPy's InfiniteAtmosphericLayer.

Same pupil in both: 128 px across an 8 m pupil (0.0625 m per pixel), von Karman turbulence of
r0 = 0.15 m at 500 nm and L0 = 25 m, OPD in metres (HCIPy's phase in radians at 500 nm times
500 nm / 2 pi).

1. Speed. One instant = the pupil's OPD at time t: ``FourierAtmosphere.opd(t)`` (one inverse
   FFT for all layers, the per-frame boiling update of every Fourier coefficient included),
   against ``hcipy.MultiLayerAtmosphere`` of ``InfiniteAtmosphericLayer``s (Assemat et al. 2006
   extrusion of one row / column per pixel crossed, then its sub-pixel interpolation) evolved to
   t, its phase converted to OPD and its piston over the pupil removed (as the package's).
   ``--frames`` frames of T = 4 ms, ``--instants`` instants per frame at the segment midpoints
   (the SCC engine asks for one OPD per segment). Cases: the 3-layer boiling atmosphere
   (weights 0.5 / 0.3 / 0.2 at 8 / 15 / 25 m/s, 10 / 130 / 245 deg, tau_b = 0.1 s) against
   three frozen HCIPy layers of the same Cn^2 shares, speeds and directions (HCIPy has no
   boiling); one frozen layer (the package's default, 10 m/s along x) against one HCIPy layer;
   HCIPy without interpolation; the package's single frozen layer on the screen a 10 s run
   needs (a frozen screen grows with the run; HCIPy's cost does not). Setup times apart.
   HCIPy's screen moves against its ``velocity`` (its window moves with it), so it is given
   -v to move the turbulence along +v, as the package does.
2. Statistics. The phase structure function D(r) along x at lags of 1, 2, 4, 8, 16 px, mean and
   standard error over ``--realisations`` screens of one frozen layer of the full r0: the
   package's (independent seeds, t = 0); HCIPy's initial screen (FFT with sub-harmonics,
   ``reset(make_independent_realization=True)``); HCIPy's extruded screen (one layer moved by
   160 integer pixels between samples, no interpolation: all of it made by extrusion;
   ``--extruded`` of them, 150 by default: with 50, one seed gave 0.89 +- 0.03 at 16 px).
   Against the exact von Karman D(r) = 4 pi int k PSD(k) [1 - J0(2 pi k r)] dk of the PSD
   0.0229 r0^-5/3 (k^2 + L0^-2)^-11/6 (k in cycles/m; checked against HCIPy's closed form),
   which L0 lowers below Kolmogorov's 6.88 (r / r0)^5/3 (both printed), and the package's own
   expectation sum_k P_k 2 [1 - cos(2 pi k_x r)] (its periodic, band-limited screen).
3. Temporal sanity. The variance of s(t + dt) - s(t) for a frozen shift of 0.25 px per step
   against the frozen-flow expectation D(v dt), and D(1 px) of HCIPy's screen at half-pixel
   offsets against integer ones (the loss of high spatial frequencies of its interpolation,
   ``scipy.ndimage.affine_transform`` with ``order=5`` in 0.7.1, edges ``mode='nearest'``).

Usage::

    OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 python benchmarks/bench_atmosphere.py [--repeats 3]

Prints the load average at start, median wall times (ms per instant) and ratios, D(r) in nm^2
of OPD and its ratios; about a minute on two cores.
"""

import argparse
import math
import os
import time

import hcipy
import numpy as np
import scipy.integrate
import scipy.special

from fastscc_ctrl.scc.atmosphere import FourierAtmosphere
from fastscc_ctrl.studies.closed_loop import SimulationConfig

R0, L0, WAVELENGTH = 0.15, 25.0, 500e-9
N_PUPIL, DIAMETER, TS = 128, 8.0, 0.004
DX = DIAMETER / N_PUPIL
LAGS = (1, 2, 4, 8, 16)
LAYERS = [{"weight": 0.5, "speed": 8.0, "direction_deg": 10.0, "coherence_time": 0.1},
          {"weight": 0.3, "speed": 15.0, "direction_deg": 130.0, "coherence_time": 0.1},
          {"weight": 0.2, "speed": 25.0, "direction_deg": 245.0, "coherence_time": 0.1}]
RAD2 = (WAVELENGTH / (2 * np.pi)) ** 2  # m^2 of OPD per rad^2 at 500 nm


def config(layers=()):
    return SimulationConfig.from_dict({"atmosphere": {"model": "layers", "r0": R0, "outer_scale": L0,
                                                      "layers": list(layers)}})


def velocity(layer):
    th = np.deg2rad(layer["direction_deg"])
    return layer["speed"] * np.array([np.cos(th), np.sin(th)])


def hcipy_layers(grid, layers, seed, interpolate=True):
    """HCIPy layers of the same Cn^2 shares and winds (velocity -v: HCIPy moves its window)."""
    cn2 = hcipy.Cn_squared_from_fried_parameter(R0, WAVELENGTH)
    total = sum(x["weight"] for x in layers)
    return [hcipy.InfiniteAtmosphericLayer(grid, cn2 * x["weight"] / total, L0, velocity=-velocity(x),
                                           use_interpolation=interpolate, seed=seed + i)
            for i, x in enumerate(layers)]


def hcipy_opd(atm, pupil):
    """OPD (m) of an HCIPy layer or atmosphere on the pupil grid, piston over the pupil removed."""
    w = np.asarray(atm.phase_for(WAVELENGTH)).reshape(N_PUPIL, N_PUPIL) * (WAVELENGTH / (2 * np.pi))
    return w - w[pupil].mean()


def instants(n_frames, per_frame, start=0.0):
    mid = (np.arange(per_frame) + 0.5) / per_frame
    return [start + (k + m) * TS for k in range(n_frames) for m in mid]


def median_time(func, repeats):
    t = []
    for i in range(repeats):
        t0 = time.perf_counter()
        func(i)
        t.append(time.perf_counter() - t0)
    return float(np.median(t))


def von_karman_sf(r):
    """Exact von Karman D(r) (rad^2 at 500 nm): 4 pi int k PSD(k) [1 - J0(2 pi k r)] dk."""
    def f(k):
        psd = 0.0229 * R0 ** (-5 / 3) * (k**2 + L0**-2) ** (-11 / 6)
        return 4 * np.pi * k * psd * (1 - scipy.special.j0(2 * np.pi * k * r))

    edges = np.r_[0.0, np.logspace(-5, 4, 91)]
    total = sum(scipy.integrate.quad(f, a, b, limit=200)[0] for a, b in zip(edges[:-1], edges[1:]))
    return total + 4 * np.pi * 0.0229 * R0 ** (-5 / 3) * 0.6 * edges[-1] ** (-5 / 3)  # tail, 1 - J0 ~ 1


def structure(screens, lags):
    """Per-screen D(lag px) along x, then mean and standard error over the screens."""
    d = np.array([[np.mean((s[:, lag:] - s[:, :-lag]) ** 2) for lag in lags] for s in screens])
    return d.mean(axis=0), d.std(axis=0, ddof=1) / math.sqrt(len(d))


def expected_sf(atm, shifts_px):
    """The package's own expectation sum_k P_k 2 [1 - cos(2 pi k_x r)] (m^2) for shifts along x."""
    kx = atm._k[None, :]
    return np.array([np.sum(atm.power * 2 * (1 - np.cos(2 * np.pi * kx * r * atm.pixel))) for r in shifts_px])


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--repeats", type=int, default=3)
    p.add_argument("--frames", type=int, default=200, help="frames of 4 ms per timed run")
    p.add_argument("--instants", type=int, default=2, help="OPD instants per frame")
    p.add_argument("--realisations", type=int, default=50, help="screens for the structure functions")
    p.add_argument("--extruded", type=int, default=150, help="HCIPy extruded screens (cheap: 160 extrusions each)")
    args = p.parse_args()
    start = time.perf_counter()
    load = os.getloadavg()
    print(f"load average at start {load[0]:.2f} {load[1]:.2f} {load[2]:.2f} on {os.cpu_count()} CPUs; "
          f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')}; hcipy {hcipy.__version__}")
    grid = hcipy.make_pupil_grid(N_PUPIL, DIAMETER)
    duration = args.frames * TS
    times = instants(args.frames, args.instants)
    n_inst = len(times)
    cfg3, cfg1 = config(LAYERS), config()
    pupil = FourierAtmosphere(cfg1, np.random.default_rng(0), duration)._pupil

    # --- 1. speed ------------------------------------------------------------------------------
    print(f"\n1. speed: {n_inst} instants ({args.frames} frames x {args.instants}), {N_PUPIL} px / {DIAMETER:g} m "
          f"pupil; ms per instant, median of {args.repeats}")
    rows = {}
    for name, cfg, dur in (("3 boiling layers", cfg3, duration), ("1 frozen layer", cfg1, duration),
                           ("1 frozen layer, 10 s screen", cfg1, 10.0)):
        t0 = time.perf_counter()
        atm = FourierAtmosphere(cfg, np.random.default_rng(1), dur)
        setup = time.perf_counter() - t0
        sub = times if dur == duration else times[: max(n_inst // 8, 1)]
        atm.opd(sub[0])  # FFT plans
        fresh = [FourierAtmosphere(cfg, np.random.default_rng(10 + i), dur) for i in range(args.repeats)]
        t = median_time(lambda i: [fresh[i].opd(x) for x in sub], args.repeats) / len(sub)
        rows[name] = 1e3 * t
        print(f"  fastscc_ctrl {name:28s}: {1e3 * t:8.3f} ms  (screen {atm.n_screen}^2, setup {1e3 * setup:.0f} ms)")
    for name, layers, interp in (("3 frozen layers", LAYERS, True), ("1 frozen layer", [{"weight": 1.0, "speed": 10.0,
                                  "direction_deg": 0.0}], True), ("3 frozen layers, no interp.", LAYERS, False)):
        t0 = time.perf_counter()
        atm = hcipy.MultiLayerAtmosphere(hcipy_layers(grid, layers, 1, interp), scintillation=False)
        setup = time.perf_counter() - t0
        atm.evolve_until(0.0)
        hcipy_opd(atm, pupil)

        def run(i):
            for x in instants(args.frames, args.instants, start=i * duration + TS):
                atm.evolve_until(x)
                hcipy_opd(atm, pupil)

        t = median_time(run, args.repeats) / n_inst
        rows["hcipy " + name] = 1e3 * t
        print(f"  HCIPy        {name:28s}: {1e3 * t:8.3f} ms  (setup {setup:.2f} s)")
    print(f"  ratio HCIPy / fastscc_ctrl: 3 layers {rows['hcipy 3 frozen layers'] / rows['3 boiling layers']:.2f} x, "
          f"1 layer {rows['hcipy 1 frozen layer'] / rows['1 frozen layer']:.2f} x, "
          f"HCIPy 3 layers without interpolation / fastscc_ctrl 3 layers "
          f"{rows['hcipy 3 frozen layers, no interp.'] / rows['3 boiling layers']:.2f} x")

    # --- 2. statistics -------------------------------------------------------------------------
    n = args.realisations
    r = np.array(LAGS) * DX
    vk = np.array([von_karman_sf(x) for x in r]) * RAD2
    closed = np.asarray(hcipy.phase_structure_function_von_karman(R0, L0)(
        hcipy.CartesianGrid(hcipy.UnstructuredCoords((r, 0 * r))))) * RAD2
    kolmo = 6.88 * (r / R0) ** (5 / 3) * RAD2
    pkg_atm = [FourierAtmosphere(cfg1, np.random.default_rng(100 + i), duration) for i in range(n)]
    pkg = structure([a.opd(0.0).astype(float) for a in pkg_atm], LAGS)
    pkg_exp = expected_sf(pkg_atm[0], LAGS)
    (lay,) = hcipy_layers(grid, [{"weight": 1.0, "speed": 10.0, "direction_deg": 0.0}], 7, interpolate=False)
    init = []
    for _ in range(n):
        lay.reset(make_independent_realization=True)
        init.append(hcipy_opd(lay, pupil))
    init = structure(init, LAGS)
    ext, step = [], 160 * DX / 10.0  # 160 px of extrusion between samples
    for i in range(args.extruded):
        lay.evolve_until((i + 1) * step + 1e-9)
        ext.append(hcipy_opd(lay, pupil))
    ext = structure(ext, LAGS)
    print(f"\n2. D(r) along x (nm^2 OPD), one frozen layer r0 = {R0} m, L0 = {L0:g} m, mean +- s.e. of {n} screens"
          f" ({args.extruded} HCIPy extruded ones, consecutive, 10 m apart);"
          f" von Karman exact (max |rel. diff| to HCIPy's closed form {np.max(np.abs(vk / closed - 1)):.1e}),"
          " Kolmogorov 6.88 (r/r0)^5/3")
    print("  lag px  r (m)   Kolmogorov  von Karman | fastscc_ctrl (own expect.) | HCIPy FFT start | HCIPy extruded")
    for j, lag in enumerate(LAGS):
        print(f"  {lag:5d} {r[j]:6.4f} {1e18 * kolmo[j]:11.4g} {1e18 * vk[j]:11.4g} | "
              f"{1e18 * pkg[0][j]:9.4g} +- {1e18 * pkg[1][j]:7.2g} ({1e18 * pkg_exp[j]:8.4g}) | "
              f"{1e18 * init[0][j]:9.4g} +- {1e18 * init[1][j]:7.2g} | {1e18 * ext[0][j]:9.4g} +- {1e18 * ext[1][j]:7.2g}")
    print("  ratio to von Karman:")
    for j, lag in enumerate(LAGS):
        print(f"  {lag:5d} px   fastscc_ctrl {pkg[0][j] / vk[j]:.3f} +- {pkg[1][j] / vk[j]:.3f} (own expectation "
              f"{pkg_exp[j] / vk[j]:.3f})   HCIPy FFT {init[0][j] / vk[j]:.3f} +- {init[1][j] / vk[j]:.3f}   "
              f"HCIPy extruded {ext[0][j] / vk[j]:.3f} +- {ext[1][j] / vk[j]:.3f}   (Kolmogorov {kolmo[j] / vk[j]:.3f})")
    far = np.array([vk[-1], von_karman_sf(64 * DX) * RAD2])
    big = [expected_sf(FourierAtmosphere(cfg1, np.random.default_rng(0), duration, s), [LAGS[-1], 64]) / far
           for s in (2, 4, 8)]
    print(f"  fastscc_ctrl expectation / von Karman at {LAGS[-1]} px and 64 px (4 m) on screens of 2, 4, 8 D: "
          + ", ".join(f"{x[0]:.3f} and {x[1]:.3f}" for x in big) + f" (default here: {pkg_atm[0].size} D)")

    # --- 3. temporal sanity --------------------------------------------------------------------
    shift, dt, n_steps = 0.25, TS / 2, 64
    v = shift * DX / dt
    (lay,) = hcipy_layers(grid, [{"weight": 1.0, "speed": v, "direction_deg": 0.0}], 11, interpolate=True)
    pkg1 = FourierAtmosphere(config([{"weight": 1.0, "speed": v, "direction_deg": 0.0}]),
                             np.random.default_rng(11), n_steps * dt)
    h_s, h_frac, p_s = [], [], []
    for j in range(n_steps + 1):
        lay.evolve_until(j * dt)
        c = lay.center[0] / DX
        h_frac.append(abs(c - np.round(c)))
        h_s.append(hcipy_opd(lay, pupil))
        p_s.append(pkg1.opd(j * dt).astype(float))
    h_s, p_s, h_frac = np.array(h_s), np.array(p_s), np.round(np.array(h_frac), 6)
    e = 4  # away from HCIPy's 'nearest' edges
    var_h = np.mean((h_s[1:] - h_s[:-1])[:, e:-e, e:-e] ** 2)
    var_p = np.mean((p_s[1:] - p_s[:-1]) ** 2)
    d_exact = von_karman_sf(shift * DX) * RAD2
    edge = np.mean((h_s[1:] - h_s[:-1])[:, :, -1] ** 2)
    d1 = {f: np.mean([np.mean((s[:, 1:] - s[:, :-1]) ** 2) for s in h_s[h_frac == f]]) for f in (0.0, 0.25, 0.5)}
    print(f"\n3. frozen shift of {shift} px per step ({v:.3f} m/s, dt = {1e3 * dt:g} ms, {n_steps} steps):"
          f" Var[s(t+dt) - s(t)] / von Karman D(v dt):")
    print(f"  fastscc_ctrl (exact Fourier shift) {var_p / d_exact:.3f} (own expectation "
          f"{expected_sf(pkg1, [shift])[0] / d_exact:.3f}); HCIPy (spline order 5) {var_h / d_exact:.3f} "
          f"inside, {edge / d_exact:.3f} on its last column")
    print(f"  HCIPy D(1 px) at sub-pixel offset 0.25 / 0.5 px over that at integer positions: "
          f"{d1[0.25] / d1[0.0]:.3f} / {d1[0.5] / d1[0.0]:.3f}")
    print(f"\ntotal {time.perf_counter() - start:.0f} s")


if __name__ == "__main__":
    main()
