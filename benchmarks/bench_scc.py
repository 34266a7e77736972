"""One SCC frame (DM update, propagation, detector): this package against HCIPy.

Same optical train and grids in both: 128-px pupil, prolate APLC apodizer, SCC mask of
2.5 lambda/D radius sampled at 16 px per lambda/D, Lyot stop with the pinhole at 1.6 D,
detector at 2 px per lambda/D out to 22 lambda/D, 32 x 32 Gaussian-influence DM.
HCIPy "idiomatic": DeformableMirror + FraunhoferPropagator on a pupil grid that covers
the pinhole (the semi-analytic Lyot steps written with its propagators), complex128,
one DM + Fraunhofer forward/backward/forward chain per frame. Prints the median time per
frame of each and the ratio. Both sides run their matrix products through the same
OpenBLAS: on a loaded machine its spinning threads can inflate both times by ~100x;
``OPENBLAS_NUM_THREADS=1`` then gives stable numbers for both.

Then the real-time reconstruction (image -> coefficients -> integrator -> DM command, float32)
on the default sensing grid (8 px per lambda/D, 352^2 detector, half dark hole, the tuned
SVD cutoff of ``SCCConfig``, full rank): median of
``--rt-frames`` calls against the paper's estimate (two FFTs 350 us + matrix-vector
product < 500 us, section 3.2.1) and the 300 us goal, beside the float64 reference route
(:meth:`Reconstructor.coefficients` then :meth:`Reconstructor.dm_command`).

Then a closed-loop frame of the paper's configuration (``sims/configs/paper.toml``: the open
loop and five integrator loops over the same atmosphere, 11 images, six photon-noise draws and
reconstructions, BLAS on one thread as ``simulate`` runs it), its loops on one thread against
shared among the threads of :func:`fastscc_ctrl._threads.n_threads`, with the frames' results
compared to the bit. With ``--simulate``, the whole paper run (``simulate``, as ``fastscc-ctrl
simulate sims/configs/paper.toml`` does) on one thread and on all, back to back (~2.5 minutes),
and the floor its images set on this machine: the images it computes times a frame's
multiply-adds, over the rate of the detector's matrix product on one thread and on all.

Usage::

    python benchmarks/bench_scc.py [--frames 50] [--sampling 2] [--rt-frames 1000] [--threads N]
                                   [--loop-frames 20] [--simulate]

``--threads`` limits the BLAS threads (threadpoolctl) for the imaging and real-time parts; the
real-time path is also printed with one thread.
"""

import argparse
import itertools
import time
from pathlib import Path

import hcipy
import numpy as np
from threadpoolctl import threadpool_limits

from fastscc_ctrl._threads import n_threads, parallel_map
from fastscc_ctrl.controllers import Integrator
from fastscc_ctrl.scc import SCCConfig, SCCSystem, calibrate
from fastscc_ctrl.scc.engine import ClosedLoopEngine
from fastscc_ctrl.scc.optics import OpticalTrain
from fastscc_ctrl.studies.closed_loop import SimulationConfig, simulate

PAPER = Path(__file__).resolve().parents[1] / "sims" / "configs" / "paper.toml"


def median_ms(func, n):
    func()
    t = []
    for _ in range(n):
        t0 = time.perf_counter()
        func()
        t.append(time.perf_counter() - t0)
    return 1e3 * float(np.median(t))


