"""Per-mode controllers from telemetry: LQG, Youla synthesis or the integrator, chosen per mode.

Three candidates per mode, each margin-checked on its written (b, a):

- the **integrator** under the modulus-margin bound, optimal on the measured spectrum
  (:func:`fastscc_ctrl.synthesis.best_integrators`);
- **LQG**: the Kalman controller of the mode's maximum-likelihood AR(n) + noise model
  (:mod:`fastscc_ctrl.lqg`), which reaches the fitted model's limit;
- **Youla**: the FIR-Youla synthesis on the measured spectrum (:mod:`fastscc_ctrl.synthesis`),
  which follows any spectrum the model cannot.

``method="auto"`` (the default) takes LQG where the fitted model explains the record (Bartlett's
cumulative-periodogram test, :func:`fastscc_ctrl.identify.cumulative_periodogram_test`, p >=
``BARTLETT_LEVEL``) and Youla where it does not (a broadband, band-pass or multi-line spectrum);
``"lqg"`` and ``"youla"`` take one of them everywhere. The Kalman controller minimises the
frame residual: with the science objective ``auto`` is ``youla`` and ``lqg`` is refused. LQG replaces the integrator wherever it
meets the bounds (on the known-truth cases of ``reports/lqg`` a check of it against the
integrator on the measured PSD picks the integrator wrongly: that estimate's bias at a slow
mode's bandwidth favours the integrator); Youla replaces what a mode has only where its cost
on the measured spectrum is lower by more than ``z`` standard errors of the difference (its FIR
is fitted to that very PSD, so its measured cost is optimistic).

**Standard error of a cost difference.** Both costs are integrals of the same measured PSD
S_y against the loops' |H_rej|^2 (plus noise terms with the same S_n), so the difference is
sum_k w_k S_k D_k with D = |H_rej,1|^2 - |H_rej,2|^2. Periodogram ordinates 1 / (N T) apart
are independent with variance S^2 (Brockwell & Davis, *Time Series: Theory and Methods*,
1991, Thm 10.3.2), and a smoothed estimate's integral over a wide band has the variance of the
ordinates' sum, so var = (1 / (N T)) sum_k w_k S_k^2 D_k^2 (S_n's error, common to both, is
left out; for the science objective this is the same expression on its H_rej).
"""

from dataclasses import replace

import numpy as np

from .controllers import FilterController, Integrator
from .identify import cumulative_periodogram_test, fit_ar_noise
from .loop import LoopModel, as_plant
from .lqg import LQGSpec, lqg_controllers, modulus_margin, predicted_residual
from .pol import pseudo_open_loop
from .synthesis import DEFAULT_LEAKS, SynthesisResult, SynthesisSpec, integrator_baseline, synthesize

__all__ = ["METHODS", "BARTLETT_LEVEL", "cost_difference_se", "design_controllers"]

#: What ``design_controllers`` may build.
METHODS = ("auto", "lqg", "youla")
#: p-value of the cumulative-periodogram test below which ``auto`` does not trust the model.
BARTLETT_LEVEL = 1e-3


def cost_difference_se(spectra, first, second, n_frames):
    """Standard error of J(first) - J(second) on a measured spectrum (module docstring).

    Parameters
    ----------
    spectra : fastscc_ctrl.science.ScienceSpectra
        The measured spectra (modes (M,)).
    first, second : LinearController
        One controller per mode each.
    n_frames : int
        Frames of the record the spectrum was estimated from.

    Returns
    -------
    ndarray (M,)
    """
    plant = spectra.plant
    d = (np.abs(LoopModel(plant, first).h_rej(spectra.f)) ** 2
         - np.abs(LoopModel(plant, second).h_rej(spectra.f)) ** 2)
    var = np.sum(spectra.weights * (spectra.s_y * d) ** 2, axis=-1) / (n_frames * plant.ts)
    return np.sqrt(var)


def _pad(b, a, nb, na):
    out_b = np.zeros((b.shape[0], nb))
    out_a = np.zeros((a.shape[0], na))
    out_b[:, :b.shape[1]] = b
    out_a[:, :a.shape[1]] = a
    return out_b, out_a


def _combine(parts, pick):
    """One FilterController from per-mode choices among several (M,) controllers."""
    coeffs = [c.coefficients() for c in parts]
    nb = max(b.shape[-1] for b, _ in coeffs)
    na = max(a.shape[-1] for _, a in coeffs)
    m = pick.size
    b_out, a_out = np.zeros((m, nb)), np.zeros((m, na))
    for k, (b, a) in enumerate(coeffs):
        b, a = _pad(np.broadcast_to(b, (m, b.shape[-1])), np.broadcast_to(a, (m, a.shape[-1])), nb, na)
        sel = pick == k
        b_out[sel], a_out[sel] = b[sel], a[sel]
    return FilterController(b_out, a_out)


