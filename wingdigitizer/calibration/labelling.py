"""Assign (row, col) grid labels to the dots detected in an image of a full dot grid.

`label_grid` finds the lattice among the detected dot centres and returns
`GridLabels` (the label of every detection, the image point of every grid dot
and the plane-to-image homography), or a `LabellingFailure` that evaluates
False and says why (e.g. ``"found 470 of 484 dots"``), so that an image in
which the whole grid is not found can be skipped and listed.

Method
------
1. Seed: a detection near the middle of the point set, and a local lattice
   basis from its nearest neighbours (the shortest neighbour vector, then the
   shortest one not nearly parallel to it). This basis spans the lattice but,
   under an oblique view, need not be along the grid's rows and columns
   (a view tilted about a grid diagonal makes the diagonal the shortest vector).
2. Growth in lattice coordinates, one ring at a time: every free site next to
   the labelled ones is predicted by the homography fitted to all labelled dots,
   corrected by the mean residual of its labelled neighbours (which follows lens
   distortion), and takes the nearest unused detection if it lies within
   ``tolerance`` times the local dot spacing.
3. Grid axes: the two unimodular lattice directions along which the labelled
   dots lie on the fewest lines (rows and columns; any other direction, e.g.
   a diagonal, needs more lines). In those coordinates the grid is a rows x cols
   rectangle; surplus outer lines with few dots (stray blobs) are trimmed and
   the rectangle must be complete.
4. Canonical labelling (a square grid has 8 symmetric labellings, a
   non-square one 4; the images cannot tell them apart, a later multi-view step
   can): dot (0, 0) is the corner dot with the smallest ``u + v`` (nearest the
   image's top-left along the diagonal) and, for a square grid, rows increase
   along the grid edge at that corner whose image direction is closer to
   image +y (so columns go along the other edge, roughly image +x). For a
   non-square grid the row direction is fixed by the dimensions and only the
   corner rule applies. At the 45 degree ties of these rules the choice can
   flip between images; `apply_symmetry` relabels.

Symmetries
----------
``apply_symmetry(labels, k, rows, cols)`` with ``k = 4 m + q`` first transposes
(if ``m = 1``) and then turns the labels by ``q`` quarter turns. Written out
(``R = rows - 1``, ``C = cols - 1``)::

    k = 0: (r, c)            k = 4: (c, r)             (transpose)
    k = 1: (c, R - r)        k = 5: (r, C - c)         (mirror columns)
    k = 2: (R - r, C - c)    k = 6: (C - c, R - r)     (anti-transpose)
    k = 3: (C - c, r)        k = 7: (R - r, c)         (mirror rows)

For a non-square grid only k in {0, 2, 5, 7} map the grid onto itself.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import cv2
import numpy as np
from scipy.spatial import cKDTree

from wingdigitizer.calibration.detect import DotDetections, detect_dots
from wingdigitizer.calibration.target import DotGrid
from wingdigitizer.errors import InputError

__all__ = [
    "GridLabels",
    "LabellingFailure",
    "label_grid",
    "find_grid",
    "apply_symmetry",
    "compose_symmetries",
    "inverse_symmetry",
    "valid_symmetries",
    "symmetry_permutation",
]

_SQUARE_ONLY = (1, 3, 4, 6)


# ------------------------------------------------------------------------ symmetries
def valid_symmetries(rows: int, cols: int) -> tuple[int, ...]:
    """The symmetry indices that map a rows x cols grid onto itself: 0..7, or (0, 2, 5, 7)."""
    return tuple(range(8)) if rows == cols else (0, 2, 5, 7)


def apply_symmetry(labels: np.ndarray, k: int, rows: int, cols: int) -> np.ndarray:
    """Relabel (row, col) labels by one of the grid's dihedral symmetries.

    Parameters
    ----------
    labels : array_like of int, shape (..., 2)
        (row, col) labels; rows with a negative entry (unlabelled) are kept as they are.
    k : int
        Symmetry index 0..7 (see the module docstring); for a non-square grid one of 0, 2, 5, 7.
    rows, cols : int
        Grid size.

    Returns
    -------
    ndarray of int, shape (..., 2)
    """
    k = int(k)
    if not 0 <= k <= 7:
        raise InputError(f"apply_symmetry: k must be 0..7, got {k}")
    if rows != cols and k in _SQUARE_ONLY:
        raise InputError(
            f"apply_symmetry: symmetry {k} (a quarter turn or transpose) does not map a "
            f"{rows} x {cols} grid onto itself; use one of {valid_symmetries(rows, cols)}"
        )
    lab = np.asarray(labels)
    if lab.shape[-1:] != (2,):
        raise InputError(f"apply_symmetry: labels must have shape (..., 2), got {lab.shape}")
    r, c = lab[..., 0], lab[..., 1]
    R, C = rows - 1, cols - 1
    table = {
        0: (r, c),
        1: (c, R - r),
        2: (R - r, C - c),
        3: (C - c, r),
        4: (c, r),
        5: (r, C - c),
        6: (C - c, R - r),
        7: (R - r, c),
    }
    out = np.stack(table[k], axis=-1)
    missing = np.any(lab < 0, axis=-1)
    return np.where(missing[..., None], lab, out)


def symmetry_permutation(k: int, rows: int, cols: int) -> np.ndarray:
    """Flat-index permutation (rows*cols,) of symmetry k.

    ``perm[j]`` is the flat index (``r * cols + c``) of the label that symmetry
    ``k`` gives to the dot labelled ``j`` (the convention of
    `wingdigitizer.calibration.initial.grid_symmetries`, whose own order of the
    symmetries differs from k here).
    """
    rc = DotGrid(rows, cols, 2.0, 1.0).labels()
    out = apply_symmetry(rc, k, rows, cols)
    return out[:, 0] * cols + out[:, 1]


def _symmetry_tables() -> tuple[np.ndarray, np.ndarray]:
    n = 5
    probe = np.stack(np.meshgrid(np.arange(n), np.arange(n), indexing="ij"), -1).reshape(-1, 2)
    imgs = [apply_symmetry(probe, k, n, n) for k in range(8)]
    comp = np.zeros((8, 8), dtype=int)
    for a in range(8):
        for b in range(8):
            ab = apply_symmetry(imgs[b], a, n, n)
            comp[a, b] = next(k for k in range(8) if np.array_equal(imgs[k], ab))
    inv = np.array([int(np.flatnonzero(comp[a] == 0)[0]) for a in range(8)])
    return comp, inv


_COMPOSE, _INVERSE = _symmetry_tables()


def compose_symmetries(a: int, b: int) -> int:
    """The symmetry ``k`` with ``apply(apply(x, b), a) == apply(x, k)`` (b first, then a)."""
    return int(_COMPOSE[int(a), int(b)])


def inverse_symmetry(k: int) -> int:
    """The symmetry that undoes ``k``."""
    return int(_INVERSE[int(k)])


def _symmetry_affine(k: int, grid: DotGrid) -> np.ndarray:
    """3x3 affine map of grid-plane mm (x = c p, y = r p, 1) under symmetry k."""
    rc = np.array([[0, 0], [1, 0], [0, 1]])
    out = apply_symmetry(rc, k, grid.rows, grid.cols).astype(float)
    p = grid.pitch_mm
    src = np.column_stack([rc[:, 1] * p, rc[:, 0] * p, np.ones(3)])  # (x, y, 1)
    dst = np.column_stack([out[:, 1] * p, out[:, 0] * p, np.ones(3)])
    return np.linalg.solve(src, dst).T  # dst^T = S src^T


# ------------------------------------------------------------------------ results
@dataclass(frozen=True, eq=False)
class GridLabels:
    """A fully labelled grid in one image.

    Attributes
    ----------
    grid : DotGrid
    labels : ndarray of int, shape (n_detections, 2)
        (row, col) of each detection; (-1, -1) for detections that are not grid dots.
    detection_index : ndarray of int, shape (rows*cols,)
        For each grid dot (flat order ``r * cols + c``), the index of its detection.
    image_points : ndarray of shape (rows*cols, 2), px
        Image position of each grid dot, flat order (matches ``grid.points_mm()``).
    homography : ndarray of shape (3, 3)
        Grid plane (x = c * pitch, y = r * pitch, 1) in mm to homogeneous pixels,
        least-squares fit to all dots.
    rms : float
        RMS distance (px) of the dots from the homography (lens distortion and the
        perspective centroid bias make it non-zero).
    symmetry : int
        The symmetry applied to the canonical labelling (0: canonical).
    detections : DotDetections or None
        The detections that were labelled, when known.
    """

    grid: DotGrid
    labels: np.ndarray
    detection_index: np.ndarray
    image_points: np.ndarray
    homography: np.ndarray
    rms: float
    symmetry: int = 0
    detections: DotDetections | None = None

    def __bool__(self) -> bool:
        return True

    ok = property(lambda self: True, doc="True: the whole grid was labelled.")
    reason = property(lambda self: "", doc="Empty: nothing went wrong.")

    @property
    def n_extra(self) -> int:
        """Detections that are not grid dots."""
        return int(np.count_nonzero(self.labels[:, 0] < 0))

    @property
    def message(self) -> str:
        extra = f", {self.n_extra} other detections ignored" if self.n_extra else ""
        return (
            f"labelled all {self.grid.n_dots} dots of the {self.grid.rows} x {self.grid.cols} "
            f"grid (homography RMS {self.rms:.2f} px{extra})"
        )

    def object_points(self) -> np.ndarray:
        """Grid-frame dot centres (rows*cols, 3) mm, in the order of `image_points`."""
        return self.grid.points_mm()

    def sigma(self) -> np.ndarray | None:
        """Per-dot centre standard error (rows*cols,) px in flat order, when detections are known."""
        if self.detections is None:
            return None
        return self.detections.sigma[self.detection_index]

    def with_symmetry(self, k: int) -> GridLabels:
        """The same dots relabelled by symmetry ``k`` (applied on top of the current labels).

        The homography is updated exactly so that it still maps each dot's
        (new) grid position to its image point.
        """
        g = self.grid
        new_labels = apply_symmetry(self.labels, k, g.rows, g.cols)
        old_rc = g.labels()
        new_rc = apply_symmetry(old_rc, k, g.rows, g.cols)
        flat_new = g.flat_index(new_rc[:, 0], new_rc[:, 1])
        det_idx = np.empty_like(self.detection_index)
        det_idx[flat_new] = self.detection_index
        pts = np.empty_like(self.image_points)
        pts[flat_new] = self.image_points
        S = _symmetry_affine(k, g)
        H = self.homography @ np.linalg.inv(S)
        return replace(
            self,
            labels=new_labels,
            detection_index=det_idx,
            image_points=pts,
            homography=H / H[2, 2],
            symmetry=compose_symmetries(k, self.symmetry),
        )


@dataclass(frozen=True)
class LabellingFailure:
    """The grid could not be labelled completely in an image. Evaluates False.

    Attributes
    ----------
    reason : str
        What went wrong, in words (e.g. ``"found 470 of 484 dots"``).
    n_found : int
        Grid dots that could be labelled.
    n_expected : int
        Dots in the grid.
    n_detections : int
        Dots detected in the image.
    detections : DotDetections or None
    """

    reason: str
    n_found: int
    n_expected: int
    n_detections: int
    detections: DotDetections | None = None

    def __bool__(self) -> bool:
        return False

    ok = property(lambda self: False, doc="False: the grid was not labelled.")

    @property
    def message(self) -> str:
        return self.reason

    def __str__(self) -> str:
        return self.reason


# ------------------------------------------------------------------------ lattice
def _fit_h(src: np.ndarray, dst: np.ndarray) -> np.ndarray | None:
    if len(src) < 4:
        return None
    H, _ = cv2.findHomography(src.astype(np.float64), dst.astype(np.float64), 0)
    return H


def _apply_h(H: np.ndarray, p: np.ndarray) -> np.ndarray:
    q = np.column_stack([p, np.ones(len(p))]) @ H.T
    return q[:, :2] / q[:, 2:3]


def _seed_basis(pts: np.ndarray, tree: cKDTree, seed: int) -> tuple[np.ndarray, np.ndarray] | None:
    k = min(len(pts), 13)
    dist, idx = tree.query(pts[seed], k=k)
    vec = pts[idx[1:]] - pts[seed]
    lens = dist[1:]
    if len(lens) < 2 or not lens[0] > 0:
        return None
    v1 = vec[0]
    cosang = np.abs(vec @ v1) / (lens * lens[0])
    cand = np.flatnonzero((cosang < 0.9) & (lens < 3.0 * lens[0]))
    if cand.size == 0:
        return None
    v2 = vec[cand[0]]
    return v1, v2


def _grow(
    pts: np.ndarray,
    tree: cKDTree,
    seed: int,
    v1: np.ndarray,
    v2: np.ndarray,
    span: int,
    tolerance: float,
    areas: np.ndarray | None,
) -> dict[tuple[int, int], int]:
    """Label detections with lattice coordinates (i, j) in the basis (v1, v2), from a seed."""
    S = 2 * span + 3
    o = span + 1  # lattice (0, 0) at array index (o, o)
    occ = np.full((S, S), -1, dtype=np.int64)
    occ[o, o] = seed
    used = np.zeros(len(pts), bool)
    used[seed] = True
    nb8 = [(di, dj) for di in (-1, 0, 1) for dj in (-1, 0, 1) if (di, dj) != (0, 0)]
    di8, dj8 = np.array([d[0] for d in nb8]), np.array([d[1] for d in nb8])
    A = np.column_stack([v1, v2])
    while True:
        lab = occ >= 0
        ii, jj = np.nonzero(lab)
        src = np.column_stack([ii - o, jj - o]).astype(float)
        dst = pts[occ[ii, jj]]
        H = _fit_h(src, dst) if len(src) >= 6 else None
        # Free sites next to labelled ones (inside the array).
        front = cv2.dilate(lab.view(np.uint8), np.ones((3, 3), np.uint8)).view(bool)
        front &= ~lab
        front[[0, -1], :] = False
        front[:, [0, -1]] = False
        fi, fj = np.nonzero(front)
        if fi.size == 0:
            break
        site = np.column_stack([fi - o, fj - o]).astype(float)
        if H is None:
            pred = pts[seed] + site @ A.T
            step = np.full(len(site), min(np.linalg.norm(v1), np.linalg.norm(v2)))
        else:
            pred = _apply_h(H, site)
            # Residuals of the labelled dots, averaged over each site's labelled neighbours.
            res = np.zeros((S, S, 2))
            res[ii, jj] = dst - _apply_h(H, src)
            # The neighbours in nb8's order, added one by one as before (0 where unlabelled):
            # the same sums to the last bit. Front sites are off the array's edge.
            ni, nj = fi[:, None] + di8, fj[:, None] + dj8
            nres = res[ni, nj]
            acc = nres[:, 0]
            for k in range(1, 8):
                acc = acc + nres[:, k]
            cnt = lab[ni, nj].sum(axis=1)
            pred = pred + acc / np.maximum(cnt, 1)[:, None]
            base = _apply_h(H, site)
            e1 = _apply_h(H, site + [1.0, 0.0]) - base
            e2 = _apply_h(H, site + [0.0, 1.0]) - base
            e3 = _apply_h(H, site + [1.0, 1.0]) - base
            e4 = _apply_h(H, site + [1.0, -1.0]) - base
            step = np.min([np.hypot(*e.T) for e in (e1, e2, e3, e4)], axis=0)
        ok = np.all(np.isfinite(pred), axis=1)
        if not np.any(ok):
            break
        fi, fj, pred, step = fi[ok], fj[ok], pred[ok], step[ok]
        dist, cand = tree.query(pred)
        good = (dist < tolerance * step) & ~used[cand]
        if areas is not None and np.any(good):
            # A dot's area should be like its labelled neighbours' (not a speck or a smudge).
            ni, nj = fi[:, None] + di8, fj[:, None] + dj8
            nocc = occ[ni, nj]
            nar = np.where(nocc >= 0, areas[np.maximum(nocc, 0)], 0.0)
            ref = nar[:, 0]
            for k in range(1, 8):
                ref = ref + nar[:, k]
            ref = ref / np.maximum((nocc >= 0).sum(axis=1), 1)
            ratio = areas[cand] / np.maximum(ref, 1e-9)
            good &= (ratio > 1.0 / 3.0) & (ratio < 3.0)
        if not np.any(good):
            break
        # One site per detection: the nearest claim wins.
        gi = np.flatnonzero(good)
        order = gi[np.argsort(dist[gi])]
        _, first = np.unique(cand[order], return_index=True)
        win = order[first]
        occ[fi[win], fj[win]] = cand[win]
        used[cand[win]] = True
    ii, jj = np.nonzero(occ >= 0)
    return {(int(i - o), int(j - o)): int(occ[i, j]) for i, j in zip(ii, jj, strict=True)}


def _primitive_directions(n: int = 3) -> list[tuple[int, int]]:
    out = []
    for a in range(0, n + 1):
        for b in range(-n, n + 1):
            if (a == 0 and b <= 0) or np.gcd(a, b) != 1:
                continue
            out.append((a, b))
    return out


def _grid_axes(ij: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """Two unimodular lattice directions along which the points lie on the fewest lines."""
    scored = []
    for a, b in _primitive_directions():
        key = ij[:, 0] * b - ij[:, 1] * a  # constant along direction (a, b)
        _, counts = np.unique(key, return_counts=True)
        n_lines = int(np.count_nonzero(counts >= 2))
        scored.append((n_lines, -int(counts.max()), (a, b)))
    scored.sort()
    d1 = np.array(scored[0][2])
    for _, _, d in scored[1:]:
        d2 = np.array(d)
        if abs(d1[0] * d2[1] - d1[1] * d2[0]) == 1:
            return d1, d2
    return None


def _trim(coord: np.ndarray, target: int) -> tuple[np.ndarray, str]:
    """Keep-mask that trims the outer lines of a coordinate to at most ``target`` lines."""
    keep = np.ones(len(coord), bool)
    while True:
        lo, hi = coord[keep].min(), coord[keep].max()
        if hi - lo + 1 <= target:
            return keep, ""
        n_lo = np.count_nonzero(keep & (coord == lo))
        n_hi = np.count_nonzero(keep & (coord == hi))
        if n_lo == n_hi:
            return keep, f"{hi - lo + 1} full lines of dots where the grid has {target}"
        keep &= coord != (lo if n_lo < n_hi else hi)


# ------------------------------------------------------------------------ main
def label_grid(
    detections: DotDetections | np.ndarray,
    grid: DotGrid,
    *,
    tolerance: float = 0.3,
    max_seeds: int = 4,
) -> GridLabels | LabellingFailure:
    """Label the detected dots of an image of a complete grid.

    Parameters
    ----------
    detections : DotDetections or ndarray of shape (n, 2)
        Detected dot centres (px); with `DotDetections` their areas also guard the growth.
    grid : DotGrid
        The grid that was imaged; all ``rows * cols`` dots must be found.
    tolerance : float
        A detection is accepted for a lattice site when it is within this
        fraction of the local dot spacing from the predicted position.
    max_seeds : int
        Starting dots tried (near the middle of the detections) before giving up.

    Returns
    -------
    GridLabels or LabellingFailure
        `GridLabels` (true) with the canonical labelling (module docstring), or a
        `LabellingFailure` (false) whose ``reason`` says why, e.g. ``"found 470 of 484 dots"``.
    """
    det = detections if isinstance(detections, DotDetections) else None
    pts = np.asarray(det.centres if det is not None else detections, dtype=float)
    if pts.ndim != 2 or pts.shape[1] != 2:
        raise InputError(f"label_grid: detections must have shape (n, 2), got {pts.shape}")
    fin = np.all(np.isfinite(pts), axis=1)
    N = grid.n_dots
    n_det = len(pts)

    def fail(reason: str, found: int) -> LabellingFailure:
        return LabellingFailure(reason, int(found), N, n_det, det)

    if np.count_nonzero(fin) < N:
        n_fin = int(np.count_nonzero(fin))
        return fail(f"found {n_fin} of {N} dots{_rejections(det)}", n_fin)
    idx_fin = np.flatnonzero(fin)
    P = pts[idx_fin]
    areas = None if det is None else np.asarray(det.areas, float)[idx_fin]
    tree = cKDTree(P)
    med = np.median(P, axis=0)
    seeds = np.argsort(np.hypot(*(P - med).T))[: max(1, max_seeds)]
    span = grid.rows + grid.cols + 2
    best_fail: LabellingFailure | None = None
    for seed in seeds:
        basis = _seed_basis(P, tree, int(seed))
        if basis is None:
            continue
        lat = _grow(P, tree, int(seed), *basis, span=span, tolerance=tolerance, areas=areas)
        if len(lat) < 4:
            continue
        result = _rectangle(lat, P, grid)
        if isinstance(result, str):
            found = min(len(lat), N)
            if best_fail is None or found > best_fail.n_found:
                best_fail = fail(result, found)
            continue
        labels_fin, det_index = result
        break
    else:
        if best_fail is not None:
            return best_fail
        return fail(f"no dot lattice found among {n_det} detections (of {N} grid dots)", 0)

    # Canonical orientation.
    k = _canonical_symmetry(labels_fin, P, grid)
    labels_fin = apply_symmetry(labels_fin, k, grid.rows, grid.cols)
    flat = np.full(N, -1, dtype=np.int64)
    m = labels_fin[:, 0] >= 0
    flat[grid.flat_index(labels_fin[m, 0], labels_fin[m, 1])] = np.flatnonzero(m)
    image_points = P[flat]
    labels = np.full((n_det, 2), -1, dtype=np.int64)
    labels[idx_fin] = labels_fin
    H = _fit_h(grid.points_mm()[:, :2], image_points)
    if H is None or not np.all(np.isfinite(H)):
        return fail("the grid-to-image homography could not be fitted", N)
    rms = float(
        np.sqrt(np.mean(np.sum((_apply_h(H, grid.points_mm()[:, :2]) - image_points) ** 2, axis=1)))
    )
    return GridLabels(
        grid=grid,
        labels=labels,
        detection_index=idx_fin[flat],
        image_points=image_points,
        homography=H / H[2, 2],
        rms=rms,
        symmetry=0,
        detections=det,
    )


def _rectangle(
    lat: dict[tuple[int, int], int], P: np.ndarray, grid: DotGrid
) -> tuple[np.ndarray, np.ndarray] | str:
    """Turn lattice labels into (row, col) labels of a complete grid, or say why not."""
    N = grid.n_dots
    ij = np.array(list(lat.keys()), dtype=np.int64)
    didx = np.array(list(lat.values()), dtype=np.int64)
    axes = _grid_axes(ij)
    if axes is None:
        return f"found {min(len(ij), N)} of {N} dots (no grid rows and columns among them)"
    d1, d2 = axes
    M = np.column_stack([d1, d2])  # ij = M @ ab
    ab = np.rint(ij @ np.linalg.inv(M).T).astype(np.int64)
    reasons = []
    for rows_axis in (0, 1) if grid.rows != grid.cols else (0,):
        ra, ca = rows_axis, 1 - rows_axis
        keep_r, why_r = _trim(ab[:, ra], grid.rows)
        keep_c, why_c = _trim(ab[keep_r, ca], grid.cols)
        keep = keep_r.copy()
        keep[np.flatnonzero(keep_r)] = keep_c
        why = why_r or why_c
        rr = ab[keep, ra] - ab[keep, ra].min()
        cc = ab[keep, ca] - ab[keep, ca].min()
        n_rows, n_cols = int(rr.max()) + 1, int(cc.max()) + 1
        found = int(keep.sum())
        if not why and found == N and n_rows == grid.rows and n_cols == grid.cols:
            labels = np.full((len(P), 2), -1, dtype=np.int64)
            labels[didx[keep]] = np.column_stack([rr, cc])
            return labels, didx[keep]
        head = f"found {min(found, N)} of {N} dots"
        if why:
            reasons.append(
                (
                    found,
                    f"the dots form a bigger lattice than the grid ({why}; "
                    f"{len(ij)} lattice dots for {N} grid dots)",
                )
            )
        elif n_rows < grid.rows or n_cols < grid.cols:
            reasons.append(
                (
                    found,
                    (
                        f"{head} (they span {n_rows} x {n_cols} of the {grid.rows} x {grid.cols} grid: "
                        "part of it is outside the image, hidden or not detected)"
                    ),
                )
            )
        else:
            reasons.append((found, f"{head} ({N - found} missing inside the grid)"))
    return max(reasons)[1]


def _canonical_symmetry(labels: np.ndarray, P: np.ndarray, grid: DotGrid) -> int:
    """The symmetry that makes a labelling canonical (see the module docstring)."""
    best: tuple[tuple[float, float], int] | None = None
    for k in valid_symmetries(grid.rows, grid.cols):
        lab = apply_symmetry(labels, k, grid.rows, grid.cols)

        def at(r: int, c: int, lab=lab) -> np.ndarray:
            return P[np.flatnonzero((lab[:, 0] == r) & (lab[:, 1] == c))[0]]

        p00 = at(0, 0)
        drow = at(1, 0) - p00
        dcol = at(0, 1) - p00
        row_down = drow[1] / np.hypot(*drow) - dcol[1] / np.hypot(*dcol)
        key = (round(float(p00[0] + p00[1]), 6), -row_down)
        if best is None or key < best[0]:
            best = (key, k)
    assert best is not None  # valid_symmetries always holds the identity
    return best[1]


def find_grid(
    image: np.ndarray, grid: DotGrid, *, dark: bool = True, tolerance: float = 0.3, **detect_options
) -> GridLabels | LabellingFailure:
    """Detect and label the dots of a grid image in one call.

    Parameters
    ----------
    image : ndarray of shape (H, W)
        Grey image.
    grid : DotGrid
    dark : bool
        Dark dots on a bright field (default) or the reverse.
    tolerance : float
        See `label_grid`.
    **detect_options
        Passed on to `wingdigitizer.calibration.detect.detect_dots`.

    Returns
    -------
    GridLabels or LabellingFailure
        Either carries the detections (``.detections``).
    """
    det = detect_dots(image, expected=grid, dark=dark, **detect_options)
    return label_grid(det, grid, tolerance=tolerance)


def _rejections(det: DotDetections | None) -> str:
    """`` (rejected: 4 at the border)`` or ``""``."""
    if det is None or not det.rejected:
        return ""
    return " (rejected: " + ", ".join(f"{v} {k}" for k, v in sorted(det.rejected.items())) + ")"
