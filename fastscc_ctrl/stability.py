"""Stability of modal DM loops: closed-loop poles, stability verdicts and stability limits.

Every quantity is computed for all loops of a :class:`~fastscc_ctrl.loop.LoopModel` whose
controller holds arrays of gains (and leaks) in one call.

Discrete model: a loop is stable when all closed-loop poles, the roots of the
characteristic polynomial A(z) + B(z) P(z) (for an integrator (z - l) z^(m+1) +
g ((1 - a) z + a)), lie strictly inside the unit circle (Franklin, Powell & Workman,
*Digital Control of Dynamic Systems*, 3rd ed., ch. 4 and 7). The roots of many polynomials
of one degree are the eigenvalues of their stacked companion matrices, as
:func:`numpy.roots` computes them one at a time (Edelman & Murakami, "Polynomial roots from
companion matrix eigenvalues", *Math. Comp.* 64, 763, 1995). For integrators with delays
over 62 frames, where that eigenproblem grows large, the critical-gain criterion below
gives the same answer for these controllers (tests/test_margins.py checks it against the
Jury criterion).

Hybrid model (a frequency response, no poles): the Nyquist criterion. For these
controllers the open loop has no unstable pole (the integrator's pole at z = 1 is
indented), the loop with g -> 0 is stable, and the number of encirclements of -1 first
changes when g reaches the smallest critical gain 1 / max_k |P(f_k) / d(f_k)| over the phase
crossovers f_k (H_OL real and negative, found by :mod:`fastscc_ctrl.crossings`), which is
therefore the maximum stable gain (Skogestad & Postlethwaite, *Multivariable Feedback
Control*, 2nd ed., sec. 2.4: the gain margin). Any controller: the poles of 1 + k C P cross
the unit circle only at the critical scalings k = 1/|C P| of the phase crossovers
(:func:`max_stable_scale`).

A zero gain (open loop) is reported stable.
"""

import numpy as np

from .controllers import Integrator, LeakyIntegrator  # noqa: F401 (Integrator: doctests)
from .crossings import (_CHUNK, _general_phase_crossings, _grid, _phase_crossings_unit, _reduce_min,
                        _Rows)
from .loop import LoopModel, Plant, as_loop, as_plant  # noqa: F401 (LoopModel, Plant: doctests)

__all__ = [
    "max_stable_gain",
    "max_stable_scale",
    "characteristic_polynomial",
    "closed_loop_poles",
    "is_stable",
]

_MAX_POLE_DEGREE = 62  # longer delays: the critical-gain criterion instead of a big eigenproblem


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

    Examples
    --------
    One frame of delay (m = 1, a = 0): (z - 1) z + g = z^2 - z + 2/9 = (z - 1/3) (z - 2/3).

    >>> p = closed_loop_poles(LoopModel(Plant(0.004, 0.004, "discrete"), Integrator(2 / 9)))
    >>> np.sort(np.abs(p)).round(12).tolist()
    [0.333333333333, 0.666666666667]
    """
    ch = characteristic_polynomial(loop)
    poles = _roots_batched(ch.reshape(-1, ch.shape[-1]))
    return poles.reshape(loop.controller.shape + poles.shape[-1:])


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

    Examples
    --------
    >>> is_stable(LoopModel(Plant(0.004, 0.001, "discrete"), Integrator(np.array([3.9, 4.1]))))
    array([ True, False])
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
