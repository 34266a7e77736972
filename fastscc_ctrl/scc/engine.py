"""The SCC closed-loop engine: the instrument, its calibration, the atmosphere and the frame loop.

:class:`ClosedLoopEngine` holds what every loop of a run shares: the SCC (optics, static
aberrations, DM), its calibration and real-time reconstructor, the atmosphere and
the photon noise; :meth:`ClosedLoopEngine.frame` advances any number of loops
(:class:`ClosedLoopRun`, one controller per sine/cosine pair each) by one frame in lockstep,
over the same atmosphere. The studies (:mod:`fastscc_ctrl.studies`) set up runs on it.

Frame timing (the discrete loop model, :class:`~fastscc_ctrl.loop.Plant`): frame k integrates
the evolving atmosphere over ``[k T, (k+1) T)``; its coefficients give the command u_k, which
reaches the DM at ``(k+1) T + tau`` and stays until the next one. Each frame is split into
``substeps`` equal sub-steps, and once more at the DM update instant, so every segment has
one DM shape (:func:`frame_segments`); the atmosphere is taken at each segment's midpoint and
the image is the duration-weighted sum of the segments' images. At T = 4 ms, tau = 1 ms and 4
sub-steps a frame sees u_{k-2} for 1 ms and u_{k-1} for 3 ms: the exact discrete model
``z^-(1+m) ((1 - a) + a z^-1)`` with m = 0, a = 1/4. An open loop (no controller: the DM stays
flat) has no update instant to split at: its frames take the ``substeps`` equal segments only
(:func:`frame_segments` with ``split=False``), so its images do not depend on the delay.

Random streams (:class:`ClosedLoopEngine`): each is derived from the seed and its purpose alone,
never from what else the run does. The static aberrations and the atmosphere are two children of
``SeedSequence(seed)``; the photon noise of each loop is its own stream, keyed by the seed, the
loop's name and how many loops of that name the engine made before it
(:meth:`ClosedLoopEngine.noise_stream`). So a loop's noise is the same whichever other loops run
beside it, and the open loop of a run is the same for every delay and every list of gains.

Per frame and per run the float32 real-time path runs (:class:`RealTimeReconstructor`):
image -> least-squares coefficients -> one controller per sine/cosine pair (the same
controller for the cosine and the sine, a ``make_state().step()`` per frame:
:class:`~fastscc_ctrl.controllers.FilterState`) -> DM command. Photon noise: Poisson counts
for the star's photo-electrons per frame (:func:`photons_per_frame`), drawn by
:func:`~fastscc_ctrl.scc.photometry.add_photon_noise` from the loop's own stream.

The engine reads its set-up from a configuration object with the fields of
:class:`fastscc_ctrl.studies.closed_loop.SimulationConfig` that it needs: ``scc``,
``plant``, ``substeps``, ``static_aberrations``, ``photon_noise``, ``screen_size``,
``open_loop_frames`` and ``closed_loop_frames``.
"""

import collections
import contextlib
import math
import time
import zlib

import numpy as np

from .._threads import check_threads, n_threads, parallel_map
from .aberrations import FrozenFlowScreen, static_aberrations
from .atmosphere import make_atmosphere_model
from .calibration import calibrate
from .contrast import contrast_annular, photon_noise_limit
from .optics import pupil_support
from .photometry import add_photon_noise
from .system import SCCSystem

__all__ = ["ClosedLoopEngine", "ClosedLoopRun", "frame_segments", "make_atmosphere", "progress_bar"]


