"""Crossings of loop frequency responses: bracketed on a grid, refined by bisection.

The margins and the stability limits of :mod:`fastscc_ctrl.margins` and
:mod:`fastscc_ctrl.stability` are read at the frequencies where the open-loop response
H_OL(f) of a loop crosses the unit circle (a gain crossover, |H_OL| = 1) or the negative
real axis (a phase crossover, H_OL real and negative). This module finds them, for all the
loops of a :class:`~fastscc_ctrl.loop.LoopModel` at once:

- each crossing is first bracketed by a sign change on a frequency grid over (0, f_n]
  (geometric near 0, where the gain crossovers of tiny integrator gains lie, then uniform
  to exactly f_n), and then refined by vectorised bisection to machine precision, never
  read off the nearest grid point (a known pitfall of python-control's
  ``stability_margins``);
- a phase crossing exactly at the Nyquist frequency (the discrete model's z = -1 is real)
  is detected explicitly, since rounding gives its imaginary part either sign (python-control
  issue #87);
- a minimum (that of |1 + H_OL|, the modulus margin) is refined by golden-section search
  about the grid's smallest value.

A phase crossover is a sign change of Im H / |H| where Re H < 0; a gain crossover a sign
change of ln |H|. Bisection keeps the sub-interval with the sign change and halves the
bracket each step (Press et al., *Numerical Recipes*, 3rd ed., sec. 9.1), so 56 halvings
bring any grid step below double precision; a gain crossover, a zero of the smooth, monotone
ln |H_OL| (nearly linear in ln f), is found by Illinois false position in ln f instead (a
few steps, :func:`false_position`); golden-section search shrinks a bracket of a
unimodal function by (sqrt 5 - 1)/2 per step (ibid., sec. 10.2; Kiefer 1953).

Integrator loops C = g / (1 - l z^-1) use the plant's closed-form terms
(:meth:`Plant.integrator_terms <fastscc_ctrl.loop.Plant.integrator_terms>`); any other
controller B(z^-1)/A(z^-1) is evaluated row by row (the loops flattened to rows) as
(A, B P). Definitions of the margins: :mod:`fastscc_ctrl.margins`.
"""

import functools

import numpy as np

__all__ = ["bisect", "false_position", "golden_section_min"]

_BISECT_ITERS = 56  # bracket width / 2^56: below double precision of any grid step
_CHUNK = 256  # loops evaluated together on the grid (bounds memory to ~tens of MB)


def _grid(f_n, n):
    """Frequencies for bracketing: geometric near 0 (integrator crossovers of tiny gains),
    then uniform to exactly f_n."""
    low = np.geomspace(1e-10, 1e-3, 160, endpoint=False)
    return f_n * np.concatenate([low, np.linspace(1e-3, 1.0, n)])


def bisect(fun, lo, hi, n_iter=_BISECT_ITERS):
    """Vectorised bisection of ``fun`` (elementwise) on brackets [lo, hi] with a sign change.

    Each step keeps the half of every bracket whose ends have opposite signs (the sign bit
    of ``fun``, so -0.0 counts as negative).

    Parameters
    ----------
    fun : callable
        ``fun(x)`` for an array ``x`` of the brackets' shape, evaluated elementwise.
    lo, hi : ndarray
        Ends of the brackets, ``fun`` of opposite signs at the two ends of each.
    n_iter : int
        Halvings; the default 56 leaves a bracket of width (hi - lo) / 2^56.

    Returns
    -------
    ndarray
        The midpoints of the final brackets, shape of ``lo``.

    References
    ----------
    Press, Teukolsky, Vetterling & Flannery, *Numerical Recipes*, 3rd ed., sec. 9.1.

    Examples
    --------
    >>> x = bisect(lambda x: x * x - 2.0, np.array([0.0, -2.0]), np.array([2.0, 0.0]))
    >>> bool(np.allclose(x, [2 ** 0.5, -2 ** 0.5], rtol=1e-15))
    True
    """
    flo = fun(lo)
    for _ in range(n_iter):
        mid = 0.5 * (lo + hi)
        fm = fun(mid)
        left = np.signbit(fm) == np.signbit(flo)
        lo = np.where(left, mid, lo)
        flo = np.where(left, fm, flo)
        hi = np.where(left, hi, mid)
    return 0.5 * (lo + hi)


