"""Reproduce the paper's figure 4 experiment and write ``reports/calibration/``.

Runs the default :class:`~fastscc_ctrl.scc.SCCConfig` (seed 1): the bump optimiser (fringe
visibility over FWHM and amplitude), the calibration experiment, and a scan of the SVD
cutoff on the same calibration. Refuses to overwrite existing report files unless
``--force`` is given (files are staged and moved in only when all are written).

Usage::

    python sims/scc_calibration.py [--out reports/calibration] [--force]

Takes about 40 s on 2 cores.
"""

import argparse
import sys

import numpy as np

from fastscc_ctrl.report.calibration import BUMP_FILE, REPORT_FILES, check_report_dir, write_calibration_report
from fastscc_ctrl.scc import SCCConfig, SCCSystem
from fastscc_ctrl.scc.calibration import Reconstructor
from fastscc_ctrl.scc.experiment import figure4_experiment
from fastscc_ctrl.scc.fpm_design import optimize_bump


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="reports/calibration", help="report folder")
    p.add_argument("--force", action="store_true", help="overwrite existing report files")
    args = p.parse_args(argv)
    check_report_dir(args.out, list(REPORT_FILES) + [BUMP_FILE], args.force)
    config = SCCConfig()
    system = SCCSystem.with_static_aberrations(config, np.random.default_rng(1))
    bump = optimize_bump(system, np.linspace(0.5, 5.0, 10), np.linspace(0, 4e-6, 17))
    summary, data = figure4_experiment(config, np.random.default_rng(1))
    scc, recon = data["system"], data["reconstructor"]
    before = data["images"]["before"]
    scan = []
    for cut in (0.15, 0.05, 0.01, 1e-3, 1e-4):
        r = Reconstructor(scc.optics, scc.modes, recon.references, recon.probe_amplitude, cut)
        cmd = r.dm_command(r.coefficients(before))
        scan.append((cut, r.n_kept, scc.contrast(scc.image(cmd)), scc.contrast(scc.image(cmd, pinhole=False))))
    factors = write_calibration_report(args.out, config, summary, data, force=args.force,
                                       command="python sims/scc_calibration.py" + (" --force" if args.force else ""),
                                       bump=bump, cutoff_scan=scan)
    print({**summary, **factors, "bump_fwhm": bump.best_fwhm, "bump_amplitude": bump.best_amplitude,
           "bump_visibility": bump.best_visibility})
    return 0


if __name__ == "__main__":
    sys.exit(main())
