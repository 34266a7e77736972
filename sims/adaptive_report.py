"""Closed-loop adaptive gains in the modal simulator: convergence and tracking.

The demo's dark hole (``fastscc_ctrl.demo`` defaults: 472 Fourier pairs, T = 4 ms,
tau = 1 ms) starts from a poor map, g = 0.2 everywhere, and runs 24 blocks of 4096
closed-loop frames in the modal simulator (4 sub-steps per frame; each block a new
turbulence and noise realisation, the DM starting flat as the pseudo open loop assumes).
After every block :meth:`fastscc_ctrl.adaptive.GainAdapter.update` re-optimises the gains
(eq. 2, discrete model, beta = 0.5, at most x2 per update). Conditions change twice:

- blocks 0-7: wind 10 m/s (the demo's);
- blocks 8-15: wind 20 m/s (every temporal knee doubles);
- blocks 16-23: the star 1.5 magnitudes fainter (noise rms x 10^(0.6/2) ~ 2).

Targets: the optimum of a 32768-frame open-loop record of each regime. The same scenario
is run again with :class:`fastscc_ctrl.adaptive.ControllerAdapter` (synthesised controllers,
order 8, re-synthesised from every block). Writes
``reports/adaptive/README.md`` and ``adaptive_gains.png``. Run from the repository root:
``python sims/adaptive_report.py --force`` (about seven minutes on 2 cores).
"""

import dataclasses
import sys

import numpy as np

from fastscc_ctrl.adaptive import AdaptiveConfig, ControllerAdapter, GainAdapter
from fastscc_ctrl.controllers import Integrator
from fastscc_ctrl.demo import DemoConfig
from fastscc_ctrl.gains import minimize_cost, rejection_coefficients
from fastscc_ctrl.modal import FrozenFlowTurbulence, ModalLoop
from fastscc_ctrl.spectra import open_loop_spectrum
from fastscc_ctrl.report._files import save_figure, staged_dir
from fastscc_ctrl.report.synthesis import figure_adaptive
from fastscc_ctrl.science import ScienceSpectra
from fastscc_ctrl.synthesis import SynthesisSpec, synthesize
from fastscc_ctrl.loop import Plant
from synthesis_report import may_write, mode_set, pair_controller  # sims/ is on the path

OUT = "reports/adaptive"
FILES = ("README.md", "adaptive_gains.png")
BLOCK, N_BLOCKS, N_SUB, SEED = 4096, 24, 4, 2
SPEC = SynthesisSpec(order=8)  # the controller adapter's synthesis (frame objective)
REGIMES = ((0, "10 m/s", 10.0, 1.0), (8, "20 m/s", 20.0, 1.0),
           (16, "20 m/s, star +1.5 mag", 20.0, 10 ** (0.6 / 2)))


def regime(cfg, wind, noise_factor):
    """Turbulence and noise of the controlled pairs' cosines and sines for one regime.

    The rms of every mode is the demo's (``mode_set`` of ``sims/synthesis_report.py``); the
    wind sets the knees and the star the noise.
    """
    s, t, sigma = mode_set(dataclasses.replace(cfg, wind_speed=wind))
    sigma = sigma * noise_factor
    turb2 = FrozenFlowTurbulence(np.r_[t.rms, t.rms], np.r_[t.knee_hz, t.knee_hz], t.slope)
    return s, t, sigma, turb2, np.r_[sigma, sigma]


def main():
    """Run the scenario and write the report."""
    if not may_write(__doc__, OUT, FILES):
        return 1
    cfg = DemoConfig()
    conf = AdaptiveConfig(update_every=BLOCK, beta=0.5, max_rel_step=1.0)  # the default PSD estimator
    ad = GainAdapter(Plant(cfg.ts, cfg.delay), conf)
    rng = np.random.default_rng(SEED)
    targets, predicted, setups = [], [], []
    for _, _, wind, nf in REGIMES:
        s, t, sigma, turb2, sigma2 = regime(cfg, wind, nf)
        n = s.size
        ol = ModalLoop(Plant(cfg.ts, cfg.delay), n_sub=N_SUB).simulate(turb2, sigma2, 32768, open_loop=True, rng=rng)
        spec = open_loop_spectrum((ol.measurements[:, :n], ol.measurements[:, n:]), Plant(cfg.ts, cfg.delay),
                                  estimator=conf.estimator, pair_sum_dtype=np.float64).spectrum
        g_t = minimize_cost(spec.f, spec.flat(), rejection_coefficients(Plant(cfg.ts, cfg.delay), spec.f),
                            conf.search.gain_min, ad.gain_max, weights=spec.weights)[0]
        exact = ScienceSpectra.from_psd(t.psd, Plant(cfg.ts, cfg.delay), 2 * sigma**2 * cfg.ts, n_freq=2048, n_alias=16)
        targets.append(g_t)
        best = synthesize(exact, SPEC).controller
        predicted.append((float(np.mean(2 * exact.frame_residual(Integrator(g_t)))),
                          float(np.mean(2 * exact.frame_residual(Integrator(np.full(n, 0.2))))),
                          float(np.mean(2 * exact.frame_residual(best)))))
        setups.append((turb2, sigma2))
    state = ad.initial_state(np.full(s.size, 0.2))
    history, residual, which = [state.gains], [], []
    for k in range(N_BLOCKS):
        r = max(i for i, (start, *_) in enumerate(REGIMES) if k >= start)
        turb2, sigma2 = setups[r]
        g2 = np.r_[state.gains, state.gains]
        run = ModalLoop(Plant(cfg.ts, cfg.delay), g2, n_sub=N_SUB).simulate(turb2, sigma2, BLOCK, rng=rng)
        res = np.mean(run.residual[300:].astype(float) ** 2, axis=0)
        residual.append(float(np.mean(res[:n] + res[n:])))
        y = run.measurements
        state = ad.update(state, (y[:, :n], y[:, n:]))
        history.append(state.gains)
        which.append(r)
    history = np.array(history)
    # the same scenario with synthesised controllers re-synthesised after every block
    cad = ControllerAdapter(Plant(cfg.ts, cfg.delay), SPEC, beta=0.5)
    cstate, residual_ctrl = cad.initial_state(np.full(s.size, 0.2)), []
    for k in range(N_BLOCKS):
        turb2, sigma2 = setups[which[k]]
        run = ModalLoop(Plant(cfg.ts, cfg.delay), pair_controller(cstate.controller(Plant(cfg.ts, cfg.delay))),
                        n_sub=N_SUB).simulate(turb2, sigma2, BLOCK, rng=rng)
        res = np.mean(run.residual[300:].astype(float) ** 2, axis=0)
        residual_ctrl.append(float(np.mean(res[:n] + res[n:])))
        y = run.measurements
        cstate = cad.update(cstate, (y[:, :n], y[:, n:]))
    with staged_dir(OUT, FILES, force=True) as tmp:
        save_figure(figure_adaptive(history, targets, [start for start, *_ in REGIMES],
                                    [lab for _, lab, *_ in REGIMES], residual, predicted, s,
                                    residual_ctrl),
                    tmp / "adaptive_gains.png")
        (tmp / "README.md").write_text(markdown(history, targets, residual, predicted, which,
                                                residual_ctrl))
    print(f"wrote {OUT}/README.md")
    return 0