def frame_segments(plant, substeps, split=True):
    """Segments of one frame with one DM shape each (module docstring).

    Parameters
    ----------
    plant : Plant
        Frame period T and loop delay tau.
    substeps : int
        Equal sub-steps per frame.
    split : bool
        Split the frame at the DM update instant too (a loop); False: the equal sub-steps only
        (an open loop, whose DM never changes).

    Returns
    -------
    mid : ndarray
        Segment midpoints from the frame start (s).
    weight : ndarray
        Durations / T (sum 1).
    lag : ndarray of int
        The DM holds u_{k - lag} during that segment of frame k:
        ``lag = 1 - floor((mid - tau) / T)`` (the latest u_j with (j + 1) T + tau <= t).
    """
    ts, delay = plant.ts, plant.delay
    edges = np.linspace(0.0, ts, substeps + 1)
    cut = math.fmod(delay, ts)
    if split and cut > 1e-12 * ts and np.min(np.abs(edges - cut)) > 1e-12 * ts:
        edges = np.sort(np.r_[edges, cut])
    mid = 0.5 * (edges[1:] + edges[:-1])
    lag = 1 - np.floor((mid - delay) / ts).astype(int)
    return mid, np.diff(edges) / ts, lag


class ClosedLoopRun:
    """State of one loop: controller states (cosine and sine), DM history, accumulators.

    Parameters
    ----------
    name : str
        The run's name (a key of the results).
    controller : LinearController or None
        One controller per sine/cosine pair (pair layout or broadcast); None: the open loop.
    system : SCCSystem
        The instrument (its pupil size sizes the DM history).
    rt : RealTimeReconstructor
        The run's real-time path (image -> coefficients, commands -> DM).
    n_lag : int
        Commands the DM history holds (the longest lag of :func:`frame_segments`).
    n_det : int
        Detector side (pixels) of the exposure accumulators.
    record : int
        Frames of coefficients to keep (``coeffs``, float32).
    rng : numpy.random.Generator
        The loop's own photon-noise stream (:meth:`ClosedLoopEngine.noise_stream`).
    """

    def __init__(self, name, controller, system, rt, n_lag, n_det, record, rng):
        self.name = name
        self.rng = rng
        self.rt = rt
        self.cos_state = None if controller is None else controller.make_state()
        self.sin_state = None if controller is None else controller.make_state()
        self.controller = controller
        self.last_u = None  # the controller's output of the last frame (coefficient units)
        n = system.config.n_pupil
        # DM OPD of u_{k-1}, u_{k-2}, ...: index j holds the command of lag j + 1.
        self.dm_opd = [np.zeros((n, n)) for _ in range(n_lag)]
        self.sum_noisy = np.zeros((n_det, n_det))
        self.sum_clean = np.zeros((n_det, n_det))
        self.coeffs = np.zeros((record, rt.n_modes), np.float32)
        self.commands = None  # set to an array like coeffs to record the controller's outputs
        self.contrast_t = []
        self.annular_t = []
        self.limit_t = []


def make_atmosphere(config, rng, duration=None):
    """The run's atmosphere, long enough not to repeat during ``duration`` seconds.

    The paper's frozen-flow screen (``atmosphere.model = "frozen"``), or the layers, XAO
    residual or phase cube of :mod:`fastscc_ctrl.scc.atmosphere`.

    Parameters
    ----------
    config : SimulationConfig
        Its ``scc`` (wind speed, diameter, frame time), ``atmosphere``, ``screen_size`` (0: the
        smallest power of two of pupil diameters that the run does not cross) and loop lengths.
    rng : numpy.random.Generator
        The atmosphere's random stream.
    duration : float, optional
        Seconds of wind; default the open and closed loops of ``config``.

    Returns
    -------
    FrozenFlowScreen, FourierAtmosphere or CubeAtmosphere

    Raises
    ------
    ValueError
        The run needs more than the largest screen (64 pupil diameters) or the cube holds.
    """
    c = config.scc
    if duration is None:
        duration = (config.open_loop_frames + config.closed_loop_frames + 1) * c.frame_time
    if config.atmosphere.model != "frozen":
        return make_atmosphere_model(config, rng, duration, config.screen_size)
    size = config.screen_size
    if size == 0:
        crossing = c.wind_speed * duration / c.diameter
        if crossing + 1 >= 64:
            raise ValueError(f"the run needs {duration:.1f} s of frozen flow at wind_speed = {c.wind_speed:g} m/s, "
                             f"{crossing:.1f} pupil diameters, but the largest screen (64 diameters) repeats "
                             f"after {64 * c.diameter / c.wind_speed:.1f} s: shorten the run or lower wind_speed")
        size = 2
        while size <= crossing + 1:
            size *= 2
    return FrozenFlowScreen(c, rng, screen_size=size, dtype=np.float32)