def design_controllers(series, loop, spectra, spec=SynthesisSpec(), method="auto", commands=None, z=1.0,
                       leaks=DEFAULT_LEAKS):
    """Per-mode controllers from telemetry, the best of integrator, LQG and Youla (module docstring).

    Parameters
    ----------
    series : ndarray (n_frames, ...) or tuple (cos, sin)
        The telemetry (modes flattened in C order); a Fourier pair's two records get one
        model (:func:`fastscc_ctrl.identify.fit_ar_noise`) and one controller.
    loop : Plant or LoopModel
        A plant for open-loop telemetry, else the loop that recorded it (its pseudo open loop
        is fitted).
    spectra : fastscc_ctrl.science.ScienceSpectra
        The measured spectra of the same telemetry (:func:`fastscc_ctrl.science.spectra_from_telemetry`).
    spec : SynthesisSpec
        Modulus-margin bound, objective, FIR order and options of the Youla synthesis.
    method : {"auto", "lqg", "youla"}
    commands : ndarray, optional
        Recorded DM commands of a closed-loop record.
    z : float
        Youla replaces a mode's controller only where it is better by more than ``z``
        standard errors (>= 0).
    leaks : sequence of float
        Leak grid of the leaky-integrator comparison.

    Returns
    -------
    SynthesisResult
        With ``method`` per mode ("integrator", "lqg", "youla", "off" without signal),
        ``limit``, ``model_cost`` and ``model_cost_se`` (on the fitted models; NaN without a
        fit), ``bartlett_p`` and ``fit``.
    """
    if method not in METHODS:
        raise ValueError(f"method must be one of {METHODS}, got {method!r}")
    if not z >= 0:
        raise ValueError(f"z must be >= 0, got {z}")
    if spec.objective != "frame":  # the Kalman controller minimises the frame residual
        if method == "lqg":
            raise ValueError("method='lqg' minimises the frame residual (objective='frame'); use "
                             "method='youla' for the science objective")
        method = "youla"
    raw = series if isinstance(series, tuple) else (series,)
    raw = tuple(np.asarray(p, dtype=float) for p in raw)
    n_frames = raw[0].shape[0]
    parts = tuple(p.reshape(n_frames, -1) for p in raw)
    plant = as_plant(loop, "discrete")
    cost = spectra.cost(spec.objective)
    m = cost.shape[0]
    if parts[0].shape[1] != m:
        raise ValueError(f"series holds {parts[0].shape[1]} modes, the spectra {m}")
    if method == "youla":
        base = synthesize(spectra, spec, leaks)
    else:  # the integrators without the conic solves
        base = _integrators_only(cost, spec, leaks)
    integ = Integrator(base.integrator_gain)
    candidates = [integ, integ, integ]  # integrator, LQG, Youla (filled in below)
    cand_cost = [base.integrator_cost] * 3
    active = np.any(spectra.s_y > 0, axis=-1)
    fit = lq = p_value = None
    use = np.zeros(m, int)  # 0 integrator, 1 LQG, 2 Youla
    if method in ("auto", "lqg"):
        if isinstance(loop, LoopModel):  # in the telemetry's mode layout, the loop's
            cmds = commands if isinstance(commands, tuple) else (commands,) * len(raw)
            parts = tuple(pseudo_open_loop(p, loop, c).reshape(-1, m) for p, c in zip(raw, cmds))
        fitted = np.nonzero(active)[0]  # a mode without signal has no model to fit
        pol = tuple(p[:, fitted] for p in parts)
        pol = pol if len(pol) > 1 else pol[0]
        fit = fit_ar_noise(pol)
        lq = lqg_controllers(fit, plant, LQGSpec(spec.min_modulus_margin, integral_action=spec.integral_action))
        p_value = np.full(m, np.nan)
        p_value[fitted] = cumulative_periodogram_test(pol, fit.model)[1]
        candidates[1] = _combine([integ, _expand(lq.controller, active, m)], active.astype(int))
        cand_cost[1] = cost.of(candidates[1])
        ok = active.copy()
        if spec.max_noise_gain is not None:  # LQG knows no |H_n| bound: check it on a fine grid
            f = plant.nyquist_hz * np.arange(16 * spec.n_constraint + 1) / (16 * spec.n_constraint)
            ok &= np.abs(LoopModel(plant, candidates[1]).h_n(f)).max(axis=-1) <= spec.max_noise_gain * (1 + 1e-3)
        use[ok] = 1
    doubt = np.ones(m, bool) if method == "youla" else ((p_value < BARTLETT_LEVEL) & active if method == "auto"
                                                         else np.zeros(m, bool))
    sub = None
    if doubt.any():  # Youla where the model is not trusted, against what the mode has so far
        sub = base if method == "youla" else synthesize(_sub_spectra(spectra, doubt), spec, leaks)
        youla = sub.controller if method == "youla" else _expand(sub.controller, doubt, m)
        candidates[2] = _combine([integ, youla], doubt.astype(int))
        cand_cost[2] = np.array(base.integrator_cost, dtype=float)
        cand_cost[2][doubt] = sub.predicted_cost
        current = _combine(candidates, use)
        j_now = np.choose(use, cand_cost)
        se = cost_difference_se(spectra, current, candidates[2], n_frames)
        use[doubt & (j_now - cand_cost[2] > z * se)] = 2
    use[~active] = 0
    ctrl = _combine(candidates, use)
    b, a = ctrl.coefficients()
    b, a = b.copy(), a.copy()
    b[~active], a[~active] = 0.0, 0.0
    a[~active, 0] = 1.0
    ctrl = FilterController(b, a)
    final_loop = LoopModel(plant, ctrl)
    mm = modulus_margin(final_loop)
    names = np.array(["integrator", "lqg" if method != "youla" else "youla", "youla"])[use]
    names[~active] = "off"
    extra = {"method": names}
    if fit is not None:  # on the fitted modes; a mode without signal has residual 0
        limit, model_cost, model_se = np.zeros(m), np.zeros(m), np.zeros(m)
        sub_loop = LoopModel(plant, FilterController(b[fitted], a[fitted]))
        model_cost[fitted], model_se[fitted] = predicted_residual(sub_loop, fit)
        limit[fitted] = lq.limit
        extra.update(limit=limit, model_cost=model_cost, model_cost_se=model_se,
                     bartlett_p=p_value, fit=fit, fit_modes=fitted)
    taps = np.zeros((m, spec.order))
    youla_modes = names == "youla"
    if youla_modes.any():
        taps[youla_modes] = (sub.taps if method == "youla" else _expand_rows(sub.taps, doubt, m))[youla_modes]
    return replace(base, controller=ctrl, predicted_cost=cost.of(ctrl), modulus_margin=mm,
                   fallback=use == 0, taps=taps, **extra)