def markdown(history, targets, residual, predicted, which, residual_ctrl):
    """The report's text."""
    lines = [
        "# Adaptive gains in closed loop (modal simulator)", "",
        "Made by `python sims/adaptive_report.py --force` (seed 2). The demo's dark hole "
        "(472 Fourier pairs, T = 4 ms, tau = 1 ms) starts from g = 0.2 everywhere and runs "
        f"{N_BLOCKS} blocks of {BLOCK} closed-loop frames in the modal simulator ({N_SUB} "
        "sub-steps per frame; each block a new turbulence and noise realisation, the DM "
        "starting flat as the pseudo open loop assumes). After every block "
        "`GainAdapter.update` re-optimises the gains from that block alone (time-domain "
        "pseudo open loop, eq. 2 in the discrete model, beta = 0.5, at most x2 per update, "
        "margins checked). Blocks 0-7: wind 10 m/s; 8-15: wind 20 m/s (every temporal knee "
        "doubles); 16-23: the star 1.5 magnitudes fainter (noise rms x 2.0). Targets: the "
        "optimum of a 32768-frame open-loop record of each regime.", "",
        "The last two columns: the same scenario with `ControllerAdapter` (Youla + FIR of 8 "
        "taps, modulus margin >= 0.5, re-synthesised from every block, beta = 0.5), starting "
        "from the same integrators; its optimum is the synthesis on the exact spectra.", "",
        "In residual the loop settles within 3-4 updates of each change (the residual per "
        "block against the target map's prediction); gains whose optimum falls to the lower "
        "bound approach it geometrically (the damping halves the distance per update), which "
        "costs little residual once they are small.", "",
        "| block | regime | adaptive gains: residual, simulated (nm^2) | target map, predicted "
        "| g = 0.2 map, predicted | median abs(g / g_target - 1) after the update "
        "| adaptive controllers: residual, simulated | synthesised optimum, predicted |",
        "|---|---|---|---|---|---|---|---|"]
    for k, (r, res) in enumerate(zip(which, residual)):
        nxt = which[k + 1] if k + 1 < len(which) else r
        on = targets[nxt] > 0.01
        dev = np.median(np.abs(history[k + 1][on] / targets[nxt][on] - 1))
        lines.append(f"| {k} | {REGIMES[r][1]} | {res:.3f} | {predicted[r][0]:.3f} | "
                     f"{predicted[r][1]:.3f} | {dev:.3f} | {residual_ctrl[k]:.3f} | "
                     f"{predicted[r][2]:.3f} |")
    lines += ["", "Residuals: per pair (cos + sin), frame-averaged, mean over the dark hole; "
              "\"predicted\": exact discrete model with the known PSD (`fastscc_ctrl.science`). "
              "The median gain deviation is over the pairs whose target gain is above 0.01 "
              "(below, the gains sit near the lower bound and a ratio means little); it is "
              "computed against the target of the regime of the next block. PSDs (the blocks' and the "
              "targets' records): the package's pipeline and default estimator, the whole-record sine "
              "multitaper (`fastscc_ctrl.spectra`; this study used Welch 256-frame segments before the package's "
              "estimators were made one: `reports/estimators` compares them against the truth).", "",
              "![adaptive gains](adaptive_gains.png)", "",
              "The same adapters in the SCC closed loop (photon noise that depends on the loop, a wind change "
              "and a fainter star): [scc/README.md](scc/README.md), `python sims/scc_adaptive.py --force`.", ""]
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    sys.exit(main())
