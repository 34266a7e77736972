"""Stability and stability margins of modal DM loops, vectorised over gains and leaks.

Every quantity is computed for all loops of a :class:`~fastscc_ctrl.loop.LoopModel` whose
controller holds arrays of gains (and leaks) in one call. Crossings are first bracketed on
a frequency grid over (0, f_n] and then refined by vectorised bisection to machine
precision, never read off the nearest grid point (a known pitfall of python-control's
``stability_margins``); a phase crossing exactly at the Nyquist frequency is detected
explicitly.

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
  sum of the squared noise impulse response, by Parseval).

Stability: discrete model, all closed-loop poles (roots of (z - l) z^(m+1) +
g ((1 - a) z + a)) strictly inside the unit circle (for delays over 62 frames, where that
eigenproblem grows large, the critical-gain criterion below, which gives the same answer for
these controllers: tests/test_margins.py checks it against the Jury criterion); hybrid
model, the Nyquist criterion: for
these controllers the open loop has no unstable pole (the integrator's pole at z = 1 is
indented), the loop with g -> 0 is stable, and the number of encirclements of -1 first
changes when g reaches the smallest critical gain 1 / max_k |P(f_k) / d(f_k)| over the phase
crossovers f_k, which is therefore the maximum stable gain. A zero gain (open loop) is
reported stable.
"""

import functools
from dataclasses import dataclass, fields

import numpy as np

from .controllers import Integrator, LeakyIntegrator  # noqa: F401 (Integrator: doctests)
from .loop import LoopModel, Plant, as_loop, as_plant  # noqa: F401 (LoopModel, Plant: doctests)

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

_BISECT_ITERS = 56  # bracket width / 2^56: below double precision of any grid step
_CHUNK = 256  # loops evaluated together on the grid (bounds memory to ~tens of MB)
_MAX_POLE_DEGREE = 62  # longer delays: the critical-gain criterion instead of a big eigenproblem


def _grid(f_n, n):
    """Frequencies for bracketing: geometric near 0 (integrator crossovers of tiny gains),
    then uniform to exactly f_n."""
    low = np.geomspace(1e-10, 1e-3, 160, endpoint=False)
    return f_n * np.concatenate([low, np.linspace(1e-3, 1.0, n)])


def _bisect(fun, lo, hi, n_iter=_BISECT_ITERS):
    """Vectorised bisection of ``fun`` (elementwise) on brackets [lo, hi] with a sign change."""
    flo = fun(lo)
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        fm = fun(mid)
        left = np.signbit(fm) == np.signbit(flo)
        lo = np.where(left, mid, lo)
        flo = np.where(left, fm, flo)
        hi = np.where(left, hi, mid)
    return 0.5 * (lo + hi)


def _golden_min(fun, lo, hi, n_iter=80):
    """Vectorised golden-section minimisation of ``fun`` on [lo, hi]."""
    r = (np.sqrt(5.0) - 1) / 2
    a, b = lo.copy(), hi.copy()
    c, d = b - r * (b - a), a + r * (b - a)
    fc, fd = fun(c), fun(d)
    for _ in range(n_iter):
        left = fc < fd
        b = np.where(left, d, b)
        a = np.where(left, a, c)
        d_new = np.where(left, c, a + r * (b - a))
        c_new = np.where(left, b - r * (b - a), d)
        fc_new = np.where(left, fun(c_new), fd)
        fd_new = np.where(left, fc, fun(d_new))
        c, d, fc, fd = c_new, d_new, fc_new, fd_new
    x = 0.5 * (a + b)
    return x, fun(x)


def _reduce_min(values, owner, n, fill=np.inf):
    """Minimum of ``values`` grouped by ``owner`` (in 0..n-1), ``fill`` where a group is empty."""
    out = np.full(n, fill)
    np.minimum.at(out, owner, values)
    return out


def _pick_by_min(values, owner, payload, n):
    """For each group, the ``payload`` at the group's minimum of ``values`` (NaN if empty)."""
    best = _reduce_min(values, owner, n)
    out = np.full(n, np.nan)
    hit = values == best[owner]
    out[owner[hit]] = payload[hit]
    return best, out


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
        Largest k for which k C(z) is stable (:func:`max_stable_scale`); g_max / g for an
        integrator.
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