def _expand_rows(rows, sel, m):
    out = np.zeros((m,) + rows.shape[1:])
    out[sel] = rows
    return out


def _integrators_only(cost, spec, leaks):
    """A SynthesisResult of the integrators alone (every mode falls back)."""
    active, _, (g0, j0), (gl0, ll0, jl0) = integrator_baseline(cost, spec, leaks)
    m = cost.shape[0]
    const = np.broadcast_to(cost.constant, (m,)).astype(float)
    g, gl, ll = np.zeros(m), np.zeros(m), np.ones(m)
    j, jl = const.copy(), const.copy()
    g[active], j[active], gl[active], ll[active], jl[active] = g0, j0, gl0, ll0, jl0
    ctrl = Integrator(g).as_filter()
    return SynthesisResult(ctrl, j, g, j, gl, ll, jl, np.full(m, np.nan), np.ones(m, bool),
                           np.zeros((m, spec.order)), cost.plant, spec, {"setup_s": 0.0,
                                                                          "solve_s_per_mode": 0.0,
                                                                          "n_active": int(active.sum())})


def _sub_spectra(spectra, sel):
    """The spectra of the selected modes."""
    return replace(spectra, s_y=spectra.s_y[sel], cross=spectra.cross[sel],
                   variance=np.broadcast_to(spectra.variance, spectra.shape)[sel],
                   noise_psd=np.broadcast_to(spectra.noise_psd, spectra.shape)[sel])


def _expand(ctrl, sel, m):
    """Controllers of the selected modes placed into (m,) modes (C = 0 elsewhere)."""
    b, a = ctrl.coefficients()
    bo, ao = np.zeros((m, b.shape[-1])), np.zeros((m, a.shape[-1]))
    ao[:, 0] = 1.0
    bo[sel], ao[sel] = b, a
    return FilterController(bo, ao)
