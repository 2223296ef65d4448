"""Bundle adjustment of a camera rig on a target of known geometry (paper section 2.4, appendix A).

The unknowns are the cameras' parameters (any subset of each camera's
`Camera.param_names`: the 14 `PARAM_NAMES` of a ``brown`` camera, more for the
``rational`` lens model or a free aspect ratio) and one rigid pose of
the target per instant: ``X = R(omega) P + t`` for target point ``P`` (mm,
target frame), Rodrigues vector ``omega`` and translation ``t`` (mm, object
frame). The target's known geometry is the constraint and the scale, as in
the paper: only the target's pose is solved for in each instant, never its
points. Camera 1's pose is usually held fixed, which makes its frame the
object frame.

The solver is a Levenberg-Marquardt on the normal equations (Nielsen 1999
damping, Marquardt's diagonal scaling), solved by the Schur complement on the
camera parameters (an instant's pose meets no other instant's, so the pose
part is block diagonal and the cost is linear in the number of instants),
built from analytic per-observation Jacobian blocks: the 2 x n_params camera block of
`Camera.project_with_jacobians` and the 2 x 6 pose block by the chain rule
through the pose's Rodrigues rotation. ``J^T J`` is accumulated per camera
with batched matrix products over instants (camera-camera, camera-pose and
pose-pose blocks), so that one iteration of a 4-camera, 24-instant,
484-point problem (200 parameters, 93 k residuals) costs a few
milliseconds; the reduced camera system (56 x 56 there) is solved by Cholesky. A
finite-difference trust-region solver with an iterative inner solver
(scipy's ``trf`` + LSMR) was measured to zig-zag on this problem; the exact
Gauss-Newton model does not.

Convergence is declared on the parameters, not on the cost: the iteration
stops when the undamped Gauss-Newton step from the current estimate is
smaller than ``xtol`` of every parameter's standard error (so that no
further iteration could move any parameter by a meaningful amount), or when
the gradient is orthogonal to the residuals to within ``gtol``. A small RPE
alone proves nothing: a cost that has stopped falling by 1e-4 can still sit
5 px of principal distance from the optimum.

Robust losses (Huber, soft-L1, Cauchy on the 2D residual norm) are handled
by iteratively reweighted least squares: the normal equations use the loss's
weights ``rho'(|r|^2)``, and steps are accepted on the robust cost.

This module does not make initial estimates (`wingdigitizer.calibration.initial`),
reject outliers or write reports (`wingdigitizer.calibration.pipeline`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from wingdigitizer.calibration._blas import single_threaded_blas
from wingdigitizer.calibration._linalg import LinAlgError, cho_factor, cho_solve
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rotation import rodrigues_jacobians

__all__ = [
    "LOSSES",
    "POSE_NAMES",
    "BundleProblem",
    "BundleResult",
    "bundle_adjust",
    "loss_weights",
]

#: Names of the six pose parameters of each instant: Rodrigues vector, translation (mm).
POSE_NAMES = ("rx", "ry", "rz", "tx", "ty", "tz")
#: Robust losses on the squared 2D residual norm s = |r|^2 (px^2), scale d (px).
LOSSES = ("linear", "huber", "soft_l1", "cauchy")
# Nielsen's damping update lowers mu by at most 3x per good step; on these ill-conditioned
# problems (principal distance vs distance, ~1e-9 scaled eigenvalues) that costs ~10 extra
# iterations once the model is good, so a step whose gain ratio is near 1 may lower it 10x.
_MU_INITIAL = 1e-4
_MU_FLOOR = 0.1


def loss_weights(s: np.ndarray, loss: str, scale: float) -> tuple[np.ndarray, np.ndarray]:
    """The loss rho(s) and its derivative rho'(s) (the IRLS weight) for squared norms s (px^2).

    ``linear``: rho = s. ``huber``: s inside d^2, else 2 d sqrt(s) - d^2.
    ``soft_l1``: 2 d^2 (sqrt(1 + s/d^2) - 1). ``cauchy``: d^2 log(1 + s/d^2).
    All equal s for s << d^2.
    """
    if loss == "linear":
        return s, np.ones_like(s)
    d2 = float(scale) ** 2
    z = s / d2
    if loss == "huber":
        root = np.sqrt(np.maximum(z, 1.0))
        rho = np.where(z <= 1.0, s, d2 * (2.0 * root - 1.0))
        return rho, np.where(z <= 1.0, 1.0, 1.0 / root)
    if loss == "soft_l1":
        t = np.sqrt(1.0 + z)
        return 2.0 * d2 * (t - 1.0), 1.0 / t
    if loss == "cauchy":
        return d2 * np.log1p(z), 1.0 / (1.0 + z)
    raise InputError(f"unknown loss {loss!r}; choose one of {', '.join(LOSSES)}")


def _rotations(r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation matrices (n, 3, 3) and derivatives (n, 3, 3, 3) of Rodrigues vectors (n, 3)."""
    return rodrigues_jacobians(r)