def closed_loop_poles(loop):
    """Closed-loop poles of the discrete model, shape ``controller.shape + (N,)``.

    Roots of the characteristic polynomial (:func:`characteristic_polynomial`); for an
    integrator (z - l) z^(m+1) + g ((1 - a) z + a) (the discrete model). Computed
    for all loops at once as eigenvalues of stacked companion matrices.

    Parameters
    ----------
    loop : LoopModel
        Any controller.

    Returns
    -------
    ndarray of complex
    """
    ch = characteristic_polynomial(loop)
    poles = _roots_batched(ch.reshape(-1, ch.shape[-1]))
    return poles.reshape(loop.controller.shape + poles.shape[-1:])


def _phase_crossings_unit(plant, leaks, n_grid):
    """Phase crossover of largest |P/d| of the unit-gain loop, for each leak in ``leaks``.

    Returns ``(max |L1| over the crossings, its frequency)``, (0, NaN) without a crossing;
    L1 = P/d is the loop with g = 1, whose phase does not depend on the gain. Cached: a gain
    map asks for the same few leaks several times (bound, margins, stability).
    """
    peak, f180 = _phase_crossings_cached(plant, tuple(np.asarray(leaks, float).tolist()),
                                         int(n_grid))
    return peak.copy(), f180.copy()


@functools.lru_cache(maxsize=64)
def _phase_crossings_cached(plant, leaks, n_grid):
    leaks = np.asarray(leaks, dtype=float)
    f = _grid(plant.nyquist_hz, n_grid)
    peak = np.zeros(leaks.size)
    f180 = np.full(leaks.size, np.nan)
    for s in range(0, leaks.size, _CHUNK):
        l = leaks[s:s + _CHUNK, None]
        d, p = plant.integrator_terms(f, 1.0, l)
        (mags, fx), owner = _phase_crossings(p / d, f, plant, 1.0, l)
        best, at = _pick_by_min(-mags, owner, fx, l.shape[0])
        peak[s:s + _CHUNK] = np.where(np.isfinite(best), -best, 0.0)
        f180[s:s + _CHUNK] = at
    return peak, f180


def _phase_crossings(h, f, plant, g, l):
    """Phase crossovers (H real and negative) of loops ``h`` (n, F) on grid ``f``.

    Returns ``((|H| at crossings, crossing frequencies), owner index)``.
    """
    n = h.shape[0]
    g = np.broadcast_to(g, (n, 1))[:, 0]
    l = np.broadcast_to(l, (n, 1))[:, 0]
    im = h.imag / np.abs(h)
    neg = h.real < 0
    # a crossing exactly at Nyquist (the discrete model's z = -1 is real): |Im| ~ rounding;
    # it is taken as such, and the sign of that rounding is not read as a crossing before it
    last = h[:, -1]
    at_ny_mask = (np.abs(im[:, -1]) <= 1e-9) & (last.real < 0)
    im[at_ny_mask, -1] = im[at_ny_mask, -2]
    i, j = np.nonzero((np.signbit(im[:, :-1]) != np.signbit(im[:, 1:])) & neg[:, :-1] & neg[:, 1:])

    def fun(x):
        d, gp = plant.integrator_terms(x, g[i], l[i])
        hh = gp / d
        return hh.imag / np.abs(hh)

    fx = _bisect(fun, f[j], f[j + 1])
    at_ny = np.nonzero(at_ny_mask)[0]
    owner = np.concatenate([i, at_ny])
    fx = np.concatenate([fx, np.full(at_ny.size, f[-1])])
    d, gp = plant.integrator_terms(fx, g[owner], l[owner])
    return (np.abs(gp / d), fx), owner


