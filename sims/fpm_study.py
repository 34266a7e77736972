"""The SCC focal-plane mask study of the paper's section 2; writes ``reports/fpm/``.

Bump optimum maps (G18 and section-3 set-ups), fringe visibility against bandpass for the
p1, p0 and pm1 designs, the 4 pi piston scan at 0.975, 1.17 and 1.3 um, visibility against
mask surface WFE over random power-law maps, and the pinhole trade-off
(:mod:`fastscc_ctrl.studies.masks`). Run from the repository root:

    python sims/fpm_study.py [--quick] [--json] [--force] [--out DIR]

The full run writes ``reports/fpm/README.md`` and its figures (about 3 CPU-minutes; the report
lists the wall time of each step);
``--quick`` runs reduced grids (under a minute) and writes a report only with ``--out``.
Existing report files are kept unless ``--force``. Exit code 1 if a self-check fails
(piston-scan periodicity at lambda_0; p0 no worse than pm1 at the widest band), 2 on bad
input.
"""

import argparse
import json
import sys
from pathlib import Path

from fastscc_ctrl.report.fpm import REPORT_FILES, check_report_dir, write_fpm_report
from fastscc_ctrl.studies.masks import run_fpm_study

__all__ = ["main"]

OUT = "reports/fpm"


def main(argv=None):
    """Run the study; see the module docstring.

    Parameters
    ----------
    argv : list of str, optional
        Command-line arguments (default ``sys.argv[1:]``).

    Returns
    -------
    int
        Exit code.
    """
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--quick", action="store_true", help="reduced grids for a test run (no report unless --out)")
    p.add_argument("--json", action="store_true", help="print the summary as JSON on stdout")
    p.add_argument("--force", action="store_true", help="overwrite existing report files")
    p.add_argument("--out", default=None, help=f"report folder (default {OUT}; none with --quick)")
    a = p.parse_args(argv)
    out = a.out if a.out is not None else (None if a.quick else OUT)
    if out is not None:
        taken = [n for n in REPORT_FILES if (Path(out) / n).exists()]
        if taken and not a.force:
            print(f"fpm_study: --out {out}: {taken[0]} exists; pass --force to overwrite the report", file=sys.stderr)
            return 2
        try:
            check_report_dir(out, REPORT_FILES, a.force)
        except ValueError as exc:
            print(f"fpm_study: --out: {exc}", file=sys.stderr)
            return 2
    study = run_fpm_study(quick=a.quick)
    summary = study.summary()
    if out is not None:
        cmd = "python sims/fpm_study.py" + (" --quick" if a.quick else "") + (" --force" if a.force else "")
        write_fpm_report(out, study, force=a.force, command=cmd)
    if a.json:
        print(json.dumps(summary, indent=1))
    else:
        print({k: summary[k] for k in ("piston_periods", "surface_wfe_at_half_visibility_nm", "bump_optimum_g18",
                                       "checks")})
    failed = [k for k, ok in summary["checks"].items() if not ok]
    if failed:
        print(f"fpm_study: self-check failed: {', '.join(failed)}", file=sys.stderr)
        return 1
    return 0


if __name__ == "__main__":
    sys.exit(main())
