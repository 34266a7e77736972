"""Stability margins of modal DM loops, vectorised over gains and leaks.

Every quantity is computed for all loops of a :class:`~fastscc_ctrl.loop.LoopModel` whose
controller holds arrays of gains (and leaks) in one call. Crossings are first bracketed on
a frequency grid over (0, f_n] and then refined by vectorised bisection to machine
precision (:mod:`fastscc_ctrl.crossings`); stability, the closed-loop poles and the
stability limits are in :mod:`fastscc_ctrl.stability`, whose public functions this module
also exports.

Definitions (Skogestad & Postlethwaite, *Multivariable Feedback Control*, 2nd ed., sec. 2.4):

- phase margin PM = 180 deg + arg H_OL(f_c) at a gain crossover |H_OL(f_c)| = 1, wrapped to
  [-180, 180) as python-control does; with several crossovers the smallest is reported;
- gain margin GM = 1 / |H_OL(f_180)| at a phase crossover (H_OL real and negative), the
  smallest over crossovers; GM_dB = 20 log10 GM;
- delay margin = min over crossovers of (PM mod 360 deg) / (360 deg f_c) (s): the smallest
  extra pure delay e^{-2 pi i f d} on the frequency response that puts the Nyquist curve on
  -1. In the hybrid model that is exactly an increase of tau; in the discrete model a longer
  tau also changes how the DM is averaged over a frame, so the tau that destabilises the
  sampled loop differs slightly (4.41 against 4.31 ms at T = 4 ms, tau = 1 ms, g = 0.9);
- modulus margin = min over f of |1 + H_OL(f)| = 1 / max |H_rej|;
- correction bandwidth = the first f where |H_rej(f)| = 1;
- noise gain = (1/f_n) * integral_0^{f_n} |H_n|^2 df: the factor by which the loop
  multiplies the variance of white measurement noise (for the discrete model this is the
  sum of the squared noise impulse response, by Parseval), computed by composite
  Gauss-Legendre quadrature (Abramowitz & Stegun, *Handbook of Mathematical Functions*,
  25.4.29).

Stability (module docstring of :mod:`fastscc_ctrl.stability`): the closed-loop poles in the
discrete model, the Nyquist criterion in the hybrid model. The delay margin and the noise
gain of an unstable loop are NaN.
"""

import functools
from dataclasses import dataclass, fields

import numpy as np

from .controllers import Integrator  # noqa: F401 (doctests)
from .crossings import (
    _CHUNK,
    _general_gain_crossings,
    _general_phase_crossings,
    _grid,
    _phase_crossings_unit,
    _pick_by_min,
    _reduce_min,
    _Rows,
    bisect,
    false_position,
    golden_section_min,
)
from .loop import LoopModel, Plant, as_loop, as_plant  # noqa: F401 (LoopModel, Plant: doctests)
from .stability import _integrator_loop, _max_stable_scale, _stable_general
from .stability import (  # re-exported: public names of this module before fastscc_ctrl.stability
    characteristic_polynomial,
    closed_loop_poles,
    is_stable,
    max_stable_gain,
    max_stable_scale,
)

__all__ = [
    "Margins",
    "margins",
    "crossover_margins",
    "max_stable_gain",
    "max_stable_scale",
    "characteristic_polynomial",
    "closed_loop_poles",
    "is_stable",
    "noise_gain",
    "margin_limited_gain",
]


