"""Initial estimates for the bundle adjustment (paper section 2.4): one camera at a time.

For a planar target, each image's plane-to-image homography (normalized DLT)
gives, by Zhang's (2000) constraints with the principal point at the image
centre and square pixels, the camera's principal distance (least squares over
all its images, after a weighted-median screen of the per-image values), and
then the target's pose relative to that camera in each image.

A square grid looks the same after a quarter turn or a mirror image (seen
through the glass from the other side), so each image's labelling is one of 8
(4 for a non-square grid) that name the physical dots differently. Because
the target is planar, every relabelling is still a rigid pose of the grid
(a mirror in the plane is a half turn about an in-plane axis): per camera
all 8 labellings give valid poses, and only the rig's geometry can tell
which one names the dots as the other cameras do. `initialize_rig` places
the cameras one at a time: the grid's pose in the object frame (camera 1's)
is known for the instants already seen by placed cameras; for the next
camera, each (instant, symmetry) hypothesis implies a camera pose, which
predicts where the grid appears in that camera at every other instant; the
hypothesis whose predictions agree with the most instants (agreement judged
in the image, relative to the grid's image size) wins, each instant then
takes the symmetry that agrees with it, and the camera's pose is the robust
mean over those instants. Images that agree under no symmetry are dropped
and reported. The bundle adjustment's RPE then verifies the choice.

For a 3D control object (one pose, known points) each camera is resected by
the DLT and decomposed into principal distance, rotation and centre.

This module does not refine anything (`wingdigitizer.calibration.bundle`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wingdigitizer.calibration.observations import TargetObservations
from wingdigitizer.errors import InputError
from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rotation import matrix_to_rodrigues, rodrigues_to_matrix

__all__ = [
    "InitialEstimate",
    "apply_symmetry_uv",
    "control_dlt_camera",
    "grid_symmetries",
    "homography",
    "image_homographies",
    "initialize_rig",
    "pose_from_homography",
    "principal_distance_from_homographies",
]

#: Minimum number of seen points for an image to give a homography.
MIN_POINTS = 8
#: An (instant, symmetry) agrees with a camera pose hypothesis if the grid's predicted image
#: is within this fraction of the grid's image size of the observed one.
AGREEMENT = 0.4


# --------------------------------------------------------------------------- homographies
def _normalizer(p: np.ndarray) -> np.ndarray:
    """Hartley normalization (3, 3) of points (n, 2): centroid to 0, mean distance sqrt(2)."""
    m = p.mean(0)
    d = np.sqrt(((p - m) ** 2).sum(1)).mean()
    s = np.sqrt(2.0) / max(d, 1e-300)
    return np.array([[s, 0.0, -s * m[0]], [0.0, s, -s * m[1]], [0.0, 0.0, 1.0]])


def homography(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    """Plane homography (3, 3) with ``dst ~ H src`` from >= 4 point pairs (n, 2) by normalized DLT.

    Returns None if the points are degenerate (collinear, too few).
    """
    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    if len(src) < 4:
        return None
    Ts, Td = _normalizer(src), _normalizer(dst)
    s = src @ Ts[:2, :2].T + Ts[:2, 2]
    d = dst @ Td[:2, :2].T + Td[:2, 2]
    n = len(s)
    A = np.zeros((2 * n, 9))
    A[0::2, 0:2] = s
    A[0::2, 2] = 1.0
    A[0::2, 6:8] = -d[:, :1] * s
    A[0::2, 8] = -d[:, 0]
    A[1::2, 3:5] = s
    A[1::2, 5] = 1.0
    A[1::2, 6:8] = -d[:, 1:] * s
    A[1::2, 8] = -d[:, 1]
    _, sv, vt = np.linalg.svd(A, full_matrices=False)
    if sv[-2] < 1e-9 * sv[0]:
        return None
    Hn = vt[-1].reshape(3, 3)
    H = np.linalg.solve(Td, Hn @ Ts)
    return H / np.linalg.norm(H)


def image_homographies(obs: TargetObservations, usable: np.ndarray | None = None) -> np.ndarray:
    """Homographies (n_cameras, n_instants, 3, 3) from the target plane (mm) to each image.

    NaN where the image has fewer than `MIN_POINTS` points, is not ``usable``
    or is degenerate.
    """
    Hs = np.full((obs.n_cameras, obs.n_instants, 3, 3), np.nan)
    seen = obs.seen
    for k in range(obs.n_cameras):
        for i in range(obs.n_instants):
            if usable is not None and not usable[k, i]:
                continue
            m = seen[k, i]
            if m.sum() < MIN_POINTS:
                continue
            H = homography(obs.points[m, :2], obs.uv[k, i, m])
            if H is not None:
                Hs[k, i] = H
    return Hs


def principal_distance_from_homographies(
    Hs: np.ndarray, principal_point: np.ndarray, image_size: tuple[int, int], *, name: str = ""
) -> tuple[float, np.ndarray]:
    """Principal distance (px) from plane homographies, Zhang's method with a known principal
    point and square pixels.

    Each homography ``H = K [r1 r2 t]`` gives two linear equations in
    ``a = 1 / c^2``: ``h1' W h2 = 0`` and ``h1' W h1 = h2' W h2`` with
    ``W = diag(a, a, 1)`` in centred, scaled pixel coordinates. Per-image
    values screen out images whose value is more than 30 % from the weighted
    median (weights: the equations' sensitivity to ``a``, which vanishes for a
    grid parallel to the sensor); the rest are solved together.

    Parameters
    ----------
    Hs : ndarray of shape (m, 3, 3)
    principal_point : ndarray of shape (2,), px
    image_size : (int, int)
    name : str
        The camera's name, for messages.

    Returns
    -------
    c : float, px
    per_image : ndarray of shape (m,), px; NaN where an image gives no value.

    Raises
    ------
    InputError
        If no image constrains the principal distance (the grid is parallel to the
        sensor in every image).
    """
    Hs = np.asarray(Hs, float).reshape(-1, 3, 3)
    s = 0.5 * (image_size[0] + image_size[1])
    N = np.array(
        [[1 / s, 0, -principal_point[0] / s], [0, 1 / s, -principal_point[1] / s], [0, 0, 1.0]]
    )
    Hn = N[None] @ Hs
    Hn /= np.linalg.norm(Hn, axis=(1, 2), keepdims=True)
    h1, h2 = Hn[:, :, 0], Hn[:, :, 1]
    a1 = h1[:, 0] * h2[:, 0] + h1[:, 1] * h2[:, 1]
    b1 = h1[:, 2] * h2[:, 2]
    a2 = h1[:, 0] ** 2 + h1[:, 1] ** 2 - h2[:, 0] ** 2 - h2[:, 1] ** 2
    b2 = h1[:, 2] ** 2 - h2[:, 2] ** 2
    wt = a1**2 + a2**2
    with np.errstate(divide="ignore", invalid="ignore"):
        a_i = -(a1 * b1 + a2 * b2) / wt
        per_image = np.where(a_i > 0, s / np.sqrt(a_i), np.nan)
    ok = np.isfinite(per_image) & (wt > 1e-14)
    where = f"camera {name!r}: " if name else ""
    if not ok.any():
        raise InputError(
            f"{where}the principal distance cannot be estimated: the grid looks parallel to "
            "the sensor in every image; tilt the grid by 20-45 degrees in several images"
        )
    order = np.argsort(per_image[ok])
    cw = np.cumsum(wt[ok][order])
    med = per_image[ok][order][np.searchsorted(cw, 0.5 * cw[-1])]
    keep = ok & (np.abs(per_image / med - 1.0) < 0.3)
    a = -(np.sum(a1[keep] * b1[keep]) + np.sum(a2[keep] * b2[keep])) / np.sum(wt[keep])
    c = s / np.sqrt(a) if a > 0 else med
    return float(c), per_image


def pose_from_homography(H: np.ndarray, c: float, principal_point: np.ndarray):
    """Target pose (R (3, 3), t (3,) mm) in the camera frame from a plane homography.

    ``X_camera = R P + t`` for target points ``P = (x, y, 0)``; the target is put in
    front of the camera (t_z > 0).
    """
    Kinv = np.array(
        [[1 / c, 0, -principal_point[0] / c], [0, 1 / c, -principal_point[1] / c], [0, 0, 1.0]]
    )
    B = Kinv @ H
    lam = 2.0 / (np.linalg.norm(B[:, 0]) + np.linalg.norm(B[:, 1]))
    if B[2, 2] * lam < 0:
        lam = -lam
    r1, r2, t = lam * B[:, 0], lam * B[:, 1], lam * B[:, 2]
    M = np.stack([r1, r2, np.cross(r1, r2)], 1)
    U, _, Vt = np.linalg.svd(M)
    R = U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt
    return R, t


# --------------------------------------------------------------------------- symmetries
def grid_symmetries(rows: int, cols: int) -> np.ndarray:
    """Label permutations (n_sym, rows*cols) of the symmetries of a rows x cols grid.

    ``perm[s, j]`` is the flat index of the label that symmetry ``s`` gives to the
    point labelled ``j``. Order: identity, half turn, mirror of rows, mirror of
    columns, and for square grids also transpose, the two quarter turns and
    the anti-transpose (8 in all; 4 for a non-square grid).
    """
    r = np.repeat(np.arange(rows), cols)
    c = np.tile(np.arange(cols), rows)
    R, C = rows - 1, cols - 1
    maps = [(r, c), (R - r, C - c), (R - r, c), (r, C - c)]
    if rows == cols:
        maps += [(c, r), (c, R - r), (C - c, r), (C - c, R - r)]
    return np.stack([rr * cols + cc for rr, cc in maps])


def apply_symmetry_uv(uv: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """Relabel pixels (..., n_points, 2) of one image by a symmetry permutation (n_points,)."""
    out = np.empty_like(uv)
    out[..., perm, :] = uv
    return out


def _plane_map(points: np.ndarray, perm: np.ndarray) -> np.ndarray:
    """Homogeneous plane affinity M (3, 3) with M (P_j, 1) = (P_perm[j], 1)."""
    src = np.column_stack([points[:, :2], np.ones(len(points))])
    M2, *_ = np.linalg.lstsq(src, points[perm, :2], rcond=None)
    M = np.eye(3)
    M[:2] = M2.T
    return M


# --------------------------------------------------------------------------- rotations
def _chordal_mean(Rs: np.ndarray) -> np.ndarray:
    """Rotation (3, 3) nearest to the mean of rotation matrices (n, 3, 3)."""
    U, _, Vt = np.linalg.svd(Rs.sum(0))
    return U @ np.diag([1.0, 1.0, np.linalg.det(U @ Vt)]) @ Vt


@dataclass(frozen=True, eq=False)
class InitialEstimate:
    """Cameras and target poses to start the bundle adjustment from.

    Attributes
    ----------
    cameras : tuple of Camera
        Camera 1 at the origin with identity rotation; the others relative to it.
    poses : ndarray of shape (n_instants, 6)
        Target pose per instant (Rodrigues vector, translation mm), NaN where no camera saw it.
    observations : TargetObservations
        The input relabelled so that each instant's labels name the same physical
        points in every camera (the labelling of the first camera that saw it).
    symmetry : ndarray of shape (n_cameras, n_instants), int
        Index into `grid_symmetries` applied to each image; -1 where not used.
    dropped : tuple of (int, int, str)
        (camera, instant, reason) of images left out.
    principal_distances : ndarray of shape (n_cameras,)
        Zhang's estimates, px.
    guessed : tuple of int
        Cameras whose principal distance Zhang's method could not estimate (grid parallel to
        the sensor in every image); they start from twice the image width.
    """

    cameras: tuple[Camera, ...]
    poses: np.ndarray
    observations: TargetObservations
    symmetry: np.ndarray
    dropped: tuple[tuple[int, int, str], ...]
    principal_distances: np.ndarray
    guessed: tuple[int, ...] = ()


def _project_n(R: np.ndarray, t: np.ndarray, P: np.ndarray) -> np.ndarray:
    """Normalized image coordinates (..., m, 2) of points P (m, 3) under poses R (..., 3, 3),
    t (..., 3)."""
    Y = np.einsum("...ab,mb->...ma", R, P) + t[..., None, :]
    with np.errstate(divide="ignore", invalid="ignore"):
        return Y[..., :2] / Y[..., 2:3]


def initialize_rig(
    obs: TargetObservations,
    *,
    usable: np.ndarray | None = None,
    resolve_symmetry: bool = True,
) -> InitialEstimate:
    """Initial cameras and grid poses of a planar target seen by a rig (see the module docstring).

    Parameters
    ----------
    obs : TargetObservations
        Planar target; ``grid_shape`` is needed for the symmetry resolution.
    usable : ndarray of shape (n_cameras, n_instants), bool, optional
        Images to use (default: every image with at least `MIN_POINTS` points).
    resolve_symmetry : bool
        Resolve the grid's labelling ambiguity by multi-view consistency.

    Raises
    ------
    InputError
        If a camera has no usable image, its principal distance cannot be estimated, or
        it shares no instant with the cameras already placed.
    """
    if not obs.is_planar:
        raise InputError("initialize_rig needs a planar target (points with z = 0)")
    nc, ni = obs.n_cameras, obs.n_instants
    if usable is None:
        usable = np.ones((nc, ni), bool)
    Hs = image_homographies(obs, usable)
    has = np.isfinite(Hs).all(axis=(2, 3))
    dropped: list[tuple[int, int, str]] = []
    for k, i in zip(*np.nonzero(usable & ~has), strict=True):
        if obs.n_seen[k, i] > 0:
            dropped.append((int(k), int(i), f"too few or degenerate points ({obs.n_seen[k, i]})"))
    pps = [np.array([(w - 1) / 2.0, (h - 1) / 2.0]) for w, h in obs.image_sizes]
    cs = np.zeros(nc)
    guessed: list[int] = []
    for k in range(nc):
        if not has[k].any():
            raise InputError(
                f"camera {obs.camera_names[k]!r} has no usable image of the target "
                f"(each needs at least {MIN_POINTS} points)"
            )
        try:
            cs[k], _ = principal_distance_from_homographies(
                Hs[k, has[k]], pps[k], obs.image_sizes[k], name=obs.camera_names[k]
            )
        except InputError:
            # Every grid parallel to the sensor: start from a typical lens (c ~ 2 image
            # widths) and let the adjustment's standard error tell how (un)determined c is.
            cs[k] = 2.0 * max(obs.image_sizes[k])
            guessed.append(k)
    if resolve_symmetry and obs.grid_shape is not None and nc > 1:
        perms = grid_symmetries(*obs.grid_shape)
    else:
        perms = np.arange(obs.n_points)[None]
    ns = len(perms)
    Ms = np.stack([_plane_map(obs.points, p) for p in perms])
    Minv = np.linalg.inv(Ms)
    # Poses of the grid in each camera under each labelling: (nc, ni, ns, 3, 3), (.., 3).
    Rp = np.full((nc, ni, ns, 3, 3), np.nan)
    tp = np.full((nc, ni, ns, 3), np.nan)
    for k, i in zip(*np.nonzero(has), strict=True):
        for s in range(ns):
            Rp[k, i, s], tp[k, i, s] = pose_from_homography(Hs[k, i] @ Minv[s], cs[k], pps[k])
    # Reference points for agreement: the grid's corners and centre.
    lo, hi = obs.points[:, :2].min(0), obs.points[:, :2].max(0)
    Pref = np.array(
        [
            [lo[0], lo[1], 0],
            [hi[0], lo[1], 0],
            [hi[0], hi[1], 0],
            [lo[0], hi[1], 0],
            [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, 0],
        ]
    )

    sym = np.full((nc, ni), -1)
    cam_R = np.full((nc, 3, 3), np.nan)
    cam_t = np.full((nc, 3), np.nan)
    W_R = np.full((ni, 3, 3), np.nan)  # grid -> object (camera 1 frame), reference labelling
    W_t = np.full((ni, 3), np.nan)
    placed = np.zeros(nc, bool)
    use = has.copy()
    # Views that disagree with the other cameras' pose of their instant when the points carry
    # their ids (one labelling, nothing to resolve): kept for the adjustment, whose lens model
    # and robust rejection judge them (the pinhole start cannot: a view at the field's edge
    # disagrees through the lens's distortion alone), but left out of the starting poses.
    weak = np.zeros((nc, ni), bool)

    def place(k: int, R: np.ndarray, t: np.ndarray) -> None:
        cam_R[k], cam_t[k] = R, t
        placed[k] = True
        new = use[k] & ~np.isfinite(W_t).all(1)
        for i in np.flatnonzero(new):
            sym[k, i] = 0
            W_R[i] = R.T @ Rp[k, i, 0]
            W_t[i] = R.T @ (tp[k, i, 0] - t)

    place(0, np.eye(3), np.zeros(3))
    while not placed.all():
        known = np.isfinite(W_t).all(1)
        common = np.array([(use[k] & known).sum() if not placed[k] else -1 for k in range(nc)])
        b = int(np.argmax(common))
        if common[b] <= 0:
            others = [obs.camera_names[k] for k in np.flatnonzero(placed)]
            raise InputError(
                f"camera {obs.camera_names[b]!r} shares no usable instant with cameras "
                f"{others}: the rig cannot be connected (each camera must see the grid at the "
                "same instant as another camera at least once)"
            )
        inst = np.flatnonzero(use[b] & known)
        # Hypotheses: camera pose T = pose_b(i, s) o W(i)^-1, for every (i, s).
        Rh = Rp[b, inst] @ W_R[inst][:, None].transpose(0, 1, 3, 2)  # (m, ns, 3, 3)
        th = tp[b, inst] - np.einsum("msab,mb->msa", Rh, W_t[inst])
        Rh, th = Rh.reshape(-1, 3, 3), th.reshape(-1, 3)
        # Predicted grid image at every instant j under every hypothesis: (H, m, 5, 2).
        Rpred = Rh[:, None] @ W_R[inst][None]
        tpred = np.einsum("hab,mb->hma", Rh, W_t[inst]) + th[:, None]
        pred = _project_n(Rpred, tpred, Pref)
        seen_n = _project_n(Rp[b, inst], tp[b, inst], Pref)  # (m, ns, 5, 2)
        size = np.sqrt(
            ((seen_n[:, 0] - seen_n[:, 0].mean(1, keepdims=True)) ** 2).sum(-1).mean(-1)
        )  # (m,) grid image radius, normalized units
        with np.errstate(invalid="ignore"):
            err = np.sqrt(((pred[:, :, None] - seen_n[None]) ** 2).sum(-1).mean(-1))  # (H,m,ns)
            err = err / size[None, :, None]
        err = np.where(np.isfinite(err), err, np.inf)
        best = err.min(-1)  # (H, m)
        score = (best < AGREEMENT).sum(1) - np.minimum(best, AGREEMENT).sum(1) / AGREEMENT / (
            len(inst) + 1
        )
        h = int(np.argmax(score))
        choice = err[h].argmin(-1)  # (m,)
        agree = best[h] < AGREEMENT
        for j, i in enumerate(inst):
            if agree[j]:
                sym[b, i] = choice[j]
            elif ns == 1:
                sym[b, i] = 0
                weak[b, i] = True
            else:
                use[b, i] = False
                dropped.append(
                    (
                        b,
                        int(i),
                        "grid pose inconsistent with the other cameras "
                        f"(disagreement {best[h, j]:.2f} of the grid's image size)",
                    )
                )
        ok = inst[agree]
        s_ok = sym[b, ok]
        Rk = Rp[b, ok, s_ok] @ W_R[ok].transpose(0, 2, 1)
        R_b = _chordal_mean(Rk)
        t_all = tp[b, ok, s_ok] - np.einsum("ab,mb->ma", R_b, W_t[ok])
        place(b, R_b, np.median(t_all, axis=0))

    # Refine each instant's grid pose as the mean over the cameras that saw it.
    poses = np.full((ni, 6), np.nan)
    for i in range(ni):
        ks = np.flatnonzero(use[:, i] & (sym[:, i] >= 0) & ~weak[:, i])
        if ks.size == 0:
            continue
        Rw = np.stack([cam_R[k].T @ Rp[k, i, sym[k, i]] for k in ks])
        tw = np.stack([cam_R[k].T @ (tp[k, i, sym[k, i]] - cam_t[k]) for k in ks])
        poses[i, :3] = matrix_to_rodrigues(_chordal_mean(Rw))
        poses[i, 3:] = tw.mean(0)
    uv = np.full_like(obs.uv, np.nan)
    for k, i in zip(*np.nonzero(use & (sym >= 0)), strict=True):
        uv[k, i] = apply_symmetry_uv(obs.uv[k, i], perms[sym[k, i]])
    sym[~(use & (sym >= 0))] = -1
    cams = []
    for k in range(nc):
        R = cam_R[k]
        centre = -R.T @ cam_t[k]
        rot = np.zeros(3) if k == 0 else matrix_to_rodrigues(R)
        cams.append(
            Camera(
                obs.camera_names[k],
                obs.image_sizes[k],
                cs[k],
                rot,
                np.zeros(3) if k == 0 else centre,
                pps[k],
            )
        )
    return InitialEstimate(
        cameras=tuple(cams),
        poses=poses,
        observations=obs.with_uv(uv),
        symmetry=sym,
        dropped=tuple(dropped),
        principal_distances=cs,
        guessed=tuple(guessed),
    )


# --------------------------------------------------------------------------- control objects
def _rq(M: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """RQ decomposition of a 3x3 matrix: M = K R, K upper triangular with positive diagonal."""
    P = np.flipud(np.eye(3))
    Q, U = np.linalg.qr((P @ M).T)
    K = P @ U.T @ P
    R = P @ Q.T
    D = np.diag(np.sign(np.diag(K)))
    return K @ D, D @ R


def control_dlt_camera(
    X: np.ndarray, uv: np.ndarray, name: str, image_size: tuple[int, int]
) -> Camera:
    """A pinhole camera from known 3D points (n, 3) mm and their pixels (n, 2) by the DLT.

    For a planar control object (all points on one plane) the homography route is
    used instead, as for a grid. The principal distance is the mean of the DLT's
    two focal lengths and the principal point is the image centre; the bundle
    adjustment refines both.

    Raises
    ------
    InputError
        With fewer than 6 points (4 for a planar object) or a degenerate configuration.
    """
    X = np.asarray(X, float)
    uv = np.asarray(uv, float)
    pp = np.array([(image_size[0] - 1) / 2.0, (image_size[1] - 1) / 2.0])
    centred = X - X.mean(0)
    sv = np.linalg.svd(centred, compute_uv=False)
    if sv[2] < 1e-6 * sv[0]:
        # Planar: express the points in the plane's own frame and use the homography.
        _, _, Vt = np.linalg.svd(centred)
        B = Vt.T if np.linalg.det(Vt) > 0 else Vt.T @ np.diag([1, 1, -1.0])
        q = centred @ B  # plane coordinates in columns 0, 1
        H = homography(q[:, :2], uv)
        if H is None:
            raise InputError(f"camera {name!r}: control points are degenerate")
        c, _ = principal_distance_from_homographies(H[None], pp, image_size, name=name)
        Rq, tq = pose_from_homography(H, c, pp)
        # X_cam = Rq q + tq with q = B^T (X - m)
        R = Rq @ B.T
        t = tq - R @ X.mean(0)
        return Camera(name, image_size, c, matrix_to_rodrigues(R), -R.T @ t, pp)
    if len(X) < 6:
        raise InputError(f"camera {name!r}: the DLT needs at least 6 control points, got {len(X)}")
    Tx = np.eye(4)
    m, d = X.mean(0), np.sqrt(((X - X.mean(0)) ** 2).sum(1)).mean()
    Tx[:3, :3] *= np.sqrt(3) / d
    Tx[:3, 3] = -m * np.sqrt(3) / d
    Tu = _normalizer(uv)
    Xn = X @ Tx[:3, :3].T + Tx[:3, 3]
    un = uv @ Tu[:2, :2].T + Tu[:2, 2]
    n = len(X)
    A = np.zeros((2 * n, 12))
    Xh = np.column_stack([Xn, np.ones(n)])
    A[0::2, 0:4] = Xh
    A[0::2, 8:12] = -un[:, :1] * Xh
    A[1::2, 4:8] = Xh
    A[1::2, 8:12] = -un[:, 1:] * Xh
    _, sv, vt = np.linalg.svd(A)
    Pn = vt[-1].reshape(3, 4)
    P = np.linalg.solve(Tu, Pn @ Tx)
    if np.linalg.det(P[:, :3]) < 0:
        P = -P
    K, R = _rq(P[:, :3])
    if np.linalg.det(R) < 0:
        raise InputError(f"camera {name!r}: the DLT solution is a reflection; check the points")
    K = K / K[2, 2]
    c = 0.5 * (K[0, 0] + K[1, 1])
    centre = -np.linalg.solve(P[:, :3], P[:, 3])
    # Points must be in front of the camera.
    if np.median((X - centre) @ R[2]) < 0:
        raise InputError(f"camera {name!r}: the DLT puts the control points behind the camera")
    rot = matrix_to_rodrigues(R)
    if not np.allclose(rodrigues_to_matrix(rot), R, atol=1e-6):
        raise InputError(f"camera {name!r}: could not decompose the DLT solution")
    return Camera(name, image_size, c, rot, centre, pp)
