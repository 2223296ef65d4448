"""Compiled Levenberg-Marquardt of the blurred-edge model (`outline_silhouette._refine_blurred`).

The numpy path evaluates the model on a few profiles at a time (2-4 a call, 9 batched
misfit evaluations of ~40 small array operations each): on a front-lit click that is
~3 ms of Python and numpy overhead for microseconds of arithmetic. This module runs the same
iterations per profile in one numba-compiled loop: the same model (three blurred steps
from the same `edges._erf` approximation, the two levels solved linearly), the same
forward-difference Jacobian, damping, bounds and acceptance rule. Arithmetic differs only
in rounding: sums in order rather than numpy's, the small linear systems by Gaussian
elimination with partial pivoting rather than LAPACK's (the same algorithm), numba's
``exp``. The numpy function stays the reference and the path without numba (or with
``WINGDIGITIZER_NUMBA=0``, or `_kernels.use_compiled` off); a test checks that both agree.
"""

from __future__ import annotations

import math

import numpy as np

from wingdigitizer.tracking import _kernels

__all__ = ["available", "refine_blurred"]


def available() -> bool:
    """Whether the compiled path is in use (`_kernels.available`)."""
    return _kernels.available()


def _erf(x):
    # `edges._erf` (Abramowitz & Stegun 7.1.26), one value.
    s = 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)
    a = abs(x)
    t = 1.0 / (1.0 + 0.3275911 * a)
    y = 1.0 - (
        ((((1.061405429 * t - 1.453152027) * t) + 1.421413741) * t - 0.284496736) * t + 0.254829592
    ) * t * math.exp(-a * a)
    return s * y


def _misfit(y, t, c, w, v, sg, r, g1, g2):
    """`outline_silhouette._blur_misfit` of one profile y (T,) into r (T,) (g1, g2: scratch
    (T,)); returns |r|^2."""
    T = t.shape[0]
    k = 1.0 / (sg * math.sqrt(2.0))
    a11 = 0.0
    a12 = 0.0
    a22 = 0.0
    b1 = 0.0
    b2 = 0.0
    for q in range(T):
        e0 = 0.5 * (1.0 + _erf((t[q] - c) * k))
        eo = 0.5 * (1.0 + _erf((t[q] - c + 0.5 * w) * k))
        ei = 0.5 * (1.0 + _erf((t[q] - c - 0.5 * w) * k))
        u1 = (1.0 - e0) - (1.0 - v) * (eo - e0)
        u2 = e0 - (1.0 - v) * (e0 - ei)
        g1[q] = u1
        g2[q] = u2
        a11 += u1 * u1
        a12 += u1 * u2
        a22 += u2 * u2
        b1 += u1 * y[q]
        b2 += u2 * y[q]
    a11 += 1e-9
    a22 += 1e-9
    # 2 x 2 solve, partial pivoting (as LAPACK's gesv)
    if abs(a12) > abs(a11):
        f = a11 / a12
        d = a12 - f * a22  # rows swapped: [a12 a22; a11 a12]
        x2 = (b1 - f * b2) / d if d != 0.0 else 0.0
        x1 = (b2 - a22 * x2) / a12
    else:
        f = a12 / a11 if a11 != 0.0 else 0.0
        d = a22 - f * a12
        x2 = (b2 - f * b1) / d if d != 0.0 else 0.0
        x1 = (b1 - a12 * x2) / a11 if a11 != 0.0 else 0.0
    cost = 0.0
    for q in range(T):
        rq = y[q] - (g1[q] * x1 + g2[q] * x2)
        r[q] = rq
        cost += rq * rq
    return cost


def _solve4(A, g, out):
    """out = A^-1 g for a 4 x 4 system (Gaussian elimination, partial pivoting); A, g are
    overwritten. False if singular."""
    n = 4
    for col in range(n):
        piv = col
        for row in range(col + 1, n):
            if abs(A[row, col]) > abs(A[piv, col]):
                piv = row
        if A[piv, col] == 0.0:
            return False
        if piv != col:
            for j in range(n):
                tmp = A[col, j]
                A[col, j] = A[piv, j]
                A[piv, j] = tmp
            tmp = g[col]
            g[col] = g[piv]
            g[piv] = tmp
        for row in range(col + 1, n):
            f = A[row, col] / A[col, col]
            for j in range(col, n):
                A[row, j] -= f * A[col, j]
            g[row] -= f * g[col]
    for row in range(n - 1, -1, -1):
        s = g[row]
        for j in range(row + 1, n):
            s -= A[row, j] * out[j]
        out[row] = s / A[row, row]
    return True