@dataclass(frozen=True)
class Margins:
    """Stability margins of a set of loops; every field has the controller's shape.

    Parameters
    ----------
    stable : ndarray of bool
    phase_margin_deg, crossover_hz : ndarray
        Phase margin (deg) and gain-crossover frequency (Hz); NaN without a crossover.
    gain_margin, gain_margin_db, phase_crossover_hz : ndarray
        Gain margin (linear, dB) and phase-crossover frequency (Hz); inf/NaN without one.
    delay_margin_s : ndarray
        Delay margin (s); NaN for an unstable loop or without a crossover.
    modulus_margin, modulus_margin_hz : ndarray
        min |1 + H_OL| and where it is reached (Hz).
    max_stable_gain : ndarray
        Integrators: the largest stable gain for the loop's ts, delay, leak and model
        (NaN for other controllers).
    max_stable_scale : ndarray
        Largest k for which k C(z) is stable
        (:func:`~fastscc_ctrl.stability.max_stable_scale`); g_max / g for an integrator.
    correction_bandwidth_hz : ndarray
        First frequency where |H_rej| = 1 (Hz); NaN if |H_rej| never reaches 1.
    noise_gain : ndarray
        (1/f_n) int_0^{f_n} |H_n|^2 df; NaN for an unstable loop.
    """

    stable: np.ndarray
    phase_margin_deg: np.ndarray
    crossover_hz: np.ndarray
    gain_margin: np.ndarray
    gain_margin_db: np.ndarray
    phase_crossover_hz: np.ndarray
    delay_margin_s: np.ndarray
    modulus_margin: np.ndarray
    modulus_margin_hz: np.ndarray
    max_stable_gain: np.ndarray
    max_stable_scale: np.ndarray
    correction_bandwidth_hz: np.ndarray
    noise_gain: np.ndarray

    def __getitem__(self, index):
        """The margins of a subset of the loops (numpy indexing on every field).

        Parameters
        ----------
        index : int, slice, array or tuple
            A numpy index of the loops' shape.

        Returns
        -------
        Margins
        """
        return Margins(**{f.name: np.asarray(getattr(self, f.name))[index] for f in fields(self)})

    def to_records(self, loop):
        """One plain dict per loop (C order), NaN/inf as None, with the loop's parameters.

        Parameters
        ----------
        loop : LoopModel
            The loops these margins belong to.

        Returns
        -------
        list of dict
            ``model``, ``ts``, ``delay``, the controller (``gain`` and ``leak`` for an
            integrator, else ``b`` and ``a``) and every margin.
        """
        shape = np.shape(self.stable)
        if loop.is_integrator:
            gains = np.broadcast_to(loop.gain, shape).ravel()
            leaks = np.broadcast_to(loop.leak, shape).ravel()
            params = [{"gain": float(g), "leak": float(l)} for g, l in zip(gains, leaks)]
        else:
            b, a = loop.controller.coefficients()
            b, a = b.reshape(-1, b.shape[-1]), a.reshape(-1, a.shape[-1])
            params = [{"b": bi.tolist(), "a": ai.tolist()} for bi, ai in zip(b, a)]
        cols = {f.name: np.asarray(getattr(self, f.name)).ravel() for f in fields(self)}
        records = []
        for i, par in enumerate(params):
            rec = {"model": loop.model, "ts": loop.ts, "delay": loop.delay, **par}
            for name, col in cols.items():
                v = col[i].item()
                rec[name] = bool(v) if name == "stable" else (v if np.isfinite(v) else None)
            records.append(rec)
        return records


def _quadrature(f_n, n_panels, order):
    """Nodes and weights of composite Gauss-Legendre quadrature on (0, f_n)."""
    x, w = np.polynomial.legendre.leggauss(order)
    edges = np.linspace(0.0, f_n, n_panels + 1)
    half = 0.5 * np.diff(edges)
    return (edges[:-1, None] + half[:, None] * (x + 1)).ravel(), (half[:, None] * w).ravel()


def noise_gain(loop, n_panels=512, order=8):
    """Noise gain (1/f_n) int_0^{f_n} |H_n(f)|^2 df of each loop (stable or not).

    Composite Gauss-Legendre quadrature (``n_panels`` x ``order`` nodes on (0, f_n)); the
    integrand is smooth, so this converges fast except at a resonance of a loop at the edge
    of stability.

    Parameters
    ----------
    loop : LoopModel
        Any controller.
    n_panels, order : int
        Quadrature panels and Gauss-Legendre nodes per panel.

    Returns
    -------
    ndarray, shape ``controller.shape``
    """
    fast = _integrator_loop(loop)
    if fast is None:
        return _noise_gain_general(loop, _Rows(loop), n_panels, order)
    loop = fast
    nodes, weights = _quadrature(loop.nyquist_hz, n_panels, order)
    shape = loop.controller.shape
    g = np.broadcast_to(loop.gain, shape).reshape(-1, 1)
    l = np.broadcast_to(loop.leak, shape).reshape(-1, 1)
    # |H_n|^2 = g^2 |P|^2 / |d + g P|^2 in real arithmetic (d = 1 - l z^-1): no complex
    # temporaries of size n_loops x n_nodes
    p = loop.plant.response(nodes)
    w = 2 * np.pi * nodes * loop.ts
    re = (1.0 - l * np.cos(w)) + g * p.real
    im = l * np.sin(w) + g * p.imag
    hn2 = (g * g) * (np.abs(p) ** 2) / (re * re + im * im)
    return (hn2 @ weights).reshape(shape) / loop.nyquist_hz


