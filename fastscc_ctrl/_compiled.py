"""Compiled kernels of the identification (numba): the likelihood's recursion, the DARE.

:func:`innovation_sums` runs, for every record column (threads over the columns, each
record contiguous in memory), the two linear recursions of
:mod:`fastscc_ctrl.identify`'s likelihood: the innovations e = (A(z) / C(z)) y with zero
initial conditions, and the n columns of U_k = e_1' Phi^k, which obey C's recursion from
their first n values (Cayley-Hamilton); it returns e'e, U'e and U'U, from which the
likelihood's determinant-lemma and Woodbury terms follow. Once the U columns of a record have
decayed below :data:`U_FLOOR` (a stable filter), the rest of its record runs on
the innovations alone: U's further terms are below rounding.
"""

import numba
import numpy as np

from ._threads import compiled_threads

__all__ = ["innovation_sums", "dare_doubling", "U_FLOOR"]

#: |U_k| below this for the last n frames of a column: its U is dropped.
U_FLOOR = 1e-20
_CHECK = 32  # frames between the checks of U's decay


@numba.njit(parallel=True, cache=True)
def _sums(yt, cols, coef, c, starts, ee, b, gram):  # pragma: no cover - compiled
    n_frames = yt.shape[1]
    width, n = coef.shape
    for j in numba.prange(width):
        x = yt[cols[j]]
        eprev = np.zeros(n)  # e_(k-1) .. e_(k-n)
        uprev = np.zeros((n, n))  # [U column l, lag i]
        acc = 0.0
        live = True
        for k in range(n_frames):
            v = x[k]
            for i in range(min(n, k)):
                v -= coef[j, i] * x[k - 1 - i]
            e = v
            for i in range(n):
                e -= c[j, i] * eprev[i]
            acc += e * e
            for i in range(n - 1, 0, -1):
                eprev[i] = eprev[i - 1]
            eprev[0] = e
            if live:
                for l in range(n):
                    u = starts[k, j, l] if k < n else 0.0
                    for i in range(n):
                        u -= c[j, i] * uprev[l, i]
                    for i in range(n - 1, 0, -1):
                        uprev[l, i] = uprev[l, i - 1]
                    uprev[l, 0] = u
                    b[j, l] += u * e
                for l in range(n):
                    for m in range(l + 1):
                        gram[j, m, l] += uprev[m, 0] * uprev[l, 0]
                if k >= n and (k + 1) % _CHECK == 0:
                    biggest = 0.0
                    for l in range(n):
                        for i in range(n):
                            biggest = max(biggest, abs(uprev[l, i]))
                    live = biggest >= U_FLOOR
        ee[j] = acc
        for l in range(n):
            for m in range(l):
                gram[j, l, m] = gram[j, m, l]


@numba.njit(parallel=True, cache=True)
def _sums1(yt, cols, coef, c, starts, ee, b, gram):  # pragma: no cover - compiled
    """:func:`_sums` for n = 1, the state in scalars."""
    n_frames = yt.shape[1]
    for j in numba.prange(cols.size):
        x = yt[cols[j]]
        a1, c1 = coef[j, 0], c[j, 0]
        e1 = 0.0
        u1 = 0.0
        acc, bu, gu = 0.0, 0.0, 0.0
        k_live = n_frames
        xp = 0.0
        for k in range(n_frames):
            e = x[k] - a1 * xp - c1 * e1
            xp = x[k]
            acc += e * e
            e1 = e
            if k < k_live:
                u = (starts[0, j, 0] if k == 0 else 0.0) - c1 * u1
                u1 = u
                bu += u * e
                gu += u * u
                if (k + 1) % _CHECK == 0 and abs(u) < U_FLOOR:
                    k_live = k
        ee[j], b[j, 0], gram[j, 0, 0] = acc, bu, gu


