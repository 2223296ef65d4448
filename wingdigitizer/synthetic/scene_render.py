"""Back-lit high-speed camera images of a `~wingdigitizer.synthetic.wing.WingScene`.

`SceneRenderer` draws what each camera of a rig sees at a frame, the way the
paper's locust recordings look (section 2.1: the insect silhouetted against
white cards): a bright, slightly vignetted background, the wing membrane as a
semi-transparent grey silhouette with a darker outline and a thicker leading
edge vein (the costa), the painted marker dots as dark ellipses and the body
as a dark silhouette, plus seeded Gaussian sensor noise, 8 bits.

Method
------
All geometry is built in 3D from the scene and projected with
`Camera.project`, so perspective and lens distortion are exact at the
vertices:

* the membrane is a mesh in wing coordinates (``n_span x n_chord`` quads split
  into triangles), each triangle filled with ``cv2.fillConvexPoly`` at 1/16 px
  vertex precision (``shift = 4``); its aliased border is covered by the
  anti-aliased outline vein;
* each marker is the polygon of a ``marker_diameter`` disc lying in the tangent
  plane of the surface at its centre (48 vertices), filled anti-aliased
  (``cv2.LINE_AA``, ``shift = 4``), so its dark-blob centroid is the projected
  centre to a few hundredths of a pixel;
* each body ellipsoid is filled through its exact occluding contour (the
  circle of tangency seen from the perspective centre), projected.

Intensities follow a transmission model, so the order of the layers does not
matter (a silhouette image shows no depth)::

    I = L(x, y) * prod_k (1 - (1 - T_k) coverage_k)      L = background (1 - vignetting rho^2)
    I <- round(I + N(0, noise_sigma^2)), clipped to 0..255

with ``rho`` the distance to the image centre over the half-diagonal and ``T_k``
the transmittances of `RenderStyle`. Composition happens only inside the
bounding box of the projected geometry; the four views of a `locust_rig`
frame render in ~0.1 s on one core.

`observe_truth` gives the matching image-space truth: projections of the
markers, tip and outline, whether they fall in the image, whether the line of
sight crosses the body (in a silhouette image a dot is lost whether the body is
in front of it or behind it), and how obliquely each marker is seen.

This module does not write files (see `wingdigitizer.synthetic.demo`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.synthetic.wing import Ellipsoid, WingScene, WingTruth

__all__ = ["RenderStyle", "SceneRenderer", "observe_truth", "body_occludes"]

_SHIFT = 4
_SCALE = float(1 << _SHIFT)
_SUPERSAMPLE = 4


@dataclass(frozen=True)
class RenderStyle:
    """How the scene looks (grey levels of 8-bit full scale, transmittances 0..1).

    Attributes
    ----------
    background : float
        Background grey level at the image centre.
    vignetting : float
        Relative darkening at the image corners.
    membrane : float
        Transmittance of the wing membrane (background 218 -> ~142).
    vein : float
        Transmittance of the outline and leading-edge veins.
    fine_vein : float
        Transmittance of the other veins (`WingScene.veins_wing`, 1 px wide).
    marker : float
        Transmittance of a marker dot (over the membrane -> ~40).
    body : float
        Transmittance of the body.
    outline_px, costa_px : int
        Line widths of the outline vein and of the leading-edge vein, px.
    noise_sigma : float
        Standard deviation of the Gaussian sensor noise, grey levels (0 = none).
    mesh : (int, int)
        Membrane mesh resolution: spanwise, chordwise cells.
    marker_vertices : int
        Vertices of each marker disc polygon.
    """

    background: float = 218.0
    vignetting: float = 0.08
    membrane: float = 0.65
    vein: float = 0.6
    fine_vein: float = 0.86
    marker: float = 0.28
    body: float = 0.2
    outline_px: int = 2
    costa_px: int = 3
    noise_sigma: float = 1.5
    mesh: tuple[int, int] = (40, 12)
    marker_vertices: int = 48


def _grid_triangles(n_s: int, n_c: int) -> np.ndarray:
    """Triangles (2 n_s n_c, 3) of a (n_s + 1) x (n_c + 1) vertex grid, row-major."""
    i, j = np.meshgrid(np.arange(n_s), np.arange(n_c), indexing="ij")
    a = (i * (n_c + 1) + j).ravel()
    b, c, d = a + 1, a + n_c + 1, a + n_c + 2
    return np.concatenate([np.stack([a, b, d], 1), np.stack([a, d, c], 1)])


def _background(cam: Camera, style: RenderStyle) -> np.ndarray:
    w, h = cam.image_size
    x = (np.arange(w, dtype=np.float32) - (w - 1) / 2) / np.float32(np.hypot(w - 1, h - 1) / 2)
    y = (np.arange(h, dtype=np.float32) - (h - 1) / 2) / np.float32(np.hypot(w - 1, h - 1) / 2)
    rho2 = y[:, None] ** 2 + x[None, :] ** 2
    return (style.background * (1.0 - style.vignetting * rho2)).astype(np.float32)


def _lut(transmittance: float) -> np.ndarray:
    """Coverage (0..255) -> multiplicative factor, (256,) float32."""
    return (1.0 - (1.0 - transmittance) * np.arange(256, dtype=np.float32) / 255.0).astype(
        np.float32
    )


def _contour_generator(body: Ellipsoid, centre: np.ndarray, n: int = 96) -> np.ndarray | None:
    """Points (n, 3) mm where lines of sight from ``centre`` graze the ellipsoid, or None."""
    E, A = np.asarray(body.centre, float), np.asarray(body.semi_axes, float)
    q = (centre - E) / A
    qq = float(q @ q)
    if qq <= 1.0:
        return None  # camera inside the body
    u = np.cross(q, [1.0, 0.0, 0.0] if abs(q[0]) < 0.9 * np.sqrt(qq) else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(q, u) / np.sqrt(qq)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    y = q / qq + np.sqrt(1.0 - 1.0 / qq) * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
    return E + A * y


def _draw_supersampled(layer: np.ndarray, poly: np.ndarray, factor: int = _SUPERSAMPLE) -> None:
    """Add the coverage of a polygon (k, 2) px (layer coordinates) to a uint8 layer (max).

    The polygon is filled anti-aliased on a ``factor`` times finer grid of its bounding box
    and block-averaged back (``cv2.INTER_AREA`` at an integer factor), which removes most of
    the vertical bias of OpenCV's scan-line anti-aliasing: centroids are exact to ~0.02 px
    instead of ~0.1 px.
    """
    h, w = layer.shape
    x0, y0 = np.floor(poly.min(0)).astype(int) - 1
    x1, y1 = np.ceil(poly.max(0)).astype(int) + 1
    x0, y0, x1, y1 = max(x0, 0), max(y0, 0), min(x1, w - 1), min(y1, h - 1)
    if x1 < x0 or y1 < y0:
        return
    f = factor
    patch = np.zeros(((y1 - y0 + 1) * f, (x1 - x0 + 1) * f), np.uint8)
    # Pixel centre x of the layer <-> fine-grid coordinate (x - x0 + 0.5) f - 0.5.
    fine = (poly - [x0, y0] + 0.5) * f - 0.5
    cv2.fillPoly(patch, [np.round(fine * _SCALE).astype(np.int32)], 255, cv2.LINE_AA, _SHIFT)
    small = cv2.resize(patch, (x1 - x0 + 1, y1 - y0 + 1), interpolation=cv2.INTER_AREA)
    roi = layer[y0 : y1 + 1, x0 : x1 + 1]
    np.maximum(roi, small, out=roi)


def body_occludes(body: tuple[Ellipsoid, ...], centre: np.ndarray, X: np.ndarray) -> np.ndarray:
    """Whether the line of sight from ``centre`` through ``X`` crosses the body.

    Parameters
    ----------
    body : tuple of Ellipsoid
    centre : ndarray (3,)
        Perspective centre, mm.
    X : ndarray (..., 3)
        Points, mm.

    Returns
    -------
    ndarray (...) of bool
        True where the line from the camera through the point, anywhere in front of the
        camera (also beyond the point: a back-lit silhouette), meets an ellipsoid.
    """
    X = np.asarray(X, float)
    out = np.zeros(X.shape[:-1], bool)
    for b in body:
        E, A = np.asarray(b.centre, float), np.asarray(b.semi_axes, float)
        q = (centre - E) / A
        w = (X - centre) / A
        a = np.sum(w * w, -1)
        bb = 2.0 * (w @ q)
        c = q @ q - 1.0
        disc = bb * bb - 4 * a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            lam2 = (-bb + np.sqrt(disc)) / (2 * a)
        out |= (disc >= 0) & (lam2 > 0)
    return out


class SceneRenderer:
    """Renders the camera images of a `WingScene` seen by a `CameraRig`.

    Parameters
    ----------
    scene : WingScene
    rig : CameraRig
    style : RenderStyle, optional
    seed : int, optional
        Seed of the sensor noise; default ``scene.seed``. The noise of (frame, camera) depends
        only on (seed, frame, camera index), so frames may be rendered in any order or process.
    """

    def __init__(
        self,
        scene: WingScene,
        rig: CameraRig,
        style: RenderStyle | None = None,
        seed: int | None = None,
    ) -> None:
        self.scene = scene
        self.rig = rig
        self.style = RenderStyle() if style is None else style
        self.seed = scene.seed if seed is None else int(seed)
        st = self.style
        n_s, n_c = st.mesh
        # Mesh in (s, xi): denser towards the tip, where the outline curves fastest.
        s = scene.span * np.sin(np.linspace(0.0, np.pi / 2, n_s + 1))
        xi = np.linspace(0.0, 1.0, n_c + 1)
        le, te = scene.leading_edge(s), scene.trailing_edge(s)
        c = le[:, None] + xi[None, :] * (te - le)[:, None]
        self._mesh_wing = np.stack([np.repeat(s, n_c + 1), c.ravel()], -1)
        self._triangles = _grid_triangles(n_s, n_c)
        outline = scene.outline_wing(360)
        self._outline_wing = outline
        i_tip = int(np.argmin(np.linalg.norm(outline - scene.tip_wing, axis=1)))
        self._costa = np.arange(0, i_tip + 1)
        self._veins_wing = scene.veins_wing()
        self._vein_sizes = [len(v) for v in self._veins_wing]
        a = np.linspace(0, 2 * np.pi, st.marker_vertices, endpoint=False)
        self._disc = np.stack([np.cos(a), np.sin(a)], -1) * (scene.marker_diameter / 2)
        self._bg = [_background(cam, st) for cam in rig.cameras]
        self._luts = {
            k: _lut(getattr(st, k)) for k in ("membrane", "vein", "fine_vein", "marker", "body")
        }

    # ------------------------------------------------------------- geometry
    def frame_geometry(self, frame: float) -> dict[str, np.ndarray]:
        """The 3D geometry drawn at ``frame`` (mm): mesh vertices, outline, marker discs."""
        sc = self.scene
        m = sc.marker_wing
        veins = np.concatenate(self._veins_wing)
        X, e1, e2, _ = sc.surface_frame(frame, m[:, 0], m[:, 1])
        disc = (
            X[:, None, :]
            + self._disc[None, :, :1] * e1[:, None, :]
            + self._disc[None, :, 1:] * e2[:, None, :]
        )
        return {
            "mesh": sc.wing_surface(frame, self._mesh_wing[:, 0], self._mesh_wing[:, 1]),
            "outline": sc.wing_surface(frame, self._outline_wing[:, 0], self._outline_wing[:, 1]),
            "veins": sc.wing_surface(frame, veins[:, 0], veins[:, 1]),
            "markers": disc,
        }

    # --------------------------------------------------------------- images
    def render(
        self, frame: int, camera: int | str = 0, *, geometry: dict | None = None, noise: bool = True
    ) -> np.ndarray:
        """One camera's image at ``frame``.

        Parameters
        ----------
        frame : int
            Frame number (the noise seed uses it; fractional frames render the geometry but
            take the noise of ``int(frame)``).
        camera : int or str
            Camera index or name.
        geometry : dict, optional
            `frame_geometry` (frame), to share between cameras.
        noise : bool
            Add the sensor noise of the style (False: noise-free image).

        Returns
        -------
        ndarray (height, width) uint8
        """
        k = self.rig.index(camera)
        cam = self.rig[k]
        st = self.style
        g = self.frame_geometry(frame) if geometry is None else geometry
        w, h = cam.image_size
        mesh = cam.project(g["mesh"])
        outline = cam.project(g["outline"])
        veins = cam.project(g["veins"])
        markers = cam.project(g["markers"])
        bodies = []
        for b in self.scene.body:
            pts = _contour_generator(b, cam.perspective_centre)
            if pts is not None:
                bodies.append(cam.project(pts))
        everything = np.concatenate([mesh, outline, markers.reshape(-1, 2)] + bodies)
        everything = everything[np.isfinite(everything).all(1)]
        img = self._bg[k].copy()
        if len(everything):
            lo = np.floor(everything.min(0) - 6).astype(int)
            hi = np.ceil(everything.max(0) + 6).astype(int)
            x0, y0 = max(lo[0], 0), max(lo[1], 0)
            x1, y1 = min(hi[0], w - 1), min(hi[1], h - 1)
            if x1 >= x0 and y1 >= y0:
                roi = (slice(y0, y1 + 1), slice(x0, x1 + 1))
                shape = (y1 - y0 + 1, x1 - x0 + 1)
                off = np.array([x0, y0], float)
                fix = lambda p: np.round((p - off) * _SCALE).astype(np.int32)  # noqa: E731
                factor = np.ones(shape, np.float32)
                # Membrane: triangles without anti-aliasing (no seams between them).
                layer = np.zeros(shape, np.uint8)
                tri = fix(np.nan_to_num(mesh, nan=-1e4))[self._triangles]
                ok = np.isfinite(mesh[self._triangles]).all((1, 2))
                for t in tri[ok]:
                    cv2.fillConvexPoly(layer, t, 255, cv2.LINE_8, _SHIFT)
                factor *= self._luts["membrane"][layer]
                # Fine veins, then the outline and the costa (leading edge), anti-aliased.
                layer[:] = 0
                if np.isfinite(veins).all():
                    parts = np.split(fix(veins), np.cumsum(self._vein_sizes)[:-1])
                    cv2.polylines(layer, parts, False, 255, 1, cv2.LINE_AA, _SHIFT)
                factor *= self._luts["fine_vein"][layer]
                layer[:] = 0
                if np.isfinite(outline).all():
                    o = fix(outline)
                    cv2.polylines(layer, [o], True, 255, st.outline_px, cv2.LINE_AA, _SHIFT)
                    cv2.polylines(
                        layer, [o[self._costa]], False, 255, st.costa_px, cv2.LINE_AA, _SHIFT
                    )
                factor *= self._luts["vein"][layer]
                # Markers: projected discs, supersampled (see _draw_supersampled).
                layer[:] = 0
                for poly in markers:
                    if np.isfinite(poly).all():
                        _draw_supersampled(layer, poly - off)
                factor *= self._luts["marker"][layer]
                # Body.
                layer[:] = 0
                for poly in bodies:
                    if np.isfinite(poly).all():
                        cv2.fillPoly(layer, [fix(poly)], 255, cv2.LINE_AA, _SHIFT)
                factor *= self._luts["body"][layer]
                img[roi] *= factor
        if noise and st.noise_sigma > 0:
            rng = np.random.default_rng([self.seed, int(frame), k, 0x1D])
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(st.noise_sigma)
        np.clip(img + 0.5, 0, 255, out=img)
        return img.astype(np.uint8)

    def render_frame(self, frame: int, *, noise: bool = True) -> list[np.ndarray]:
        """All cameras' images at ``frame``: a list of (height, width) uint8 arrays."""
        g = self.frame_geometry(frame)
        return [self.render(frame, k, geometry=g, noise=noise) for k in range(self.rig.n_cameras)]


