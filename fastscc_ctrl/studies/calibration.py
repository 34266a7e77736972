"""The paper's figure 4 experiment: calibrate, correct the static aberration once, compare.

Daytime calibration, no photon noise (section 3.1): fringe visibility and pinhole-to-pupil
intensity ratio of the SCC, calibration, one correction of the static aberration; the
same DM command imaged with the pinhole blocked; the whole procedure repeated with the
opaque (amplitude) mask of the same radius.
"""

import time

import numpy as np

from .._threads import n_threads
from ..scc.calibration import calibrate, noise_to_dm
from ..scc.contrast import contrast_annular, contrast_curve
from ..scc.sensing import fringe_visibility
from ..scc.system import SCCSystem

__all__ = ["figure4_experiment", "median_time"]


def median_time(func, n):
    """Median wall time (s) of ``n`` calls of ``func()`` after one warm-up call.

    Parameters
    ----------
    func : callable
    n : int

    Returns
    -------
    float
    """
    func()
    times = np.empty(n)
    for i in range(n):
        t0 = time.perf_counter()
        func()
        times[i] = time.perf_counter() - t0
    return float(np.median(times))


def figure4_experiment(config, rng, n_timing=1000, progress=None):
    """Run the figure 4 experiment.

    Parameters
    ----------
    config : SCCConfig
        Instrument; ``fpm`` is forced to ``"scc"`` for the main run and ``"opaque"`` for
        the comparison.
    rng : numpy.random.Generator
        Draws the static aberrations.
    n_timing : int
        Frames for the median latency of the real-time path.
    progress : callable, optional
        Called as ``progress(stage, done, total)`` during the two calibrations (probe images
        recorded) and once at the start of the timing stage.

    Returns
    -------
    summary : dict
        The ``--json`` keys of ``fastscc-ctrl calibrate`` plus a few extras.
    data : dict
        Images, contrast curves and the two systems, for the report.
    """
    # The matrices of a frame are small (<= 352 x 128): BLAS threads only spin, and on a busy
    # machine they made the calibration 13-20x slower, the more so for small pupils (n_pupil =
    # 64 slower than 128); see benchmarks/bench_scc.py and studies.closed_loop.simulate. The
    # probe images are shared among threads of the package's own instead (the same images).
    from threadpoolctl import threadpool_limits

    with threadpool_limits(limits=1, user_api="blas"):
        return _figure4(config, rng, n_timing, progress or (lambda stage, done, total: None))


def _figure4(config, rng, n_timing, step):
    base = SCCSystem.with_static_aberrations(config, rng, threads=n_threads())  # the probe batches on threads
    scc = base if config.fpm == "scc" else base.variant(fpm="scc")
    opaque = scc.variant(fpm="opaque")
    before = scc.image()
    ph, pu = scc.lyot_intensities()
    recon = calibrate(scc, progress=lambda done, total: step("calibration, SCC mask", done, total))
    command = recon.dm_command(recon.coefficients(before))
    after = scc.image(command)
    after_blocked = scc.image(command, pinhole=False)
    before_blocked = scc.image(pinhole=False)

    before_op = opaque.image()
    recon_op = calibrate(opaque, progress=lambda done, total: step("calibration, opaque mask", done, total))
    command_op = recon_op.dm_command(recon_op.coefficients(before_op))
    after_op = opaque.image(command_op)
    after_op_blocked = opaque.image(command_op, pinhole=False)

    step("timing", 0, 1)
    frame_s = median_time(lambda: scc.image(command), 20)
    rt = recon.real_time()
    img32 = before.astype(np.float32)
    reconstruct_s = median_time(lambda: rt(img32), n_timing)

    c = scc.contrast
    dh, u, peak = scc.dark_hole(), scc.optics.u_det, scc.psf_peak

    def ca(image):
        return contrast_annular(image, u, peak, dh)

    summary = {
        "fringe_visibility": fringe_visibility(before, scc.optics),
        "pinhole_to_pupil_intensity": ph / pu,
        "contrast_before": c(before),
        "contrast_after": c(after),
        "contrast_after_pinhole_blocked": c(after_blocked),
        "contrast_after_amplitude_fpm": opaque.contrast(after_op),
        "n_modes": int(scc.modes.n_modes),
        "calibration_s": recon.calibration_s,
        "frame_ms": 1e3 * frame_s,
        "reconstruct_us": 1e6 * reconstruct_s,
        "contrast_before_pinhole_blocked": c(before_blocked),
        "contrast_before_amplitude_fpm": opaque.contrast(before_op),
        "contrast_after_amplitude_fpm_pinhole_blocked": opaque.contrast(after_op_blocked),
        "fringe_visibility_amplitude_fpm": fringe_visibility(before_op, opaque.optics),
        "n_active_modes": int(scc.modes.active.sum()),
        "n_singular_values_kept": recon.n_kept,
        "reconstructor": recon.kind,
        "effective_rank": recon.effective_rank,
        # one frame's photon noise (the star's flux, the uncorrected image) on the DM, nm rms
        "noise_to_dm_nm": 1e9 * noise_to_dm(recon, before, scc.n_photons)[0],
        "apodizer_throughput": float((scc.optics.apodizer**2).sum() / scc.optics.pupil.sum()),
        "apodizer_eigenvalue": base.optics.apodizer_eigenvalue,
        "svd_cutoff": config.svd_cutoff,
        "probe_normalisation": config.probe_normalisation,
        "contrast_before_annular": ca(before),
        "contrast_after_annular": ca(after),
        "contrast_before_pinhole_blocked_annular": ca(before_blocked),
        "contrast_after_pinhole_blocked_annular": ca(after_blocked),
        "contrast_after_amplitude_fpm_annular": contrast_annular(after_op, u, opaque.psf_peak, opaque.dark_hole()),
    }
    half = config.dark_hole == "half"
    curves = {}
    images = {
        "before": before,
        "before_pinhole_blocked": before_blocked,
        "after": after,
        "after_pinhole_blocked": after_blocked,
        "after_amplitude_fpm": after_op,
    }
    for name, im in images.items():
        curves[name] = contrast_curve(
            im, scc.optics.u_det, scc.psf_peak, config.dark_hole_size, half, inner=config.fpm_iwa
        )
    data = {"system": scc, "images": images, "curves": curves, "reconstructor": recon, "command": command}
    return summary, data