def crossover_margins(loop, n_grid=4096):
    """Phase, gain and delay margins, crossovers and maximum stable gain of every loop.

    The cheap part of :func:`margins`, used where only these are needed (gain maps of
    thousands of modes). |H_OL| is strictly decreasing on (0, f_n] for these controllers
    (|P| is non-increasing: sinc^2(fT) in the hybrid model, |(1-a) + a z^-1| in the discrete
    one; 1/|1 - l z^-1| decreases), so there is at most one gain crossover, found by
    false position in log f without a grid. The phase of H_OL does not depend on the gain, so
    the phase crossovers are found once per distinct leak on the grid.

    Parameters
    ----------
    loop : LoopModel
        With an integrator or leaky integrator (any other controller: :func:`margins`).
    n_grid : int
        Bracketing grid size over (0, f_n] for the phase crossovers.

    Returns
    -------
    dict of ndarray, each of the controller's shape
        ``phase_margin_deg``, ``crossover_hz``, ``gain_margin``, ``phase_crossover_hz``,
        ``delay_margin_s`` (NaN where undefined; not yet masked for unstable loops) and
        ``max_stable_gain``.
    """
    fast = _integrator_loop(loop)
    if fast is None:
        raise ValueError("crossover_margins is the integrators' fast path; use margins() for "
                         f"a {type(loop.controller).__name__}")
    loop = fast
    shape = loop.controller.shape
    g = np.broadcast_to(loop.gain, shape).ravel().astype(float)
    l = np.broadcast_to(loop.leak, shape).ravel().astype(float)
    plant, f_n = loop.plant, loop.nyquist_hz
    ul, inv = np.unique(l, return_inverse=True)
    peak, f180 = _phase_crossings_unit(plant, ul, n_grid)
    with np.errstate(divide="ignore"):
        gmax = (1.0 / peak)[inv]
        gm = gmax / g

    def logmag(f, idx):
        d, gp = plant.integrator_terms(f, g[idx], l[idx])
        return np.log(np.abs(gp)) - np.log(np.abs(d))

    f_lo = f_n * 1e-12
    with np.errstate(divide="ignore"):
        m_lo, m_hi = logmag(np.full(g.size, f_lo), slice(None)), logmag(np.full(g.size, f_n), slice(None))
    idx = np.nonzero((g > 0) & (m_lo > 0) & (m_hi < 0))[0]
    fc = np.full(g.size, np.nan)
    # ln |H_OL| is nearly linear in ln f (an integrator's -1 slope): false position in ln f
    fc[idx] = np.exp(false_position(lambda u, rows: logmag(np.exp(u), idx[rows]), np.full(idx.size, np.log(f_lo)),
                                    np.full(idx.size, np.log(f_n)), m_lo[idx], m_hi[idx]))
    d, gp = plant.integrator_terms(fc[idx], g[idx], l[idx])
    pm = np.full(g.size, np.nan)
    pm[idx] = np.remainder(np.angle(gp / d, deg=True), 360.0) - 180.0
    dm = np.remainder(pm, 360.0) / (360.0 * fc)
    f180 = np.where(g > 0, f180[inv], np.nan)  # no loop, no crossover
    out = {"phase_margin_deg": pm, "crossover_hz": fc, "gain_margin": gm,
           "phase_crossover_hz": f180, "delay_margin_s": dm, "max_stable_gain": gmax}
    return {k: v.reshape(shape) for k, v in out.items()}