def _jacobian(y, t, p, r, h, J, tmp, g1, g2):
    for j in range(4):
        pj0 = p[0]
        pj1 = p[1]
        pj2 = p[2]
        pj3 = p[3]
        if j == 0:
            pj0 += h[0]
        elif j == 1:
            pj1 += h[1]
        elif j == 2:
            pj2 += h[2]
        else:
            pj3 += h[3]
        _misfit(y, t, pj0, pj1, pj2, pj3, tmp, g1, g2)
        for q in range(t.shape[0]):
            J[q, j] = (tmp[q] - r[q]) / h[j]


def _refine_rows(y, p0, t, lo, hi, h, iters, p_out, cost_out):
    """The iterations of `outline_silhouette._refine_blurred`, row by row."""
    m, T = y.shape
    r = np.empty(T)
    rn = np.empty(T)
    tmp = np.empty(T)
    g1 = np.empty(T)
    g2 = np.empty(T)
    J = np.empty((T, 4))
    Jn = np.empty((T, 4))
    A = np.empty((4, 4))
    g = np.empty(4)
    step = np.empty(4)
    p = np.empty(4)
    pn = np.empty(4)
    for i in range(m):
        for j in range(4):
            p[j] = min(max(p0[i, j], lo[j]), hi[j])
        lam = 1e-2
        cost = _misfit(y[i], t, p[0], p[1], p[2], p[3], r, g1, g2)
        _jacobian(y[i], t, p, r, h, J, tmp, g1, g2)
        for it in range(iters):
            for a in range(4):
                ga = 0.0
                for q in range(T):
                    ga += J[q, a] * r[q]
                g[a] = -ga
                for b in range(4):
                    s = 0.0
                    for q in range(T):
                        s += J[q, a] * J[q, b]
                    A[a, b] = s
            for a in range(4):
                A[a, a] = A[a, a] + lam * (A[a, a] + 1e-9)
            if not _solve4(A, g, step):
                for j in range(4):
                    step[j] = np.nan
            for j in range(4):
                pn[j] = min(max(p[j] + step[j], lo[j]), hi[j])
            cn = _misfit(y[i], t, pn[0], pn[1], pn[2], pn[3], rn, g1, g2)
            if cn < cost:
                for j in range(4):
                    p[j] = pn[j]
                for q in range(T):
                    r[q] = rn[q]
                cost = cn
                if it < iters - 1:
                    _jacobian(y[i], t, p, r, h, Jn, tmp, g1, g2)
                    for q in range(T):
                        for j in range(4):
                            J[q, j] = Jn[q, j]
                lam *= 0.3
            else:
                lam *= 10.0
        for j in range(4):
            p_out[i, j] = p[j]
        cost_out[i] = cost


if _kernels.numba is not None:
    _nj = _kernels.numba.njit(nogil=True, cache=True)
    _erf = _nj(_erf)
    _misfit = _nj(_misfit)
    _solve4 = _nj(_solve4)
    _jacobian = _nj(_jacobian)
    _refine_rows = _nj(_refine_rows)


def refine_blurred(
    y: np.ndarray,
    p: np.ndarray,
    t: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
    h: np.ndarray,
    iters: int,
) -> tuple[np.ndarray, np.ndarray]:
    """`outline_silhouette._refine_blurred` compiled: profiles y (m, T) sampled at t (T,),
    starts p (m, 4), bounds lo, hi (4,), Jacobian steps h (4,). Returns (p (m, 4), misfits
    (m,))."""
    y = np.ascontiguousarray(y, np.float64)
    p = np.ascontiguousarray(p, np.float64)
    p_out = np.empty_like(p)
    cost = np.empty(len(p))
    _refine_rows(
        y,
        p,
        np.ascontiguousarray(t, np.float64),
        np.asarray(lo, np.float64),
        np.asarray(hi, np.float64),
        np.asarray(h, np.float64),
        int(iters),
        p_out,
        cost,
    )
    return p_out, cost
