"""Rendered wings whose outline is not a marginal vein, for the outline-matching tests.

Shared by tests/test_outline_silhouette.py and tests/benchmarks/bench_outline_corpus.py (not
a test module). `SceneRenderer` draws the wing's margin as a 2 px vein centred on the outline
and the membrane as an aliased mesh under it. These renderers draw the same scene with the
membrane filled exactly to the outline polygon (`fill_exact`: its 50% contour is the outline
as drawn, `outline_truth.rendered_outline`) and one of three margins:

* ``"vein"``: a marginal vein centred on the outline (the demo's look);
* ``"band"``: a soft dark band along the leading edge, inside the wing from the outline to
  ``band_mm`` in, darkest at the margin and fading inwards, with two fine veins running
  parallel to the leading edge ``vein_offsets_mm`` inside the outline (darker and sharper
  than the band, so that a matcher that takes the strongest edge takes a vein); the rest of
  the margin bare;
* ``"bare"``: bare membrane all round (a fly-like wing): a step from background to membrane.

The optics blur every image (Gaussian PSF, ``psf_px``) before the sensor noise. The true
outline is the membrane's border in every kind.
"""

from __future__ import annotations

from dataclasses import replace

import cv2
import numpy as np

from wingdigitizer.synthetic.scene_render import RenderStyle, SceneRenderer

_FINE = 8


def fill_exact(layer: np.ndarray, poly: np.ndarray) -> None:
    """Add a polygon's (k, 2) px coverage to a uint8 layer (max): filled without
    anti-aliasing on an 8x finer grid and area-averaged back, so that its 50% contour is
    the polygon to 1/16 px. (`scene_render._draw_supersampled` fills with ``cv2.LINE_AA``,
    which dilates the polygon by ~0.17 px: harmless for the centroid of a dot, but the
    border of a membrane would lie 0.17 px outside the outline.)"""
    h, w = layer.shape
    x0, y0 = np.floor(poly.min(0)).astype(int) - 1
    x1, y1 = np.ceil(poly.max(0)).astype(int) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)
    if x1 < x0 or y1 < y0:
        return
    f = _FINE
    patch = np.zeros(((y1 - y0 + 1) * f, (x1 - x0 + 1) * f), np.uint8)
    fine = (poly - [x0, y0] + 0.5) * f - 0.5
    cv2.fillPoly(patch, [np.round(fine * 16).astype(np.int32)], 255, cv2.LINE_8, 4)
    small = cv2.resize(patch, (x1 - x0 + 1, y1 - y0 + 1), interpolation=cv2.INTER_AREA)
    roi = layer[y0 : y1 + 1, x0 : x1 + 1]
    np.maximum(roi, small, out=roi)


KINDS = ("vein", "band", "bare")