class _SymFactor:
    """Cholesky factor of a symmetric matrix; an eigen-decomposition if that fails.

    The Schur complement U - W V^-1 W^T is a difference, so with strongly correlated
    parameters (the rational model's numerator and denominator) rounding can leave it
    a hair from positive definite where the full matrix was not; its eigenvalues below
    1e-14 of the largest are then raised to that floor (a pseudo-inverse in those
    directions), which only touches directions the data do not determine.
    """

    def __init__(self, M: np.ndarray) -> None:
        self.chol: Any  # cho_factor's (c, lower) pair (scipy's stubs say an array), or None
        self.eig: tuple[np.ndarray, np.ndarray] | None
        try:
            self.chol = cho_factor(M, check_finite=False)
            self.eig = None
        except LinAlgError:
            if not np.all(np.isfinite(M)):
                raise
            w, Q = np.linalg.eigh(0.5 * (M + M.T))
            if w[-1] <= 0:
                raise
            self.chol = None
            self.eig = (np.maximum(w, 1e-14 * w[-1]), Q)

    def solve(self, b: np.ndarray) -> np.ndarray:
        if self.chol is not None:
            return cho_solve(self.chol, b, check_finite=False)
        assert self.eig is not None  # set whenever the Cholesky factor is not
        w, Q = self.eig
        return Q @ ((Q.T @ b) / (w[:, None] if b.ndim == 2 else w))


@dataclass(frozen=True, eq=False)
class _Normal:
    """Normal equations ``J^T W J`` and ``J^T W r`` of the free parameters, in blocks.

    The free camera parameters come first (``U``, n_c x n_c), then 6 per free
    instant; the pose-pose part is block diagonal (``V``, (n_i, 6, 6)), since an
    instant's target pose meets no other instant's, and ``W`` (n_c, 6 n_i) couples
    cameras and poses. Systems are solved by the Schur complement on the camera
    parameters, so that the cost grows linearly with the number of instants (186
    chessboard views of one camera: an 18 x 18 reduced system, not a dense 1134 x 1134).
    """

    U: np.ndarray
    W: np.ndarray
    V: np.ndarray
    gc: np.ndarray
    gp: np.ndarray

    @property
    def n(self) -> int:
        return len(self.gc) + self.gp.size

    @property
    def g(self) -> np.ndarray:
        return np.concatenate([self.gc, self.gp.reshape(-1)])

    def diag(self) -> np.ndarray:
        return np.concatenate([np.diag(self.U), np.diagonal(self.V, axis1=1, axis2=2).reshape(-1)])

    def dense(self) -> np.ndarray:
        """The full (n, n) matrix (for tests and small problems)."""
        nc = len(self.gc)
        A = np.zeros((self.n, self.n))
        A[:nc, :nc] = self.U
        A[:nc, nc:] = self.W
        A[nc:, :nc] = self.W.T
        for i in range(len(self.V)):
            A[nc + 6 * i : nc + 6 * i + 6, nc + 6 * i : nc + 6 * i + 6] = self.V[i]
        return A

    def scaled(self, S: np.ndarray) -> _Normal:
        """The system in the variables x / S (Marquardt's diagonal scaling: S A S, S g)."""
        nc = len(self.gc)
        Sc, Sp = S[:nc], S[nc:].reshape(-1, 6)
        return _Normal(
            self.U * Sc[:, None] * Sc[None, :],
            self.W * Sc[:, None] * S[None, nc:],
            self.V * Sp[:, :, None] * Sp[:, None, :],
            self.gc * Sc,
            self.gp * Sp,
        )

    def factor(self, mu: float):
        """Factors of A + mu I for `solve` (raises LinAlgError if not positive definite)."""
        nc = len(self.gc)
        Vd = self.V + mu * np.eye(6)[None]
        Lv = np.linalg.cholesky(Vd)  # (n_i, 6, 6); raises if a block is not PD
        Vinv = np.linalg.inv(Vd)
        Wb = self.W.reshape(nc, len(self.V), 6).transpose(1, 0, 2)  # (n_i, n_c, 6)
        WV = Wb @ Vinv  # (n_i, n_c, 6)
        Sc = self.U + mu * np.eye(nc) - np.einsum("iak,ibk->ab", WV, Wb)
        del Lv
        return _SymFactor(Sc) if nc else None, Vinv, Wb, WV

    def solve(self, factors, rhs_c: np.ndarray, rhs_p: np.ndarray) -> np.ndarray:
        cf, Vinv, Wb, WV = factors
        rhs_p = rhs_p.reshape(-1, 6)
        if cf is not None:
            dc = cf.solve(rhs_c - np.einsum("iak,ik->a", WV, rhs_p))
        else:
            dc = np.zeros(0)
        dp = np.einsum("ikl,il->ik", Vinv, rhs_p - np.einsum("iak,a->ik", Wb, dc))
        return np.concatenate([dc, dp.reshape(-1)])

    def inverse_diagonal(self, factors) -> np.ndarray:
        """diag(A^-1) without forming A^-1."""
        cf, Vinv, Wb, WV = factors
        nc = len(self.gc)
        if cf is None:
            return np.diagonal(Vinv, axis1=1, axis2=2).reshape(-1)
        Sinv = cf.solve(np.eye(nc))
        B = WV.transpose(0, 2, 1)  # (n_i, 6, n_c) = V^-1 W^T per instant
        dp = np.diagonal(Vinv, axis1=1, axis2=2) + np.einsum("ika,ab,ikb->ik", B, Sinv, B)
        return np.concatenate([np.diag(Sinv), dp.reshape(-1)])

    def inverse(self, factors) -> np.ndarray:
        """The full A^-1 (once, for the covariance of the result)."""
        cf, Vinv, Wb, WV = factors
        nc = len(self.gc)
        ni = len(Vinv)
        out = np.zeros((self.n, self.n))
        for i in range(ni):
            out[nc + 6 * i : nc + 6 * i + 6, nc + 6 * i : nc + 6 * i + 6] = Vinv[i]
        if cf is None:
            return out
        Sinv = cf.solve(np.eye(nc))
        B = WV.transpose(0, 2, 1).reshape(6 * ni, nc)  # V^-1 W^T
        out[:nc, :nc] = Sinv
        out[:nc, nc:] = -(Sinv @ B.T)
        out[nc:, :nc] = out[:nc, nc:].T
        out[nc:, nc:] += B @ Sinv @ B.T
        return out


