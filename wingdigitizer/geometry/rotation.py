"""Rotations as Rodrigues vectors, with analytic derivatives.

The paper (appendix A) holds each camera rotation as a three-element Rodrigues
vector: its direction is the rotation axis and its length the angle in
radians. This module converts between that vector and the 3x3 matrix, and
gives dR/dr, which bundle adjustment and the uncertainty propagation need.
It does not deal with quaternions or Euler angles.
"""

from __future__ import annotations

import numpy as np


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrix [v]x of a (3,) vector, so that skew(a) @ b == cross(a, b)."""
    v = np.asarray(v, dtype=float)
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


def rodrigues_to_matrix(r: np.ndarray) -> np.ndarray:
    """Rotation matrix of a Rodrigues vector ``r`` (3,), radians. Returns (3, 3)."""
    r = np.asarray(r, dtype=float).reshape(3)
    theta = float(np.linalg.norm(r))
    K = skew(r)
    if theta < 1e-12:
        # Second-order series: exact to machine precision at this size.
        return np.eye(3) + K + 0.5 * (K @ K)
    s = np.sin(theta) / theta
    c = (1.0 - np.cos(theta)) / theta**2
    return np.eye(3) + s * K + c * (K @ K)


def matrix_to_rodrigues(R: np.ndarray) -> np.ndarray:
    """Rodrigues vector (3,) of a rotation matrix (3, 3); the angle is in [0, pi]."""
    R = np.asarray(R, dtype=float)
    # Project onto SO(3) first, so that slightly non-orthogonal input is handled.
    U, _, Vt = np.linalg.svd(R)
    R = U @ Vt
    if np.linalg.det(R) < 0:
        raise ValueError("matrix is a reflection, not a rotation (det < 0)")
    cos_t = np.clip((np.trace(R) - 1.0) / 2.0, -1.0, 1.0)
    theta = float(np.arccos(cos_t))
    w = np.array([R[2, 1] - R[1, 2], R[0, 2] - R[2, 0], R[1, 0] - R[0, 1]])
    if theta < 1e-7:
        return 0.5 * w
    if np.pi - theta < 1e-4:
        # Near 180 degrees the antisymmetric part vanishes; use the symmetric part.
        B = (R + np.eye(3)) / 2.0
        axis = np.sqrt(np.clip(np.diag(B), 0.0, None))
        k = int(np.argmax(axis))
        axis[:] = B[k] / max(axis[k], 1e-12)
        axis /= np.linalg.norm(axis)
        if np.dot(axis, w) < 0:
            axis = -axis
        return axis * theta
    return w * (theta / (2.0 * np.sin(theta)))


def rodrigues_jacobian(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrix and its derivatives with respect to the Rodrigues vector.

    Uses Gallego & Yezzi (2015), dR/dr_i = (r_i [r]x + [r x (I - R) e_i]x) R / |r|^2,
    which is exact for every angle; at r = 0 it reduces to [e_i]x.

    Returns
    -------
    R : ndarray of shape (3, 3)
    dR : ndarray of shape (3, 3, 3)
        ``dR[i]`` is dR/dr_i.
    """
    r = np.asarray(r, dtype=float).reshape(3)
    R = rodrigues_to_matrix(r)
    theta2 = float(r @ r)
    E = np.eye(3)
    dR = np.empty((3, 3, 3))
    if theta2 < 1e-16:
        for i in range(3):
            dR[i] = skew(E[i])
        return R, dR
    K = skew(r)
    IR = np.eye(3) - R
    for i in range(3):
        dR[i] = (r[i] * K + skew(np.cross(r, IR[:, i]))) @ R / theta2
    return R, dR


def _skew_n(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices (..., 3, 3) of vectors (..., 3)."""
    z = np.zeros(v.shape[:-1])
    return np.stack(
        [
            np.stack([z, -v[..., 2], v[..., 1]], -1),
            np.stack([v[..., 2], z, -v[..., 0]], -1),
            np.stack([-v[..., 1], v[..., 0], z], -1),
        ],
        -2,
    )


def rodrigues_jacobians(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`rodrigues_jacobian` for many vectors at once: r (n, 3) -> R (n, 3, 3), dR (n, 3, 3, 3).

    The same formulas, vectorized (bundle adjustment evaluates one per target pose and
    iteration: 186 chessboard views made the per-vector loop the adjustment's hot spot).
    """
    r = np.asarray(r, dtype=float).reshape(-1, 3)
    theta2 = np.einsum("ni,ni->n", r, r)
    theta = np.sqrt(theta2)
    K = _skew_n(r)
    KK = K @ K
    small = theta < 1e-12
    safe = np.where(small, 1.0, theta)
    s = np.where(small, 1.0, np.sin(safe) / safe)
    c = np.where(small, 0.5, (1.0 - np.cos(safe)) / safe**2)
    R = np.eye(3)[None] + s[:, None, None] * K + c[:, None, None] * KK
    E = np.eye(3)
    IR = np.eye(3)[None] - R
    # dR/dr_i = (r_i K + [r x (I - R) e_i]x) R / theta^2; [e_i]x where theta^2 < 1e-16.
    cr = np.cross(r[:, None, :], IR.transpose(0, 2, 1))  # (n, i, 3): r x (I - R)[:, i]
    M = r[:, :, None, None] * K[:, None] + _skew_n(cr)  # (n, i, 3, 3)
    zero = theta2 < 1e-16
    t2 = np.where(zero, 1.0, theta2)
    dR = (M @ R[:, None]) / t2[:, None, None, None]
    if zero.any():
        dR[zero] = _skew_n(E)[None]
    return R, dR
