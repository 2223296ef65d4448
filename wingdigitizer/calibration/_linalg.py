"""Cholesky factor and solve in numpy alone (``scipy.linalg``'s ``cho_factor``/``cho_solve``).

``import scipy.linalg`` costs 0.2-0.3 s of CPU (it pulls in scipy's array-API layer and
``numpy.f2py``), a fifth of a whole ``wingdigitizer calibrate --points`` run; the
adjustments only need a Cholesky test-and-solve on systems of at most a few hundred
unknowns (the Schur complements on the cameras), which numpy's LAPACK does as well.
"""

from __future__ import annotations

import numpy as np

LinAlgError = np.linalg.LinAlgError  # the same class scipy.linalg raises


def cho_factor(M: np.ndarray, *, check_finite: bool = True) -> np.ndarray:
    """Lower Cholesky factor of the symmetric positive definite ``M``.

    Raises `LinAlgError` if ``M`` is not positive definite, `ValueError` (like scipy)
    if ``check_finite`` and ``M`` holds a NaN or an infinity.
    """
    M = np.asarray(M, dtype=float)
    if check_finite and not np.all(np.isfinite(M)):
        raise ValueError("array must not contain infs or NaNs")
    L = np.linalg.cholesky(M)
    if not np.all(np.isfinite(L)):
        raise LinAlgError("matrix is not positive definite")
    return L


def cho_solve(L: np.ndarray, b: np.ndarray, *, check_finite: bool = True) -> np.ndarray:
    """Solve ``L L^T x = b`` with the factor from `cho_factor`."""
    if check_finite and not np.all(np.isfinite(b)):
        raise ValueError("array must not contain infs or NaNs")
    return np.linalg.solve(L.T, np.linalg.solve(L, b))