@dataclass(frozen=True, eq=False)
class _Evaluation:
    """Cost, residuals and normal equations at one parameter vector."""

    x: np.ndarray  # full parameter vector
    residuals: np.ndarray  # (n_cam, n_inst, n_pts, 2) obs - predicted, 0 where unused
    cost: float  # 0.5 sum rho(|r|^2)
    wss: float  # sum of weight * |r|^2
    normal: _Normal | None  # J^T W J and J^T W r of the free parameters

    @property
    def A(self) -> np.ndarray | None:
        """(n_free, n_free) J^T W J, dense."""
        return None if self.normal is None else self.normal.dense()

    @property
    def g(self) -> np.ndarray | None:
        """(n_free,) J^T W r."""
        return None if self.normal is None else self.normal.g


class BundleProblem:
    """The least-squares problem: observations, target, which parameters are free.

    Parameters
    ----------
    uv : ndarray of shape (n_cameras, n_instants, n_points, 2), px
        Observed pixels, NaN where not observed.
    points : ndarray of shape (n_points, 3), mm
        Target points in the target frame.
    cameras : sequence of Camera, length n_cameras
        Templates: names, image sizes and the values of fixed parameters.
    camera_free : ndarray of shape (n_cameras, n_params) or sequence of (n_params_k,), bool
        Which of each camera's `Camera.param_names` are estimated (14 for ``brown``;
        cameras of different layouts need the sequence form).
    pose_free : ndarray of shape (n_instants,), bool, optional
        Which instants' target poses are estimated (default all).
    valid : ndarray of shape (n_cameras, n_instants, n_points), bool, optional
        Observations to use (default: all finite ones).
    instant_names : sequence of str, optional
        For parameter names; default "inst1", "inst2", ...
    """

    def __init__(
        self,
        uv: np.ndarray,
        points: np.ndarray,
        cameras: Sequence[Camera],
        *,
        camera_free: np.ndarray | Sequence[np.ndarray],
        pose_free: np.ndarray | None = None,
        valid: np.ndarray | None = None,
        instant_names: Sequence[str] | None = None,
    ) -> None:
        uv = np.asarray(uv, dtype=float)
        points = np.asarray(points, dtype=float)
        self.cameras = tuple(cameras)
        nc, ni, npts = uv.shape[:3]
        if uv.shape != (nc, ni, npts, 2) or len(self.cameras) != nc or points.shape != (npts, 3):
            raise InputError(
                f"bundle adjustment: uv {uv.shape}, points {points.shape} and "
                f"{len(self.cameras)} cameras do not agree"
            )
        finite = np.isfinite(uv).all(-1)
        self.valid = finite if valid is None else (np.asarray(valid, bool) & finite)
        self.obs = np.where(self.valid[..., None], uv, 0.0)
        self.points = points
        self.n_cameras, self.n_instants, self.n_points = nc, ni, npts
        self.n_cam_params = np.array([c.n_params for c in self.cameras], int)
        self.cam_offsets = np.concatenate([[0], np.cumsum(self.n_cam_params)])
        rows = (
            list(camera_free)
            if isinstance(camera_free, np.ndarray) and camera_free.ndim == 2
            else camera_free
        )
        if len(rows) != nc:
            raise InputError(
                f"bundle adjustment: camera_free has {len(rows)} rows for {nc} cameras"
            )
        free_rows = [np.asarray(f, dtype=bool).reshape(-1) for f in rows]
        for c, f in zip(self.cameras, free_rows, strict=True):
            if f.size != c.n_params:
                raise InputError(
                    f"bundle adjustment: camera {c.name!r} has {c.n_params} "
                    f"parameters ({', '.join(c.param_names)}); camera_free gives "
                    f"{f.size}"
                )
        pose_free = np.ones(ni, bool) if pose_free is None else np.asarray(pose_free, bool)
        pose_free = pose_free & self.valid.any(axis=(0, 2))  # an unseen instant has no pose
        self.camera_free = free_rows
        self.pose_free = pose_free
        self.free = np.concatenate(free_rows + [np.repeat(pose_free, 6)])
        self.free_index = np.flatnonzero(self.free)
        self.free_cam_index = np.flatnonzero(np.concatenate(free_rows))
        self.free_instants = np.flatnonzero(pose_free)
        names = instant_names if instant_names is not None else [f"inst{i + 1}" for i in range(ni)]
        self.instant_names = tuple(str(n) for n in names)
        self.full_names = tuple(
            [f"{c.name}.{p}" for c in self.cameras for p in c.param_names]
            + [f"{n}.{p}" for n in self.instant_names for p in POSE_NAMES]
        )
        self.n_observations = int(self.valid.sum())
        self.n_residuals = 2 * self.n_observations

    # ------------------------------------------------------------- vectors
    @property
    def n_free(self) -> int:
        return int(self.free_index.size)

    @property
    def free_names(self) -> tuple[str, ...]:
        """Names of the free parameters, e.g. ``"cam2.c"``, ``"inst07.tz"``."""
        return tuple(self.full_names[i] for i in self.free_index)

    def pack(self, cameras: Sequence[Camera], poses: np.ndarray) -> np.ndarray:
        """Full parameter vector (sum n_params + 6 n_instants,) of cameras and poses (n_inst, 6)."""
        for c, t in zip(cameras, self.cameras, strict=True):
            if c.n_params != t.n_params:
                raise InputError(
                    f"bundle adjustment: camera {c.name!r} has {c.n_params} "
                    f"parameters, the problem's {t.n_params}"
                )
        cp = [c.params for c in cameras]
        return np.concatenate(cp + [np.asarray(poses, float).reshape(-1)])

    def unpack(self, x: np.ndarray) -> tuple[list[np.ndarray], np.ndarray]:
        """Camera parameter vectors (one per camera) and poses (n_instants, 6) of a full vector."""
        o = self.cam_offsets
        cp = [x[o[k] : o[k + 1]] for k in range(self.n_cameras)]
        return cp, x[o[-1] :].reshape(self.n_instants, 6)

    def cameras_at(self, x: np.ndarray) -> tuple[Camera, ...]:
        cp, _ = self.unpack(x)
        return tuple(c.with_params(p) for c, p in zip(self.cameras, cp, strict=True))

    # ----------------------------------------------------------- evaluation
    def _blocks(self, x: np.ndarray):
        """Per-observation residuals and Jacobian blocks of the predictions.

        Returns (r, dP, Jp) lists per camera: r (n_inst, n_pts, 2) obs - predicted (0 where
        unused), dP (n_inst, n_pts, 2, n_params_k) d(uv)/d(camera params), Jp (n_inst, n_pts, 2, 6)
        d(uv)/d(pose); or None if a used observation cannot be predicted (point behind a
        camera, principal distance <= 0). The blocks of unused observations are finite but
        not zero: callers weight them out.
        """
        cp, poses = self.unpack(x)
        ni, npts = self.n_instants, self.n_points
        Rg, dRg = _rotations(poses[:, :3])
        P = self.points
        X = np.einsum("iab,pb->ipa", Rg, P) + poses[:, None, 3:]
        # dX/domega_a = dR_a P. With Q_b[i] = (dR_{i,a})_{m,b} as (m, a) matrices, the pose
        # block's rotation part is sum_b P_b (dX @ Q_b): three batched products.
        Q = dRg.transpose(0, 3, 2, 1)  # Q[i, b, m, a] = dR[i, a, m, b]
        P_nonzero = [b for b in range(3) if np.any(P[:, b] != 0)]
        out_r, out_dP, out_Jp = [], [], []
        for k, cam in enumerate(self.cameras):
            try:
                cam_k = cam.with_params(cp[k])
            except InputError:
                return None
            v = self.valid[k]
            depth = (X - cam_k.perspective_centre) @ cam_k.R[2]
            if not np.all(depth[v] > 0):
                return None  # a used point behind the camera: not a valid estimate
            with np.errstate(all="ignore"):
                uv, dX, dP = cam_k.project_with_jacobians(X)
            if not np.isfinite(uv).all():
                # Unused points may be behind the camera; their blocks must be finite zeros.
                if not np.isfinite(uv[v]).all():
                    return None
                uv = np.where(v[..., None], uv, 0.0)
                dP = np.where(v[..., None, None], dP, 0.0)
                dX = np.where(v[..., None, None], dX, 0.0)
            r = self.obs[k] - uv
            if not v.all():
                r[~v] = 0.0
            dXf = dX.reshape(ni, 2 * npts, 3)
            Jrot = np.zeros((ni, npts, 2, 3))
            for b in P_nonzero:
                Jrot += P[None, :, b, None, None] * (dXf @ Q[:, b]).reshape(ni, npts, 2, 3)
            out_r.append(r)
            out_dP.append(dP)
            out_Jp.append(np.concatenate([Jrot, dX], axis=-1))
        return out_r, out_dP, out_Jp

    def evaluate(
        self,
        x: np.ndarray,
        *,
        loss: str = "linear",
        loss_scale: float = 1.0,
        normal_equations: bool = True,
    ) -> _Evaluation | None:
        """Cost and (optionally) the normal equations at full vector ``x``; None if invalid."""
        if not normal_equations:
            res = self._residuals(x)
            if res is None:
                return None
            s = np.einsum("...i,...i->...", res, res)
            rho, w = loss_weights(s, loss, loss_scale)
            return _Evaluation(
                x, res, 0.5 * float(rho[self.valid].sum()), float((w * s)[self.valid].sum()), None
            )
        blocks = self._blocks(x)
        if blocks is None:
            return None
        rs, dPs, Jps = blocks
        res = np.stack(rs)
        s = np.einsum("...i,...i->...", res, res)
        rho, w = loss_weights(s, loss, loss_scale)
        cost = 0.5 * float(rho[self.valid].sum())
        wss = float((w * s)[self.valid].sum())
        if not normal_equations:
            return _Evaluation(x, res, cost, wss, None)
        nc, ni, npts = self.n_cameras, self.n_instants, self.n_points
        po = int(self.cam_offsets[-1])
        Ucc = np.zeros((po, po))
        gc = np.zeros(po)
        Wcp = np.zeros((po, ni, 6))
        App = np.zeros((ni, 6, 6))
        gp = np.zeros((ni, 6))
        sw = np.sqrt(w) * self.valid  # unused observations carry no weight
        for k in range(nc):
            swk = sw[k][..., None, None]
            npk = int(self.n_cam_params[k])
            Jc = (dPs[k] * swk).reshape(ni, 2 * npts, npk)
            Jp = (Jps[k] * swk).reshape(ni, 2 * npts, 6)
            rr = (rs[k] * sw[k][..., None]).reshape(ni, 2 * npts)
            Jc_flat = Jc.reshape(-1, npk)
            sl = slice(int(self.cam_offsets[k]), int(self.cam_offsets[k + 1]))
            Ucc[sl, sl] = Jc_flat.T @ Jc_flat
            gc[sl] = Jc_flat.T @ rr.reshape(-1)
            JcT = Jc.transpose(0, 2, 1)
            Wcp[sl] = (JcT @ Jp).transpose(1, 0, 2)  # (n_params_k, ni, 6)
            JpT = Jp.transpose(0, 2, 1)
            App += JpT @ Jp
            gp += (JpT @ rr[..., None])[..., 0]
        fc = self.free_cam_index
        fi = self.free_instants
        normal = _Normal(
            Ucc[np.ix_(fc, fc)],
            Wcp[fc][:, fi].reshape(len(fc), 6 * len(fi)),
            App[fi],
            gc[fc],
            gp[fi],
        )
        return _Evaluation(x, res, cost, wss, normal)

    def _residuals(self, x: np.ndarray) -> np.ndarray | None:
        """Residuals (n_cam, n_inst, n_pts, 2), 0 where unused, without Jacobians; None where
        `_blocks` would be None (a used point behind a camera, an invalid camera)."""
        cp, poses = self.unpack(x)
        Rg = rodrigues_jacobians(poses[:, :3])[0]
        X = np.einsum("iab,pb->ipa", Rg, self.points) + poses[:, None, 3:]
        out = np.zeros(self.obs.shape)
        for k, cam in enumerate(self.cameras):
            try:
                cam_k = cam.with_params(cp[k])
            except InputError:
                return None
            v = self.valid[k]
            depth = (X - cam_k.perspective_centre) @ cam_k.R[2]
            if not np.all(depth[v] > 0):
                return None
            with np.errstate(all="ignore"):
                uv = cam_k.project(X)
            if not np.isfinite(uv[v]).all():
                return None
            out[k] = np.where(v[..., None], self.obs[k] - uv, 0.0)
        return out

    def jacobian(self, x: np.ndarray) -> np.ndarray:
        """Dense Jacobian (n_residuals, n_free) of the predicted pixels (for tests; small problems).

        Rows are the used observations in (camera, instant, point) order, u then v.
        """
        blocks = self._blocks(x)
        if blocks is None:
            raise InputError("bundle adjustment: cannot evaluate the Jacobian here")
        _, dPs, Jps = blocks
        o = self.cam_offsets
        full = np.concatenate(
            [
                np.concatenate(
                    [
                        np.concatenate(
                            [
                                np.zeros(dPs[k].shape[:3] + (int(o[k]),)),
                                dPs[k],
                                np.zeros(dPs[k].shape[:3] + (int(o[-1] - o[k + 1]),)),
                            ],
                            -1,
                        ),
                        self._pose_columns(Jps[k]),
                    ],
                    -1,
                )[self.valid[k]]
                for k in range(self.n_cameras)
            ]
        )
        return full.reshape(-1, full.shape[-1])[:, self.free_index]

    def _pose_columns(self, Jp: np.ndarray) -> np.ndarray:
        """Scatter pose blocks (n_inst, n_pts, 2, 6) into columns (n_inst, n_pts, 2, 6 n_inst)."""
        ni = self.n_instants
        out = np.zeros(Jp.shape[:3] + (6 * ni,))
        for i in range(ni):
            out[i, ..., 6 * i : 6 * i + 6] = Jp[i]
        return out

    def predicted(self, x: np.ndarray) -> np.ndarray:
        """Predicted pixels (n_cameras, n_instants, n_points, 2) of every target point."""
        cp, poses = self.unpack(x)
        Rg, _ = _rotations(poses[:, :3])
        X = np.einsum("iab,pb->ipa", Rg, self.points) + poses[:, None, 3:]
        return np.stack(
            [c.with_params(p).project(X) for c, p in zip(self.cameras, cp, strict=True)]
        )