def max_stable_gain(plant, leak=1.0, n_grid=4096):
    """Largest integrator gain for which the loop is stable.

    Parameters
    ----------
    plant : Plant or LoopModel
        Frame period, delay and model (a loop's plant is used; its controller is ignored).
    leak : float or array_like
        Leak factor(s) in (0, 1]; 1 is the integrator.
    n_grid : int
        Bracketing grid size over (0, f_n].

    Returns
    -------
    float or ndarray
        1 / max_k |P(f_k)/d(f_k)| over the phase crossovers f_k (module docstring);
        inf if the Nyquist curve never crosses the negative real axis.

    Examples
    --------
    >>> round(float(max_stable_gain(Plant(0.004, 0.001, "discrete"))), 6)
    4.0
    >>> round(float(max_stable_gain(Plant(0.004, 0.001, "hybrid"))), 3)
    2.533
    """
    plant = as_plant(plant)
    LeakyIntegrator(0.0, leak)  # validates the leak
    leaks = np.atleast_1d(np.asarray(leak, dtype=float)).ravel()
    ul, inv = np.unique(leaks, return_inverse=True)
    peak, _ = _phase_crossings_unit(plant, ul, n_grid)
    with np.errstate(divide="ignore"):
        out = (1.0 / peak)[inv]
    return float(out[0]) if np.ndim(leak) == 0 else out.reshape(np.shape(leak))


def _integrator_loop(loop):
    """The loop with its controller in integrator form, or None (the general path)."""
    integ = loop.controller.integrator_form()
    return None if integ is None else loop.with_controller(integ)


def is_stable(loop):
    """Whether each loop is stable (module docstring), shape ``controller.shape``.

    Discrete model: exact, from the closed-loop poles, for any controller. Hybrid model:
    k = 1 below the first critical scaling (:func:`max_stable_scale`). A controller without
    feedback (zero numerator) leaves the open loop, reported stable.

    Parameters
    ----------
    loop : LoopModel

    Returns
    -------
    ndarray of bool
    """
    loop = as_loop(loop)
    fast = _integrator_loop(loop)
    if fast is None:
        return _stable_general(loop)
    loop = fast
    shape = loop.controller.shape
    g = np.broadcast_to(loop.gain, shape)
    if loop.model == "discrete" and loop.plant.m <= _MAX_POLE_DEGREE:
        poles = closed_loop_poles(loop)
        inside = np.max(np.abs(poles), axis=-1) < 1.0
    else:
        gmax = max_stable_gain(loop.plant, np.broadcast_to(loop.leak, shape))
        inside = g < gmax
    return np.asarray(inside | (g == 0))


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


def _log_bisect(fun, lo, hi, n_iter=48):
    """Vectorised bisection in log f of ``fun``, positive at ``lo`` and negative at ``hi``.

    48 halvings of a log range of at most ln(1e12) ~ 28 leave 1e-13 relative in f.
    """
    a, b = np.log(lo), np.log(hi)
    for _ in range(n_iter):
        mid = 0.5 * (a + b)
        pos = fun(np.exp(mid)) > 0
        a = np.where(pos, mid, a)
        b = np.where(pos, b, mid)
    return np.exp(0.5 * (a + b))


def crossover_margins(loop, n_grid=4096):
    """Phase, gain and delay margins, crossovers and maximum stable gain of every loop.

    The cheap part of :func:`margins`, used where only these are needed (gain maps of
    thousands of modes). |H_OL| is strictly decreasing on (0, f_n] for these controllers
    (|P| is non-increasing: sinc^2(fT) in the hybrid model, |(1-a) + a z^-1| in the discrete
    one; 1/|1 - l z^-1| decreases), so there is at most one gain crossover, found by
    bisection in log f without a grid. The phase of H_OL does not depend on the gain, so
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
        idx = np.nonzero((g > 0) & (logmag(np.full(g.size, f_lo), slice(None)) > 0)
                         & (logmag(np.full(g.size, f_n), slice(None)) < 0))[0]
    fc = np.full(g.size, np.nan)
    fc[idx] = _log_bisect(lambda f: logmag(f, idx), np.full(idx.size, f_lo), np.full(idx.size, f_n))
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
    fmm, mm = _golden_min(lambda x: dist(x, rows), lo, hi)
    at_end = ret[:, -1] <= mm  # minimum on the Nyquist end point itself
    cols["modulus_margin"][where] = np.where(at_end, ret[:, -1], mm)
    cols["modulus_margin_hz"][where] = np.where(at_end, f[-1], fmm)

    # correction bandwidth: first f with |H_rej| = 1, i.e. |1 + H_OL| = 1
    amplifies = ret <= 1.0
    change = amplifies[:, 1:] & ~amplifies[:, :-1]
    ib = np.nonzero(change.any(axis=1))[0]
    jb = np.argmax(change[ib], axis=1)
    fb = _bisect(lambda x: np.log(dist(x, ib)), f[jb], f[jb + 1])
    cb = np.full(n, np.nan)
    cb[ib] = fb
    cols["correction_bandwidth_hz"][where] = cb


def margin_limited_gain(plant, leak=1.0, min_gain_margin=2.0,
                        min_phase_margin=30.0, n_grid=4096):
    """Largest gain with gain margin >= ``min_gain_margin`` and PM >= ``min_phase_margin``.

    The gain margin is g_crit / g (g_crit: :func:`~fastscc_ctrl.margins.max_stable_gain`).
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
    lk = np.atleast_1d(leak).ravel()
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
    out = np.minimum(gcrit / min_gain_margin, g_pm)
    return float(out[0]) if leak.ndim == 0 else out.reshape(leak.shape)