def hcipy_frame_factory(system):
    ot = system.optics
    cfg = system.config
    n = cfg.n_pupil
    dx = 1 / n
    nx = int(round((ot.x_pinhole[-1] - ot.x[0]) / dx)) + 1
    grid = hcipy.CartesianGrid(hcipy.RegularCoords([dx, dx], [nx, n], [ot.x[0], ot.x[0]]))
    apod = np.zeros((n, nx))
    apod[:, :n] = ot.apodizer * system.static_amplitude
    static = np.zeros((n, nx))
    static[:, :n] = system.static_opd
    pitch = 1 / cfg.n_actuators
    sigma = pitch / np.sqrt(-2 * np.log(cfg.actuator_coupling))
    act_grid = hcipy.make_uniform_grid([cfg.n_actuators] * 2, [1, 1])
    pokes = hcipy.make_gaussian_pokes(grid, act_grid, sigma)
    dm = hcipy.DeformableMirror(pokes)
    # This package divides each influence function by its lattice sum (unit DC gain).
    lattice = np.exp(np.log(cfg.actuator_coupling) * np.arange(-20, 21) ** 2).sum() ** 2
    q = cfg.fpm_sampling
    nf = ot.fpm_u.size
    fgrid = hcipy.CartesianGrid(hcipy.RegularCoords([1 / q, 1 / q], [nf, nf], [ot.fpm_u[0]] * 2))
    t = ot._mats[0]["t_minus_1"].astype(complex).ravel()
    prop_f = hcipy.FraunhoferPropagator(grid, fgrid)
    stop = hcipy.make_circular_aperture(cfg.lyot_diameter)(grid) + hcipy.make_circular_aperture(
        cfg.pinhole_diameter, center=[ot.pinhole_separation, 0.0])(grid)
    s = cfg.detector_sampling
    nd = ot.n_det
    dgrid = hcipy.CartesianGrid(hcipy.RegularCoords([1 / s, 1 / s], [nd, nd], [ot.u_det[0]] * 2))
    prop_d = hcipy.FraunhoferPropagator(grid, dgrid)
    lam = cfg.wavelength
    phase0 = hcipy.Field((2 * np.pi / lam * static).ravel(), grid)
    amp = hcipy.Field(apod.ravel(), grid)

    def frame(command):
        # DM surface in HCIPy is half the OPD (reflection); commands here are OPD.
        dm.actuators = command.ravel() / 2 / lattice
        wf = hcipy.Wavefront(amp * np.exp(1j * phase0), wavelength=lam)
        wf = dm.forward(wf)
        wf.wavelength = 1.0  # grids are in D and lambda/D
        foc = prop_f.forward(wf)
        foc.electric_field *= t
        lyot = prop_f.backward(foc)
        lyot.electric_field += wf.electric_field
        lyot.electric_field *= stop
        return prop_d.forward(lyot).power

    return frame


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=50)
    p.add_argument("--sampling", type=int, default=2, help="detector px per lambda/D (imaging only below 4)")
    p.add_argument("--rt-frames", type=int, default=1000, help="frames for the real-time latency median")
    p.add_argument("--threads", type=int, default=None, help="BLAS threads for the imaging and real-time parts "
                   "(default: all)")
    p.add_argument("--loop-frames", type=int, default=20, help="closed-loop frames timed per thread count")
    p.add_argument("--simulate", action="store_true", help="also the whole paper run, one thread against all")
    args = p.parse_args()
    if args.threads is not None:
        threadpool_limits(limits=args.threads, user_api="blas")
    image_and_real_time(args)
    with threadpool_limits(limits=1, user_api="blas"):
        closed_loop_frames(args.loop_frames)
        if args.simulate:
            whole_run()


def closed_loop_frames(n_frames):
    """The paper's six loops, a frame at a time: one thread against all (module docstring)."""
    config = SimulationConfig.from_toml(PAPER)
    n = n_threads()
    times, results = {}, {}
    for threads in (1, n):
        eng = ClosedLoopEngine(config, 1, threads=threads)
        rt = eng.recon.real_time()
        runs = [eng.new_run("open_loop", None, rt, 1)] + [
            eng.new_run(f"g{g:g}", Integrator(np.full(eng.modes.pair_shape, g)), rt, 1) for g in (0.2, 0.4, 0.6, 0.8, 1.1)]
        eng.frame(runs, 0)  # warm-up
        t0 = time.perf_counter()
        out = [eng.frame(runs, k) for k in range(1, 1 + n_frames)]
        times[threads] = (time.perf_counter() - t0) / n_frames
        results[threads] = out
    same = all(np.array_equal(a, b) for fa, fb in zip(results[1], results[n]) for a, b in
               zip((fa[0], fa[1], *fa[2]), (fb[0], fb[1], *fb[2])))
    print(f"closed-loop frame, paper configuration (6 loops, {eng.images_computed // (n_frames + 1)} images; "
          f"BLAS on one thread; {n_frames} frames): 1 thread {times[1] * 1e3:.1f} ms, {n} threads "
          f"{times[n] * 1e3:.1f} ms ({times[1] / times[n]:.2f}x); images, noise and coefficients equal to the bit: "
          f"{'yes' if same else 'NO'}")


def product_rate(threads, seconds=1.0):
    """Complex64 multiply-adds per second of the detector's product (352 x 138 by 138 x 352,
    BLAS on one thread) run on ``threads`` threads at once, as the engine runs its images."""
    rng = np.random.default_rng(0)
    a = (rng.standard_normal((352, 138)) + 1j * rng.standard_normal((352, 138))).astype(np.complex64)
    b = (rng.standard_normal((138, 352)) + 1j * rng.standard_normal((138, 352))).astype(np.complex64)
    out = np.empty((threads, a.shape[0], b.shape[1]), np.complex64)  # a product's output per thread
    reps = 20

    def run(i):
        for _ in range(reps):
            np.matmul(a, b, out=out[i])

    parallel_map(run, range(threads), threads)  # warm-up
    n, t0 = 0, time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        parallel_map(run, range(threads), threads)
        n += threads * reps
    return n * a.shape[0] * a.shape[1] * b.shape[1] / (time.perf_counter() - t0)