@dataclass(frozen=True, eq=False)
class BundleResult:
    """The adjusted cameras and target poses, with their uncertainty.

    Attributes
    ----------
    cameras : tuple of Camera
    poses : ndarray of shape (n_instants, 6)
        Rodrigues vector and translation (mm) of the target in each instant:
        ``X = R P + t``; NaN for instants with no observation.
    residuals : ndarray of shape (n_cameras, n_instants, n_points, 2), px
        Observed minus predicted, NaN where the observation was not used.
    valid : ndarray of shape (n_cameras, n_instants, n_points), bool
        The observations used.
    free_names : tuple of str
        Names of the estimated parameters (``"cam2.c"``, ``"inst3.tz"``, ...).
    estimates : ndarray of shape (n_free,)
        Their values (px, rad, mm, dimensionless for distortion).
    covariance : ndarray of shape (n_free, n_free)
        ``sigma0^2 (J^T W J)^-1``: first-order covariance of the estimates.
    sigma0 : float
        A-posteriori standard deviation of an image coordinate, px:
        ``sqrt(sum w r^2 / (n_residuals - n_free))``.
    cost : float
        Final cost ``0.5 sum rho(|r|^2)``, px^2.
    initial_cost : float
    n_iterations : int
    converged : bool
    reason : str
        Why the iteration stopped.
    max_step_sigma : float
        Largest component of the (undamped) Gauss-Newton step from the solution, in
        standard errors: the test that the solution is the optimum.
    gradient_cosine : float
        Largest cosine between a Jacobian column and the residual vector at the solution.
    history : tuple of float
        RMS of the residual norms after each accepted iteration, px.
    loss : str
    loss_scale : float
    """

    cameras: tuple[Camera, ...]
    poses: np.ndarray
    residuals: np.ndarray
    valid: np.ndarray
    free_names: tuple[str, ...]
    estimates: np.ndarray
    covariance: np.ndarray
    sigma0: float
    cost: float
    initial_cost: float
    n_iterations: int
    converged: bool
    reason: str
    max_step_sigma: float
    gradient_cosine: float
    history: tuple[float, ...]
    loss: str
    loss_scale: float

    @property
    def std_errors(self) -> np.ndarray:
        """Standard error of each estimate (n_free,), in the units of the estimate."""
        return np.sqrt(np.clip(np.diag(self.covariance), 0.0, None))

    @property
    def rpe(self) -> np.ndarray:
        """Reprojection error |residual| (n_cameras, n_instants, n_points), px; NaN where unused."""
        return np.linalg.norm(self.residuals, axis=-1)

    @property
    def rms(self) -> float:
        """RMS of the reprojection errors of the used observations, px."""
        r = self.rpe[self.valid]
        return float(np.sqrt(np.mean(r**2))) if r.size else float("nan")

    @property
    def n_observations(self) -> int:
        return int(self.valid.sum())

    def std_error(self, name: str) -> float:
        """Standard error of a parameter by name (NaN if it was held fixed)."""
        try:
            i = self.free_names.index(name)
        except ValueError:
            return float("nan")
        return float(self.std_errors[i])

    def camera_std_errors(self, k: int) -> np.ndarray:
        """Standard errors of camera k's parameters in `Camera.param_names` order; NaN if fixed."""
        cam = self.cameras[k]
        return np.array([self.std_error(f"{cam.name}.{p}") for p in cam.param_names])