@numba.njit(parallel=True, cache=True)
def _sums2(yt, cols, coef, c, starts, ee, b, gram):  # pragma: no cover - compiled
    """:func:`_sums` for n = 2, the state in scalars."""
    n_frames = yt.shape[1]
    for j in numba.prange(cols.size):
        x = yt[cols[j]]
        a1, a2, c1, c2 = coef[j, 0], coef[j, 1], c[j, 0], c[j, 1]
        e1 = e2 = 0.0
        p1 = p2 = 0.0  # U's first column at lags 1, 2
        q1 = q2 = 0.0  # its second
        acc = b0 = b1 = g00 = g01 = g11 = 0.0
        x1 = x2 = 0.0
        live = True
        for k in range(n_frames):
            e = x[k] - a1 * x1 - a2 * x2 - c1 * e1 - c2 * e2
            x2, x1 = x1, x[k]
            e2, e1 = e1, e
            acc += e * e
            if live:
                u = -c1 * p1 - c2 * p2
                w = -c1 * q1 - c2 * q2
                if k < 2:
                    u += starts[k, j, 0]
                    w += starts[k, j, 1]
                p2, p1 = p1, u
                q2, q1 = q1, w
                b0 += u * e
                b1 += w * e
                g00 += u * u
                g01 += u * w
                g11 += w * w
                if (k + 1) % _CHECK == 0:
                    live = max(abs(p1), abs(p2), abs(q1), abs(q2)) >= U_FLOOR
        ee[j], b[j, 0], b[j, 1] = acc, b0, b1
        gram[j, 0, 0], gram[j, 0, 1], gram[j, 1, 0], gram[j, 1, 1] = g00, g01, g01, g11


def innovation_sums(y, cols, coef, c, starts):
    """e'e, U'e and U'U of the record columns ``y[:, cols]`` (module docstring).

    Parameters
    ----------
    y : ndarray (N, K)
        Records, one per column (float64), best held as the transpose of a C-ordered (K, N)
        array (each record contiguous; any other layout is copied into that one).
    cols : ndarray of int (W,)
        The record column of each parameter column.
    coef : ndarray (W, n)
        AR coefficients a_1..a_n (A(z) = 1 - sum a_i z^-i).
    c : ndarray (W, n)
        c_1..c_n of C(z) = det(I - z^-1 Phi) = 1 + sum c_i z^-i.
    starts : ndarray (n, W, n)
        Inputs of U's recursion at frames 0..n-1 (:mod:`fastscc_ctrl.identify`).

    Returns
    -------
    ee : ndarray (W,)
    b : ndarray (W, n)
    gram : ndarray (W, n, n)
    """
    width, n = coef.shape
    ee, b, gram = np.zeros(width), np.zeros((width, n)), np.zeros((width, n, n))
    kernel = {1: _sums1, 2: _sums2}.get(n, _sums)
    compiled_threads()
    kernel(np.ascontiguousarray(np.asarray(y, dtype=np.float64).T), np.ascontiguousarray(cols, dtype=np.int64),
          np.ascontiguousarray(coef, dtype=np.float64), np.ascontiguousarray(c, dtype=np.float64),
          np.ascontiguousarray(starts, dtype=np.float64), ee, b, gram)
    return ee, b, gram


@numba.njit(cache=True)
def _copy(x, out):  # pragma: no cover - compiled
    """out[:, :] = x as loops: numba compiles a slice assignment's array expression ~10x slower."""
    for i in range(x.shape[0]):
        for j in range(x.shape[1]):
            out[i, j] = x[i, j]


@numba.njit(cache=True)
def _matmul(x, y, out):  # pragma: no cover - compiled
    n = x.shape[0]
    for i in range(n):
        for j in range(n):
            acc = 0.0
            for k in range(n):
                acc += x[i, k] * y[k, j]
            out[i, j] = acc