def whole_run():
    """``simulate`` of the paper's configuration, one thread against all, back to back, and the
    floor its images set: their count times a frame's multiply-adds over the machine's rate."""
    config = SimulationConfig.from_toml(PAPER)
    n = n_threads()
    walls, contrasts = {}, {}
    calls = itertools.count()
    frame = OpticalTrain._frame

    def counted(self, *args):
        next(calls)
        return frame(self, *args)

    for threads in (1, n):
        OpticalTrain._frame = counted if threads == 1 else frame
        t0 = time.perf_counter()
        summary, _ = simulate(config, seed=1, threads=threads)
        walls[threads] = time.perf_counter() - t0
        contrasts[threads] = summary["contrast_dh"]
    OpticalTrain._frame = frame
    images = next(calls)
    print(f"simulate sims/configs/paper.toml: 1 thread {walls[1]:.1f} s, {n} threads {walls[n]:.1f} s "
          f"({walls[1] / walls[n]:.2f}x); the same contrasts: {'yes' if contrasts[1] == contrasts[n] else 'NO'}")
    macs = SCCSystem(config.scc).optics.macs_per_frame
    rates = {t: product_rate(t) for t in (1, n)}
    print(f"  its {images:,} images x {macs / 1e6:.1f} M complex multiply-adds; the detector product runs at "
          f"{rates[1] / 1e9:.1f} G/s on 1 thread, {rates[n] / 1e9:.1f} G/s on {n} ({rates[n] / rates[1]:.2f}x): "
          f"the images alone need {images * macs / rates[1]:.1f} s / {images * macs / rates[n]:.1f} s at that rate")


def image_and_real_time(args):
    """One frame against HCIPy's, then the real-time path (module docstring)."""
    cfg = SCCConfig(detector_sampling=args.sampling)
    rng = np.random.default_rng(1)
    system = SCCSystem.with_static_aberrations(cfg, rng)
    command = 2e-9 * rng.standard_normal((cfg.n_actuators, cfg.n_actuators))
    hframe = hcipy_frame_factory(system)
    mine = system.image(command)
    theirs = np.asarray(hframe(command)).reshape(mine.shape) / (system.optics.pupil.sum() / cfg.n_pupil**2)
    diff = np.abs(mine - theirs).max() / mine.max()
    t_mine = median_ms(lambda: system.image(command), args.frames)
    t_hcipy = median_ms(lambda: hframe(command), args.frames)
    print(f"grid: {cfg.n_pupil} px pupil, {args.sampling} px per lambda/D, {system.optics.n_det}^2 detector")
    print(f"max |difference| / image peak: {diff:.2e} (complex64 here, complex128 in HCIPy)")
    print(f"fastscc_ctrl.scc : {t_mine:8.3f} ms per frame (median of {args.frames})")
    print(f"HCIPy            : {t_hcipy:8.3f} ms per frame")
    print(f"speed-up         : {t_hcipy / t_mine:8.2f} x")

    sensing = SCCSystem.with_static_aberrations(SCCConfig(), np.random.default_rng(1))
    recon = calibrate(sensing)
    rt = recon.real_time()
    img = sensing.image()
    img32 = img.astype(np.float32)
    ref = recon.dm_command(recon.coefficients(img))
    err = np.abs(rt(img32) - ref).max() / np.abs(ref).max()
    gains = np.full(rt.n_modes, 0.5, dtype=np.float32)
    state = np.zeros(rt.n_modes, dtype=np.float32)

    def rtc_frame():
        # what an RTC runs per frame: coefficients, one integrator step per mode, DM command
        state[:] += gains * rt.coefficients(img32)
        return rt.command(state)

    t_sense = 1e3 * median_ms(lambda: rt.sensor.interleaved_vector(img32), args.rt_frames)
    t_coef = 1e3 * median_ms(lambda: rt.coefficients(img32), args.rt_frames)
    t_rt = 1e3 * median_ms(rtc_frame, args.rt_frames)
    with threadpool_limits(limits=1, user_api="blas"):
        t_rt1 = 1e3 * median_ms(rtc_frame, args.rt_frames)
    t_ref = 1e3 * median_ms(lambda: recon.dm_command(recon.coefficients(img)), max(args.rt_frames // 10, 1))
    print(f"real-time reconstruction ({sensing.optics.n_det}^2 image -> {recon.modes.patterns.shape[-1]}^2 "
          f"command, SVD cutoff {sensing.config.svd_cutoff:g}: {recon.n_kept} of {int(recon.modes.active.sum())} "
          f"active modes kept, {2 * rt.sensor.n_points} I_- values):")
    print(f"  I_- (side-lobe DFT): {t_sense:8.1f} us")
    print(f"  + coefficients     : {t_coef:8.1f} us")
    print(f"  whole frame float32: {t_rt:8.1f} us (median of {args.rt_frames}; with the integrator step and the "
          f"DM synthesis); max |diff| / max |ref| {err:.1e}")
    print(f"  same, 1 BLAS thread: {t_rt1:8.1f} us")
    print(f"  reference float64  : {t_ref:8.1f} us   ratio {t_ref / t_rt:.2f} x")
    print("  paper's estimate   :    850.0 us (two FFTs 350 us + matrix-vector product < 500 us); goal <= 300 us")


if __name__ == "__main__":
    main()