class MarginRenderer(SceneRenderer):
    """`SceneRenderer` with the membrane filled to the outline and a chosen margin kind."""

    def __init__(
        self,
        scene,
        rig,
        kind: str = "band",
        *,
        noise_sigma: float = 1.5,
        membrane: float = 0.65,
        band_mm: float = 1.5,
        band: float = 0.55,
        vein_offsets_mm=(0.5, 0.9),
        psf_px: float = 0.6,
        seed: int | None = None,
    ):
        if kind not in KINDS:
            raise ValueError(kind)
        style = replace(RenderStyle(), noise_sigma=noise_sigma, membrane=membrane)
        super().__init__(scene, rig, style, seed=seed)
        self.kind = kind
        self.band_mm = float(band_mm)
        self.band_t = float(band)
        self.vein_offsets_mm = tuple(vein_offsets_mm)
        self.psf_px = float(psf_px)
        sc = scene
        s = sc.span * np.sin(np.linspace(0.0, np.pi / 2, 200))[:-8]  # root to ~99.8% span
        le = sc.leading_edge(s)
        # Band polygons (wing coordinates): outline to depth d inside, for two depths (the
        # band is darkest at the margin).
        self._band_wing = []
        for frac in (1.0, 0.45):
            d = self.band_mm * frac
            inner = np.minimum(le + d, sc.trailing_edge(s) - 0.2)
            self._band_wing.append(
                np.concatenate([np.stack([s, le], -1), np.stack([s, inner], -1)[::-1]])
            )
        s2 = np.linspace(0.03, 0.9, 80) * sc.span
        self._par_wing = [np.stack([s2, sc.leading_edge(s2) + o], -1) for o in self.vein_offsets_mm]

    def render(self, frame, camera=0, *, geometry=None, noise=True):
        k = self.rig.index(camera)
        cam = self.rig[k]
        st = self.style
        sc = self.scene
        w, h = cam.image_size
        outline = cam.project(
            sc.wing_surface(frame, self._outline_wing[:, 0], self._outline_wing[:, 1])
        )
        img = self._bg[k].copy()
        factor = np.ones((h, w), np.float32)
        layer = np.zeros((h, w), np.uint8)

        def poly_layer(poly_px):
            layer[:] = 0
            if np.isfinite(poly_px).all():
                fill_exact(layer, poly_px)
            return layer

        def lut(t):
            return 1.0 - (1.0 - t) * layer.astype(np.float32) / 255.0

        poly_layer(outline)
        factor *= lut(st.membrane)
        if self.kind == "band":
            for bw in self._band_wing:
                poly_layer(cam.project(sc.wing_surface(frame, bw[:, 0], bw[:, 1])))
                factor *= lut(np.sqrt(self.band_t))
            for pw in self._par_wing:
                layer[:] = 0
                p = cam.project(sc.wing_surface(frame, pw[:, 0], pw[:, 1]))
                if np.isfinite(p).all():
                    cv2.polylines(
                        layer, [np.round(p * 16).astype(np.int32)], False, 255, 1, cv2.LINE_AA, 4
                    )
                factor *= lut(0.5)
        elif self.kind == "vein":
            layer[:] = 0
            if np.isfinite(outline).all():
                cv2.polylines(
                    layer,
                    [np.round(outline * 16).astype(np.int32)],
                    True,
                    255,
                    st.outline_px,
                    cv2.LINE_AA,
                    4,
                )
            factor *= lut(st.vein)
        # Markers and body as the base renderer draws them (dark dots; the body silhouette).
        g = self.frame_geometry(frame)
        for poly in cam.project(g["markers"]):
            poly_layer(poly)
            factor *= lut(st.marker)
        from wingdigitizer.synthetic.scene_render import _contour_generator

        for b in sc.body:
            pts = _contour_generator(b, cam.perspective_centre)
            if pts is not None:
                poly_layer(cam.project(pts))
                factor *= lut(st.body)
        img *= factor
        if self.psf_px > 0:
            img = cv2.GaussianBlur(img, (0, 0), self.psf_px)
        if noise and st.noise_sigma > 0:
            rng = np.random.default_rng([self.seed, int(frame), k, 0x1D])
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(st.noise_sigma)
        np.clip(img + 0.5, 0, 255, out=img)
        return img.astype(np.uint8)

    def render_frame(self, frame, *, noise=True):
        return [self.render(frame, k, noise=noise) for k in range(self.rig.n_cameras)]


def background_frames(renderer: SceneRenderer, n: int = 9) -> list[list[np.ndarray]]:
    """``n`` frames spread over the scene's sequence, per camera: [camera][frame] images."""
    fr = np.linspace(0, renderer.scene.n_frames - 1, n).round().astype(int)
    per_frame = [renderer.render_frame(int(f)) for f in fr]
    return [[imgs[k] for imgs in per_frame] for k in range(renderer.rig.n_cameras)]


def _pick_clicks(uv, vis, wing_xy, tip_wing, n):
    """Indices of ``n`` outline samples visible in every camera, evenly along the outline,
    away from the tip and the root corners (3 mm; where one does not click "along" it)."""
    idx = np.flatnonzero(vis)
    span = float(tip_wing[0])
    far = (np.linalg.norm(wing_xy - tip_wing, axis=1) > 0.07 * span) & (wing_xy[:, 0] > 0.07 * span)
    idx = idx[far[idx]]
    if not len(idx):
        return idx
    return idx[np.linspace(0, len(idx) - 1, min(n, len(idx))).round().astype(int)]


def outline_clicks(scene, rig, frame: int, ref: int, n: int = 10):
    """``n`` points evenly along the true outline visible in every camera: true 3D (n, 3) mm,
    pixels (C, n, 2), and the outline as drawn (k, 3) mm (for `SceneRenderer` scenes)."""
    from outline_truth import frame_truth

    X, uv, vis, dense = frame_truth(scene, rig, frame, 120)
    pick = _pick_clicks(uv, vis, scene.outline_wing(120), scene.tip_wing, n)
    return X[pick], uv[:, pick], dense


def corpus_clicks(seq, renderer):
    """A truth function for `evaluate` on a corpus sequence (`wingdigitizer.synthetic.corpus`):
    the analytic outline's samples (``truth["outline_uv"]``) and the outline as drawn."""
    tr = seq.truth
    wing_xy = (
        tr["outline_wing"]
        if "outline_wing" in tr
        else seq.scene.outline_wing(tr["outline_uv"].shape[2])
    )

    def clicks(frame: int, ref: int, n: int):
        uv = tr["outline_uv"][:, frame]
        vis = tr["outline_visible"][:, frame].all(0)
        pick = _pick_clicks(uv, vis, np.asarray(wing_xy), seq.scene.tip_wing, n)
        dense = renderer.frame_geometry(frame)["outline"]
        return tr["outline"][frame][pick], uv[:, pick], dense

    return clicks