# --------------------------------------------------------------------------------------
# Any linear controller C(z) = B(z^-1) / A(z^-1): the general path.
# --------------------------------------------------------------------------------------

class _Rows:
    """The loops of a LoopModel flattened to rows: evaluates (A, B P) at per-row frequencies.

    ``terms(x, idx)``: x of shape (k,) (one frequency per selected row) or (k, F) (a grid
    per selected row), rows ``idx`` (k,).
    """

    def __init__(self, loop):
        self.plant, self.ts = loop.plant, loop.ts
        b, a = loop.controller.coefficients()
        self.b = np.asarray(b, dtype=float).reshape(-1, b.shape[-1])
        self.a = np.asarray(a, dtype=float).reshape(-1, a.shape[-1])
        self.n = self.b.shape[0]

    def terms(self, x, idx):
        x = np.asarray(x, dtype=float)
        zinv = np.exp(-2j * np.pi * x * self.ts)
        num = _rows_polyval(self.b[idx], zinv)
        den = _rows_polyval(self.a[idx], zinv)
        return den, num * self.plant.response(x)

    def grid_terms(self, f, idx):
        """(A, B P) of rows ``idx`` on one frequency grid ``f`` (F,): shape (k, F), with
        z^-1 and the plant evaluated once for all rows."""
        zinv = np.exp(-2j * np.pi * f * self.ts)
        num = _grid_polyval(self.b[idx], zinv)
        den = _grid_polyval(self.a[idx], zinv)
        return den, num * self.plant.response(f)


def _grid_polyval(c, zinv):
    """sum_k c[r, k] zinv^k for every row r on a shared grid zinv (F,): (rows, F)."""
    if c.shape[1] == 1:
        return np.broadcast_to(c[:, :1].astype(complex), (c.shape[0], zinv.size))
    powers = zinv[None, :] ** np.arange(c.shape[1])[:, None]  # (K, F)
    return c.astype(complex) @ powers


def _rows_polyval(c, zinv):
    """sum_k c[r, k] zinv[r, ...]^k for every row r (Horner)."""
    shape = (c.shape[0],) + (1,) * (zinv.ndim - 1)
    out = np.broadcast_to(c[:, -1].reshape(shape), zinv.shape).astype(complex)
    for k in range(c.shape[1] - 2, -1, -1):
        out = out * zinv + c[:, k].reshape(shape)
    return out


def characteristic_polynomial(loop):
    """Closed-loop characteristic polynomial of the sampled loop, in descending powers of z.

    :meth:`LoopModel.characteristic_polynomial <fastscc_ctrl.loop.LoopModel.characteristic_polynomial>`.

    Parameters
    ----------
    loop : LoopModel
        Any controller; the model is ignored (the sampled loop is the discrete one).

    Returns
    -------
    ndarray (*controller.shape, N + 1)
    """
    return as_loop(loop).characteristic_polynomial()


def _roots_batched(coeffs):
    """Roots of many polynomials of one degree (descending coefficients, rows), as eigenvalues
    of stacked companion matrices; shape (rows, N)."""
    c = coeffs / coeffs[:, :1]
    deg = c.shape[1] - 1
    if deg == 0:
        return np.zeros((c.shape[0], 0), dtype=complex)
    comp = np.zeros((c.shape[0], deg, deg))
    comp[:, 0, :] = -c[:, 1:]
    comp[:, np.arange(1, deg), np.arange(deg - 1)] = 1.0
    return np.linalg.eigvals(comp)


