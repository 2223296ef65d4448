"""Sparse bundle adjustment with the 3D points as unknowns (wand and self-calibration).

The unknowns are each camera's parameters (any subset of them; the number per
camera is taken from ``dparams.shape[-1]`` of `Camera.project_with_jacobians`,
so that a lens model with more terms needs no change here) and the 3D
structure, in two kinds of blocks:

- free points: one 3D point (3 unknowns) per block (background points, LEDs);
- wands: two points a known length ``L`` apart (5 unknowns per frame: end A,
  and the direction to end B as a local 2D tangent update of a unit vector,
  ``X_B = X_A + L u``). The wand length is a hard constraint, which is the
  maximum-likelihood model for a rigid wand with noise only in the pixels; it
  also fixes the scale.

Levenberg-Marquardt on the normal equations, reduced by the Schur complement
onto the cameras: every structure block is eliminated on its own (3 x 3 or
5 x 5), so the work per iteration is linear in the number of points or wand
frames and the only system solved is (free camera parameters)^2. The camera
covariance comes from the same reduced system (its inverse is the exact
marginal covariance of the cameras, structure eliminated), scaled by the
residual variance.

The gauge (7 degrees of freedom of a similarity) is the caller's choice
through ``camera_free``: usually camera 1's pose fixed, and for a problem
without a wand one more coordinate (the scale). This module does not make
initial estimates or reports (`wingdigitizer.calibration.wand`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from wingdigitizer.calibration._blas import single_threaded_blas
from wingdigitizer.calibration._linalg import LinAlgError, cho_factor, cho_solve
from wingdigitizer.calibration.bundle import LOSSES, loss_weights
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.geometry.camera import Camera

__all__ = ["SparseProblem", "SparseResult", "sparse_bundle_adjust", "tangent_basis"]


def tangent_basis(u: np.ndarray) -> np.ndarray:
    """Orthonormal bases (n, 3, 2) of the planes perpendicular to unit vectors u (n, 3)."""
    u = np.asarray(u, float)
    # The axis least aligned with u keeps the cross product well conditioned.
    a = np.zeros_like(u)
    a[np.arange(len(u)), np.argmin(np.abs(u), axis=1)] = 1.0
    e1 = np.cross(u, a)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(u, e1)
    return np.stack([e1, e2], -1)


@dataclass
class _State:
    params: np.ndarray  # (n_cameras, P)
    points: np.ndarray  # (n_points, 3)
    wand_a: np.ndarray  # (n_wands, 3)
    wand_u: np.ndarray  # (n_wands, 3) unit


class SparseProblem:
    """Observations of free points and of wands, and which camera parameters are free.

    Parameters
    ----------
    cameras : sequence of Camera
        Templates (names, sizes, fixed terms).
    camera_free : ndarray of shape (n_cameras, P) or sequence of (P_k,), bool
        Which of each camera's ``params`` are estimated (P_k = ``len(camera.params)``,
        which is ``dparams.shape[-1]`` of its `Camera.project_with_jacobians`; it may
        differ between cameras, and P is the largest).
    point_uv : ndarray of shape (n_cameras, n_points, 2), px, NaN where unseen, optional
    wand_uv : ndarray of shape (n_cameras, n_wands, 2, 2), px, optional
        The two ends of the wand per frame.
    wand_length : float, mm
        Needed with ``wand_uv``.
    """

    def __init__(
        self,
        cameras: Sequence[Camera],
        camera_free: np.ndarray,
        *,
        point_uv: np.ndarray | None = None,
        wand_uv: np.ndarray | None = None,
        wand_length: float | None = None,
    ) -> None:
        self.cameras = tuple(cameras)
        nc = len(self.cameras)
        self.n_cameras = nc
        # Cameras may have different lens models (numbers of parameters): each camera's
        # parameters fill the first P_k of P = max P_k slots; the rest are fixed zeros.
        self.camera_sizes = np.array([len(c.params) for c in self.cameras])
        P = int(self.camera_sizes.max())
        self.n_params = P
        free = np.zeros((nc, P), bool)
        for k, (row, n) in enumerate(zip(camera_free, self.camera_sizes, strict=True)):
            row = np.asarray(row, bool).reshape(-1)
            if row.size not in (n, P):
                raise InputError(
                    f"camera {self.cameras[k].name!r}: camera_free has {row.size} "
                    f"entries for {n} parameters"
                )
            free[k, :n] = row[:n]
        self.camera_free = free
        if point_uv is None:
            point_uv = np.zeros((nc, 0, 2))
        if wand_uv is None:
            wand_uv = np.zeros((nc, 0, 2, 2))
        point_uv = np.asarray(point_uv, float)
        wand_uv = np.asarray(wand_uv, float)
        if point_uv.shape[0] != nc or wand_uv.shape[0] != nc:
            raise InputError(
                f"{nc} cameras but observations for {point_uv.shape[0]} / {wand_uv.shape[0]}"
            )
        if wand_uv.shape[1] and not (wand_length and wand_length > 0):
            raise InputError("a wand needs its length (> 0 mm)")
        self.wand_length = float(wand_length or 0.0)
        self.n_points = point_uv.shape[1]
        self.n_wands = wand_uv.shape[1]
        pk, pj = np.nonzero(np.isfinite(point_uv).all(-1))
        wk, wj, we = np.nonzero(np.isfinite(wand_uv).all(-1))
        self.p_cam, self.p_blk, self.p_uv = pk, pj, point_uv[pk, pj]
        self.w_cam, self.w_blk, self.w_end, self.w_uv = wk, wj, we, wand_uv[wk, wj, we]
        self.n_observations = len(pk) + len(wk)
        self._p_groups = [(k, np.flatnonzero(pk == k)) for k in range(nc)]
        self._w_groups = [
            (k, np.flatnonzero((wk == k) & (we == e))) for k in range(nc) for e in (0, 1)
        ]
        self.n_residuals = 2 * self.n_observations
        self.free_index = np.flatnonzero(self.camera_free.reshape(-1))
        self.n_structure = 3 * self.n_points + 5 * self.n_wands

    # ---------------------------------------------------------------- model
    def _world_points(self, s: _State):
        """3D point of every observation (points first, then wand ends) and the wand bases."""
        Xp = s.points[self.p_blk]
        E = tangent_basis(s.wand_u) if self.n_wands else np.zeros((0, 3, 2))
        Xw = s.wand_a[self.w_blk] + (self.wand_length * self.w_end)[:, None] * s.wand_u[self.w_blk]
        return np.concatenate([Xp, Xw]), E

    def predict(self, s: _State, *, jacobians: bool = False):
        """Predicted pixels (n_obs, 2) [and d/dX (n_obs, 2, 3), d/dparams (n_obs, 2, P)]."""
        X, _ = self._world_points(s)
        cam_of = np.concatenate([self.p_cam, self.w_cam])
        n = len(cam_of)
        uv = np.empty((n, 2))
        dX = np.empty((n, 2, 3)) if jacobians else None
        dP = np.zeros((n, 2, self.n_params)) if jacobians else None
        for k in range(self.n_cameras):
            m = np.flatnonzero(cam_of == k)
            if not len(m):
                continue
            nk = self.camera_sizes[k]
            cam = self.cameras[k].with_params(s.params[k, :nk])
            if dX is not None and dP is not None:  # jacobians
                uv[m], dX[m], dPk = cam.project_with_jacobians(X[m])
                dP[m, :, : dPk.shape[-1]] = dPk
            else:
                uv[m] = cam.project(X[m])
        return uv, dX, dP

    def observed(self) -> np.ndarray:
        return np.concatenate([self.p_uv, self.w_uv])

    def residuals(self, s: _State) -> np.ndarray:
        """Observed minus predicted pixels (n_obs, 2); NaN where a point is behind its camera."""
        return self.observed() - self.predict(s)[0]

    def cost(self, s: _State, loss: str, scale: float) -> float:
        r = self.residuals(s)
        s2 = np.einsum("ij,ij->i", r, r)
        if not np.all(np.isfinite(s2)):
            return float("inf")
        rho, _ = loss_weights(s2, loss, scale)
        return 0.5 * float(rho.sum())

    # ------------------------------------------------------- normal equations
    def normal_equations(self, s: _State, loss: str, scale: float):
        """The blocks of J^T W J and J^T W r.

        Returns U (nc, P, P), gc (nc, P), and per structure group (points, wands) a tuple
        (V (nb, b, b), gb (nb, b), Wd (nb, nc, P, b)), plus the residuals and weights.
        """
        uv, dX, dP = self.predict(s, jacobians=True)
        r = self.observed() - uv
        s2 = np.einsum("ij,ij->i", r, r)
        _, w = loss_weights(s2, loss, scale)
        nc, P = self.n_cameras, self.n_params
        cam_of = np.concatenate([self.p_cam, self.w_cam])
        wdP = dP * w[:, None, None]
        U = np.zeros((nc, P, P))
        gc = np.zeros((nc, P))
        for k in range(nc):  # one GEMM per camera
            m = cam_of == k
            A = wdP[m].reshape(-1, P)
            U[k] = A.T @ dP[m].reshape(-1, P)
            gc[k] = A.T @ r[m].reshape(-1)
        groups = []
        npo = len(self.p_cam)
        # Free points: d uv / d block = dX.
        Jb = dX[:npo]
        groups.append(
            self._group(
                self.n_points,
                3,
                self.p_blk,
                self.p_cam,
                wdP[:npo],
                Jb,
                w[:npo],
                r[:npo],
                self._p_groups,
            )
        )
        # Wands: d X / d (a, delta) = [I, end * L * E].
        if self.n_wands:
            E = tangent_basis(s.wand_u)[self.w_blk]  # (n, 3, 2)
            dXw = dX[npo:]
            end = (self.wand_length * self.w_end)[:, None, None]
            Jw = np.concatenate([dXw, end * (dXw @ E)], axis=-1)  # (n, 2, 5)
            groups.append(
                self._group(
                    self.n_wands,
                    5,
                    self.w_blk,
                    self.w_cam,
                    wdP[npo:],
                    Jw,
                    w[npo:],
                    r[npo:],
                    self._w_groups,
                )
            )
        else:
            groups.append(None)
        return U, gc, groups, r, w

    def _group(self, nb, b, blk, cam, wdP, Jb, w, r, parts):
        """V, gb, Wd of one kind of structure block.

        ``parts`` splits the observations into sets without a repeated block (one camera,
        one wand end), so that each set is summed in by plain fancy-index addition.
        """
        wJbT = (Jb * w[:, None, None]).transpose(0, 2, 1)  # (n, b, 2)
        JtJ = wJbT @ Jb  # (n, b, b)
        Jtr = (wJbT @ r[:, :, None])[..., 0]  # (n, b)
        WtJ = wdP.transpose(0, 2, 1) @ Jb  # (n, P, b)
        V = np.zeros((nb, b, b))
        gb = np.zeros((nb, b))
        Wd = np.zeros((nb, self.n_cameras, self.n_params, b))
        for k, idx in parts:
            j = blk[idx]
            V[j] += JtJ[idx]
            gb[j] += Jtr[idx]
            Wd[j, k] += WtJ[idx]
        return V, gb, Wd

    def step(self, s: _State, delta_params: np.ndarray, delta_groups) -> _State:
        """A new state from a parameter step (delta_params (nc, P); structure steps)."""
        pts = s.points + delta_groups[0] if self.n_points else s.points
        a, u = s.wand_a, s.wand_u
        if self.n_wands:
            d = delta_groups[1]
            a = a + d[:, :3]
            u = u + np.einsum("nij,nj->ni", tangent_basis(u), d[:, 3:])
            u = u / np.linalg.norm(u, axis=1, keepdims=True)
        return _State(s.params + delta_params, pts, a, u)


def _reduced(U, gc, groups, mu, free_index):
    """The Schur complement on the free camera parameters (damped by mu, Marquardt)."""
    nc, P = gc.shape
    S = np.zeros((nc * P, nc * P))
    for k in range(nc):
        S[k * P : (k + 1) * P, k * P : (k + 1) * P] = U[k]
    rhs = gc.reshape(-1).copy()
    dU = np.diagonal(S).copy()
    S[np.diag_indices_from(S)] += mu * np.maximum(dU, 1e-12 * max(dU.max(), 1.0))
    Vinvs = []
    for grp in groups:
        if grp is None or not len(grp[0]):
            Vinvs.append(None)
            continue
        V, gb, Wd = grp
        dV = np.diagonal(V, axis1=1, axis2=2)
        Vd = V.copy()
        idx = np.arange(V.shape[1])
        Vd[:, idx, idx] += mu * np.maximum(dV, 1e-12) + 1e-12
        # A block without observations (all rejected) stays where it is.
        Vd[dV.sum(1) == 0] = np.eye(V.shape[1])
        Vinv = np.linalg.inv(Vd)
        Vinvs.append(Vinv)
        Wf = Wd.reshape(len(V), nc * P, -1)  # (nb, ncP, b)
        Y = Wf @ Vinv  # (nb, ncP, b)
        S -= np.einsum("nib,njb->ij", Y, Wf, optimize=True)
        rhs -= np.einsum("nib,nb->i", Y, gb)
    f = free_index
    return S[np.ix_(f, f)], rhs[f], Vinvs


@dataclass(frozen=True, eq=False)
class SparseResult:
    """The adjusted cameras and structure.

    Attributes
    ----------
    cameras : tuple of Camera
    points : ndarray of shape (n_points, 3), mm
    wand_ends : ndarray of shape (n_wands, 2, 3), mm
    residuals : ndarray of shape (n_observations, 2), px (points' observations first)
    camera_covariance : ndarray of shape (n_cameras, P, n_cameras, P)
        Of the free parameters (zeros for fixed ones), structure marginalized,
        scaled by ``sigma0 ** 2``.
    sigma0 : float
        Residual standard deviation per coordinate, px.
    iterations : int
    converged : bool
    """

    problem: SparseProblem
    cameras: tuple[Camera, ...]
    points: np.ndarray
    wand_ends: np.ndarray
    residuals: np.ndarray
    camera_covariance: np.ndarray
    sigma0: float
    iterations: int
    converged: bool
    cost: float

    @property
    def rpe(self) -> np.ndarray:
        """Reprojection error (n_observations,) px."""
        return np.linalg.norm(self.residuals, axis=1)

    def rms_per_camera(self) -> np.ndarray:
        """RMS reprojection error (n_cameras,) px (2D norm)."""
        cam_of = np.concatenate([self.problem.p_cam, self.problem.w_cam])
        out = np.full(self.problem.n_cameras, np.nan)
        for k in range(len(out)):
            m = cam_of == k
            if m.any():
                out[k] = float(np.sqrt(np.mean(self.rpe[m] ** 2)))
        return out

    def camera_std_errors(self, k: int) -> np.ndarray:
        """Standard errors (P,) of camera k's parameters (0 where fixed)."""
        c = self.camera_covariance[k, :, k, :]
        return np.sqrt(np.maximum(np.diagonal(c), 0.0))

    def centre_covariance(self, k: int) -> np.ndarray:
        """Covariance (3, 3) mm^2 of camera k's perspective centre (params 6:9)."""
        return self.camera_covariance[k, 6:9, k, 6:9]


def _state_result(problem: SparseProblem, s: _State, loss, scale, iterations, converged):
    U, gc, groups, r, w = problem.normal_equations(s, loss, scale)
    S, _, _ = _reduced(U, gc, groups, 0.0, problem.free_index)
    n_unknown = len(problem.free_index) + problem.n_structure
    dof = max(problem.n_residuals - n_unknown, 1)
    sigma0 = float(np.sqrt(np.sum(w * np.einsum("ij,ij->i", r, r)) / dof))
    nc, P = problem.n_cameras, problem.n_params
    cov = np.zeros((nc * P, nc * P))
    if len(problem.free_index):
        try:
            d = np.sqrt(np.maximum(np.diagonal(S), 1e-300))
            Sinv = np.linalg.inv(S / np.outer(d, d)) / np.outer(d, d)
        except np.linalg.LinAlgError:
            Sinv = np.full_like(S, np.nan)
        cov[np.ix_(problem.free_index, problem.free_index)] = sigma0**2 * Sinv
    cams = tuple(
        c.with_params(p[:n])
        for c, p, n in zip(problem.cameras, s.params, problem.camera_sizes, strict=True)
    )
    L = problem.wand_length
    ends = (
        np.stack([s.wand_a, s.wand_a + L * s.wand_u], 1) if problem.n_wands else np.zeros((0, 2, 3))
    )
    return SparseResult(
        problem,
        cams,
        s.points.copy(),
        ends,
        r,
        cov.reshape(nc, P, nc, P),
        sigma0,
        iterations,
        converged,
        problem.cost(s, loss, scale),
    )


def sparse_bundle_adjust(
    problem: SparseProblem,
    cameras: Sequence[Camera],
    points: np.ndarray | None = None,
    wand_ends: np.ndarray | None = None,
    *,
    loss: str = "linear",
    loss_scale: float = 1.0,
    max_iterations: int = 100,
    ftol: float = 1e-10,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> SparseResult:
    """Adjust cameras and structure from a start.

    Parameters
    ----------
    problem : SparseProblem
    cameras : sequence of Camera
        Starting cameras.
    points : ndarray of shape (n_points, 3), mm, optional
        Starting free points.
    wand_ends : ndarray of shape (n_wands, 2, 3), mm, optional
        Starting wand ends (only the direction of B - A is used for B).
    loss, loss_scale : see `wingdigitizer.calibration.bundle.loss_weights`
    max_iterations, ftol : stopping rules (relative decrease of the cost)
    progress, cancel : callbacks

    Returns
    -------
    SparseResult
    """
    if loss not in LOSSES:
        raise InputError(f"unknown loss {loss!r}; choose one of {', '.join(LOSSES)}")
    params = np.zeros((problem.n_cameras, problem.n_params))
    for k, c in enumerate(cameras):
        params[k, : len(c.params)] = c.params
    pts = np.zeros((0, 3)) if points is None else np.asarray(points, float).reshape(-1, 3)
    if wand_ends is None:
        wand_ends = np.zeros((0, 2, 3))
    wand_ends = np.asarray(wand_ends, float)
    if len(pts) != problem.n_points or len(wand_ends) != problem.n_wands:
        raise InputError(
            f"start has {len(pts)} points and {len(wand_ends)} wands; the problem "
            f"{problem.n_points} and {problem.n_wands}"
        )
    d = wand_ends[:, 1] - wand_ends[:, 0]
    with np.errstate(invalid="ignore", divide="ignore"):
        u = d / np.linalg.norm(d, axis=1, keepdims=True)
    s = _State(params, pts, wand_ends[:, 0].copy(), u)
    with single_threaded_blas():
        return _solve(problem, s, loss, loss_scale, max_iterations, ftol, progress, cancel)


def _solve(problem, s, loss, scale, max_iterations, ftol, progress, cancel):
    cost = problem.cost(s, loss, scale)
    if not np.isfinite(cost):
        raise InputError("the starting cameras put some points behind a camera")
    mu, nu = 1e-3, 2.0
    converged = False
    it = 0
    nc, P = problem.n_cameras, problem.n_params
    f = problem.free_index
    while it < max_iterations:
        check_cancel(cancel)
        it += 1
        U, gc, groups, _, _ = problem.normal_equations(s, loss, scale)
        for _ in range(30):
            S, rhs, Vinvs = _reduced(U, gc, groups, mu, f)
            dc = np.zeros(nc * P)
            if len(f):
                try:
                    dc[f] = cho_solve(cho_factor(S), rhs)
                except LinAlgError:
                    mu *= nu
                    nu *= 2.0
                    continue
            dgroups = []
            for grp, Vinv in zip(groups, Vinvs, strict=True):
                if grp is None or Vinv is None:
                    dgroups.append(None)
                    continue
                V, gb, Wd = grp
                Wf = Wd.reshape(len(V), nc * P, -1)
                db = np.einsum("nab,nb->na", Vinv, gb - np.einsum("nib,i->nb", Wf, dc))
                dgroups.append(db)
            trial = problem.step(s, dc.reshape(nc, P), dgroups)
            new_cost = problem.cost(trial, loss, scale)
            if new_cost < cost:
                rel = (cost - new_cost) / max(cost, 1e-300)
                s, cost = trial, new_cost
                mu = max(mu / 3.0, 1e-12)
                nu = 2.0
                break
            mu *= nu
            nu *= 2.0
        else:
            converged = True  # no step lowers the cost: at the minimum (to precision)
            break
        report_progress(
            progress,
            min(1.0, it / max_iterations),
            f"sparse adjustment iteration {it}: RMS "
            f"{np.sqrt(2 * cost / max(problem.n_observations, 1)):.4f} px",
        )
        if rel < ftol:
            converged = True
            break
    return _state_result(problem, s, loss, scale, it, converged)