def evaluate(
    renderer,
    frames,
    ref: int,
    matcher,
    *,
    backgrounds=None,
    n_points: int = 10,
    click_noise_px: float = 0.0,
    rng=None,
    clicks=None,
):
    """Clicks on the true outline in camera ``ref`` on each frame, matched into the others
    (the frame's clicks together, in order along the outline, as a drawn stroke's points:
    `OutlineMatcher.match_many`).

    ``clicks(frame, ref, n)`` gives the truth (default `outline_clicks` of the renderer's
    scene). Returns a dict of arrays: per other-camera view ``err`` (px from where the
    epipolar curve of the snapped click crosses the outline as drawn; inf if no match),
    ``err_outline`` (px across the outline as drawn, near that crossing: the issue's "within
    0.5 px of the true outline"; inf if no match),
    ``flagged`` (flagged or no match), ``found``, ``angle`` (true crossing, deg); per click
    ``snap`` (px the snap moved a click on the true edge), ``refused``, ``d3`` (mm from the
    drawn 3D outline, NaN if no 3D point).
    """
    from outline_truth import local_outline_distance, point_polyline_distance, true_crossing

    from wingdigitizer.tracking.outline import EdgeImages

    rig = renderer.rig
    scene = renderer.scene
    rng = rng or np.random.default_rng(0)
    if clicks is None:

        def clicks(frame, ref, n):
            return outline_clicks(scene, rig, frame, ref, n)

    err, flagged, found, angle, snap, refused, d3 = [], [], [], [], [], [], []
    err_outline: list[float] = []
    why: list[str] = []
    for frame in frames:
        imgs = renderer.render_frame(int(frame))
        X, uv, dense = clicks(int(frame), ref, n_points)
        duv = rig.project(dense)
        ims = EdgeImages(rig, imgs, backgrounds=backgrounds)
        # The frame's clicks in order along the outline, matched as a stroke's points are
        # (`OutlineMatcher.match_many`: each continues its neighbours).
        pts = np.array(
            [
                uv[ref, p] + (rng.normal(0, click_noise_px, 2) if click_noise_px else 0.0)
                for p in range(X.shape[0])
            ]
        ).reshape(-1, 2)
        matched = matcher.match_many(ims, ref, pts)
        for p in range(X.shape[0]):
            res = matched[p]
            if not res.ok:
                refused.append(True)
                snap.append(np.nan)
                d3.append(np.nan)
                continue
            refused.append(False)
            snap.append(float(np.linalg.norm(res.views[ref].xy - uv[ref, p])))
            d3.append(point_polyline_distance(res.X, dense) if np.isfinite(res.X).all() else np.nan)
            for k in range(rig.n_cameras):
                if k == ref:
                    continue
                xy_t, ang = true_crossing(rig, ref, res.views[ref].xy, k, duv[k], uv[k, p])
                v = res.views[k]
                err.append(
                    float(np.linalg.norm(v.xy - xy_t))
                    if v.found and np.isfinite(xy_t).all()
                    else np.inf
                )
                err_outline.append(
                    local_outline_distance(v.xy, duv[k], xy_t)
                    if v.found and np.isfinite(xy_t).all()
                    else np.inf
                )
                flagged.append(bool(v.flag) or not v.found)
                why.append(
                    " ".join(v.flag.split()[:3]) if v.flag else ("" if v.found else "no match")
                )
                found.append(v.found)
                angle.append(ang)
    return {
        k: np.array(v)
        for k, v in dict(
            err=err,
            err_outline=err_outline,
            flagged=flagged,
            found=found,
            angle=angle,
            snap=snap,
            refused=refused,
            d3=d3,
            why=why,
        ).items()
    }


def summary(r) -> dict:
    """The issue's figures from `evaluate`'s arrays."""
    trusted = ~r["flagged"]
    return {
        "views": int(len(r["err"])),
        "within_0.5": float(np.mean(r["err"][trusted] < 0.5)) if trusted.any() else float("nan"),
        "within_0.5_outline": float(np.mean(r["err_outline"][trusted] < 0.5))
        if trusted.any()
        else float("nan"),
        "flagged": float(np.mean(r["flagged"])) if len(r["flagged"]) else float("nan"),
        "d3_median_um": float(np.nanmedian(r["d3"]) * 1e3)
        if np.isfinite(r["d3"]).any()
        else float("nan"),
        "snap_median_px": float(np.nanmedian(r["snap"]))
        if np.isfinite(r["snap"]).any()
        else float("nan"),
        "refused": int(np.sum(r["refused"])),
        "flagged_steep": float(np.mean(r["flagged"][r["angle"] >= 15]))
        if (r["angle"] >= 15).any()
        else float("nan"),
    }