def margins(loop, n_grid=4096):
    """All stability margins of every loop in ``loop`` (module docstring).

    Parameters
    ----------
    loop : LoopModel
        Its controller's gain and leak may be arrays; the result has their shape.
    n_grid : int
        Uniform bracketing grid size over (0, f_n] (plus 160 geometric points near 0).

    Returns
    -------
    Margins

    Notes
    -----
    Integrators use closed forms (one gain crossover, phase crossovers shared by all gains
    of one leak); any other controller is bracketed on the grid and bisected at every gain
    and phase crossover, vectorised over its modes.

    Examples
    --------
    >>> m = margins(LoopModel(Plant(0.004, 0.001, "hybrid"), Integrator(1.1)))
    >>> round(float(m.phase_margin_deg), 2)  # the paper's "45 deg"
    44.87
    >>> same = margins(LoopModel(Plant(0.004, 0.001, "hybrid"), Integrator(1.1).as_filter()))
    >>> float(same.phase_margin_deg) == float(m.phase_margin_deg)  # fast path by structure
    True
    """
    loop = as_loop(loop)
    fast = _integrator_loop(loop)
    if fast is None:
        return _general_margins(loop, n_grid)
    loop = fast
    shape = loop.controller.shape
    cm = {k: v.ravel() for k, v in crossover_margins(loop, n_grid).items()}
    g_all = np.broadcast_to(loop.gain, shape).ravel().astype(float)
    l_all = np.broadcast_to(loop.leak, shape).ravel().astype(float)
    n = g_all.size
    f = _grid(loop.nyquist_hz, n_grid)
    cols = {name: np.full(n, np.nan) for name in (
        "modulus_margin", "modulus_margin_hz", "correction_bandwidth_hz")}
    for s in range(0, n, _CHUNK):
        sl = slice(s, min(s + _CHUNK, n))
        _modulus_and_bandwidth(cols, sl, f, loop, g_all[sl], l_all[sl])
    stable = np.asarray(is_stable(loop)).ravel()
    cm["delay_margin_s"][~stable] = np.nan
    ng = np.asarray(noise_gain(loop)).ravel()
    ng[~stable] = np.nan
    with np.errstate(divide="ignore"):
        gm_db = 20 * np.log10(cm["gain_margin"])
    with np.errstate(divide="ignore", invalid="ignore"):
        scale = np.where(g_all > 0, cm["max_stable_gain"] / g_all, np.inf)
    out = dict(cols, **cm, stable=stable, gain_margin_db=gm_db, noise_gain=ng,
               max_stable_scale=scale)
    return Margins(**{k: v.reshape(shape) for k, v in out.items()})


def _modulus_and_bandwidth(cols, sl, f, loop, g, l):
    """Modulus margin and correction bandwidth of one chunk of integrator loops into
    ``cols[...][sl]`` (:func:`_modulus_and_bandwidth_from`)."""
    plant = loop.plant
    d, gp = plant.integrator_terms(f, g[:, None], l[:, None])

    def dist(x, idx):
        dd, gg = plant.integrator_terms(x, g[idx], l[idx])
        return np.abs(dd + gg) / np.abs(dd)

    _modulus_and_bandwidth_from(cols, sl, f, np.abs(d + gp) / np.abs(d), dist)


def _modulus_and_bandwidth_from(cols, where, f, ret, dist):
    """Modulus margin and correction bandwidth from |1 + H_OL| on the grid, into ``cols``.

    Both use |1 + H_OL| = |d + C P| / |d| (``ret``, rows x grid ``f``; ``dist(x, idx)`` its
    value for rows ``idx`` at frequencies ``x``): its minimum over f (refined by golden
    section about the grid minimum, Nyquist end point included), and its first crossing of 1.
    """
    n = ret.shape[0]
    rows = np.arange(n)
    k = np.argmin(ret, axis=1)
    lo = f[np.maximum(k - 1, 0)]
    hi = f[np.minimum(k + 1, f.size - 1)]
    fmm, mm = golden_section_min(lambda x: dist(x, rows), lo, hi)
    at_end = ret[:, -1] <= mm  # minimum on the Nyquist end point itself
    cols["modulus_margin"][where] = np.where(at_end, ret[:, -1], mm)
    cols["modulus_margin_hz"][where] = np.where(at_end, f[-1], fmm)

    # correction bandwidth: first f with |H_rej| = 1, i.e. |1 + H_OL| = 1
    amplifies = ret <= 1.0
    change = amplifies[:, 1:] & ~amplifies[:, :-1]
    ib = np.nonzero(change.any(axis=1))[0]
    jb = np.argmax(change[ib], axis=1)
    fb = bisect(lambda x: np.log(dist(x, ib)), f[jb], f[jb + 1])
    cb = np.full(n, np.nan)
    cb[ib] = fb
    cols["correction_bandwidth_hz"][where] = cb


