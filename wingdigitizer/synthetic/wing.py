"""A known-truth flapping insect wing: planform, deforming surface, markers and kinematics.

`WingScene` is a parametric right hindwing of a tethered locust (Walker, Thomas
& Taylor 2009, sections 2.1 and 2.7) flapping in the frame of
`~wingdigitizer.synthetic.rigs.locust_rig` (x forward, y to the insect's left,
z up, mm). It is the ground truth behind the demo data set and behind tests of
tracking, filtering and wing-surface analysis: every quantity the app measures
(marker positions, the wing tip, the outline, angle of incidence per spanwise
station, spanwise twist, camber) is available here exactly, at any (fractional)
frame.

Wing coordinates
----------------
A point of the wing is named by wing coordinates ``(s, c)`` in mm: ``s`` is
spanwise, from the root (``s = 0``) to the tip (``s = span``); ``c`` is
chordwise, measured from the straight pitch axis that runs from the hinge
along the span, positive towards the trailing edge. The planform is the
region ``0 <= s <= span``, ``c_le(s) <= c <= c_te(s)`` with::

    c_le(s) = c_tip - (c_tip - c_le0) (1 - (s/L)^4)^(1/4)     leading edge (nearly straight)
    c_te(s) = c_tip + (c_fan - c_tip) (1 - (s/L)^2)^(1/2) (1 - g exp(-(s / (0.12 L))^2))
                                                              trailing edge (the broad fan)

``L = span``, ``c_le0 = -leading_edge_offset``, ``c_fan = c_le0 + root_chord``,
``g = root_narrowing``: the fan's margin curves in towards the wing base, so
the chord is ``root_chord (1 - g)``-ish at the root and close to ``root_chord``
from ~20% span, tapering elliptically to the tip, where both edges meet at
``(L, c_tip)``. The outline is the closed curve leading edge (root -> tip),
trailing edge (tip -> root), root edge.

Surface
-------
Each spanwise station ``s`` is a plane section perpendicular to the pitch
axis, rotated about it by the *section pitch* ``theta(s) = pitch + twist * s / L``
(twist linear in span) and bent into a parabolic camber arc::

    h(s, c)   = 4 kappa(s) (c - c_le)(c_te - c) / (c_te - c_le)      camber height, mm
    local     = s e_s + c e_c(theta) + h e_n(theta)
    e_s = (0, -1, 0),  e_c(theta) = (-cos theta, 0, -sin theta),  e_n(theta) = (-sin theta, 0, cos theta)
    X(t, s, c) = hinge + R(t) local,   R = R_y(beta) R_x(-phi) R_z(dev) R_y(-beta)

``kappa`` is the camber ratio (largest deviation of the section from its
chord line over the chord length, the paper's definition); positive camber
bulges towards the dorsal side (+z at rest). At rest (all angles zero) the
wing lies flat in the z = 0 plane, span along -y, trailing edge towards -x.
``theta > 0`` is nose up (leading edge above the trailing edge). The stroke
angle ``phi`` turns the wing about the stroke axis ``R_y(beta) x`` (positive
= wing up), the deviation ``dev`` tilts it out of the stroke plane (positive
= towards the stroke axis, i.e. forward), ``beta`` (``stroke_plane``) tilts
the stroke plane so that the downstroke moves down and forward.

Because LE and TE have zero camber height, the chord line of a station runs
along ``R e_c(theta(s))`` exactly; the truth `WingScene.incidence` (angle of
that chord line to the horizontal plane, positive when the leading edge is
higher) is therefore analytic.

Kinematics (angles in degrees; ``psi`` the wingbeat phase, 0 at the bottom
of the stroke, the start of the upstroke, as the paper's ``t_hat = psi/2pi``;
``psi = 2 pi (frame / wingbeat_frames + start_phase) + m_phase``)::

    phi   = stroke_mean + m_mean - stroke_amplitude (1 + m_amp) cos psi
    dev   = deviation_amplitude (1 + m_dev) sin 2 psi                   (figure of eight)
    pitch = pitch_mean + m_pitch + pitch_amplitude sin(psi + 0.15 pi)   (supinated upstroke)
    twist = twist_amplitude (1 + m_twist) sin(psi + 0.1 pi)      (+ upstroke, - downstroke)
    kappa = (camber_mean + camber_amplitude cos(psi - 1.8 pi)) (1 + m_camber)
            * (1 - (1 - camber_tip_ratio) s / L)

Beat-to-beat variation: the ``m_*`` are small, smooth, seeded modulations
(each two sinusoids of 0.15-0.6 cycles per wingbeat; at ``variation = 1``
about 0.12 rad of phase, 4% of stroke amplitude, 2 deg of mean stroke and
pitch, 8-15% of twist, camber and deviation), so that no two beats are
identical but every signal stays analytic and band-limited (the paper's
150 Hz Butterworth filter passes it untouched at ~20 Hz flapping).
``variation = 0`` gives a strictly periodic wing.

This module is pure numpy: it does not render images (see
`wingdigitizer.synthetic.scene_render`) or write files (see
`wingdigitizer.synthetic.demo`).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from functools import cached_property

import numpy as np

from wingdigitizer.errors import InputError

__all__ = ["WingScene", "WingTruth", "Ellipsoid", "DEFAULT_BODY"]

_E_S = np.array([0.0, -1.0, 0.0])  # spanwise axis at rest (right wing: towards -y)
_FD_STEP = 1e-4  # mm, finite-difference step for surface tangents


@dataclass(frozen=True)
class Ellipsoid:
    """An axis-aligned ellipsoid, part of the insect's body.

    Attributes
    ----------
    centre : tuple of 3 float
        mm, object frame.
    semi_axes : tuple of 3 float
        Semi-axes along x, y, z, mm.
    """

    centre: tuple[float, float, float]
    semi_axes: tuple[float, float, float]


#: The locust's body for context and occlusion: thorax+abdomen and head (x forward).
DEFAULT_BODY: tuple[Ellipsoid, ...] = (
    Ellipsoid((-10.0, 0.0, -1.0), (26.0, 5.0, 5.5)),
    Ellipsoid((17.0, 0.0, 1.0), (5.0, 4.5, 5.0)),
)

# Seeded modulation channels: name -> relative size at variation = 1.
_MODULATION = {
    "phase": 0.12,  # rad
    "stroke_amplitude": 0.04,  # fraction
    "stroke_mean": 2.0,  # deg
    "deviation": 0.15,  # fraction
    "pitch_mean": 2.0,  # deg
    "twist": 0.08,  # fraction
    "camber": 0.10,  # fraction
}


@dataclass(frozen=True)
class WingTruth:
    """The exact state of the scene at a set of frames.

    ``F`` frames, ``K`` spanwise stations, ``N`` markers, ``P`` outline points.

    Attributes
    ----------
    frames : ndarray (F,)
        Frame numbers (float; fractional frames are allowed).
    time : ndarray (F,)
        s, ``frames / fps``.
    beat_phase : ndarray (F,)
        Wingbeat phase in beats (``psi / 2 pi``, ``start_phase`` at frame 0 but for the
        modulation); its fractional part is the paper's ``t_hat``
        (0 = start of the upstroke, the wing at the bottom of its stroke).
    stroke, deviation, pitch, twist : ndarray (F,)
        deg. ``pitch`` is the section pitch at the root; ``twist`` the section pitch at the tip
        minus that at the root (about the pitch axis, positive = tip more nose-up).
    stations : ndarray (K,)
        Spanwise stations ``s``, mm.
    incidence : ndarray (F, K)
        deg, angle between the chord line of each station (LE to TE at constant ``s``) and the
        horizontal plane, positive when the leading edge is higher.
    section_pitch : ndarray (F, K)
        deg, rotation of each station about the pitch axis (``pitch + twist s / span``).
    camber : ndarray (F, K)
        Camber ratio (largest deviation from the chord line / chord length) of each station.
    chord : ndarray (K,)
        Chord length of each station, mm.
    marker_names : ndarray (N,) of str
    marker_wing : ndarray (N, 2)
        Wing coordinates (s, c) of the marker centres, mm.
    markers : ndarray (F, N, 3)
        Marker centres, mm, object frame.
    marker_normals : ndarray (F, N, 3)
        Unit dorsal surface normals at the markers.
    marker_tangents : ndarray (F, N, 2, 3)
        Unit surface tangents at the markers: spanwise, and chordwise (orthogonal to it).
    tip_wing : ndarray (2,)
        Wing coordinates of the tip, mm.
    tip : ndarray (F, 3)
        The wing tip, mm.
    outline_wing : ndarray (P, 2)
        Wing coordinates of the sampled closed outline (first point not repeated), mm.
    outline : ndarray (F, P, 3)
        The outline, mm.
    """

    frames: np.ndarray
    time: np.ndarray
    beat_phase: np.ndarray
    stroke: np.ndarray
    deviation: np.ndarray
    pitch: np.ndarray
    twist: np.ndarray
    stations: np.ndarray
    incidence: np.ndarray
    section_pitch: np.ndarray
    camber: np.ndarray
    chord: np.ndarray
    marker_names: np.ndarray
    marker_wing: np.ndarray
    markers: np.ndarray
    marker_normals: np.ndarray
    marker_tangents: np.ndarray
    tip_wing: np.ndarray
    tip: np.ndarray
    outline_wing: np.ndarray
    outline: np.ndarray

    def as_dict(self) -> dict[str, np.ndarray]:
        """All fields as a plain dict (for `numpy.savez`)."""
        return {k: np.asarray(v) for k, v in asdict(self).items()}


def _rot_x(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2
    )


def _rot_y(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2
    )


def _rot_z(a: np.ndarray) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack(
        [np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2
    )


@dataclass(frozen=True)
class WingScene:
    """A flapping right hindwing with known truth (all lengths mm, angles deg).

    Parameters
    ----------
    fps : float
        Frame rate, frames/s (the paper's locust recordings: 974).
    wingbeat_frames : float
        Mean wingbeat period in frames (50 -> 19.5 Hz at 974 fps).
    n_beats : float
        Wingbeats in the sequence; sets `n_frames` unless that is given.
    n_frames : int, optional
        Number of frames; default ``round(n_beats * wingbeat_frames)``.
    seed : int
        Seed of the beat-to-beat variation (and of the image noise of the renderer).
    variation : float
        Scale of the beat-to-beat variation (0 = strictly periodic, 1 = default size).
    start_phase : float
        Wingbeat phase of frame 0 in beats (0 = bottom of the stroke, start of the upstroke;
        0.5 ~ top of the stroke).
    span, root_chord, root_narrowing, leading_edge_offset, tip_chord_offset : float
        Planform: span ``L``; chord of the fan near the root (before the narrowing at the wing
        base); relative narrowing of the fan at the base; how far the leading edge lies ahead
        of the pitch axis at the root; chordwise position ``c_tip`` of the tip.
    hinge : tuple of 3 float
        The wing root on the pitch axis (``s = c = 0``), object frame.
    stroke_amplitude, stroke_mean, stroke_plane : float
        Stroke angle amplitude and mean; tilt ``beta`` of the stroke plane about y.
    deviation_amplitude : float
        Amplitude of the (twice-per-beat) deviation from the stroke plane.
    pitch_mean, pitch_amplitude : float
        Section pitch at the root: mean and amplitude over the beat.
    twist_amplitude : float
        Largest tip-minus-root section pitch (linear spanwise twist).
    camber_mean, camber_amplitude, camber_tip_ratio : float
        Camber ratio at the root (mean and amplitude over the beat), and its value at the tip
        relative to the root.
    marker_diameter : float
        Diameter of the painted dots.
    body : tuple of Ellipsoid
        The insect's body (rendered dark; occludes the wing in silhouette).
    """

    fps: float = 974.0
    wingbeat_frames: float = 50.0
    n_beats: float = 3
    n_frames: int | None = None
    seed: int = 0
    variation: float = 1.0
    start_phase: float = 0.0
    span: float = 45.0
    root_chord: float = 24.0
    root_narrowing: float = 0.6
    leading_edge_offset: float = 1.0
    tip_chord_offset: float = 4.0
    hinge: tuple[float, float, float] = (0.0, -8.0, 0.0)
    stroke_amplitude: float = 50.0
    stroke_mean: float = 5.0
    stroke_plane: float = -20.0
    deviation_amplitude: float = 5.0
    pitch_mean: float = 20.0
    pitch_amplitude: float = 25.0
    twist_amplitude: float = 20.0
    camber_mean: float = 0.05
    camber_amplitude: float = 0.03
    camber_tip_ratio: float = 0.5
    marker_diameter: float = 1.0
    body: tuple[Ellipsoid, ...] = field(default=DEFAULT_BODY)

    def __post_init__(self) -> None:
        if not (
            self.fps > 0 and self.wingbeat_frames > 1 and self.span > 0 and self.root_chord > 0
        ):
            raise InputError("WingScene: fps, wingbeat_frames, span and root_chord must be > 0")
        n = self.n_frames
        if n is None:
            n = int(round(self.n_beats * self.wingbeat_frames))
        if int(n) < 1:
            raise InputError(f"WingScene: n_frames must be >= 1, got {n}")
        object.__setattr__(self, "n_frames", int(n))
        object.__setattr__(self, "hinge", tuple(float(v) for v in self.hinge))
        object.__setattr__(
            self, "body", tuple(b if isinstance(b, Ellipsoid) else Ellipsoid(*b) for b in self.body)
        )

    # ----------------------------------------------------------------- basics
    @property
    def frequency(self) -> float:
        """Mean wingbeat frequency, Hz."""
        return self.fps / self.wingbeat_frames

    @property
    def frames(self) -> np.ndarray:
        """Frame numbers 0 .. n_frames-1 (float), shape (n_frames,)."""
        return np.arange(self.n_frames, dtype=float)

    def frame_at(self, time) -> np.ndarray:
        """Frame numbers (float) of times in s, any shape: ``time * fps``."""
        return np.asarray(time, dtype=float) * self.fps

    def to_dict(self) -> dict:
        """The parameters as plain JSON-ready values (for manifests)."""
        d = asdict(self)
        d["body"] = [[list(b.centre), list(b.semi_axes)] for b in self.body]
        d["hinge"] = list(self.hinge)
        return d

    @cached_property
    def _modulation(self) -> dict[str, tuple[np.ndarray, np.ndarray, np.ndarray]]:
        """Seeded (amplitudes, rates in cycles/beat, phases) per modulation channel."""
        rng = np.random.default_rng([int(self.seed), 0x57A6])
        out = {}
        for name, size in _MODULATION.items():
            amps = size * self.variation * np.array([0.6, 0.4]) * rng.choice([-1.0, 1.0], 2)
            rates = rng.uniform(0.15, 0.6, 2)
            phases = rng.uniform(0.0, 2 * np.pi, 2)
            out[name] = (amps, rates, phases)
        return out

    def _mod(self, name: str, frames: np.ndarray) -> np.ndarray:
        amps, rates, phases = self._modulation[name]
        beats = frames[..., None] / self.wingbeat_frames
        return np.sum(amps * np.sin(2 * np.pi * rates * beats + phases), -1)

    # ------------------------------------------------------------- kinematics
    def phase(self, frames) -> np.ndarray:
        """Wingbeat phase ``psi`` (rad), any shape; 0 = bottom of the stroke (upstroke starts)."""
        f = np.asarray(frames, dtype=float)
        return 2 * np.pi * (f / self.wingbeat_frames + self.start_phase) + self._mod("phase", f)

    def kinematics(self, frames) -> dict[str, np.ndarray]:
        """Angles of the wing at ``frames`` (any shape; fractional frames allowed).

        Returns
        -------
        dict of ndarray, each of the shape of ``frames``
            ``psi`` (rad), ``stroke``, ``deviation``, ``pitch`` (root section pitch),
            ``twist`` (tip minus root section pitch), all deg, and ``camber_root`` (ratio).
        """
        f = np.asarray(frames, dtype=float)
        psi = self.phase(f)
        amp = self.stroke_amplitude * (1 + self._mod("stroke_amplitude", f))
        stroke = self.stroke_mean + self._mod("stroke_mean", f) - amp * np.cos(psi)
        dev = self.deviation_amplitude * (1 + self._mod("deviation", f)) * np.sin(2 * psi)
        pitch = (
            self.pitch_mean
            + self._mod("pitch_mean", f)
            + self.pitch_amplitude * np.sin(psi + 0.15 * np.pi)
        )
        twist = self.twist_amplitude * (1 + self._mod("twist", f)) * np.sin(psi + 0.1 * np.pi)
        camber = (self.camber_mean + self.camber_amplitude * np.cos(psi - 1.8 * np.pi)) * (
            1 + self._mod("camber", f)
        )
        return {
            "psi": psi,
            "stroke": stroke,
            "deviation": dev,
            "pitch": pitch,
            "twist": twist,
            "camber_root": camber,
        }

    def rotation(self, frames) -> np.ndarray:
        """Wing rotation ``R(t)`` (..., 3, 3) taking rest-frame wing vectors to the object frame."""
        k = self.kinematics(frames)
        return self._rotation(k)

    def _rotation(self, k: dict[str, np.ndarray]) -> np.ndarray:
        beta = np.full(k["stroke"].shape, np.radians(self.stroke_plane))
        return (
            _rot_y(beta)
            @ _rot_x(-np.radians(k["stroke"]))
            @ _rot_z(np.radians(k["deviation"]))
            @ _rot_y(-beta)
        )

    # --------------------------------------------------------------- planform
    @property
    def c_le0(self) -> float:
        """Chordwise position of the leading edge at the root, mm."""
        return -float(self.leading_edge_offset)

    @property
    def c_te0(self) -> float:
        """Chordwise position of the trailing edge at the root (s = 0), mm."""
        return float(self.trailing_edge(0.0))

    @property
    def tip_wing(self) -> np.ndarray:
        """Wing coordinates (s, c) of the tip, (2,) mm."""
        return np.array([float(self.span), float(self.tip_chord_offset)])

    def leading_edge(self, s) -> np.ndarray:
        """``c_le(s)``, mm, any shape (``s`` clipped to [0, span])."""
        u = np.clip(np.asarray(s, dtype=float) / self.span, 0.0, 1.0)
        ct = self.tip_chord_offset
        return ct - (ct - self.c_le0) * (1.0 - u**4) ** 0.25

    def trailing_edge(self, s) -> np.ndarray:
        """``c_te(s)``, mm, any shape (``s`` clipped to [0, span])."""
        u = np.clip(np.asarray(s, dtype=float) / self.span, 0.0, 1.0)
        ct = self.tip_chord_offset
        fan = self.c_le0 + self.root_chord
        base = 1.0 - self.root_narrowing * np.exp(-((u / 0.12) ** 2))
        return ct + (fan - ct) * np.sqrt(1.0 - u**2) * base

    def chord(self, s) -> np.ndarray:
        """Chord length ``c_te(s) - c_le(s)``, mm, any shape."""
        return self.trailing_edge(s) - self.leading_edge(s)

    def contains(self, s, c) -> np.ndarray:
        """Whether wing coordinates lie on the wing (inside the outline), bool, broadcast shape."""
        s, c = np.broadcast_arrays(np.asarray(s, float), np.asarray(c, float))
        return (
            (s >= 0) & (s <= self.span) & (c >= self.leading_edge(s)) & (c <= self.trailing_edge(s))
        )

    def outline_wing(self, n: int = 240) -> np.ndarray:
        """The closed outline sampled at ``n`` points evenly spaced in arc length, (n, 2) mm.

        Starts at the leading edge of the root and runs along the leading edge to the tip, back
        along the trailing edge, and along the root edge; the first point is not repeated. The
        tip ``(span, c_tip)`` is always one of the samples.
        """
        u = np.linspace(0.0, np.pi / 2, 4001)
        s_up = self.span * np.sin(u)
        le = np.stack([s_up, self.leading_edge(s_up)], -1)
        te = np.stack([s_up, self.trailing_edge(s_up)], -1)[::-1]
        root = np.stack([np.zeros(200), np.linspace(self.c_te0, self.c_le0, 200)], -1)
        curve = np.concatenate([le, te[1:], root[1:]])  # ends at the start point
        seg = np.linalg.norm(np.diff(curve, axis=0), axis=1)
        arc = np.concatenate([[0.0], np.cumsum(seg)])
        i_tip = len(le) - 1
        # Put the tip exactly on a sample: split n between the two arcs.
        n_a = int(round(n * arc[i_tip] / arc[-1]))
        ta = np.linspace(0.0, arc[i_tip], n_a, endpoint=False)
        tb = np.linspace(arc[i_tip], arc[-1], n - n_a, endpoint=False)
        t = np.concatenate([ta, tb])
        pts = np.stack([np.interp(t, arc, curve[:, 0]), np.interp(t, arc, curve[:, 1])], -1)
        pts[n_a] = self.tip_wing
        return pts

    @cached_property
    def marker_wing(self) -> np.ndarray:
        """Wing coordinates (s, c) of the 30 marker centres, (30, 2) mm.

        Six spanwise rows (6, 6, 5, 5, 4, 4 dots) spread over the chord, with a fixed
        hand-painted jitter; every dot is at least ~1.9 mm from the outline.
        """
        rng = np.random.default_rng(20090131)  # fixed layout, independent of `seed`
        rows = [(0.14, 6), (0.28, 6), (0.42, 5), (0.56, 5), (0.70, 4), (0.84, 4)]
        out = []
        for r, (frac, n) in enumerate(rows):
            s = frac * self.span
            le, te = float(self.leading_edge(s)), float(self.trailing_edge(s))
            margin = 2.2 * self.marker_diameter
            xi = (np.arange(n) + 0.5 + (0.25 if r % 2 else -0.1)) / (n + 0.15)
            xi = np.clip(xi, 0.0, 1.0)
            c = le + margin + xi * (te - le - 2 * margin)
            s_j = s + rng.uniform(-0.4, 0.4, n)
            c_j = c + rng.uniform(-0.3, 0.3, n)
            out.append(np.stack([s_j, c_j], -1))
        return np.concatenate(out)

    def veins_wing(self, n: int = 40) -> list[np.ndarray]:
        """Wing coordinates of the drawn veins (besides the outline): a list of (n, 2) mm.

        Two longitudinal veins behind the leading edge (at 18% and 35% of the local chord,
        root to 92% span) and seven fan veins radiating from near the wing base to the
        trailing edge. They are for the images' looks; nothing is measured on them.
        """
        out = []
        s = np.linspace(0.02, 0.92, n) * self.span
        le, te = self.leading_edge(s), self.trailing_edge(s)
        for xi in (0.18, 0.35):
            out.append(np.stack([s, le + xi * (te - le)], -1))
        s0 = 0.02 * self.span
        c0 = float(self.leading_edge(s0) + 0.45 * self.chord(s0))
        u = np.linspace(0.0, 1.0, n)[:, None]
        for f in (0.06, 0.13, 0.21, 0.30, 0.41, 0.54, 0.69):
            s1 = f * self.span
            end = np.array([s1, float(self.trailing_edge(s1))])
            out.append(np.array([s0, c0]) * (1 - u) + end * u)
        return out

    @property
    def marker_names(self) -> tuple[str, ...]:
        """``("m01", ..., "m30")``."""
        return tuple(f"m{i + 1:02d}" for i in range(len(self.marker_wing)))

    # ---------------------------------------------------------------- surface
    def section_pitch(self, frames, s) -> np.ndarray:
        """Section pitch ``pitch + twist * s / span`` (deg), broadcast shape of frames and s."""
        k = self.kinematics(frames)
        return k["pitch"] + k["twist"] * np.asarray(s, float) / self.span

    def camber(self, frames, s) -> np.ndarray:
        """Camber ratio of the station ``s`` at ``frames``, broadcast shape."""
        k = self.kinematics(frames)
        return k["camber_root"] * self._camber_profile(np.asarray(s, float))

    def _camber_profile(self, s: np.ndarray) -> np.ndarray:
        u = np.clip(s / self.span, 0.0, 1.0)
        return 1.0 - (1.0 - self.camber_tip_ratio) * u

    def wing_surface(self, frames, s, c) -> np.ndarray:
        """Object-frame position of wing points, mm.

        Parameters
        ----------
        frames : array_like
            Frame numbers (fractional allowed); broadcast against ``s`` and ``c``.
        s, c : array_like
            Wing coordinates, mm (points off the planform are extrapolated smoothly).

        Returns
        -------
        ndarray of shape (*broadcast(frames, s, c).shape, 3), mm
        """
        f, s, c = np.broadcast_arrays(
            np.asarray(frames, float), np.asarray(s, float), np.asarray(c, float)
        )
        k = self.kinematics(f)
        return self._surface(k, s, c)

    def _local(self, k, s, c) -> np.ndarray:
        """Rest-frame (hinge-relative) wing points before the rotation R(t), (..., 3)."""
        theta = np.radians(k["pitch"] + k["twist"] * s / self.span)
        le, te = self.leading_edge(s), self.trailing_edge(s)
        chord = np.maximum(te - le, 1e-9)
        kappa = k["camber_root"] * self._camber_profile(s)
        h = 4.0 * kappa * (c - le) * (te - c) / chord
        ct, st = np.cos(theta), np.sin(theta)
        x = -c * ct - h * st
        z = -c * st + h * ct
        return np.stack([x, -s, z], -1)

    def _surface(self, k, s, c) -> np.ndarray:
        R = self._rotation(k)
        loc = self._local(k, s, c)
        return np.asarray(self.hinge) + np.einsum("...ij,...j->...i", R, loc)

    def surface_frame(self, frames, s, c) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Surface points with an orthonormal tangent frame.

        Returns
        -------
        X : ndarray (..., 3), mm
        e1 : ndarray (..., 3)
            Unit tangent along increasing ``s`` (spanwise).
        e2 : ndarray (..., 3)
            Unit tangent perpendicular to ``e1``, towards increasing ``c`` (chordwise).
        n : ndarray (..., 3)
            Unit dorsal normal (``+z`` for the wing at rest), ``e2 x e1``.
        """
        f, s, c = np.broadcast_arrays(
            np.asarray(frames, float), np.asarray(s, float), np.asarray(c, float)
        )
        k = self.kinematics(f)
        h = _FD_STEP
        X = self._surface(k, s, c)
        ds = (self._surface(k, s + h, c) - self._surface(k, s - h, c)) / (2 * h)
        dc = (self._surface(k, s, c + h) - self._surface(k, s, c - h)) / (2 * h)
        e1 = ds / np.linalg.norm(ds, axis=-1, keepdims=True)
        dc = dc - np.sum(dc * e1, -1, keepdims=True) * e1
        e2 = dc / np.linalg.norm(dc, axis=-1, keepdims=True)
        n = np.cross(e2, e1)
        return X, e1, e2, n

    # ------------------------------------------------------------------ truth
    def chord_line(self, frames, s) -> tuple[np.ndarray, np.ndarray]:
        """Leading- and trailing-edge points of the stations ``s``: two arrays (..., 3) mm."""
        f, s = np.broadcast_arrays(np.asarray(frames, float), np.asarray(s, float))
        k = self.kinematics(f)
        return (
            self._surface(k, s, self.leading_edge(s)),
            self._surface(k, s, self.trailing_edge(s)),
        )

    def incidence(self, frames, s) -> np.ndarray:
        """Angle of incidence of the stations ``s`` (deg), analytic; broadcast shape.

        The angle between the chord line (joining the leading and trailing edge at constant
        ``s``) and the horizontal plane, positive when the leading edge is above the trailing
        edge: ``asin(u_z)`` for ``u = -R(t) e_c(theta(s))``, the unit chord direction from
        trailing to leading edge. Range [-90, 90].
        """
        f, s = np.broadcast_arrays(np.asarray(frames, float), np.asarray(s, float))
        k = self.kinematics(f)
        theta = np.radians(k["pitch"] + k["twist"] * s / self.span)
        e_c = np.stack([-np.cos(theta), np.zeros_like(theta), -np.sin(theta)], -1)
        u = -np.einsum("...ij,...j->...i", self._rotation(k), e_c)
        return np.degrees(np.arcsin(np.clip(u[..., 2], -1.0, 1.0)))

    def markers(self, frames) -> np.ndarray:
        """Marker centres (*frames.shape, 30, 3), mm."""
        f = np.asarray(frames, float)[..., None]
        m = self.marker_wing
        return self.wing_surface(f, m[:, 0], m[:, 1])

    def tip(self, frames) -> np.ndarray:
        """The wing tip (*frames.shape, 3), mm."""
        t = self.tip_wing
        return self.wing_surface(frames, t[0], t[1])

    def outline(self, frames, n: int = 240) -> np.ndarray:
        """The sampled outline (*frames.shape, n, 3), mm (see `outline_wing`)."""
        o = self.outline_wing(n)
        return self.wing_surface(np.asarray(frames, float)[..., None], o[:, 0], o[:, 1])

    def stations(self, k: int = 10) -> np.ndarray:
        """``k`` evenly spaced spanwise stations from 5% to 95% of the span, (k,) mm."""
        return np.linspace(0.05, 0.95, k) * self.span

    def truth(self, frames=None, *, stations=None, n_outline: int = 240) -> WingTruth:
        """Everything known about the wing at ``frames`` (default: all frames).

        Parameters
        ----------
        frames : array_like of shape (F,), optional
        stations : array_like of shape (K,), optional
            Spanwise stations for incidence, section pitch and camber; default `stations` (10).
        n_outline : int
            Outline samples ``P``.
        """
        f = self.frames if frames is None else np.atleast_1d(np.asarray(frames, float))
        st = self.stations() if stations is None else np.atleast_1d(np.asarray(stations, float))
        k = self.kinematics(f)
        m = self.marker_wing
        _, e1, e2, normals = self.surface_frame(f[:, None], m[:, 0], m[:, 1])
        ff, ss = np.broadcast_arrays(f[:, None], st[None, :])
        return WingTruth(
            frames=f,
            time=f / self.fps,
            beat_phase=k["psi"] / (2 * np.pi),
            stroke=k["stroke"],
            deviation=k["deviation"],
            pitch=k["pitch"],
            twist=k["twist"],
            stations=st,
            incidence=self.incidence(ff, ss),
            section_pitch=self.section_pitch(ff, ss),
            camber=self.camber(ff, ss),
            chord=self.chord(st),
            marker_names=np.array(self.marker_names),
            marker_wing=m.copy(),
            markers=self.markers(f),
            marker_normals=normals,
            marker_tangents=np.stack([e1, e2], -2),
            tip_wing=self.tip_wing,
            tip=self.tip(f),
            outline_wing=self.outline_wing(n_outline),
            outline=self.outline(f, n_outline),
        )