@numba.njit(cache=True)
def _solve(w, rhs, lu, out):  # pragma: no cover - compiled
    """out = w^-1 rhs by Gaussian elimination with partial pivoting (w, rhs kept)."""
    n = w.shape[0]
    _copy(w, lu)
    _copy(rhs, out)
    for col in range(n):
        piv = col
        for i in range(col + 1, n):
            if abs(lu[i, col]) > abs(lu[piv, col]):
                piv = i
        if piv != col:
            for k in range(n):
                tmp = lu[col, k]
                lu[col, k] = lu[piv, k]
                lu[piv, k] = tmp
                tmp = out[col, k]
                out[col, k] = out[piv, k]
                out[piv, k] = tmp
        for i in range(col + 1, n):
            fac = lu[i, col] / lu[col, col]
            for k in range(col, n):
                lu[i, k] -= fac * lu[col, k]
            for k in range(n):
                out[i, k] -= fac * out[col, k]
    for col in range(n - 1, -1, -1):
        for k in range(n):
            acc = out[col, k]
            for i in range(col + 1, n):
                acc -= lu[col, i] * out[i, k]
            out[col, k] = acc / lu[col, col]


@numba.njit(cache=True)
def _doubling_one(a0, g0, h0, tol, n_iter, out):  # pragma: no cover - compiled
    """One mode's doubling (:func:`dare_doubling`), into ``out``."""
    n = a0.shape[-1]
    a, g, h = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    _copy(a0, a)
    _copy(g0, g)
    _copy(h0, h)
    w, wa, wg, lu = np.empty((n, n)), np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    t1, t2, h_new = np.empty((n, n)), np.empty((n, n)), np.empty((n, n))
    for _ in range(n_iter):
        _matmul(g, h, w)
        for i in range(n):
            w[i, i] += 1.0
        _solve(w, a, lu, wa)
        _solve(w, g, lu, wg)
        _matmul(a.T, h, t1)  # H + A' H W^-1 A
        _matmul(t1, wa, h_new)
        _matmul(a, wg, t1)  # G + A W^-1 G A'
        _matmul(t1, a.T, t2)
        big, change = 0.0, 0.0
        for i in range(n):
            for k in range(n):
                h_new[i, k] += h[i, k]
                g[i, k] += t2[i, k]
                big = max(big, abs(h_new[i, k]))
                change = max(change, abs(h_new[i, k] - h[i, k]))
        _matmul(a, wa, t1)
        _copy(t1, a)
        for i in range(n):
            for k in range(n):
                h[i, k] = 0.5 * (h_new[i, k] + h_new[k, i])
        if change <= tol * big:
            break
    _copy(h, out)


@numba.njit(parallel=True, cache=True)
def _doubling(a0, g0, h0, tol, n_iter, out):  # pragma: no cover - compiled
    # the body is one call: lowered inline, the whole body made this kernel compile in twice the time
    for j in numba.prange(a0.shape[0]):
        _doubling_one(a0[j], g0[j], h0[j], tol, n_iter, out[j])


def dare_doubling(a, g, h, tol=1e-13, n_iter=64):
    """The structure-preserving doubling algorithm of the DARE, each mode to its own tolerance.

    Iterates W = I + G H, H <- H + A' H W^-1 A, G <- G + A W^-1 G A', A <- A W^-1 A from
    (A, G, H) (Chu, Fan & Lin, *Linear Algebra Appl.* 396, 2005) until a mode's update of H
    is below ``tol`` relative; :func:`fastscc_ctrl.identify._dare` sets it up for the Kalman
    filter (A = F', G = h h' / lambda, H = Q).

    Parameters
    ----------
    a, g, h : ndarray (M, n, n)
    tol : float
    n_iter : int

    Returns
    -------
    ndarray (M, n, n)
        The converged H of every mode.
    """
    out = np.empty(np.shape(h))
    compiled_threads()
    _doubling(np.ascontiguousarray(a, dtype=np.float64), np.ascontiguousarray(g, dtype=np.float64),
              np.ascontiguousarray(h, dtype=np.float64), float(tol), int(n_iter), out)
    return out