def margin_limited_gain(plant, leak=1.0, min_gain_margin=2.0,
                        min_phase_margin=30.0, n_grid=4096):
    """Largest gain with gain margin >= ``min_gain_margin`` and PM >= ``min_phase_margin``.

    The gain margin is g_crit / g (g_crit: :func:`~fastscc_ctrl.stability.max_stable_gain`).
    For the phase margin: |H_OL| = g |L1(f)| is strictly decreasing in f (L1 = P/d, see
    :func:`~fastscc_ctrl.margins.crossover_margins`), so the crossover f_c(g) rises with g and
    g = 1 / |L1(f_c)|. The admissible gains are those whose crossover lies below the first
    frequency f* where 180 + arg L1(f) drops below ``min_phase_margin`` (arg unwrapped from
    -90 deg at f -> 0), i.e. g <= 1 / |L1(f*)|; f* is bracketed on a grid and bisected.
    Vectorised over ``leak``.

    Parameters
    ----------
    plant : Plant or LoopModel
        Frame period, delay and model (a loop's plant is used).
    leak : float or array_like
        Leak factor(s) in (0, 1].
    min_gain_margin : float
        Required gain margin (linear, >= 1).
    min_phase_margin : float
        Required phase margin (deg).
    n_grid : int
        Grid size over (0, f_n] that brackets f*.

    Returns
    -------
    float or ndarray
        The largest admissible gain, shape of ``leak``.

    References
    ----------
    Skogestad & Postlethwaite, *Multivariable Feedback Control*, sec. 2.4.
    """
    plant = as_plant(plant)
    leak = np.asarray(leak, dtype=float)
    out = np.array(_margin_limited_gains(plant, tuple(np.atleast_1d(leak).ravel().tolist()),
                                         float(min_gain_margin), float(min_phase_margin), int(n_grid)))
    return float(out[0]) if leak.ndim == 0 else out.reshape(leak.shape)


@functools.lru_cache(maxsize=256)
def _margin_limited_gains(plant, leaks, min_gain_margin, min_phase_margin, n_grid):
    """:func:`margin_limited_gain` of a plant for a tuple of leaks (cached: a plant's bound is
    asked for by every gain map, adaptive update and study made for it)."""
    lk = np.asarray(leaks, dtype=float)
    gcrit = np.atleast_1d(max_stable_gain(plant, lk))
    f = plant.frequencies(n_grid)
    d, p = plant.integrator_terms(f, 1.0, lk[:, None])
    l1 = p / d
    phase = np.unwrap(np.angle(l1), axis=1)
    below = 180.0 + np.degrees(phase) < min_phase_margin
    has = below.any(axis=1)
    j = np.argmax(below, axis=1)
    rows = np.nonzero(has & (j > 0))[0]
    lo, hi = f[j[rows] - 1], f[j[rows]]
    ref = phase[rows, j[rows] - 1]

    def pm_excess(x):
        dd, pp = plant.integrator_terms(x, 1.0, lk[rows])
        ang = np.angle(pp / dd)
        ang = ang + 2 * np.pi * np.round((ref - ang) / (2 * np.pi))  # continue the unwrap
        return 180.0 + np.degrees(ang) - min_phase_margin

    for _ in range(60):
        mid = 0.5 * (lo + hi)
        pos = pm_excess(mid) > 0
        lo, hi = np.where(pos, mid, lo), np.where(pos, hi, mid)
    g_pm = np.full(lk.size, np.inf)
    dd, pp = plant.integrator_terms(0.5 * (lo + hi), 1.0, lk[rows])
    g_pm[rows] = np.abs(dd) / np.abs(pp)
    g_pm[has & (j == 0)] = 0.0
    return tuple(np.minimum(gcrit / min_gain_margin, g_pm).tolist())


