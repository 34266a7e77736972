"""Fringe visibility of a batch of SCC masks: the batched imager against one train per mask.

The G18 set-up of the mask study (128-px pupil, unapodized, 6 lambda_0/D mask at 16 px per
lambda_0/D, 8 px per lambda/D detector out to 22 lambda/D, five wavelengths over 1 %).
Baseline: what a study without :class:`~fastscc_ctrl.scc.fpm_batch.MaskImager` does, one
:class:`~fastscc_ctrl.scc.optics.OpticalTrain` per mask (a config variant, its own MFT
matrices) and its image (complex64 fast path), then
:func:`~fastscc_ctrl.scc.sensing.fringe_visibility`. Ours: all masks through one imager
(mask-plane field once per wavelength, stacked products). Both use the package's physically
magnified detector so they compute the same numbers (checked); prints the time per mask,
the ratio and the largest visibility difference. The detector transform, the same in both,
dominates, so the ratio is near 1 on an idle machine; on a loaded one the many small
threaded products of the per-mask route suffer more than the batch's few large ones.

Usage::

    python benchmarks/bench_fpm.py [--masks 32]
"""

import argparse
import dataclasses
import time

import numpy as np

from fastscc_ctrl.scc import fringe_visibility
from fastscc_ctrl.studies.masks import FPMSetup, g18_config
from fastscc_ctrl.scc.optics import OpticalTrain


def main():
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--masks", type=int, default=32, help="number of masks (bump amplitudes)")
    a = p.parse_args()
    setup = FPMSetup(g18_config(), apodized=False)
    amps = np.linspace(0, 4e-6, a.masks)
    lams, w = setup.band()

    t0 = time.perf_counter()
    base = []
    for amp in amps:
        c = dataclasses.replace(setup.config, bump_amplitude=float(amp))
        ot = OpticalTrain(c, apodizer=setup.optics.apodizer)
        base.append(fringe_visibility(ot.image(setup.pupil_opd, setup.pupil_amplitude), ot))
    t_base = time.perf_counter() - t0

    t0 = time.perf_counter()
    imager = setup.imager(lams, detector_magnification=True)
    maps = np.stack([setup.mask_opd(bump_amplitude=float(amp)) for amp in amps])
    ours = imager.visibilities(maps, w[None])[:, 0]
    t_ours = time.perf_counter() - t0

    n = amps.size
    print(f"{n} masks x {lams.size} wavelengths, {setup.optics.n_det}^2 detector")
    print(f"one OpticalTrain per mask: {1e3 * t_base / n:.1f} ms/mask")
    print(f"MaskImager (batched):      {1e3 * t_ours / n:.1f} ms/mask (set-up included)")
    print(f"ratio {t_base / t_ours:.1f}x; max |visibility difference| {np.abs(np.array(base) - ours).max():.1e}")


if __name__ == "__main__":
    main()
