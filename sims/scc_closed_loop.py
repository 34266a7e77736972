"""Regenerate ``reports/closed_loop/`` (the paper's figures 5 and 6) for the paper configuration.

Runs ``fastscc-ctrl simulate sims/configs/paper.toml --out reports/closed_loop`` (seed 1):
calibration, 2,000 open-loop frames, the telemetry FITS file, the gain maps, 2 s closed loops
with g = 0.2, g = 1.1 and the optimised maps beside the open loop, the report; then the same
at m_H = 3 (``sims/configs/paper_m3.toml``) into ``reports/closed_loop/m3/``, without static
aberrations (``sims/configs/paper_no_static.toml``) into ``reports/closed_loop/no_static/`` and
behind an extreme-AO loop (``sims/configs/paper_xao.toml``) into ``reports/closed_loop/xao/``; the
main README gets two comparison sections (``--summary-only`` rewrites only those).
Refuses to overwrite an existing report unless ``--force`` is given (all files or none).

Usage::

    python sims/scc_closed_loop.py [--out reports/closed_loop] [--seed 1] [--force] [--only-paper] [--jobs 3]

Each configuration takes a few minutes of CPU time (its report says how many).
"""

import argparse
import json
import os
import sys
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

from fastscc_ctrl._atomic import atomic_path
from fastscc_ctrl.cli import main as cli_main

PAPER = Path(__file__).resolve().parent / "configs" / "paper.toml"
NO_STATIC = PAPER.with_name("paper_no_static.toml")
FAINT = PAPER.with_name("paper_m3.toml")
XAO = PAPER.with_name("paper_xao.toml")


def main(argv=None):
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--out", default="reports/closed_loop", help="report folder")
    p.add_argument("--seed", type=int, default=1, help="random seed, >= 0")
    p.add_argument("--force", action="store_true", help="overwrite an existing report")
    p.add_argument("--only-paper", action="store_true",
                   help="skip the runs at m_H = 3, without static aberrations and behind the XAO loop")
    p.add_argument("--jobs", type=int, default=1, help="configurations run at once, >= 1")
    p.add_argument("--summary-only", action="store_true",
                   help="only rewrite the comparison section from the two results.json files")
    args = p.parse_args(argv)
    if args.jobs < 1:
        print(f"--jobs must be an integer >= 1, got {args.jobs}", file=sys.stderr)
        return 2
    out = Path(args.out)
    if args.summary_only and not args.only_paper:
        missing = [p for p in (out / "results.json", out / "no_static" / "results.json") if not p.is_file()]
        if missing:
            print(f"--summary-only needs {missing[0]} (a report folder this script wrote), not found", file=sys.stderr)
            return 2
    runs = [(PAPER, out)]
    if not args.only_paper:
        runs += [(FAINT, out / "m3"), (NO_STATIC, out / "no_static"), (XAO, out / "xao")]
    if not args.summary_only:
        argvs = []
        for config, folder in runs:
            config = config.relative_to(Path.cwd()) if config.is_relative_to(Path.cwd()) else config
            argvs.append(["simulate", str(config), "--out", str(folder), "--seed", str(args.seed)]
                         + (["--force"] if args.force else []))
        if args.jobs > 1:  # the runs share the cores; one run alone shares its frames among them
            os.environ["OMP_NUM_THREADS"] = "1"
        with ProcessPoolExecutor(args.jobs) as pool:
            codes = list(pool.map(cli_main, argvs))
        if any(codes):
            return max(codes)
    if not args.only_paper:
        append_comparison(out / "README.md", out / "results.json", out / "no_static" / "results.json",
                          out / "xao" / "results.json")
    return 0


MARK = "## With and without the static aberrations"