def _std_units(N: _Normal, wss: float, n_res: int, *, full: bool = False):
    """Undamped Gauss-Newton step in standard errors, the standard errors, sigma0, and
    (with ``full``) A^-1 -- all through the Schur complement of `_Normal`."""
    n = N.n
    S = 1.0 / np.sqrt(N.diag())
    Ns = N.scaled(S)
    try:
        f = Ns.factor(0.0)
    except LinAlgError:
        f = Ns.factor(1e-10)
    step = Ns.solve(f, Ns.gc, Ns.gp) * S
    dof = max(n_res - n, 1)
    sigma0 = np.sqrt(max(wss, 0.0) / dof)
    dinv = Ns.inverse_diagonal(f) * S**2
    std = np.sqrt(np.clip(dinv, 0.0, None)) * max(sigma0, 1e-12)
    with np.errstate(divide="ignore", invalid="ignore"):
        step_sigma = float(np.max(np.abs(step) / std)) if n else 0.0
    Ainv = Ns.inverse(f) * S[:, None] * S[None, :] if full else None
    return step_sigma, std, Ainv, sigma0


def bundle_adjust(
    problem: BundleProblem,
    cameras: Sequence[Camera],
    poses: np.ndarray,
    *,
    loss: str = "linear",
    loss_scale: float = 1.0,
    max_iterations: int = 100,
    xtol: float = 1e-3,
    gtol: float = 1e-10,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> BundleResult:
    """Levenberg-Marquardt bundle adjustment from initial cameras and target poses.

    Parameters
    ----------
    problem : BundleProblem
    cameras : sequence of Camera
        Initial estimates (fixed parameters are taken from here too).
    poses : ndarray of shape (n_instants, 6)
        Initial target poses, Rodrigues vector and translation (mm); rows of
        instants without observations are ignored.
    loss : {"linear", "huber", "soft_l1", "cauchy"}
    loss_scale : float
        Residual norm (px) where a robust loss starts to down-weight.
    max_iterations : int
    xtol : float
        Stop when the Gauss-Newton step is below ``xtol`` standard errors in every parameter.
    gtol : float
        Stop when every Jacobian column is this close to orthogonal to the residuals.
    progress, cancel
        See `wingdigitizer.errors`; progress is reported once per iteration.

    Returns
    -------
    BundleResult

    Raises
    ------
    InputError
        If the initial estimate cannot be evaluated (a point behind a camera) or a
        free parameter has no influence on any observation.
    wingdigitizer.errors.Cancelled
    """
    with single_threaded_blas():
        return _bundle_adjust(
            problem,
            cameras,
            poses,
            loss=loss,
            loss_scale=loss_scale,
            max_iterations=max_iterations,
            xtol=xtol,
            gtol=gtol,
            progress=progress,
            cancel=cancel,
        )


def _bundle_adjust(
    problem, cameras, poses, *, loss, loss_scale, max_iterations, xtol, gtol, progress, cancel
) -> BundleResult:
    if loss not in LOSSES:
        raise InputError(f"unknown loss {loss!r}; choose one of {', '.join(LOSSES)}")
    if problem.n_free == 0:
        raise InputError("bundle adjustment: no free parameters")
    if problem.n_residuals <= problem.n_free:
        raise InputError(
            f"bundle adjustment: {problem.n_residuals} residuals cannot determine "
            f"{problem.n_free} parameters; give more images or points"
        )
    poses = np.where(np.isfinite(poses), poses, 0.0)
    x = problem.pack(cameras, poses)
    fi = problem.free_index
    kw = {"loss": loss, "loss_scale": loss_scale}
    ev = problem.evaluate(x, **kw)
    if ev is None:
        raise InputError(
            "bundle adjustment: the initial estimate puts target points behind a camera; "
            "the initial poses are wrong (check that the images of each instant show the "
            "same grid position)"
        )
    dA = ev.normal.diag()
    if np.any(dA <= 0) or not np.all(np.isfinite(dA)):
        bad = [problem.free_names[i] for i in np.flatnonzero(~(dA > 0))]
        raise InputError(
            f"bundle adjustment: parameters {bad[:6]} do not affect any observation; "
            "a camera or instant has no usable detections"
        )
    initial_cost = ev.cost
    n_res = problem.n_residuals

    def rms(e: _Evaluation) -> float:
        # RMS of the 2D residual norms (the RPE) over the used observations.
        return float(np.sqrt(np.sum(e.residuals**2) / max(problem.n_observations, 1)))

    history = [rms(ev)]
    mu, nu = _MU_INITIAL, 2.0
    converged, reason = False, "iteration limit reached"
    it = 0
    step_sigma = float("inf")
    while it < max_iterations:
        check_cancel(cancel)
        it += 1
        N = ev.normal
        S = 1.0 / np.sqrt(N.diag())
        Ns = N.scaled(S)
        gs = N.g * S
        step_sigma, std, _, _ = _std_units(N, ev.wss, n_res)
        wnorm = np.sqrt(max(ev.wss, 1e-300))
        gcos = float(np.max(np.abs(gs)) / wnorm)
        if step_sigma < xtol:
            converged, reason = True, f"Gauss-Newton step below {xtol:g} standard errors"
            it -= 1
            break
        if gcos < gtol:
            converged, reason = True, f"gradient below {gtol:g}"
            it -= 1
            break
        accepted = False
        while not accepted:
            check_cancel(cancel)
            try:
                ds = Ns.solve(Ns.factor(mu), Ns.gc, Ns.gp)
            except (LinAlgError, ValueError):
                mu *= nu
                nu *= 2.0
                if mu > 1e16:
                    break
                continue
            delta = ds * S
            x_new = ev.x.copy()
            x_new[fi] += delta
            # The cost first (no Jacobians); the normal equations only for an accepted step.
            ev_new = problem.evaluate(x_new, normal_equations=False, **kw)
            pred = 0.5 * float(ds @ (mu * ds + gs))
            gain = (ev.cost - ev_new.cost) / pred if (ev_new is not None and pred > 0) else -1.0
            if gain > 0:
                ev_full = problem.evaluate(x_new, **kw)
                if ev_full is None:
                    gain = -1.0
            if gain > 0:
                ev = ev_full
                mu *= max(_MU_FLOOR, 1.0 - (2.0 * gain - 1.0) ** 3)
                nu = 2.0
                accepted = True
            else:
                mu *= nu
                nu *= 2.0
                if mu > 1e16:
                    break
        if not accepted:
            # No step decreases the cost: the solution is as good as floating point allows.
            converged = step_sigma < 1.0
            reason = "no step decreases the cost (numerical precision reached)"
            break
        history.append(rms(ev))
        report_progress(
            progress,
            it / max_iterations,
            f"bundle adjustment iteration {it}: RMS RPE {history[-1]:.4f} px",
        )
    step_sigma, std, Ainv, sigma0 = _std_units(ev.normal, ev.wss, n_res, full=True)
    wnorm = np.sqrt(max(ev.wss, 1e-300))
    gcos = float(np.max(np.abs(ev.normal.g / np.sqrt(ev.normal.diag()))) / wnorm)
    cams = problem.cameras_at(ev.x)
    _, poses_out = problem.unpack(ev.x)
    poses_out = poses_out.copy()
    poses_out[~problem.valid.any(axis=(0, 2))] = np.nan
    res = np.where(problem.valid[..., None], ev.residuals, np.nan)
    report_progress(progress, 1.0, f"bundle adjustment: {reason} after {it} iterations")
    return BundleResult(
        cameras=cams,
        poses=poses_out,
        residuals=res,
        valid=problem.valid.copy(),
        free_names=problem.free_names,
        estimates=ev.x[fi].copy(),
        covariance=Ainv * sigma0**2,
        sigma0=float(sigma0),
        cost=float(ev.cost),
        initial_cost=float(initial_cost),
        n_iterations=it,
        converged=bool(converged),
        reason=reason,
        max_step_sigma=float(step_sigma),
        gradient_cosine=gcos,
        history=tuple(history),
        loss=loss,
        loss_scale=float(loss_scale),
    )
