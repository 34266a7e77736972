"""Reproduce the paper's figure 4 experiment and write ``reports/calibration/``.

Runs the default :class:`~fastscc_ctrl.scc.SCCConfig` (seed 1): the bump optimiser (fringe
visibility over FWHM and amplitude), the calibration experiment, a scan of the SVD cutoff
on the same calibration (one static correction, no noise), and the same scan on the
photon-noise closed loop of ``sims/configs/paper.toml`` (2 s, g = 0.2 and 1.1), which tunes
the default cutoff. Refuses to overwrite existing report files unless ``--force`` is given
(files are staged and moved in only when all are written).

Usage::

    python sims/scc_calibration.py [--out reports/calibration] [--force] [--closed-loop-frames 500]

Takes about 3 minutes on 2 cores (the closed-loop scan: 16 loops of 500 frames).
"""

import argparse
import dataclasses
import sys
from pathlib import Path

import numpy as np

from fastscc_ctrl.report.calibration import (BUMP_FILE, CUTOFF_FILE, REPORT_FILES, check_report_dir,
                                             write_calibration_report)
from fastscc_ctrl.scc import SCCConfig, SCCSystem, contrast_annular
from fastscc_ctrl.scc.calibration import Reconstructor
from fastscc_ctrl.studies.closed_loop import SimulationConfig, cutoff_scan
from fastscc_ctrl.studies.calibration import figure4_experiment
from fastscc_ctrl.scc.fpm_design import optimize_bump

CUTOFFS = (0.15, 0.05, 0.01, 3e-3, 1e-3, 3e-4, 1e-4, 1e-5)
PAPER = Path(__file__).resolve().parent / "configs" / "paper.toml"


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="reports/calibration", help="report folder")
    p.add_argument("--force", action="store_true", help="overwrite existing report files")
    p.add_argument("--closed-loop-frames", type=int, default=500, help="frames of each closed loop of the scan")
    args = p.parse_args(argv)
    try:
        check_report_dir(args.out, list(REPORT_FILES) + [BUMP_FILE, CUTOFF_FILE], args.force)
    except FileExistsError as exc:  # one line, no traceback
        sys.stderr.write(f"scc_calibration: error: {getattr(exc, 'path', exc)} exists; "
                         "pass --force to overwrite it\n")
        return 2
    config = SCCConfig()
    system = SCCSystem.with_static_aberrations(config, np.random.default_rng(1))
    bump = optimize_bump(system, np.linspace(0.5, 5.0, 10), np.linspace(0, 4e-6, 17))
    summary, data = figure4_experiment(config, np.random.default_rng(1))
    scc, recon = data["system"], data["reconstructor"]
    before = data["images"]["before"]
    static = []
    recons = [(cut, Reconstructor(scc.optics, scc.modes, recon.references, recon.probe_amplitude, cut))
              for cut in CUTOFFS] + ([("map", recon)] if recon.kind == "map" else [])
    for cut, r in recons:
        after = scc.image(r.dm_command(r.coefficients(before)))
        blocked = scc.image(r.dm_command(r.coefficients(before)), pinhole=False)
        static.append({**({"reconstructor": "map"} if cut == "map" else {"svd_cutoff": cut}), "n_kept": r.n_kept,
                       "after": scc.contrast(after),
                       "after_annular": contrast_annular(after, scc.optics.u_det, scc.psf_peak, scc.dark_hole()),
                       "after_blocked": scc.contrast(blocked)})
    loop_cfg = dataclasses.replace(SimulationConfig.from_toml(PAPER), closed_loop_frames=args.closed_loop_frames)
    closed = cutoff_scan(loop_cfg, CUTOFFS, seed=1, progress=True, include_map=True)
    best_gain = f"g{max(loop_cfg.gains):g}"
    tsvd = [r for r in closed if "svd_cutoff" in r]
    lowest = min(r[best_gain]["contrast_dh"] for r in tsvd)
    # the plateau: every cutoff within 2 % of the lowest contrast (the scan's scatter between
    # runs); the largest of them keeps the fewest, best-seen directions
    tuned = max(r["svd_cutoff"] for r in tsvd if r[best_gain]["contrast_dh"] <= 1.02 * lowest)
    scan = {"static": static, "closed_loop": closed, "closed_loop_s": args.closed_loop_frames * loop_cfg.ts,
            "tuned": tuned}
    factors = write_calibration_report(args.out, config, summary, data, force=args.force,
                                       command="python sims/scc_calibration.py" + (" --force" if args.force else ""),
                                       bump=bump, cutoff_scan=scan)
    print({**summary, **factors, "bump_fwhm": bump.best_fwhm, "bump_amplitude": bump.best_amplitude,
           "bump_visibility": bump.best_visibility, "tuned_cutoff": tuned})
    return 0


if __name__ == "__main__":
    sys.exit(main())