def false_position(fun, lo, hi, flo, fhi, tol=1e-14, n_iter=60):
    """Vectorised regula falsi with the Illinois modification on brackets with a sign change.

    Each step takes the secant's zero between the bracket's ends and keeps the half with the
    sign change; an end kept twice in a row has its function value halved (Illinois), which
    makes the convergence superlinear (order ~1.44) where plain false position would creep.
    A bracket is done once its estimate moves by at most ``tol`` (or ``fun`` is zero there),
    and only the brackets not yet done are evaluated.

    Parameters
    ----------
    fun : callable
        ``fun(x, rows)``: the function of brackets ``rows`` (int array) at ``x`` (same length).
    lo, hi : ndarray (n,)
        Ends of the brackets.
    flo, fhi : ndarray (n,)
        ``fun`` at those ends, of opposite signs (or zero).
    tol : float
        Absolute tolerance on the zero.
    n_iter : int
        Most steps.

    Returns
    -------
    ndarray (n,)
        The zeros.

    References
    ----------
    Dowell & Jarratt, "A modified regula falsi method for computing the root of an
    equation", *BIT* 11, 168 (1971); Press et al., *Numerical Recipes*, 3rd ed., sec. 9.2.

    Examples
    --------
    >>> fun = lambda x, rows: np.log(x) - np.log([2.0, 5.0])[rows]
    >>> lo, hi = np.array([1.0, 1.0]), np.array([3.0, 9.0])
    >>> x = false_position(fun, lo, hi, fun(lo, np.arange(2)), fun(hi, np.arange(2)))
    >>> bool(np.allclose(x, [2.0, 5.0], rtol=1e-14))
    True
    """
    lo, hi = np.array(lo, dtype=float), np.array(hi, dtype=float)
    flo, fhi = np.array(flo, dtype=float), np.array(fhi, dtype=float)
    x = np.where(flo == 0, lo, hi)
    kept = np.zeros(lo.shape, np.int8)  # +1: lo kept by the last step, -1: hi kept
    live = np.nonzero((flo != 0) & (fhi != 0))[0]
    for _ in range(n_iter):
        if live.size == 0:
            break
        a, b, fa, fb = lo[live], hi[live], flo[live], fhi[live]
        span = fb - fa
        with np.errstate(divide="ignore", invalid="ignore"):
            xn = np.where(span != 0, (a * fb - b * fa) / span, 0.5 * (a + b))
        xn = np.clip(xn, np.minimum(a, b), np.maximum(a, b))
        fx = fun(xn, live)
        same = np.signbit(fx) == np.signbit(fa)  # the zero lies in [xn, b]
        k = kept[live]
        lo[live], flo[live] = np.where(same, xn, a), np.where(same, fx, fa)
        hi[live] = np.where(same, b, xn)
        fhi[live] = np.where(same, np.where(k == -1, 0.5 * fb, fb), fx)  # hi kept again: halved
        flo[live] = np.where(~same & (k == 1), 0.5 * flo[live], flo[live])
        kept[live] = np.where(same, -1, 1)
        done = (np.abs(xn - x[live]) <= tol) | (fx == 0)
        x[live] = xn
        live = live[~done]
    return x


def golden_section_min(fun, lo, hi, n_iter=80):
    """Vectorised golden-section minimisation of ``fun`` on [lo, hi].

    Each step shrinks every bracket by r = (sqrt 5 - 1)/2 ~ 0.618, so 80 steps leave
    r^80 ~ 2e-17 of its width: the minimiser of a unimodal function to double precision.

    Parameters
    ----------
    fun : callable
        ``fun(x)`` for an array ``x`` of the brackets' shape, evaluated elementwise.
    lo, hi : ndarray
        Ends of the brackets (copied, not modified).
    n_iter : int
        Steps.

    Returns
    -------
    x : ndarray
        The minimisers (midpoints of the final brackets).
    value : ndarray
        ``fun(x)``.

    References
    ----------
    Kiefer, "Sequential minimax search for a maximum", *Proc. Am. Math. Soc.* 4, 502 (1953);
    Press, Teukolsky, Vetterling & Flannery, *Numerical Recipes*, 3rd ed., sec. 10.2.

    Examples
    --------
    >>> x, v = golden_section_min(lambda x: (x - 0.3) ** 2, np.array([0.0]), np.array([1.0]))
    >>> bool(abs(x[0] - 0.3) < 1e-7), bool(v[0] < 1e-14)
    (True, True)
    """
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


# --------------------------------------------------------------------------------------
# Integrators C(z) = g / (1 - l z^-1): the plant's closed-form terms.
# --------------------------------------------------------------------------------------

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

    fx = bisect(fun, f[j], f[j + 1])
    at_ny = np.nonzero(at_ny_mask)[0]
    owner = np.concatenate([i, at_ny])
    fx = np.concatenate([fx, np.full(at_ny.size, f[-1])])
    d, gp = plant.integrator_terms(fx, g[owner], l[owner])
    return (np.abs(gp / d), fx), owner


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

    fx = np.concatenate([bisect(fun, f[j], f[j + 1]), np.full(at_ny_mask.sum(), f[-1])])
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

    return bisect(fun, f[j], f[j + 1]), sel[i]
