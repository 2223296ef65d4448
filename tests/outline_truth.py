"""Ground truth for outline-matching tests: where an epipolar curve really crosses the outline.

Shared by tests/test_outline.py and tests/benchmarks/bench_outline.py (not a test module).
"""

from __future__ import annotations

import numpy as np

from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.synthetic.scene_render import SceneRenderer, observe_truth
from wingdigitizer.synthetic.wing import WingScene


def dense_outline(scene: WingScene, frame: float, n: int = 4000) -> np.ndarray:
    """The true 3D outline (n, 3) mm, closed."""
    return scene.outline([frame], n)[0]


def rendered_outline(scene: WingScene, rig: CameraRig, frame: float) -> np.ndarray:
    """The 3D outline (k, 3) mm as `SceneRenderer` draws it (the vein's centre line), closed.

    The renderer draws the outline vein through 360 vertices of the outline curve, so near the
    tip and the root its chords cut the curve's corners: measured up to 0.69 px from the
    4000-sample curve in the images (median 0.001 px, 99th percentile 0.05 px). What the
    matcher can find is the drawn line, so that is the truth.
    """
    return SceneRenderer(scene, rig).frame_geometry(frame)["outline"]


def _segment_hits(curve: np.ndarray, poly: np.ndarray):
    """Intersections of two polylines: points (h, 2) and the angle (deg) at each."""
    a0, a1 = curve[:-1], curve[1:]
    b0, b1 = poly[:-1], poly[1:]
    da, db = a1 - a0, b1 - b0
    # Solve a0 + s da = b0 + t db for all pairs.
    den = da[:, None, 0] * db[None, :, 1] - da[:, None, 1] * db[None, :, 0]
    w = b0[None] - a0[:, None]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = (w[..., 0] * db[None, :, 1] - w[..., 1] * db[None, :, 0]) / den
        t = (w[..., 0] * da[:, None, 1] - w[..., 1] * da[:, None, 0]) / den
    ia, ib = np.nonzero((s >= 0) & (s <= 1) & (t >= 0) & (t <= 1))
    pts = a0[ia] + s[ia, ib, None] * da[ia]
    ua = da[ia] / np.linalg.norm(da[ia], axis=1, keepdims=True)
    ub = db[ib] / np.linalg.norm(db[ib], axis=1, keepdims=True)
    ang = np.degrees(np.arcsin(np.clip(np.abs(ua[:, 0] * ub[:, 1] - ua[:, 1] * ub[:, 0]), 0, 1)))
    return pts, ang


def true_crossing(
    rig: CameraRig, i: int, uv_i: np.ndarray, k: int, outline_uv_k: np.ndarray, near: np.ndarray
) -> tuple[np.ndarray, float]:
    """Where the epipolar curve of ``uv_i`` (camera i) crosses the true outline in camera k.

    ``outline_uv_k`` is the projected dense outline (n, 2); of several crossings, the one
    nearest ``near`` (the true point's projection). Returns (xy (2,), angle deg) or NaNs.
    """
    curve = rig.epipolar_curve(i, uv_i, k, n_samples=3000)
    ok = np.isfinite(outline_uv_k).all(1)
    poly = np.concatenate([outline_uv_k[ok], outline_uv_k[ok][:1]])
    if len(curve) < 2:
        return np.full(2, np.nan), float("nan")
    # Only the part of the outline near the expected point (keeps the pair table small).
    sel = np.linalg.norm(poly - near, axis=1) < 60
    idx = np.flatnonzero(sel)
    if len(idx) < 2:
        return np.full(2, np.nan), float("nan")
    lo, hi = max(idx.min() - 1, 0), min(idx.max() + 2, len(poly))
    csel = np.linalg.norm(curve - near, axis=1) < 80
    cidx = np.flatnonzero(csel)
    if len(cidx) < 2:
        return np.full(2, np.nan), float("nan")
    c = curve[max(cidx.min() - 1, 0) : cidx.max() + 2]
    pts, ang = _segment_hits(c, poly[lo:hi])
    if len(pts) == 0:
        return np.full(2, np.nan), float("nan")
    j = int(np.argmin(np.linalg.norm(pts - near, axis=1)))
    return pts[j], float(ang[j])


def local_outline_distance(
    xy: np.ndarray, outline_uv: np.ndarray, near: np.ndarray, radius: float = 6.0
) -> float:
    """Distance (px) from ``xy`` to the true outline as drawn, near ``near``.

    The issue's "within 0.5 px of the true outline": the distance across the outline, on
    its part within ``radius`` px of ``near`` (the true crossing), so that a match on
    another stretch of the outline (the other margin the epipolar curve crosses) is not
    counted as on it. ``outline_uv`` is the projected dense outline (n, 2), open or closed.
    inf where nothing of the outline lies that near.
    """
    ok = np.isfinite(outline_uv).all(1)
    poly = np.concatenate([outline_uv[ok], outline_uv[ok][:1]])
    keep = np.linalg.norm(poly - near, axis=1) < radius
    # Segments with at least one end near: the closest point may lie between two ends.
    seg = keep[:-1] | keep[1:]
    if not seg.any():
        return float("inf")
    a, b = poly[:-1][seg], poly[1:][seg]
    ab = b - a
    t = np.clip(
        np.einsum("ij,ij->i", xy - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1
    )
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - xy, axis=1)))


def point_polyline_distance(X: np.ndarray, poly: np.ndarray) -> float:
    """Distance from a point (d,) to a closed polyline (n, d)."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    ab = b - a
    t = np.clip(
        np.einsum("ij,ij->i", X - a, ab) / np.maximum(np.einsum("ij,ij->i", ab, ab), 1e-300), 0, 1
    )
    return float(np.min(np.linalg.norm(a + t[:, None] * ab - X, axis=1)))


def frame_truth(scene: WingScene, rig: CameraRig, frame: int, n_points: int):
    """Outline samples at a frame: true 3D (P, 3), their pixels (C, P, 2), visible in all (P,),
    and the outline as rendered (k, 3) mm (`rendered_outline`)."""
    tr = scene.truth([frame], n_outline=n_points)
    obs = observe_truth(scene, rig, tr)
    uv = obs["outline_uv"][:, 0]
    vis = obs["outline_visible"][:, 0].all(0)
    return tr.outline[0], uv, vis, rendered_outline(scene, rig, frame)


def render(scene: WingScene, rig: CameraRig, frame: int, noise_sigma: float = 1.5):
    from dataclasses import replace

    from wingdigitizer.synthetic.scene_render import RenderStyle

    r = SceneRenderer(scene, rig, replace(RenderStyle(), noise_sigma=noise_sigma))
    return r.render_frame(frame)