def _general_phase_crossings(rows, f, sel, h=None):
    """Phase crossovers (B P / A real and negative) of rows ``sel`` on the grid ``f``.

    ``h``: H_OL of those rows on the grid, if already computed. Returns ``(|H| at the
    crossings, their frequencies, owner row)``; a crossing exactly at Nyquist (z = -1 is real
    in the discrete model) is taken as such (python-control #87).
    """
    if h is None:
        d, bp = rows.grid_terms(f, sel)
        h = bp / d
    with np.errstate(invalid="ignore", divide="ignore"):
        im = h.imag / np.abs(h)
    neg = h.real < 0
    at_ny_mask = (np.abs(im[:, -1]) <= 1e-9) & neg[:, -1]
    im[at_ny_mask, -1] = im[at_ny_mask, -2]
    i, j = np.nonzero((np.signbit(im[:, :-1]) != np.signbit(im[:, 1:])) & neg[:, :-1] & neg[:, 1:])

    def fun(x):
        dd, bb = rows.terms(x, sel[i])
        hh = bb / dd
        return hh.imag / np.abs(hh)

    fx = np.concatenate([_bisect(fun, f[j], f[j + 1]), np.full(at_ny_mask.sum(), f[-1])])
    owner = np.concatenate([sel[i], sel[np.nonzero(at_ny_mask)[0]]])
    dd, bb = rows.terms(fx, owner)
    return np.abs(bb / dd), fx, owner


def _general_gain_crossings(rows, f, sel, h):
    """Gain crossovers |B P / A| = 1 of rows ``sel`` (H_OL ``h`` on the grid ``f``):
    (frequencies, owner row)."""
    with np.errstate(divide="ignore"):
        lm = np.log(np.abs(h))
    i, j = np.nonzero(np.signbit(lm[:, :-1]) != np.signbit(lm[:, 1:]))

    def fun(x):
        dd, bb = rows.terms(x, sel[i])
        with np.errstate(divide="ignore"):
            return np.log(np.abs(bb)) - np.log(np.abs(dd))

    return _bisect(fun, f[j], f[j + 1]), sel[i]


def _critical_scales(loop, n_grid):
    """All critical scalings k = 1/|L(f_180)| of every loop: (values, owner row)."""
    rows = _Rows(loop)
    f = _grid(loop.nyquist_hz, n_grid)
    parts = [_general_phase_crossings(rows, f, np.arange(s, min(s + _CHUNK, rows.n)))
             for s in range(0, rows.n, _CHUNK)]
    mag = np.concatenate([p[0] for p in parts])
    owner = np.concatenate([p[2] for p in parts])
    with np.errstate(divide="ignore"):
        return 1.0 / mag, owner


def _stable_discrete_scaled(loop, k, owner):
    """Exact stability of the sampled loops k C (rows ``owner`` of the loop), by poles."""
    ch = characteristic_polynomial(loop)
    ch = ch.reshape(-1, ch.shape[-1])
    aa = np.asarray(loop.controller.coefficients()[1])
    aa = aa.reshape(-1, aa.shape[-1])
    base = np.zeros_like(ch)
    base[:, :aa.shape[1]] = aa
    # A + k (B P): the B P part is ch - A
    poly = base[owner] + k[:, None] * (ch - base)[owner]
    if poly.shape[0] == 0:
        return np.zeros(0, bool)
    return np.max(np.abs(_roots_batched(poly)), axis=1, initial=0.0) < 1.0