# --------------------------------------------------------------------------------------
# Any linear controller C(z) = B(z^-1) / A(z^-1): the general path.
# --------------------------------------------------------------------------------------

def _general_margins(loop, n_grid):
    """:func:`margins` for any controller (bracketing on the grid, then bisection)."""
    shape = loop.controller.shape
    rows = _Rows(loop)
    n = rows.n
    f = _grid(loop.nyquist_hz, n_grid)
    cols = {name: np.full(n, np.nan) for name in (
        "modulus_margin", "modulus_margin_hz", "correction_bandwidth_hz")}
    pm = np.full(n, np.nan)
    fc = np.full(n, np.nan)
    dm = np.full(n, np.nan)
    gm = np.full(n, np.inf)
    f180 = np.full(n, np.nan)
    crit, crit_owner = [], []
    for s in range(0, n, _CHUNK):
        sel = np.arange(s, min(s + _CHUNK, n))
        d_grid, bp_grid = rows.grid_terms(f, sel)
        h_grid = bp_grid / d_grid
        fx, owner = _general_gain_crossings(rows, f, sel, h_grid)
        d, bp = rows.terms(fx, owner)
        pms = np.remainder(np.angle(bp / d, deg=True), 360.0) - 180.0
        best, at = _pick_by_min(pms, owner, fx, n)
        pm[sel] = best[sel]
        fc[sel] = at[sel]
        dm[sel] = _reduce_min(np.remainder(pms, 360.0) / (360.0 * fx), owner, n)[sel]
        mag, fx, owner = _general_phase_crossings(rows, f, sel, h_grid)
        with np.errstate(divide="ignore"):
            best, at = _pick_by_min(1.0 / mag, owner, fx, n)
            crit.append(1.0 / mag)
        crit_owner.append(owner)
        gm[sel] = best[sel]
        f180[sel] = at[sel]
        _modulus_and_bandwidth_rows(cols, sel, f, rows, np.abs(d_grid + bp_grid) / np.abs(d_grid))
    pm[~np.isfinite(fc)] = np.nan
    dm[~np.isfinite(fc)] = np.nan
    scale = _max_stable_scale(loop, np.concatenate(crit), np.concatenate(crit_owner))
    stable = np.asarray(_stable_general(loop, scale)).ravel()
    dm[~stable] = np.nan
    ng = np.asarray(_noise_gain_general(loop, rows)).ravel()
    ng[~stable] = np.nan
    with np.errstate(divide="ignore"):
        gm_db = 20 * np.log10(gm)
    out = dict(cols, stable=stable, phase_margin_deg=pm, crossover_hz=fc, gain_margin=gm,
               gain_margin_db=gm_db, phase_crossover_hz=f180, delay_margin_s=dm,
               max_stable_gain=np.full(n, np.nan),
               max_stable_scale=np.asarray(scale).ravel(),
               noise_gain=ng)
    return Margins(**{k: v.reshape(shape) for k, v in out.items()})


def _modulus_and_bandwidth_rows(cols, sel, f, rows, ret):
    """Modulus margin and correction bandwidth of rows ``sel`` of any controller, from
    |1 + H_OL| ``ret`` on the grid ``f`` (:func:`_modulus_and_bandwidth_from`)."""

    def dist(x, idx):
        dd, bb = rows.terms(x, sel[idx])
        return np.abs(dd + bb) / np.abs(dd)

    _modulus_and_bandwidth_from(cols, sel, f, ret, dist)


def _noise_gain_general(loop, rows, n_panels=512, order=8):
    """:func:`noise_gain` for any controller (same quadrature), chunked over rows."""
    nodes, weights = _quadrature(loop.nyquist_hz, n_panels, order)
    out = np.empty(rows.n)
    for s in range(0, rows.n, _CHUNK):
        sel = np.arange(s, min(s + _CHUNK, rows.n))
        d, bp = rows.grid_terms(nodes, sel)
        out[sel] = (np.abs(bp) ** 2 / np.abs(d + bp) ** 2) @ weights
    return out.reshape(loop.controller.shape) / loop.nyquist_hz
