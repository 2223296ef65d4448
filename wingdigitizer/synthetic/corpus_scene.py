"""The flight corpus's scenes: a wing on a moving body, natural features, two kinds of lighting.

`FlightScene` extends `~wingdigitizer.synthetic.wing.WingScene` (same planform, surface and
wing kinematics, same wing coordinates) with what real recordings add:

* a **body pose** per frame (free flight): the scene's own frame becomes the *body* frame,
  and every point is carried into the object (world) frame by::

      X_world = pivot + t(f) + R_b(f) (X_body - pivot),   R_b = R_z(yaw) R_y(-pitch) R_x(roll)

  with a seeded drift (a few mm and a few degrees per 100 frames) plus a slow wobble;
  ``R_b = I, t = 0`` for a tethered insect;
* larger **beat-to-beat changes** of the stroke amplitude (``amplitude_variation``, a fraction,
  on top of the `WingScene` modulation) and of the **stroke plane** (``stroke_plane_variation``,
  deg);
* **features** other than painted dots: `Feature` (wing coordinates, an ellipse in the
  surface's tangent plane, a transmittance): painted markers, pigment patches, spots at vein
  junctions; and **veins** given as polylines in wing coordinates, with or without a marginal
  (outline) vein.

`FlightRenderer` draws it the way `~wingdigitizer.synthetic.scene_render.SceneRenderer` does
(same transmission model, same sub-pixel polygon drawing, same per-(frame, camera) seeded
noise), plus: a **front-lit** mode (dark background, the membrane reflecting with Lambertian
shading per mesh triangle, dark veins and features on it, an opaque body), an anti-aliased
(supersampled) membrane edge, the body's ellipsoids in any orientation, and **motion blur**
(the mean of sub-frame renders over the exposure, so the blur is largest where the wing moves
fastest: mid-stroke).

`observe_flight` is the image-space truth (projections, in-image, body occlusion, obliquity,
visibility) of features, tip, outline and body points, for either lighting (front-lit: only
a body *in front of* a point hides it; back-lit: a body anywhere on the line of sight).

Nothing here writes files (see `wingdigitizer.synthetic.corpus`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from functools import cached_property

import cv2
import numpy as np

from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.synthetic.scene_render import (
    _SCALE,
    _SHIFT,
    _background,
    _draw_supersampled,
    _grid_triangles,
    _lut,
)
from wingdigitizer.synthetic.wing import WingScene, _rot_x, _rot_y, _rot_z

__all__ = [
    "Feature",
    "FlightScene",
    "FlightStyle",
    "FlightRenderer",
    "observe_flight",
    "BODY_POINT_NAMES",
]

#: Body landmarks given in truth (and digitized in every frame of a corpus project):
#: the front of the head, the tip of the abdomen, the left wing hinge (the right wing's hinge
#: is the scene's ``hinge``), and the paper's antennae base and labrum tip (on the front of the
#: head, 0.6 of its height above and below the body's long axis, so that their body frame,
#: with the abdomen tip "tail" (`wingdigitizer.analysis.body`), is the scene's body pose), in
#: the body frame.
BODY_POINT_NAMES = ("head", "tail", "hinge_l", "antennae_base", "labrum_tip")


@dataclass(frozen=True)
class Feature:
    """A trackable feature on the wing: an ellipse in the surface's tangent plane.

    Attributes
    ----------
    name : str
    s, c : float
        Wing coordinates of its centre, mm (the point tracked: the centre of symmetry).
    a, b : float
        Semi-axes, mm (``a`` along the direction ``angle`` from the spanwise tangent).
    angle : float
        deg, in the tangent plane, from the spanwise towards the chordwise tangent.
    transmittance : float
        0..1 (back-lit: the fraction of light passed; front-lit: the fraction of the
        membrane's brightness left).
    kind : str
        "marker" (painted dot), "patch" (pigment), "junction" (spot where veins meet).
    """

    name: str
    s: float
    c: float
    a: float
    b: float
    angle: float = 0.0
    transmittance: float = 0.28
    kind: str = "marker"


def _smooth(
    rng: np.random.Generator, n: int = 2, lo: float = 0.2, hi: float = 0.55
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Seeded (amplitudes, rates in cycles/beat, phases) of a smooth modulation in [-1, 1]
    (one sinusoid: reaches +-1 within ~1/rate beats)."""
    amps = (np.array([0.65, 0.35]) if n == 2 else np.ones(1)) * rng.choice([-1.0, 1.0], n)
    rates = rng.uniform(lo, hi, n)
    phases = rng.uniform(0.0, 2 * np.pi, n)
    return amps, rates, phases


@dataclass(frozen=True)
class FlightScene(WingScene):
    """A `WingScene` on a (possibly moving) body, with features, veins and larger beat changes.

    Parameters (besides `WingScene`'s; lengths mm, angles deg)
    ----------------------------------------------------------
    amplitude_variation : float
        Peak extra relative change of the stroke amplitude between beats (0.1 = +-10%).
    stroke_plane_variation : float
        Peak change of the stroke-plane angle between beats, deg.
    free_flight : bool
        The body moves (else tethered: body frame = object frame).
    body_drift : float
        Body translation per 100 frames, mm (direction seeded).
    body_yaw_rate, body_pitch_rate : float
        Drift of yaw and pitch per 100 frames, deg (signs seeded).
    body_wobble : float
        Amplitude of the slow oscillation added to the body's position (mm, x ``body_drift``
        / 3) and angles (deg, x 1/3 of the rates).
    pivot : tuple of 3 float
        The body's centre of rotation, body frame.
    features : tuple of Feature
    veins : tuple of tuple of (s, c)
        Vein polylines in wing coordinates (drawn; nothing is measured on them).
    marginal_vein : bool
        Draw the outline as a vein (False: the trailing and tip margin is bare membrane).
    costa : bool
        Draw the thicker leading-edge vein.
    """

    amplitude_variation: float = 0.0
    stroke_plane_variation: float = 0.0
    free_flight: bool = False
    body_drift: float = 0.0
    body_yaw_rate: float = 0.0
    body_pitch_rate: float = 0.0
    body_wobble: float = 0.0
    pivot: tuple[float, float, float] = (0.0, 0.0, 0.0)
    features: tuple[Feature, ...] = field(default=())
    veins: tuple = field(default=())
    marginal_vein: bool = True
    costa: bool = True

    def to_dict(self) -> dict:
        d = super().to_dict()
        d["features"] = [list(vars(f).values()) for f in self.features]
        d["veins"] = [[list(map(float, p)) for p in v] for v in self.veins]
        d["pivot"] = list(self.pivot)
        return d

    # ------------------------------------------------------------------ modulation
    @cached_property
    def _flight_mod(self) -> dict:
        rng = np.random.default_rng([int(self.seed), 0xF1167])
        out = {name: _smooth(rng) for name in ("wx", "wy", "wz", "wyaw", "wpitch", "wroll")}
        # Beat-to-beat: one sinusoid of 0.35-0.5 cycles a beat (consecutive beats differ, and
        # the peak +-1 is reached within 1-1.5 beats).
        out["amp"] = _smooth(rng, 1, 0.35, 0.5)
        out["plane"] = _smooth(rng, 1, 0.35, 0.5)
        d = rng.normal(size=3)
        d[2] *= 0.5
        out["drift_dir"] = d / np.linalg.norm(d)
        out["signs"] = rng.choice([-1.0, 1.0], 2)
        return out

    def _m(self, name: str, f: np.ndarray) -> np.ndarray:
        amps, rates, phases = self._flight_mod[name]
        beats = np.asarray(f, float)[..., None] / self.wingbeat_frames
        return np.sum(amps * np.sin(2 * np.pi * rates * beats + phases), -1)

    # ------------------------------------------------------------------ body pose
    def body_pose(self, frames) -> dict[str, np.ndarray]:
        """Body pose at ``frames`` (any shape): ``R`` (..., 3, 3) body -> object rotation,
        ``t`` (..., 3) translation of the pivot, ``yaw``, ``pitch``, ``roll`` (...) deg."""
        f = np.asarray(frames, float)
        z = np.zeros_like(f)
        if not self.free_flight:
            return {
                "R": np.broadcast_to(np.eye(3), f.shape + (3, 3)).copy(),
                "t": np.zeros(f.shape + (3,)),
                "yaw": z,
                "pitch": z,
                "roll": z,
            }
        m = self._flight_mod
        u = f / 100.0
        w = self.body_wobble
        t = self.body_drift * u[..., None] * m["drift_dir"] + (w * self.body_drift / 3) * np.stack(
            [self._m("wx", f), self._m("wy", f), self._m("wz", f)], -1
        )
        yaw = m["signs"][0] * self.body_yaw_rate * u + w * self.body_yaw_rate / 3 * self._m(
            "wyaw", f
        )
        pitch = m["signs"][1] * self.body_pitch_rate * u + w * self.body_pitch_rate / 3 * self._m(
            "wpitch", f
        )
        roll = w * self.body_pitch_rate / 3 * self._m("wroll", f)
        R = _rot_z(np.radians(yaw)) @ _rot_y(-np.radians(pitch)) @ _rot_x(np.radians(roll))
        return {"R": R, "t": t, "yaw": yaw, "pitch": pitch, "roll": roll}

    def to_world(self, frames, X_body) -> np.ndarray:
        """Body-frame points (..., 3) at ``frames`` (broadcast) in the object frame."""
        pose = self.body_pose(frames)
        p = np.asarray(self.pivot, float)
        return p + pose["t"] + np.einsum("...ij,...j->...i", pose["R"], np.asarray(X_body) - p)

    def body_points(self, frames) -> np.ndarray:
        """`BODY_POINT_NAMES` in the object frame, (*frames.shape, 5, 3) mm."""
        b0 = self.body[0]
        head = self.body[-1]
        face = head.centre[0] + 0.5 * head.semi_axes[0]  # the front of the head
        up = 0.6 * head.semi_axes[2]
        pts = np.array(
            [
                [head.centre[0] + head.semi_axes[0], head.centre[1], head.centre[2]],
                [b0.centre[0] - b0.semi_axes[0], b0.centre[1], b0.centre[2]],
                [self.hinge[0], -self.hinge[1], self.hinge[2]],
                [face, b0.centre[1], b0.centre[2] + up],
                [face, b0.centre[1], b0.centre[2] - up],
            ]
        )
        f = np.asarray(frames, float)[..., None]
        return self.to_world(f, pts)

    def body_ellipsoids(self, frame: float) -> list[tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """The body at ``frame``: (centre (3,), semi-axes (3,), rotation (3, 3)) per ellipsoid."""
        pose = self.body_pose(float(frame))
        R = pose["R"]
        return [
            (
                self.to_world(float(frame), np.asarray(b.centre, float)),
                np.asarray(b.semi_axes, float),
                R,
            )
            for b in self.body
        ]

    # ------------------------------------------------------------------ kinematics
    def kinematics(self, frames) -> dict[str, np.ndarray]:
        f = np.asarray(frames, dtype=float)
        k = super().kinematics(f)
        if self.amplitude_variation:
            k["stroke"] = k["stroke"] - self.stroke_amplitude * self.amplitude_variation * self._m(
                "amp", f
            ) * np.cos(k["psi"])
        k["stroke_plane"] = self.stroke_plane + self.stroke_plane_variation * self._m("plane", f)
        k["frame"] = f
        return k

    def _rotation_body(self, k: dict[str, np.ndarray]) -> np.ndarray:
        beta = np.radians(k["stroke_plane"])
        return (
            _rot_y(beta)
            @ _rot_x(-np.radians(k["stroke"]))
            @ _rot_z(np.radians(k["deviation"]))
            @ _rot_y(-beta)
        )

    def _rotation(self, k: dict[str, np.ndarray]) -> np.ndarray:
        return self.body_pose(k["frame"])["R"] @ self._rotation_body(k)

    def _surface(self, k, s, c) -> np.ndarray:
        loc = self._local(k, s, c)
        Xb = np.asarray(self.hinge) + np.einsum("...ij,...j->...i", self._rotation_body(k), loc)
        pose = self.body_pose(k["frame"])
        p = np.asarray(self.pivot, float)
        return p + pose["t"] + np.einsum("...ij,...j->...i", pose["R"], Xb - p)

    # ------------------------------------------------------------------ features
    @property
    def feature_names(self) -> tuple[str, ...]:
        return tuple(f.name for f in self.features)

    @property
    def feature_wing(self) -> np.ndarray:
        """(N, 2) wing coordinates of the feature centres."""
        return np.array([[f.s, f.c] for f in self.features], float).reshape(-1, 2)

    @cached_property
    def marker_wing(self) -> np.ndarray:  # the features play the markers' part in the truth
        return self.feature_wing

    @property
    def marker_names(self) -> tuple[str, ...]:
        return self.feature_names

    def veins_wing(self, n: int = 40) -> list[np.ndarray]:
        return [np.asarray(v, float) for v in self.veins]

    def hinge_world(self, frames) -> np.ndarray:
        """The right wing's hinge in the object frame, (*frames.shape, 3)."""
        return self.to_world(np.asarray(frames, float), np.asarray(self.hinge, float))


@dataclass(frozen=True)
class FlightStyle:
    """Looks of a corpus sequence (grey levels of 8-bit full scale, transmittances 0..1).

    Attributes
    ----------
    lighting : "backlit" or "frontlit"
    background : float
        Back-lit: the bright background; front-lit: the dark one.
    vignetting : float
    membrane : float
        Back-lit: the membrane's transmittance. Front-lit: its brightness (grey level) when
        facing the light.
    ambient : float
        Front-lit: the fraction of ``membrane`` left when the membrane is edge-on to the light.
    light : (3,) tuple
        Front-lit: direction towards the light (object frame).
    vein, fine_vein, body : float
        Transmittances (front-lit: fraction of brightness left; the body: its grey level
        is ``body * 255`` front-lit).
    outline_px, costa_px, vein_px : int
    noise_sigma : float
    blur : float
        Exposure time in frames for motion blur (0: none).
    blur_samples : int
        Sub-frame renders averaged over the exposure.
    mesh : (int, int)
    """

    lighting: str = "backlit"
    background: float = 218.0
    vignetting: float = 0.08
    membrane: float = 0.65
    ambient: float = 0.35
    light: tuple[float, float, float] = (-0.3, -0.5, 0.8)
    vein: float = 0.6
    fine_vein: float = 0.8
    body: float = 0.2
    outline_px: int = 2
    costa_px: int = 3
    vein_px: int = 1
    noise_sigma: float = 1.5
    blur: float = 0.0
    blur_samples: int = 4
    mesh: tuple[int, int] = (40, 12)


def _contour(
    E: np.ndarray, A: np.ndarray, R: np.ndarray, centre: np.ndarray, n: int = 96
) -> np.ndarray | None:
    """Occluding contour (n, 3) of a rotated ellipsoid seen from ``centre``, or None."""
    q = (R.T @ (centre - E)) / A
    qq = float(q @ q)
    if qq <= 1.0:
        return None
    u = np.cross(q, [1.0, 0.0, 0.0] if abs(q[0]) < 0.9 * np.sqrt(qq) else [0.0, 1.0, 0.0])
    u /= np.linalg.norm(u)
    v = np.cross(q, u) / np.sqrt(qq)
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    y = q / qq + np.sqrt(1.0 - 1.0 / qq) * (np.cos(a)[:, None] * u + np.sin(a)[:, None] * v)
    return E + (A * y) @ R.T


def occluded(ellipsoids, centre: np.ndarray, X: np.ndarray, front_only: bool) -> np.ndarray:
    """Whether the line of sight from ``centre`` to ``X`` (..., 3) meets the rotated ellipsoids
    (``front_only``: between the camera and the point; else anywhere in front of the camera)."""
    X = np.asarray(X, float)
    out = np.zeros(X.shape[:-1], bool)
    for E, A, R in ellipsoids:
        q = (R.T @ (centre - E)) / A
        w = ((X - centre) @ R) / A
        a = np.sum(w * w, -1)
        bb = 2.0 * (w @ q)
        c = q @ q - 1.0
        disc = bb * bb - 4 * a * c
        with np.errstate(invalid="ignore", divide="ignore"):
            sq = np.sqrt(disc)
            lam1 = (-bb - sq) / (2 * a)
            lam2 = (-bb + sq) / (2 * a)
        hit = (disc >= 0) & (lam2 > 0)
        if front_only:
            hit &= lam1 < 0.999
        out |= hit
    return out


class FlightRenderer:
    """Renders the camera images of a `FlightScene` seen by a `CameraRig`.

    Parameters
    ----------
    scene : FlightScene
    rig : CameraRig
    style : FlightStyle, optional
    seed : int, optional
        Seed of the sensor noise (default ``scene.seed``); the noise of (frame, camera) depends
        only on (seed, frame, camera), so frames render identically in any order or process.
    """

    def __init__(
        self,
        scene: FlightScene,
        rig: CameraRig,
        style: FlightStyle | None = None,
        seed: int | None = None,
    ) -> None:
        self.scene = scene
        self.rig = rig
        self.style = FlightStyle() if style is None else style
        self.seed = scene.seed if seed is None else int(seed)
        st = self.style
        n_s, n_c = st.mesh
        s = scene.span * np.sin(np.linspace(0.0, np.pi / 2, n_s + 1))
        xi = np.linspace(0.0, 1.0, n_c + 1)
        le, te = scene.leading_edge(s), scene.trailing_edge(s)
        c = le[:, None] + xi[None, :] * (te - le)[:, None]
        self._mesh_wing = np.stack([np.repeat(s, n_c + 1), c.ravel()], -1)
        self._triangles = _grid_triangles(n_s, n_c)
        self._outline_wing = scene.outline_wing(360)
        i_tip = int(np.argmin(np.linalg.norm(self._outline_wing - scene.tip_wing, axis=1)))
        self._costa = np.arange(0, i_tip + 1)
        self._veins_wing = scene.veins_wing()
        self._vein_sizes = [len(v) for v in self._veins_wing]
        fw = scene.features
        a = np.linspace(0, 2 * np.pi, 40, endpoint=False)
        self._feat_polys = []  # per feature (40, 2) offsets along (spanwise, chordwise), mm
        for f in fw:
            ang = np.radians(f.angle)
            ca, sa = np.cos(ang), np.sin(ang)
            x, y = f.a * np.cos(a), f.b * np.sin(a)
            self._feat_polys.append(np.stack([ca * x - sa * y, sa * x + ca * y], -1))
        self._feat_groups: dict[float, list[int]] = {}
        for i, f in enumerate(fw):
            self._feat_groups.setdefault(round(float(f.transmittance), 3), []).append(i)
        self._bg = [_background(cam, _BgStyle(st.background, st.vignetting)) for cam in rig.cameras]
        self._luts = {
            round(t, 3): _lut(t)
            for t in [
                st.vein,
                st.fine_vein,
                st.body,
                st.membrane if st.lighting == "backlit" else 0.0,
                *self._feat_groups,
            ]
        }
        light = np.asarray(st.light, float)
        self._light = light / np.linalg.norm(light)

    # ------------------------------------------------------------------ geometry
    def frame_geometry(self, frame: float) -> dict:
        """The 3D geometry drawn at ``frame`` (mm)."""
        sc = self.scene
        g = {
            "mesh": sc.wing_surface(frame, self._mesh_wing[:, 0], self._mesh_wing[:, 1]),
            "outline": sc.wing_surface(frame, self._outline_wing[:, 0], self._outline_wing[:, 1]),
            "veins": (
                sc.wing_surface(frame, *np.concatenate(self._veins_wing).T)
                if self._veins_wing
                else np.zeros((0, 3))
            ),
            "body": sc.body_ellipsoids(frame),
        }
        if len(sc.features):
            m = sc.feature_wing
            X, e1, e2, _ = sc.surface_frame(frame, m[:, 0], m[:, 1])
            polys = np.stack(self._feat_polys)  # (N, 40, 2)
            g["features"] = (
                X[:, None, :] + polys[..., :1] * e1[:, None, :] + polys[..., 1:] * e2[:, None, :]
            )
        else:
            g["features"] = np.zeros((0, 40, 3))
        return g

    # ------------------------------------------------------------------ images
    def render(
        self, frame: int, camera: int | str = 0, *, geometry: dict | None = None, noise: bool = True
    ) -> np.ndarray:
        """One camera's image at ``frame`` (height, width) uint8 (motion blur included)."""
        k = self.rig.index(camera)
        st = self.style
        if st.blur > 0 and st.blur_samples > 1 and geometry is None:
            offs = (np.arange(st.blur_samples) + 0.5) / st.blur_samples - 0.5
            img = np.zeros_like(self._bg[k])
            for o in offs:
                img += self._render_float(
                    frame + st.blur * o, k, self.frame_geometry(frame + st.blur * o)
                )
            img /= len(offs)
        else:
            g = self.frame_geometry(frame) if geometry is None else geometry
            img = self._render_float(frame, k, g)
        return self._finish(img, frame, k, noise)

    def _finish(self, img: np.ndarray, frame: int, k: int, noise: bool) -> np.ndarray:
        st = self.style
        if noise and st.noise_sigma > 0:
            rng = np.random.default_rng([self.seed, int(frame), k, 0x1D])
            img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(st.noise_sigma)
        np.clip(img + 0.5, 0, 255, out=img)
        return img.astype(np.uint8)

    def render_frame(self, frame: int, *, noise: bool = True) -> list[np.ndarray]:
        """All cameras' images at ``frame``."""
        st = self.style
        if st.blur > 0 and st.blur_samples > 1:
            offs = (np.arange(st.blur_samples) + 0.5) / st.blur_samples - 0.5
            gs = [(frame + st.blur * o, self.frame_geometry(frame + st.blur * o)) for o in offs]
            out = []
            for k in range(self.rig.n_cameras):
                img = np.zeros_like(self._bg[k])
                for fr, g in gs:
                    img += self._render_float(fr, k, g)
                img /= len(gs)
                out.append(self._finish(img, frame, k, noise))
            return out
        g = self.frame_geometry(frame)
        return [self.render(frame, k, geometry=g, noise=noise) for k in range(self.rig.n_cameras)]

    def _render_float(self, frame: float, k: int, g: dict) -> np.ndarray:
        cam = self.rig[k]
        st = self.style
        w, h = cam.image_size
        mesh = cam.project(g["mesh"])
        outline = cam.project(g["outline"])
        veins = cam.project(g["veins"]) if len(g["veins"]) else np.zeros((0, 2))
        feats = cam.project(g["features"]) if len(g["features"]) else np.zeros((0, 40, 2))
        bodies = []
        for E, A, R in g["body"]:
            pts = _contour(E, A, R, cam.perspective_centre)
            if pts is not None:
                bodies.append(cam.project(pts))
        img = self._bg[k].copy()
        everything = np.concatenate([mesh, outline, feats.reshape(-1, 2)] + bodies)
        everything = everything[np.isfinite(everything).all(1)]
        if not len(everything):
            return img
        lo = np.floor(everything.min(0) - 6).astype(int)
        hi = np.ceil(everything.max(0) + 6).astype(int)
        x0, y0 = max(lo[0], 0), max(lo[1], 0)
        x1, y1 = min(hi[0], w - 1), min(hi[1], h - 1)
        if x1 < x0 or y1 < y0:
            return img
        roi = (slice(y0, y1 + 1), slice(x0, x1 + 1))
        shape = (y1 - y0 + 1, x1 - x0 + 1)
        off = np.array([x0, y0], float)
        fix = lambda p: np.round((p - off) * _SCALE).astype(np.int32)  # noqa: E731
        # Membrane coverage (and front-lit shading) supersampled 4x: an anti-aliased edge.
        ss = 4
        fine_shape = (shape[0] * ss, shape[1] * ss)
        fine_fix = lambda p: np.round(((p - off + 0.5) * ss - 0.5) * _SCALE).astype(np.int32)  # noqa: E731
        tri_ok = np.isfinite(mesh[self._triangles]).all((1, 2))
        tri = fine_fix(np.nan_to_num(mesh, nan=-1e4))[self._triangles]
        cov_f = np.zeros(fine_shape, np.uint8)
        # The membrane ends at the outline as drawn (360 vertices; the outline vein is
        # centred on it), not at the mesh's border: the mesh's 40 spanwise chords cut the
        # curved margin by up to ~1.6 px (fly_bare_edge's trailing edge; issue 22), so a bare
        # margin would lie inside the outline there. The triangles give the shading only.
        exact = bool(np.isfinite(outline).all())
        if exact:
            cv2.fillPoly(cov_f, [fine_fix(outline)], 255, cv2.LINE_8, _SHIFT)
        else:
            for t in tri[tri_ok]:
                cv2.fillConvexPoly(cov_f, t, 255, cv2.LINE_8, _SHIFT)
        cov = cv2.resize(cov_f, (shape[1], shape[0]), interpolation=cv2.INTER_AREA)
        factor = np.ones(shape, np.float32)
        base = img[roi]
        if st.lighting == "frontlit":
            # Lambertian shade per triangle (the wing is two-sided: |n . l|).
            P = g["mesh"][self._triangles]  # (T, 3, 3)
            n = np.cross(P[:, 1] - P[:, 0], P[:, 2] - P[:, 0])
            n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
            shade = st.ambient + (1 - st.ambient) * np.abs(n @ self._light)
            sh_f = np.zeros(fine_shape, np.uint8)
            vals = np.clip(np.round(shade * 255), 1, 255).astype(int)
            for t, v in zip(tri[tri_ok], vals[tri_ok], strict=True):
                cv2.fillConvexPoly(sh_f, t, int(v), cv2.LINE_8, _SHIFT)
            if exact:  # within the outline only; between the mesh's chords and it, nearby shade
                grown = cv2.dilate(sh_f, np.ones((9, 9), np.uint8), iterations=4)
                sh_f = np.where(cov_f > 0, np.where(sh_f == 0, grown, sh_f), 0).astype(np.uint8)
            sh = (
                cv2.resize(sh_f, (shape[1], shape[0]), interpolation=cv2.INTER_AREA).astype(
                    np.float32
                )
                / 255.0
            )
            cf = cov.astype(np.float32) / 255.0
            base = base * (1 - cf) + np.float32(st.membrane) * sh
            # The opaque body hides only the parts of the wing behind it (as `observe_flight`
            # says: a body between the camera and the point): the triangles in front of it
            # (their centre's line of sight meets no body before them) are drawn over it.
            front = ~occluded(g["body"], cam.perspective_centre, P.mean(1), True)
            fr_f = np.zeros(fine_shape, np.uint8)  # 255: a triangle in front, 1: behind
            for t, f in zip(tri[tri_ok], front[tri_ok], strict=True):
                cv2.fillConvexPoly(fr_f, t, 255 if f else 1, cv2.LINE_8, _SHIFT)
            # Between the mesh's chords and the outline, and under the marginal vein's
            # outer half, the wing is in front where its nearest triangle is (as the
            # shading above): else the body hid the margin of a wing in front of it, up to
            # ~1.6 px of membrane and the vein's outer half (issue 22).
            if exact:
                grown = cv2.dilate(fr_f, np.ones((9, 9), np.uint8), iterations=4)
                fr_f = np.where(fr_f == 0, grown, fr_f)
            fr_f = np.where(fr_f == 255, 255, 0).astype(np.uint8)
            wing_front = (
                cv2.resize(fr_f, (shape[1], shape[0]), interpolation=cv2.INTER_AREA).astype(
                    np.float32
                )
                / 255.0
            )
        else:
            factor *= self._luts[round(st.membrane, 3)][cov]
        layer = np.zeros(shape, np.uint8)
        if len(veins) and np.isfinite(veins).all():
            parts = np.split(fix(veins), np.cumsum(self._vein_sizes)[:-1])
            cv2.polylines(layer, parts, False, 255, st.vein_px, cv2.LINE_AA, _SHIFT)
        factor *= self._luts[round(st.fine_vein, 3)][layer]
        layer[:] = 0
        if np.isfinite(outline).all():
            o = fix(outline)
            if self.scene.marginal_vein:
                cv2.polylines(layer, [o], True, 255, st.outline_px, cv2.LINE_AA, _SHIFT)
            if self.scene.costa:
                cv2.polylines(layer, [o[self._costa]], False, 255, st.costa_px, cv2.LINE_AA, _SHIFT)
        factor *= self._luts[round(st.vein, 3)][layer]
        for t, idx in self._feat_groups.items():
            layer[:] = 0
            for i in idx:
                poly = feats[i]
                if np.isfinite(poly).all():
                    _draw_supersampled(layer, poly - off)
            factor *= self._luts[t][layer]
        layer[:] = 0
        for poly in bodies:
            if np.isfinite(poly).all():
                cv2.fillPoly(layer, [fix(poly)], 255, cv2.LINE_AA, _SHIFT)
        if st.lighting == "frontlit":
            # Back to front: the background, the body, the wing (membrane, veins) where it is
            # in front of the body; else the body over the wing. A vein's half beyond the
            # membrane darkens whatever is behind it: the body where the wing is in front.
            bl = layer.astype(np.float32) / 255.0
            body = np.float32(st.body * 255)
            behind = (base * factor) * (1 - bl) + body * bl
            cf = cov.astype(np.float32) / 255.0
            in_front = (base + (body - img[roi]) * bl * (1 - cf)) * factor
            img[roi] = wing_front * in_front + (1 - wing_front) * behind
        else:
            factor *= self._luts[round(st.body, 3)][layer]
            img[roi] = base * factor
        return img


@dataclass(frozen=True)
class _BgStyle:
    background: float
    vignetting: float


def observe_flight(
    scene: FlightScene,
    rig: CameraRig,
    frames=None,
    *,
    lighting: str = "backlit",
    margin_px: float = 3.0,
    min_cos_view: float = 0.2,
    n_outline: int = 240,
) -> dict[str, np.ndarray]:
    """World and image-space truth of a `FlightScene` seen by a rig.

    ``C`` cameras, ``F`` frames, ``N`` features, ``P`` outline points, ``B`` body points.

    Returns
    -------
    dict of ndarray
        Object frame (mm): ``points`` (F, N, 3), ``point_normals`` (F, N, 3), ``tip`` (F, 3),
        ``outline`` (F, P, 3), ``body_points`` (F, B, 3), ``hinge`` (F, 3); body pose
        ``body_rotation`` (F, 3, 3), ``body_translation`` (F, 3), ``body_yaw``,
        ``body_pitch``, ``body_roll`` (F,) deg; wing kinematics in the body frame
        ``stroke``, ``deviation``, ``pitch``, ``twist``, ``stroke_plane``, ``beat_phase``
        (F,). Image (px): ``points_uv`` (C, F, N, 2), ``points_in_image``,
        ``points_occluded``, ``points_visible`` (in the image by ``margin_px``, not hidden
        by the body, seen within ``acos(min_cos_view)`` of the normal), ``points_cos_view``
        (C, F, N); ``tip_uv`` (C, F, 2), ``tip_visible`` (C, F); ``outline_uv`` (C, F, P, 2),
        ``outline_visible`` (C, F, P); ``body_points_uv`` (C, F, B, 2),
        ``body_points_visible`` (C, F, B). Names: ``point_names`` (N,), ``point_kinds``
        (N,), ``point_wing`` (N, 2), ``outline_wing`` (P, 2), ``tip_wing`` (2,),
        ``body_point_names`` (B,), ``camera_names`` (C,). The ``markers*`` keys of
        `~wingdigitizer.synthetic.scene_render.observe_truth` are given too (the same arrays
        as ``points*``), so code written for the demo's truth reads this one.
    """
    f = scene.frames if frames is None else np.atleast_1d(np.asarray(frames, float))
    front = lighting == "frontlit"
    m = scene.feature_wing
    N = len(m)
    k = scene.kinematics(f)
    if N:
        X, e1, e2, nrm = scene.surface_frame(f[:, None], m[:, 0], m[:, 1])
        radius = np.array([max(ft.a, ft.b) for ft in scene.features])
    else:
        X = nrm = e1 = e2 = np.zeros((len(f), 0, 3))
        radius = np.zeros(0)
    tip = scene.tip(f)
    ow = scene.outline_wing(n_outline)
    outline = scene.wing_surface(f[:, None], ow[:, 0], ow[:, 1])
    body_pts = scene.body_points(f)
    pose = scene.body_pose(f)
    out: dict[str, list] = {
        key: []
        for key in (
            "points_uv",
            "points_in_image",
            "points_occluded",
            "points_cos_view",
            "points_visible",
            "tip_uv",
            "tip_in_image",
            "tip_occluded",
            "tip_visible",
            "outline_uv",
            "outline_in_image",
            "outline_visible",
            "body_points_uv",
            "body_points_visible",
        )
    }
    bodies = [scene.body_ellipsoids(fr) for fr in f]

    def occ_all(C, P):  # P (F, ..., 3)
        return np.stack([occluded(bodies[i], C, P[i], front) for i in range(len(f))])

    for cam in rig.cameras:
        C = cam.perspective_centre
        uv = cam.project(X)
        inside = cam.in_image(uv) & np.isfinite(uv).all(-1)
        occ = occ_all(C, X)
        for a in np.linspace(0, 2 * np.pi, 8, endpoint=False):
            rim = X + 1.5 * radius[None, :, None] * (np.cos(a) * e1 + np.sin(a) * e2)
            occ |= occ_all(C, rim)
        ray = X - C
        ray /= np.maximum(np.linalg.norm(ray, axis=-1, keepdims=True), 1e-12)
        cosv = np.abs(np.sum(ray * nrm, -1))
        out["points_uv"].append(uv)
        out["points_in_image"].append(inside)
        out["points_occluded"].append(occ)
        out["points_cos_view"].append(cosv)
        out["points_visible"].append(
            cam.in_image(uv, -margin_px) & np.isfinite(uv).all(-1) & ~occ & (cosv >= min_cos_view)
        )
        tuv = cam.project(tip)
        tin = cam.in_image(tuv) & np.isfinite(tuv).all(-1)
        tocc = occ_all(C, tip)
        out["tip_uv"].append(tuv)
        out["tip_in_image"].append(tin)
        out["tip_occluded"].append(tocc)
        out["tip_visible"].append(tin & ~tocc)
        ouv = cam.project(outline)
        oin = cam.in_image(ouv) & np.isfinite(ouv).all(-1)
        out["outline_uv"].append(ouv)
        out["outline_in_image"].append(oin)
        out["outline_visible"].append(oin & ~occ_all(C, outline))
        buv = cam.project(body_pts)
        out["body_points_uv"].append(buv)
        out["body_points_visible"].append(cam.in_image(buv, -margin_px) & np.isfinite(buv).all(-1))
    res = {key: np.stack(v) for key, v in out.items()}
    res.update(
        points=X,
        point_normals=nrm,
        tip=tip,
        outline=outline,
        body_points=body_pts,
        hinge=scene.hinge_world(f),
        body_rotation=pose["R"],
        body_translation=pose["t"],
        body_yaw=pose["yaw"],
        body_pitch=pose["pitch"],
        body_roll=pose["roll"],
        stroke=k["stroke"],
        deviation=k["deviation"],
        pitch=k["pitch"],
        twist=k["twist"],
        stroke_plane=k["stroke_plane"],
        beat_phase=k["psi"] / (2 * np.pi),
        frames=f,
        point_names=np.array(scene.feature_names, dtype=str),
        point_kinds=np.array([ft.kind for ft in scene.features], dtype=str),
        point_wing=m,
        outline_wing=ow,
        tip_wing=scene.tip_wing,
        body_point_names=np.array(BODY_POINT_NAMES),
        camera_names=np.array(rig.names),
    )
    for a, b in (
        ("markers_uv", "points_uv"),
        ("markers_in_image", "points_in_image"),
        ("markers_occluded", "points_occluded"),
        ("markers_cos_view", "points_cos_view"),
        ("markers_visible", "points_visible"),
        ("markers", "points"),
        ("marker_names", "point_names"),
        ("marker_wing", "point_wing"),
        ("marker_normals", "point_normals"),
    ):
        res[a] = res[b]
    return res