def max_stable_scale(loop, n_grid=4096):
    """Largest k for which the loop with controller k C(z) is stable, for every controller.

    The poles of 1 + k C P cross the unit circle only where C P is real and negative, at
    k = 1/|C P| (the critical scalings, at the phase crossovers, whose frequencies do not
    depend on k). If the loop is stable for k -> 0+ (e.g. an integrator), the answer is the
    first critical scaling met as k grows from 0 (inf if none); otherwise (a conditionally
    stable loop) it is the upper end of the stable interval of k that contains k = 1, and NaN
    if k = 1 is unstable. Discrete model: the stability of each interval between critical
    scalings is decided exactly from the closed-loop poles. Hybrid model (no poles): the
    Nyquist argument of the module docstring, valid for controllers without poles outside
    the unit circle (others give NaN). For an integrator C = g / (1 - l z^-1) this is
    g_max / g (:func:`max_stable_gain`).

    Parameters
    ----------
    loop : LoopModel
        Any controller (array of controllers: the result has its shape).
    n_grid : int
        Bracketing grid size over (0, f_n].

    Returns
    -------
    ndarray of float, shape ``controller.shape``

    References
    ----------
    Skogestad & Postlethwaite, *Multivariable Feedback Control*, 2nd ed., sec. 2.4 (gain
    margin); Franklin, Powell & Workman, *Digital Control of Dynamic Systems*, ch. 7.
    """
    return _max_stable_scale(loop, *_critical_scales(loop, n_grid))


def _max_stable_scale(loop, kc, owner):
    """:func:`max_stable_scale` from the critical scalings ``kc`` of rows ``owner``."""
    shape = loop.controller.shape
    n = int(np.prod(shape, dtype=int))
    order = np.lexsort((kc, owner))
    kc, owner = kc[order], owner[order]
    first = _reduce_min(kc, owner, n)
    if loop.model == "hybrid":
        _, aa = loop.controller.coefficients()
        aa = np.asarray(aa).reshape(-1, aa.shape[-1])
        poles = _roots_batched(aa) if aa.shape[1] > 1 else np.zeros((aa.shape[0], 0))
        ok = np.max(np.abs(poles), axis=1, initial=0.0) <= 1.0 + 1e-12
        out = np.where(np.broadcast_to(ok, (n,)), first, np.nan)
        return out.reshape(shape)
    # test scales: one inside each interval between consecutive critical scalings
    counts = np.bincount(owner, minlength=n)
    starts = np.r_[0, np.cumsum(counts)[:-1]]
    # vectorised: interval q of row r spans (edge[q-1], edge[q]) with edge[-1] = 0 and
    # edge[counts] = inf
    rows_iv = np.repeat(np.arange(n), counts + 1)
    pos = np.arange(rows_iv.size) - np.repeat(starts + np.arange(n), counts + 1)
    idx_lo = starts[rows_iv] + pos - 1
    idx_hi = starts[rows_iv] + pos
    has_lo = pos > 0
    has_hi = pos < counts[rows_iv]
    padded = np.r_[kc, 0.0]  # a safe index target where an edge does not exist
    lo = np.where(has_lo, padded[np.where(has_lo, idx_lo, -1)], 0.0)
    hi = np.where(has_hi, padded[np.where(has_hi, idx_hi, -1)], np.inf)
    with np.errstate(invalid="ignore", over="ignore"):
        test = np.where(has_hi & has_lo, np.sqrt(lo * np.where(has_hi, hi, 1.0)),
                        np.where(has_hi, 0.5 * hi, np.where(has_lo, 2.0 * lo, 1.0)))
    stable_iv = _stable_discrete_scaled(loop, test, rows_iv)
    out = np.full(n, np.nan)
    from_zero = stable_iv[pos == 0]  # interval 0 of each row, in row order
    out[from_zero] = first[from_zero]
    contains_one = (lo < 1.0) & (1.0 <= hi) & stable_iv
    r1 = rows_iv[contains_one & ~from_zero[rows_iv]]
    out[r1] = hi[contains_one & ~from_zero[rows_iv]]
    out[np.asarray(loop.controller.is_zero()).ravel()] = np.inf  # no feedback at any k
    return out.reshape(shape)


def _stable_general(loop, scale=None):
    """Stability of every loop of any controller (exact in the discrete model); ``scale``:
    :func:`max_stable_scale`, if already computed (the hybrid verdict)."""
    shape = loop.controller.shape
    zero = np.asarray(loop.controller.is_zero()).reshape(shape)
    if loop.model == "discrete":
        ch = characteristic_polynomial(loop)
        ch = ch.reshape(-1, ch.shape[-1])
        stable = np.max(np.abs(_roots_batched(ch)), axis=1, initial=0.0) < 1.0
        return stable.reshape(shape) | zero
    scale = max_stable_scale(loop) if scale is None else scale
    return (np.asarray(scale).reshape(shape) > 1.0) | zero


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