def progress_bar(progress, total, desc):
    """Progress over frames on stderr (:func:`fastscc_ctrl._progress.progress_bar`: a tqdm bar on
    a terminal, a line every 30 s in a log), or a null context without ``progress``.

    Parameters
    ----------
    progress : bool
        Whether to show it.
    total : int
        Frames to come.
    desc : str
        Its label.

    Returns
    -------
    context manager
        Yields the bar (``update(n)``), or None.
    """
    if not progress:
        return contextlib.nullcontext(None)
    from .._progress import progress_bar as bar

    return bar(total, desc, "frame")


class ClosedLoopEngine:
    """The instrument, its calibration, the atmosphere and the frame loop shared by all runs.

    Parameters
    ----------
    config : SimulationConfig
        The set-up (module docstring: the fields the engine reads).
    seed : int
        Seed (>= 0) of the independent streams of the module docstring: the static
        aberrations, the atmosphere and each loop's photon noise.
    duration : float, optional
        Seconds of atmosphere the runs will need (default: the open and closed loops of
        ``config``).
    threads : int, optional
        Threads (>= 1) for what the loops of a frame do apart, and for the calibration's probe
        images: the images of every segment of every loop, each loop's photon noise and its
        reconstruction (:func:`fastscc_ctrl._threads.parallel_map`; every result is the same
        for any number of threads); also the system's :attr:`OpticalTrain.threads`, which the
        noise law's and the calibration's batches use. Default
        :func:`fastscc_ctrl._threads.n_threads` (the CPUs, or ``OMP_NUM_THREADS`` where set).
        Meant to run with BLAS on one thread (``threadpoolctl``), as the studies do.

    Attributes
    ----------
    threads : int
        The threads a frame's loops are shared among: ``threads``, or 1 where a frame is too
        small to share (:meth:`OpticalTrain.useful_threads`).
    """

    def __init__(self, config, seed, duration=None, threads=None):
        self.prof = dict.fromkeys(("calibration", "atmosphere", "optics", "photon_noise", "real_time",
                                   "contrast", "gain_maps", "other"), 0.0)
        c = config.scc
        self.config = config
        threads = n_threads() if threads is None else check_threads(threads)
        self.ts = c.frame_time
        ss = np.random.SeedSequence(seed)
        # the first two children of the seed; the third is the root of the loops' noise streams
        rng_static, rng_atm = (np.random.default_rng(s) for s in ss.spawn(2))
        self._noise_root = ss.spawn(1)[0]
        self._made = collections.Counter()  # loops made so far, by name
        self.images_computed = 0
        # the atmosphere first (independent random stream): a run too long for the screen
        # is refused before the calibration's work
        t0 = time.perf_counter()
        self.atm = make_atmosphere(config, rng_atm, duration)
        # what the runs of an adaptive scenario change during a run (fastscc_ctrl.studies.adaptive): the
        # screen's time (a wind-speed change is a time warp of frozen flow) and the flux
        self.atm_time = None
        self.photon_scale = 1.0
        self.prof["atmosphere"] += time.perf_counter() - t0
        t0 = time.perf_counter()
        if config.static_aberrations:
            opd0, amp0 = static_aberrations(c, pupil_support(c), rng_static)
            self.system = SCCSystem(c, opd0, amp0, threads=threads)
        else:
            self.system = SCCSystem(c, threads=threads)
        self.threads = self.system.optics.useful_threads(threads)
        self.mean_image = None
        if c.reconstructor == "map":
            # the open loop's long exposure, whose photon noise the MAP reconstructor weighs: the
            # noiseless images of 8 instants spread over the open-loop window
            times = np.arange(8) * (config.open_loop_frames * c.frame_time / 8)
            self.mean_image = np.mean([self.system.image(None, self.atm.opd(t)) for t in times], axis=0)
        self.recon = calibrate(self.system, mean_image=self.mean_image,
                               atmosphere=None if config.atmosphere.model == "frozen" else self.atm)
        self.prof["calibration"] = time.perf_counter() - t0
        self.mid, self.weight, self.lag = frame_segments(config.plant, config.substeps)
        self.mid_open, self.weight_open, _ = frame_segments(config.plant, config.substeps, split=False)
        # fraction of a loop's frame exposed to the command of lag l (index l; index 0 unused = 0)
        self.lag_weights = np.bincount(self.lag, weights=self.weight)
        self.n_lag = int(self.lag.max())
        sys_ = self.system
        self.static = sys_.static_opd if sys_.static_opd is not None else np.zeros((c.n_pupil,) * 2)
        self.modes = sys_.modes
        self.n_det = sys_.optics.n_det

    def new_run(self, name, controller, rt, record):
        """A run starting from a flat DM.

        Parameters
        ----------
        name, controller, rt, record
            As for :class:`ClosedLoopRun`.

        Returns
        -------
        ClosedLoopRun
            With its own photon-noise stream (:meth:`noise_stream`).
        """
        return ClosedLoopRun(name, controller, self.system, rt, self.n_lag, self.n_det, record,
                             self.noise_stream(name))

    def noise_stream(self, name):
        """The photon-noise stream of the next loop called ``name``.

        Keyed by (seed, name, occurrence): the third child of ``SeedSequence(seed)`` spawns it
        with the spawn key ``(crc32(name), i)``, ``i`` the loops of that name made before
        (0 for the first; the open loop of the telemetry and the one beside the closed loops
        are two occurrences). Independent of every other loop and parameter of the run.

        Parameters
        ----------
        name : str
            The loop's name.

        Returns
        -------
        numpy.random.Generator
        """
        i = self._made[name]
        self._made[name] += 1
        root = self._noise_root
        key = (*root.spawn_key, zlib.crc32(name.encode()), i)
        return np.random.default_rng(np.random.SeedSequence(root.entropy, spawn_key=key))

    def frame(self, runs, k):
        """Advance every run by frame k: image, noise, real-time path, controller, DM.

        Parameters
        ----------
        runs : list of ClosedLoopRun
            The loops, advanced in lockstep over the same atmosphere.
        k : int
            Frame index from the start of the atmosphere (t = k T).

        Returns
        -------
        clean, noisy : ndarray (n_runs, n_det, n_det)
            The noiseless and the noisy frames.
        coefficients : list of ndarray
            Each run's measured coefficients of the frame.
        """
        system, modes = self.system, self.modes
        t1 = time.perf_counter()
        # the segments of a loop (split at the DM update) and of an open loop (module docstring)
        segs = [(self.mid_open, self.weight_open) if r.controller is None else (self.mid, self.weight) for r in runs]
        screen = self._screens([k], {float(m) for mid, _ in segs for m in mid})[0]
        t2 = time.perf_counter()
        opd = []
        for r, (mid, _) in zip(runs, segs):
            if r.controller is None:
                opd += [screen[float(m)] for m in mid]
            else:
                opd += [screen[float(m)] + r.dm_opd[self.lag[j] - 1] for j, m in enumerate(mid)]
        imgs = system.optics.image(np.stack(opd), system.static_amplitude)
        self.images_computed += len(opd)
        clean = np.empty((len(runs), self.n_det, self.n_det))
        start = 0
        for i, (mid, weight) in enumerate(segs):
            clean[i] = np.tensordot(weight, imgs[start:start + mid.size], axes=([0], [0]))
            start += mid.size
        t3 = time.perf_counter()
        if self.config.photon_noise:
            noisy = np.stack(parallel_map(lambda i: add_photon_noise(clean[i], self._n_ph(), runs[i].rng),
                                          range(len(runs)), self.threads))
        else:
            noisy = clean
        t4 = time.perf_counter()
        out = parallel_map(lambda i: runs[i].rt.coefficients(noisy[i].astype(np.float32)), range(len(runs)),
                           self.threads)
        for r, y in zip(runs, out):
            if r.controller is not None:
                yc, ys = modes.split_pairs(y)
                r.last_u = modes.join_pairs(r.cos_state.step(yc), r.sin_state.step(ys))
                cmd = r.rt.command(r.last_u)
                r.dm_opd.insert(0, system.dm.opd(cmd))
                r.dm_opd.pop()
        t5 = time.perf_counter()
        self._stage_times(t1, t2, t3, t4, t5)
        return clean, noisy, out

    def open_loop_frames(self, runs, first_frame, n):
        """Frames ``first_frame`` .. ``first_frame + n - 1`` of open loops at once.

        No frame of an open loop depends on the one before (its DM stays flat), so the block's
        images are shared among the engine's threads together, the photon noise is drawn frame
        after frame from each loop's stream, and the reconstructions of all the block's frames
        are shared again: the same numbers as ``n`` calls of :meth:`frame`, in less time.

        Parameters
        ----------
        runs : list of ClosedLoopRun
            Open loops (no controller).
        first_frame : int
            Index of the first frame (t = first_frame T).
        n : int
            Frames (>= 1).

        Returns
        -------
        clean, noisy : ndarray (n, n_runs, n_det, n_det)
            The noiseless and the noisy frames.
        coefficients : list of list of ndarray
            Per frame, each run's measured coefficients.
        """
        if not runs or any(r.controller is not None for r in runs):
            raise ValueError("open_loop_frames takes one or more open loops (no controller); use frame for a loop")
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 1:
            raise ValueError(f"n must be an integer >= 1 (frames), got {n!r}")
        system = self.system
        mid, weight = self.mid_open, self.weight_open
        t1 = time.perf_counter()
        screens = self._screens(range(first_frame, first_frame + n), mid)
        t2 = time.perf_counter()
        opd = [screen[float(m)] for screen in screens for _ in runs for m in mid]
        imgs = system.optics.image(np.stack(opd), system.static_amplitude)
        self.images_computed += len(opd)
        clean = np.empty((n, len(runs), self.n_det, self.n_det))
        for i in range(n):
            for j in range(len(runs)):
                start = (i * len(runs) + j) * mid.size
                clean[i, j] = np.tensordot(weight, imgs[start:start + mid.size], axes=([0], [0]))
        t3 = time.perf_counter()
        if self.config.photon_noise:
            noisy = np.empty_like(clean)

            def draw(j):  # a loop's stream, frame after frame
                for i in range(n):
                    noisy[i, j] = add_photon_noise(clean[i, j], self._n_ph(), runs[j].rng)

            parallel_map(draw, range(len(runs)), self.threads)
        else:
            noisy = clean
        t4 = time.perf_counter()
        pairs = [(i, j) for i in range(n) for j in range(len(runs))]
        ys = parallel_map(lambda ij: runs[ij[1]].rt.coefficients(noisy[ij].astype(np.float32)), pairs, self.threads)
        out = [ys[i * len(runs):(i + 1) * len(runs)] for i in range(n)]
        t5 = time.perf_counter()
        self._stage_times(t1, t2, t3, t4, t5)
        return clean, noisy, out

    def open_loop_blocks(self, runs, first_frame, n):
        """Frames ``first_frame`` .. ``first_frame + n - 1`` of open loops, a block at a time.

        Blocks of ``4 * threads`` frames (the last one shorter) of :meth:`open_loop_frames`:
        enough frames to keep the threads busy, few enough images to stay small.

        Parameters
        ----------
        runs : list of ClosedLoopRun
            Open loops (no controller).
        first_frame : int
            Index of the first frame.
        n : int
            Frames in all (>= 0).

        Yields
        ------
        k : int
            The block's first frame.
        clean, noisy, coefficients
            As :meth:`open_loop_frames` returns them for the block.
        """
        block = 4 * self.threads
        for k in range(first_frame, first_frame + n, block):
            yield (k, *self.open_loop_frames(runs, k, min(block, first_frame + n - k)))

    def _stage_times(self, t1, t2, t3, t4, t5):
        """Add a frame's (or a block's) stage times to ``prof``: atmosphere, optics, photon
        noise, real time (the intervals between the five instants)."""
        for key, a, b in (("atmosphere", t1, t2), ("optics", t2, t3), ("photon_noise", t3, t4), ("real_time", t4, t5)):
            self.prof[key] += b - a

    def _screens(self, frames, mids):
        """The atmosphere (plus the static OPD) of each of ``frames`` at the segment midpoints
        ``mids`` (from the frame's start): per frame {midpoint: OPD}. Computed in time order, or
        on the engine's threads where the atmosphere allows it (``concurrent_opd``)."""
        mids = sorted(float(m) for m in mids)
        t = [k * self.ts + m for k in frames for m in mids]
        if self.atm_time is not None:
            t = [self.atm_time(x) for x in t]
        threads = self.threads if getattr(self.atm, "concurrent_opd", False) else 1
        opd = parallel_map(lambda x: self.atm.opd(x) + self.static, t, threads)
        return [dict(zip(mids, opd[i:i + len(mids)])) for i in range(0, len(opd), len(mids))]

    def _n_ph(self):
        """Photo-electrons per frame now (the flux of an adaptive scenario may change)."""
        return self.system.n_photons * self.photon_scale

    def closed_loops(self, runs, first_frame, n, samples, progress, desc, after=None):
        """Run ``runs`` in lockstep, accumulating each run's exposure.

        Parameters
        ----------
        runs : list of ClosedLoopRun
        first_frame : int
            Index of the first frame (t = first_frame T).
        n : int
            Frames to run.
        samples : set of int
            Frame counts (1 .. n) after which each run's exposure is sampled (contrast,
            annular contrast, photon-noise limit).
        progress : bool
            A progress bar on stderr.
        desc : str
            Its label.
        after : (int, callable), optional
            ``(every, fn)``: ``fn(done)`` after every ``every`` frames (``done`` frames so far),
            between two frames (e.g. new gains loaded into a run's filters).

        Returns
        -------
        None
        """
        with progress_bar(progress, n, desc) as bar:
            for i in range(n):
                clean, noisy, ys = self.frame(runs, first_frame + i)
                self.accumulate(runs, i, clean, noisy, ys, i + 1 in samples)
                if after is not None and (i + 1) % after[0] == 0:
                    after[1](i + 1)
                if bar is not None:
                    bar.update(1)

    def accumulate(self, runs, i, clean, noisy, ys, sample):
        """Add frame i of the closed-loop window to each run's exposure (and sample it).

        Parameters
        ----------
        runs : list of ClosedLoopRun
        i : int
            Frame index within the window (0-based).
        clean, noisy : ndarray (n_runs, n_det, n_det)
            The frame's images (:meth:`frame`).
        ys : list of ndarray
            Each run's coefficients of the frame.
        sample : bool
            Sample each run's exposure after this frame.

        Returns
        -------
        None
        """
        t0 = time.perf_counter()
        system = self.system
        dh, peak, u_det = system.dark_hole(), system.psf_peak, system.optics.u_det
        for j, r in enumerate(runs):
            r.sum_clean += clean[j]
            r.sum_noisy += noisy[j]
            r.coeffs[i] = ys[j]
            if r.commands is not None and r.last_u is not None:
                r.commands[i] = r.last_u
            if sample:
                img = r.sum_noisy / (i + 1)
                r.contrast_t.append(system.contrast(img))
                r.annular_t.append(contrast_annular(img, u_det, peak, dh))
                r.limit_t.append(photon_noise_limit(r.sum_clean / (i + 1), peak, dh, (i + 1) * system.n_photons))
        self.prof["contrast"] += time.perf_counter() - t0