def append_comparison(readme, with_static, without_static, xao=None):
    """Add (or replace) the sections comparing the runs at the end of the main README."""
    a, b = (json.loads(Path(p).read_text()) for p in (with_static, without_static))
    names = [n for n in a["contrast_dh"] if n in b["contrast_dh"]]
    lines = [MARK, "",
             "The same seed and atmosphere without the static phase and amplitude screens "
             "(`fastscc-ctrl simulate sims/configs/paper_no_static.toml --out reports/closed_loop/no_static`, "
             "[its report](no_static/README.md)): if the static speckles, which the detrended open-loop PSDs do not "
             "see, were why the optimised map loses, it would win here. Added by `python sims/scc_closed_loop.py`.",
             "", "| loop | full DH, with static | without | measured residual, with | without |", "|---|---|---|---|---|"]
    for n in names:
        lines.append(f"| {n} | {a['contrast_dh'][n]:.3g} | {b['contrast_dh'][n]:.3g} | "
                     f"{a['measured_residual'][n]:.3g} | {b['measured_residual'][n]:.3g} |")
    if xao is not None and Path(xao).is_file():
        lines += [""] + xao_section(a, json.loads(Path(xao).read_text()))
    text = Path(readme).read_text()
    if MARK in text:
        text = text[: text.index(MARK)].rstrip() + "\n"
    with atomic_path(readme, force=True) as tmp:
        tmp.write_text(text.rstrip() + "\n\n" + "\n".join(lines) + "\n")


def xao_section(frozen, xao):
    """The section comparing the paper's frozen flow with the XAO residual (same star, seed, loops)."""
    names = [n for n in frozen["contrast_dh"] if n in xao["contrast_dh"]]
    consts = [n for n in names if n.startswith("g")]
    lines = ["## The paper's frozen flow against an extreme-AO residual", "",
             "The same set-up, seed and loops behind an extreme-AO loop instead of one frozen-flow screen "
             "(`fastscc-ctrl simulate sims/configs/paper_xao.toml --out reports/closed_loop/xao`, "
             f"[its report](xao/README.md): {len(xao['atmosphere']['layers'])} boiling layers, "
             f"{xao['atmosphere']['ao']['n_actuators']} x {xao['atmosphere']['ao']['n_actuators']} Shack-Hartmann at "
             f"{xao['atmosphere']['ao']['frame_rate']:g} Hz; residual {xao['atmosphere']['rms_nm']:.0f} nm rms against "
             f"{frozen['atmosphere']['rms_nm']:.0f} nm). Added by `python sims/scc_closed_loop.py`.", "",
             "| loop | annular, frozen flow | annular, XAO | full DH, frozen flow | full DH, XAO |", "|---|---|---|---|---|"]
    for n in names:
        lines.append(f"| {n} | {frozen['contrast_dh_annular'][n]:.3g} | {xao['contrast_dh_annular'][n]:.3g} | "
                     f"{frozen['contrast_dh'][n]:.3g} | {xao['contrast_dh'][n]:.3g} |")
    for atm, r in (("frozen flow", frozen), ("XAO", xao)):
        best = min(consts, key=lambda n: r["contrast_dh_annular"][n])
        ratio = r["contrast_dh_annular"]["optimised"] / r["contrast_dh_annular"][best]
        prof = r["gain_map"]["optimised"]["radial"]
        med = prof["median"]
        i_max = max(range(len(med)), key=med.__getitem__)
        lines += ["", f"- {atm}: the optimised map's annular contrast is {ratio:.3f} x the best constant gain's "
                  f"({best}); its median gain per ring runs {med[0]:.2f} at {prof['radius'][0]:g} λ/D, "
                  f"{med[i_max]:.2f} at {prof['radius'][i_max]:g} λ/D (highest), {med[-1]:.2f} at "
                  f"{prof['radius'][-1]:g} λ/D."]
    lines += ["", f"- Run time: {xao['wall_s']:.0f} s wall for the XAO run against {frozen['wall_s']:.0f} s for the "
              f"frozen flow ({xao['wall_s'] / frozen['wall_s']:.2f} x; the atmosphere itself "
              f"{xao['profile_s']['atmosphere']:.0f} s against {frozen['profile_s']['atmosphere']:.0f} s)."]
    return lines


if __name__ == "__main__":
    sys.exit(main())