def observe_truth(
    scene: WingScene,
    rig: CameraRig,
    truth: WingTruth,
    *,
    margin_px: float = 3.0,
    min_cos_view: float = 0.2,
) -> dict[str, np.ndarray]:
    """Image-space truth: projections and visibility of markers, tip and outline.

    ``C`` cameras, ``F`` frames, ``N`` markers, ``P`` outline points.

    Parameters
    ----------
    scene : WingScene
    rig : CameraRig
    truth : WingTruth
        From ``scene.truth(frames)``.
    margin_px : float
        A visible marker's centre lies at least this far inside the image, px.
    min_cos_view : float
        A visible marker is seen at most ``acos(min_cos_view)`` (78 deg) from its normal.

    Returns
    -------
    dict of ndarray
        ``markers_uv`` (C, F, N, 2) px; ``markers_in_image``, ``markers_occluded`` (a line of
        sight to the dot, or to a ring of 1.5 dot radii around its centre, crosses the body), ``markers_visible`` (in the image by ``margin_px``, not
        occluded, not too oblique) (C, F, N) bool; ``markers_cos_view`` (C, F, N), the
        |cosine| between the line of sight and the surface normal; ``tip_uv`` (C, F, 2),
        ``tip_in_image``, ``tip_occluded``, ``tip_visible`` (C, F); ``outline_uv``
        (C, F, P, 2), ``outline_in_image``, ``outline_visible`` (C, F, P); ``camera_names``
        (C,).
    """
    out: dict[str, list] = {
        k: []
        for k in (
            "markers_uv",
            "markers_in_image",
            "markers_occluded",
            "markers_cos_view",
            "markers_visible",
            "tip_uv",
            "tip_in_image",
            "tip_occluded",
            "tip_visible",
            "outline_uv",
            "outline_in_image",
            "outline_visible",
        )
    }
    for cam in rig.cameras:
        C = cam.perspective_centre
        for name, X in (("markers", truth.markers), ("tip", truth.tip), ("outline", truth.outline)):
            uv = cam.project(X)
            inside = cam.in_image(uv) & np.isfinite(uv).all(-1)
            occ = body_occludes(scene.body, C, X)
            out[f"{name}_uv"].append(uv)
            out[f"{name}_in_image"].append(inside)
            if name == "markers":
                # A dot is lost when the body hides any of it (or comes within half a radius).
                r = 0.75 * scene.marker_diameter
                for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
                    rim = X + r * (
                        np.cos(a) * truth.marker_tangents[..., 0, :]
                        + np.sin(a) * truth.marker_tangents[..., 1, :]
                    )
                    occ = occ | body_occludes(scene.body, C, rim)
                ray = X - C
                ray /= np.linalg.norm(ray, axis=-1, keepdims=True)
                cosv = np.abs(np.sum(ray * truth.marker_normals, -1))
                out["markers_occluded"].append(occ)
                out["markers_cos_view"].append(cosv)
                out["markers_visible"].append(
                    cam.in_image(uv, -margin_px) & ~occ & (cosv >= min_cos_view)
                )
            elif name == "tip":
                out["tip_occluded"].append(occ)
                out["tip_visible"].append(inside & ~occ)
            else:
                out["outline_visible"].append(inside & ~occ)
    res = {k: np.stack(v) for k, v in out.items()}
    res["camera_names"] = np.array(rig.names)
    return res
