"""The flight corpus: rendered multi-camera wingbeat sequences that differ the way recordings do.

Tracking, outline and analysis code is tested and benchmarked on these, not only on the demo.
Each named sequence (`names`, `spec`) combines a wing, a flight and an imaging condition:

====================  ===========================================  ==============  ==========================================
name                  wing (features tracked)                      flight          imaging
====================  ===========================================  ==============  ==========================================
locust_marked         locust hindwing, 30 painted spots            tethered,       back-lit, lens-distorted rig (locust_rig),
                                                                   amplitude       sensor noise 1.5
                                                                   +-10%, stroke
                                                                   plane +-4 deg
forewing_patches      unmarked forewing, 20 pigment patches        tethered        front-lit, noise 2.0, motion blur
                                                                                   (0.12-frame exposure: mid-stroke)
hoverfly_junctions    hoverfly-like, 14 spots at vein junctions,   free flight     back-lit, 4 x 1024 x 1024 at 5000 fps,
                      no markers (real size: 11 mm span)                           noise 1.5
fly_bare_edge         fly-like, bare membrane margin (no           free flight,    back-lit, noise 3.0, 2 of 4 cameras
                      marginal vein), 10 junction spots            amplitude       (cam3, cam4) near edge-on for part of
                                                                   +-10%, plane    the stroke
                                                                   +-5 deg
le_veins              two veins parallel to the leading edge       tethered,       front-lit, noise 2.5, motion blur
                      0.45 and 0.9 mm inside it, 12 junction       stroke plane
                      spots                                        +-5 deg
====================  ===========================================  ==============  ==========================================

Each is 3 wingbeats of 50 frames (150 frames) at full size; the first beat (frames 0:50) is
the *reference beat* a corpus project has digitized. ``seed`` (default 0, the tests' seed)
draws a new sequence of the same kind: the beat-to-beat modulations, the body's drift, the
start phase, the features' layout and the sensor noise change; the kind does not.

Python::

    from wingdigitizer.synthetic import corpus
    corpus.names()                                   # the sequence names
    seq = corpus.render("hoverfly_junctions")        # in memory; scale=0.5, frames=60 for tests
    seq.get_camera(0, 10)                            # an image (H, W) uint8
    seq.truth["points_uv"], seq.truth["points_visible"]   # (C, F, N, 2), (C, F, N)
    session = corpus.make_session(seq)               # reference beat + tip (+ body) digitized
    seq = corpus.render("fly_bare_edge", "out/fly", seed=3)   # PNGs, truth.npz, a project
    seq.project                                      # out/fly/sequence.wdproj

Command line (`wingdigitizer.cli.corpus`; ``python -m wingdigitizer.synthetic.corpus`` takes
the same options)::

    wingdigitizer corpus --list
    wingdigitizer corpus --render NAME --out DIR [--seed S] [--scale X] [--frames N] [--force]

A folder written by `render` holds ``manifest.json`` (written last: the folder is complete),
``cam1/ .. camK/frame_000000.png ...``, ``calibration.json``, ``truth.npz`` (`load_truth`;
keys of `~wingdigitizer.synthetic.corpus_scene.observe_flight` plus ``spec_json``,
``scene_json``, ``fps``, ``reference``) and ``sequence.wdproj`` (`make_project`: the features
of the reference beat, the tip in every frame and the body points in every frame "clicked" as
truth + 0.3 px of seeded Gaussian noise, provenance manual; also the root and edge points in
every frame, for the analysis) and ``wing.json`` (`analysis_wing`: its wing definition, with
the paper's three body points), so that::

    wingdigitizer track DIR/sequence.wdproj --reference 0:50 --guide tip
    wingdigitizer analyze DIR/sequence.wdproj --wing DIR/wing.json -o results.h5 \
        --body-csv body.csv

run on it. A later `render` with the same parameters finds the folder complete and only
loads it (``force=True`` renders again).
"""

from __future__ import annotations

import concurrent.futures as cf
import json
import os
import re
import sys
import time
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import cv2
import numpy as np

from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.synthetic.corpus_scene import (
    BODY_POINT_NAMES,
    Feature,
    FlightRenderer,
    FlightScene,
    FlightStyle,
    observe_flight,
)
from wingdigitizer.synthetic.rigs import _cam, locust_rig
from wingdigitizer.synthetic.sequences import scaled_rig
from wingdigitizer.synthetic.wing import DEFAULT_BODY, Ellipsoid, WingScene

__all__ = [
    "CORPUS_VERSION",
    "SequenceSpec",
    "CorpusSequence",
    "names",
    "spec",
    "render",
    "render_spec",
    "load",
    "load_truth",
    "make_session",
    "make_project",
    "analysis_wing",
    "edge_layout",
    "main",
    "truth_errors",
]

#: Bump when scenes, rendering or the layout change: old folders are rendered again.
CORPUS_VERSION = 4
# 2: the paper's body points, the edges, wing.json (issue 23); 3: the front-lit wing drawn
# over the body where it is in front of it (version 2 painted the body over everything, where
# the truth says only a body in front of a point hides it; issue 21), and the membrane
# ending at the outline as drawn, not at the mesh's chords (issue 22); 4: the front-lit wing's
# margin in front of the body drawn over it too (version 3 drew only the mesh's triangles
# there: the marginal vein's outer half and the membrane beyond the chords were hidden; issue 22).
FORMAT_NAME = "wingdigitizer-corpus"
FRAME_PATTERN = "frame_{:06d}.png"
PROJECT_NAME = "sequence.wdproj"
WING_NAME = "wing.json"
CLICK_NOISE_PX = 0.3
_FRAME_RE = re.compile(r"^frame_\d{6}\.png$")
_PNG_PARAMS = [
    cv2.IMWRITE_PNG_COMPRESSION,
    1,
    cv2.IMWRITE_PNG_STRATEGY,
    cv2.IMWRITE_PNG_STRATEGY_HUFFMAN_ONLY,
]


# ====================================================================== specs
@dataclass(frozen=True)
class SequenceSpec:
    """What a corpus sequence is (see the module docstring's table).

    Attributes
    ----------
    name, description : str
    wing : str
        "locust_marked", "forewing_patches", "hoverfly_junctions", "fly_bare_edge", "le_veins".
    length_scale : float
        Real size relative to the locust-sized model (0.25: an 11 mm hoverfly wing); the rig
        scales with it, so images look the same size.
    rig : str
        "locust", "locust_distorted", "freeflight" (4 x 1024 x 1024), "edge_on".
    lighting : str
        "backlit" or "frontlit".
    free_flight : bool
    n_beats, wingbeat_frames, fps, start_phase : float
    variation : float
        `WingScene` beat-to-beat modulation scale (phase, amplitude, pitch, twist, camber).
    amplitude_variation, stroke_plane_variation : float
        Extra peak beat-to-beat change of the stroke amplitude (fraction) and plane (deg).
    body_drift, body_yaw_rate, body_pitch_rate : float
        Free flight: mm (real size) and deg per 100 frames.
    noise_sigma, blur : float
        Sensor noise (grey levels), motion-blur exposure (frames).
    reference : (int, int)
        The reference beat a corpus project has digitized.
    seed : int
    """

    name: str
    description: str
    wing: str
    length_scale: float = 1.0
    rig: str = "locust"
    lighting: str = "backlit"
    free_flight: bool = False
    n_beats: float = 3
    wingbeat_frames: float = 50
    fps: float = 974.0
    start_phase: float = 0.68
    variation: float = 1.0
    amplitude_variation: float = 0.0
    stroke_plane_variation: float = 0.0
    body_drift: float = 0.0
    body_yaw_rate: float = 0.0
    body_pitch_rate: float = 0.0
    noise_sigma: float = 1.5
    blur: float = 0.0
    reference: tuple[int, int] = (0, 50)
    seed: int = 0

    @property
    def n_frames(self) -> int:
        return int(round(self.n_beats * self.wingbeat_frames))


_SPECS: dict[str, SequenceSpec] = {
    s.name: s
    for s in (
        SequenceSpec(
            "locust_marked",
            "marked locust hindwing, tethered, back-lit, lens-distorted "
            "rig, beat-to-beat amplitude +-10% and stroke plane +-4 deg",
            wing="locust_marked",
            rig="locust_distorted",
            amplitude_variation=0.10,
            stroke_plane_variation=4.0,
            noise_sigma=1.5,
        ),
        SequenceSpec(
            "forewing_patches",
            "unmarked forewing with pigment patches, tethered, "
            "front-lit, sensor noise 2, motion blur at mid-stroke",
            wing="forewing_patches",
            rig="locust",
            lighting="frontlit",
            noise_sigma=2.0,
            blur=0.12,
            amplitude_variation=0.05,
        ),
        SequenceSpec(
            "hoverfly_junctions",
            "hoverfly-like wing, natural spots at vein junctions, "
            "free flight (drift, yaw, pitch), back-lit, 4 x 1024 x 1024 at 5000 fps",
            wing="hoverfly_junctions",
            length_scale=0.25,
            rig="freeflight",
            free_flight=True,
            fps=5000.0,
            amplitude_variation=0.06,
            body_drift=3.0,
            body_yaw_rate=4.0,
            body_pitch_rate=3.0,
            noise_sigma=1.5,
        ),
        SequenceSpec(
            "fly_bare_edge",
            "fly-like wing with a bare membrane margin, free flight, "
            "back-lit, sensor noise 3, two cameras near edge-on for part of the stroke",
            wing="fly_bare_edge",
            length_scale=0.25,
            rig="edge_on",
            free_flight=True,
            fps=7500.0,
            amplitude_variation=0.10,
            stroke_plane_variation=5.0,
            body_drift=2.0,
            body_yaw_rate=3.0,
            body_pitch_rate=3.0,
            noise_sigma=3.0,
        ),
        SequenceSpec(
            "le_veins",
            "veins parallel to the leading edge a few px inside it, tethered, "
            "front-lit, sensor noise 2.5, motion blur, stroke plane +-5 deg",
            wing="le_veins",
            rig="locust",
            lighting="frontlit",
            noise_sigma=2.5,
            blur=0.1,
            stroke_plane_variation=5.0,
            amplitude_variation=0.05,
        ),
    )
}


def names() -> list[str]:
    """The corpus's sequence names, in table order."""
    return list(_SPECS)


def spec(name: str, seed: int = 0, **changes) -> SequenceSpec:
    """The `SequenceSpec` of a named sequence, drawn with ``seed``; ``changes`` replace fields
    (e.g. ``n_beats=2``, ``wingbeat_frames=30``)."""
    if isinstance(name, SequenceSpec):
        base = name
    else:
        if name not in _SPECS:
            raise InputError(
                f"unknown corpus sequence {name!r}; the corpus has {', '.join(_SPECS)}"
            )
        base = _SPECS[name]
    out = replace(base, seed=int(seed), **changes)
    if out.lighting not in ("backlit", "frontlit"):
        raise InputError(f"lighting must be backlit or frontlit, not {out.lighting!r}")
    return out


# ====================================================================== wings
def _long_vein(w: WingScene, xi: float, s0: float, s1: float, n: int = 30) -> np.ndarray:
    """A longitudinal vein at the fraction ``xi`` of the local chord, spans s0..s1 (fractions)."""
    s = np.linspace(s0, s1, n) * w.span
    le, te = w.leading_edge(s), w.trailing_edge(s)
    return np.stack([s, le + xi * (te - le)], -1)


def _at(w: WingScene, s_frac: float, xi: float) -> tuple[float, float]:
    s = s_frac * w.span
    le, te = float(w.leading_edge(s)), float(w.trailing_edge(s))
    return s, le + xi * (te - le)


def _junction_wing(
    w: WingScene,
    longs: list[tuple[float, float, float]],
    cross: list[tuple[float, int, int]],
    rng,
    prefix: str,
    radius: float,
    transmittance: float,
    jitter: float,
):
    """Veins (longitudinal ones, cross veins between them) and a spot at every cross vein's end.

    ``longs``: (xi, s0, s1) per longitudinal vein; ``cross``: (s fraction, i, j) per cross vein
    joining longitudinal veins i and j. ``jitter`` moves each cross vein's span (fraction).
    """
    veins = [_long_vein(w, *lv) for lv in longs]
    feats, k = [], 0
    for s_frac, i, j in cross:
        sf = s_frac + rng.uniform(-jitter, jitter)
        a, b = _at(w, sf, longs[i][0]), _at(w, sf + 0.02, longs[j][0])
        veins.append(np.array([a, b]))
        for p in (a, b):
            k += 1
            feats.append(
                Feature(
                    f"{prefix}{k:02d}",
                    float(p[0]),
                    float(p[1]),
                    radius,
                    radius,
                    0.0,
                    transmittance,
                    "junction",
                )
            )
    return feats, veins


def _wing(sp: SequenceSpec) -> dict:
    """FlightScene keyword arguments (planform, features, veins) of the spec's wing, in the
    locust-sized model (lengths are scaled by ``length_scale`` afterwards)."""
    rng = np.random.default_rng([int(sp.seed), 0x3176])
    kind = sp.wing
    if kind == "locust_marked":
        w = WingScene()
        m = w.marker_wing + rng.uniform(-0.3, 0.3, w.marker_wing.shape) * (sp.seed != 0)
        feats = [
            Feature(n, float(s), float(c), 0.5, 0.5, 0.0, 0.28, "marker")
            for n, (s, c) in zip(w.marker_names, m, strict=True)
        ]
        return {"features": tuple(feats), "veins": tuple(map(_tup, w.veins_wing()))}
    if kind == "forewing_patches":
        pl = dict(
            span=42.0,
            root_chord=10.0,
            root_narrowing=0.2,
            leading_edge_offset=0.8,
            tip_chord_offset=3.5,
        )
        w = WingScene(**pl)
        feats, k = [], 0
        for frac, n in ((0.16, 2), (0.3, 3), (0.44, 3), (0.58, 3), (0.72, 2), (0.85, 2)):
            for j in range(n):
                a = rng.uniform(0.45, 0.75)
                b = a * rng.uniform(0.55, 0.85)
                s = (frac + rng.uniform(-0.02, 0.02)) * w.span
                le, te = float(w.leading_edge(s)), float(w.trailing_edge(s))
                margin = a + 0.8
                xi = (j + 0.5 + rng.uniform(-0.15, 0.15)) / n
                c = le + margin + xi * max(te - le - 2 * margin, 0.0)
                k += 1
                feats.append(
                    Feature(
                        f"p{k:02d}",
                        float(s),
                        float(c),
                        float(a),
                        float(b),
                        float(rng.uniform(0, 180)),
                        float(rng.choice([0.45, 0.55])),
                        "patch",
                    )
                )
        veins = [_long_vein(w, xi, 0.02, s1) for xi, s1 in ((0.1, 0.88), (0.93, 0.7))]
        return {**pl, "features": tuple(feats), "veins": tuple(map(_tup, veins))}
    if kind == "hoverfly_junctions":
        pl = dict(
            span=44.0,
            root_chord=16.0,
            root_narrowing=0.55,
            leading_edge_offset=0.6,
            tip_chord_offset=4.0,
        )
        w = WingScene(**pl)
        longs = [
            (0.08, 0.02, 0.7),
            (0.24, 0.02, 0.93),
            (0.44, 0.04, 0.86),
            (0.63, 0.04, 0.8),
            (0.82, 0.04, 0.45),
        ]
        cross = [
            (0.30, 1, 2),
            (0.52, 0, 1),
            (0.45, 2, 3),
            (0.72, 2, 3),
            (0.28, 3, 4),
            (0.62, 1, 2),
            (0.40, 3, 4),
        ]
        feats, veins = _junction_wing(w, longs, cross, rng, "j", 0.55, 0.42, 0.015)
        return {**pl, "features": tuple(feats), "veins": tuple(map(_tup, veins))}
    if kind == "fly_bare_edge":
        pl = dict(
            span=44.0,
            root_chord=18.0,
            root_narrowing=0.7,
            leading_edge_offset=0.5,
            tip_chord_offset=5.0,
        )
        w = WingScene(**pl)
        longs = [
            (0.1, 0.02, 0.45),
            (0.25, 0.03, 0.95),
            (0.45, 0.05, 0.9),
            (0.64, 0.05, 0.85),
            (0.84, 0.05, 0.55),
        ]
        cross = [(0.38, 2, 3), (0.58, 3, 4), (0.3, 1, 2), (0.5, 1, 2), (0.72, 2, 3)]
        feats, veins = _junction_wing(w, longs, cross, rng, "j", 0.6, 0.4, 0.015)
        return {
            **pl,
            "features": tuple(feats),
            "veins": tuple(map(_tup, veins)),
            "marginal_vein": False,
        }
    if kind == "le_veins":
        pl = dict(
            span=42.0,
            root_chord=12.0,
            root_narrowing=0.3,
            leading_edge_offset=1.0,
            tip_chord_offset=3.0,
        )
        w = WingScene(**pl)
        s = np.linspace(0.03, 0.93, 40) * w.span
        le = w.leading_edge(s)
        par = [np.stack([s, le + d], -1) for d in (0.45, 0.9)]
        # Longitudinal veins behind them, cross veins from the second parallel vein.
        longs = [(0.2, 0.03, 0.9), (0.42, 0.04, 0.88), (0.66, 0.04, 0.8)]
        cross = [(0.3, 0, 1), (0.55, 0, 1), (0.4, 1, 2), (0.7, 1, 2), (0.25, 1, 2), (0.8, 0, 1)]
        feats, veins = _junction_wing(w, longs, cross, rng, "j", 0.5, 0.45, 0.015)
        return {**pl, "features": tuple(feats), "veins": tuple(map(_tup, par + veins))}
    raise InputError(f"unknown corpus wing {kind!r}")


def _tup(v: np.ndarray) -> tuple:
    return tuple((float(a), float(b)) for a, b in np.asarray(v, float))


def _scale_feature(f: Feature, k: float) -> Feature:
    return replace(f, s=f.s * k, c=f.c * k, a=f.a * k, b=f.b * k)


def make_scene(sp: SequenceSpec, n_frames: int | None = None) -> FlightScene:
    """The `FlightScene` of a spec (real size)."""
    k = float(sp.length_scale)
    kw = _wing(sp)
    for key in ("span", "root_chord", "leading_edge_offset", "tip_chord_offset"):
        kw[key] = kw.get(key, getattr(WingScene, key)) * k
    kw["features"] = tuple(_scale_feature(f, k) for f in kw["features"])
    kw["veins"] = tuple(tuple((a * k, b * k) for a, b in v) for v in kw["veins"])
    rng = np.random.default_rng([int(sp.seed), 0x5EED])
    start = sp.start_phase + (rng.uniform(-0.04, 0.04) if sp.seed else 0.0)
    body = tuple(
        Ellipsoid(tuple(c * k for c in b.centre), tuple(a * k for a in b.semi_axes))
        for b in DEFAULT_BODY
    )
    return FlightScene(
        fps=sp.fps,
        wingbeat_frames=sp.wingbeat_frames,
        n_beats=sp.n_beats,
        n_frames=n_frames,
        seed=sp.seed,
        variation=sp.variation,
        start_phase=start,
        hinge=(0.0, -8.0 * k, 0.0),
        marker_diameter=1.0 * k,
        body=body,
        amplitude_variation=sp.amplitude_variation,
        stroke_plane_variation=sp.stroke_plane_variation,
        free_flight=sp.free_flight,
        body_drift=sp.body_drift,
        body_yaw_rate=sp.body_yaw_rate,
        body_pitch_rate=sp.body_pitch_rate,
        body_wobble=1.0 if sp.free_flight else 0.0,
        **kw,
    )


# ====================================================================== rigs
def _rig_from(views, k: float, target, size=(1024, 1024)) -> CameraRig:
    """Cameras given by (name, azimuth, elevation, distance, c) around ``target``
    (locust-sized model), scaled by ``k``."""
    t = np.asarray(target, float) * k
    cams = []
    for name, az, el, dist, c in views:
        a, e = np.radians(az), np.radians(el)
        centre = t + dist * k * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        cams.append(_cam(name, size, c, centre, t))
    return CameraRig(cams)


def _scale_positions(rig: CameraRig, k: float) -> CameraRig:
    """The same images of a scene ``k`` times the size: perspective centres scaled by k."""
    if k == 1.0:
        return rig
    return CameraRig(
        [c.replace(perspective_centre=np.asarray(c.perspective_centre) * k) for c in rig.cameras],
        rig.report,
    )


def make_rig(sp: SequenceSpec, scale: float = 1.0) -> CameraRig:
    """The spec's camera rig (real size), images ``scale`` times the full size."""
    k = float(sp.length_scale)
    if sp.rig in ("locust", "locust_distorted"):
        rig = _scale_positions(locust_rig(distortion=sp.rig == "locust_distorted"), k)
    elif sp.rig == "freeflight":
        rig = _rig_from(
            [
                ("cam1", -130.0, 55.0, 380.0, 3300.0),
                ("cam2", -40.0, 40.0, 380.0, 3300.0),
                ("cam3", -100.0, -35.0, 380.0, 3300.0),
                ("cam4", -20.0, -45.0, 380.0, 3300.0),
            ],
            k,
            (-2.0, -28.0, 0.0),
        )
    elif sp.rig == "edge_on":
        rig = _rig_from(
            [
                ("cam1", -100.0, 70.0, 380.0, 3300.0),
                ("cam2", -80.0, -40.0, 380.0, 3300.0),
                ("cam3", 5.0, 28.0, 380.0, 3300.0),
                ("cam4", 175.0, -24.0, 380.0, 3300.0),
            ],
            k,
            (-2.0, -28.0, 0.0),
        )
    else:
        raise InputError(f"unknown corpus rig {sp.rig!r}")
    return scaled_rig(rig, scale) if scale != 1.0 else rig


def make_style(sp: SequenceSpec) -> FlightStyle:
    if sp.lighting == "frontlit":
        return FlightStyle(
            lighting="frontlit",
            background=38.0,
            vignetting=0.1,
            membrane=175.0,
            ambient=0.45,
            vein=0.55,
            fine_vein=0.7,
            body=0.3,
            noise_sigma=sp.noise_sigma,
            blur=sp.blur,
        )
    return FlightStyle(noise_sigma=sp.noise_sigma, blur=sp.blur)


# ====================================================================== sequence
@dataclass
class CorpusSequence:
    """A rendered corpus sequence: frames (in memory or as PNG files) and truth.

    Attributes
    ----------
    spec : SequenceSpec
    scene : FlightScene
    rig : CameraRig
    style : FlightStyle
    truth : dict of ndarray
        `~wingdigitizer.synthetic.corpus_scene.observe_flight` (``points_uv`` (C, F, N, 2),
        ``points_visible`` (C, F, N), ``points`` (F, N, 3), ``tip_uv``, ``tip``,
        ``outline_uv``, ``outline``, ``body_points``, ``body_rotation``, ...).
    frames : list of ndarray (F, H, W) uint8, or None
        In memory (``out_dir=None``); else read from ``root`` by `get_camera`.
    root : Path or None
        The folder written (PNG frames, calibration.json, truth.npz, sequence.wdproj).
    scale : float
        Image scale relative to full size.
    seconds : float
        Rendering time (0 when found complete on disk).
    """

    spec: SequenceSpec
    scene: FlightScene
    rig: CameraRig
    style: FlightStyle
    truth: dict
    frames: list | None = None
    root: Path | None = None
    scale: float = 1.0
    seconds: float = 0.0
    _cache: dict = field(default_factory=dict, repr=False)

    @property
    def name(self) -> str:
        return self.spec.name

    @property
    def n_frames(self) -> int:
        return self.scene.n_frames

    @property
    def n_cameras(self) -> int:
        return self.rig.n_cameras

    @property
    def point_names(self) -> list[str]:
        """The tracked features' names (truth index order)."""
        return list(self.scene.feature_names)

    @property
    def reference(self) -> tuple[int, int]:
        """The reference beat (A, B), clipped to the frames rendered."""
        a, b = self.spec.reference
        return min(a, self.n_frames), min(b, self.n_frames)

    @property
    def camera_dirs(self) -> list[Path]:
        if self.root is None:
            raise InputError(f"corpus sequence {self.name} was rendered in memory: give out_dir")
        return [self.root / n for n in self.rig.names]

    @property
    def project(self) -> Path | None:
        """``root / sequence.wdproj`` when it was written."""
        if self.root is None:
            return None
        p = self.root / PROJECT_NAME
        return p if p.is_file() else None

    def frame_path(self, camera: int, frame: int) -> Path:
        return self.camera_dirs[camera] / FRAME_PATTERN.format(int(frame))

    def get_camera(self, camera: int, frame: int) -> np.ndarray | None:
        """Camera ``camera``'s image at ``frame`` (the trackers' frame-provider interface)."""
        if not (0 <= frame < self.n_frames and 0 <= camera < self.n_cameras):
            return None
        if self.frames is not None:
            return self.frames[camera][frame]
        if self.root is None:
            return None  # truth only (render(images=False))
        key = (camera, frame)
        img = self._cache.get(key)
        if img is None:
            img = cv2.imread(str(self.frame_path(camera, frame)), cv2.IMREAD_GRAYSCALE)
            if len(self._cache) > 64:
                self._cache.clear()
            self._cache[key] = img
        return img

    def load_frames(self) -> CorpusSequence:
        """Read every frame into memory (``frames``); returns self."""
        if self.frames is None:
            self.frames = [
                np.stack([self.get_camera(c, f) for f in range(self.n_frames)])
                for c in range(self.n_cameras)
            ]
        return self


# ====================================================================== rendering
_WORKER: dict = {}


def _worker_init(scene, rig, style, dirs) -> None:
    cv2.setNumThreads(1)
    _WORKER["renderer"] = FlightRenderer(scene, rig, style)
    _WORKER["dirs"] = None if dirs is None else [Path(d) for d in dirs]


def _render_one(frame: int):
    imgs = _WORKER["renderer"].render_frame(frame)
    dirs = _WORKER["dirs"]
    if dirs is None:
        return frame, imgs
    for d, img in zip(dirs, imgs, strict=True):
        path = d / FRAME_PATTERN.format(frame)
        if not cv2.imwrite(str(path), img, _PNG_PARAMS):
            raise OSError(f"{path}: could not write the image")
    return frame, None


def _render_frames(scene, rig, style, dirs, workers, progress, cancel):
    n = scene.n_frames
    out = (
        None
        if dirs is not None
        else [np.empty((n, c.height, c.width), np.uint8) for c in rig.cameras]
    )
    done = 0

    def take(frame, imgs):
        nonlocal done
        if out is not None:
            for c, img in enumerate(imgs):
                out[c][frame] = img
        done += 1
        report_progress(progress, 0.9 * done / n, f"rendered {done} of {n} frames")

    args = (scene, rig, style, None if dirs is None else [str(d) for d in dirs])
    if workers > 1 and n >= 4 * workers:
        from wingdigitizer.synthetic.demo import _pool_context

        with cf.ProcessPoolExecutor(
            workers, mp_context=_pool_context(), initializer=_worker_init, initargs=args
        ) as pool:
            it = iter(range(n))
            pending = set()
            try:
                for f in it:
                    pending.add(pool.submit(_render_one, f))
                    if len(pending) >= 3 * workers:
                        break
                while pending:
                    finished, pending = cf.wait(pending, return_when=cf.FIRST_COMPLETED)
                    for fut in finished:
                        take(*fut.result())
                    check_cancel(cancel)
                    for f in it:
                        pending.add(pool.submit(_render_one, f))
                        if len(pending) >= 3 * workers:
                            break
            except BaseException:
                pool.shutdown(wait=True, cancel_futures=True)
                raise
        return out
    _worker_init(*args)
    try:
        for f in range(n):
            check_cancel(cancel)
            take(*_render_one(f))
    finally:
        _WORKER.clear()
    return out


def _manifest(sp: SequenceSpec, n_frames: int, scale: float, rig: CameraRig) -> dict:
    return {
        "format": FORMAT_NAME,
        "version": CORPUS_VERSION,
        "complete": True,
        "spec": _jsonable(asdict(sp)),
        "n_frames": int(n_frames),
        "scale": float(scale),
        "cameras": list(rig.names),
        "frame_pattern": FRAME_PATTERN,
        "calibration": "calibration.json",
        "truth": "truth.npz",
        "project": PROJECT_NAME,
    }


def _jsonable(d):
    return json.loads(json.dumps(d, default=lambda o: list(o) if isinstance(o, tuple) else str(o)))


def render(
    name: str | SequenceSpec,
    out_dir: str | os.PathLike | None = None,
    *,
    seed: int = 0,
    frames: int | None = None,
    scale: float | None = None,
    workers: int | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    force: bool = False,
    project: bool = True,
    images: bool = True,
) -> CorpusSequence:
    """Render a corpus sequence (or find it rendered).

    Parameters
    ----------
    name : str or SequenceSpec
        A name of `names` (drawn with ``seed``), or a spec (its own seed is used).
    out_dir : path-like, optional
        Write PNG frames, calibration, truth and a project there (found complete: only
        loaded). None: render into memory.
    seed : int
        Draw of the sequence (0: the tests' sequences).
    frames : int, optional
        Render only the first ``frames`` frames (small test builds).
    scale : float, optional
        Image scale (default 1: full size; 0.5 renders ~4x faster).
    workers : int, optional
        Rendering processes (default: 2 when writing files, 1 in memory).
    progress, cancel : callbacks (see `wingdigitizer.errors`)
    force : bool
        Render again even if ``out_dir`` holds the same sequence.
    project : bool
        With ``out_dir``: write ``sequence.wdproj`` (`make_project`) and its wing definition
        ``wing.json`` (`analysis_wing`).
    images : bool
        False: compute the truth only (no frames; ``out_dir`` must be None), in ~0.5 s.

    Returns
    -------
    CorpusSequence
    """
    sp = name if isinstance(name, SequenceSpec) else spec(name, seed)
    n = sp.n_frames if frames is None else int(frames)
    if n < 1:
        raise InputError(f"frames must be at least 1, got {frames}")
    sc = 1.0 if scale is None else float(scale)
    if not (0.05 <= sc <= 4):
        raise InputError(f"scale must be within 0.05..4, got {scale}")
    t0 = time.perf_counter()
    scene = make_scene(sp, n)
    rig = make_rig(sp, sc)
    style = make_style(sp)
    if not images:
        if out_dir is not None:
            raise InputError("images=False renders nothing to write: give no out_dir")
        return CorpusSequence(
            sp, scene, rig, style, _truth(sp, scene, rig), None, None, sc, time.perf_counter() - t0
        )
    if out_dir is None:
        imgs = _render_frames(
            scene, rig, style, None, 1 if workers is None else int(workers), progress, cancel
        )
        truth = _truth(sp, scene, rig)
        report_progress(progress, 1.0, "rendered")
        return CorpusSequence(
            sp, scene, rig, style, truth, imgs, None, sc, time.perf_counter() - t0
        )
    root = Path(out_dir).expanduser().absolute()
    expected = _manifest(sp, n, sc, rig)
    if not force:
        found = _load_if_complete(root, expected)
        if found is not None:
            report_progress(progress, 1.0, "corpus sequence found")
            return found
    if root.exists() and not root.is_dir():
        raise InputError("the output folder is a file", path=root)
    root.mkdir(parents=True, exist_ok=True)
    man = root / "manifest.json"
    if man.exists():
        man.unlink()
    dirs = [root / c for c in rig.names]
    for d in dirs:
        d.mkdir(exist_ok=True)
        for old in d.iterdir():
            if _FRAME_RE.match(old.name):
                old.unlink()
    from wingdigitizer.io.atomic import replacing, write_text_atomic
    from wingdigitizer.io.calibration import save_calibration

    save_calibration(rig, root / "calibration.json", report={"source": f"corpus {sp.name}"})
    if workers is None:
        workers = min(2, os.cpu_count() or 1)
    _render_frames(scene, rig, style, dirs, int(workers), progress, cancel)
    check_cancel(cancel)
    report_progress(progress, 0.92, "writing the truth")
    truth = _truth(sp, scene, rig)
    with replacing(root / "truth.npz", suffix=".npz") as tmp:
        np.savez(tmp, **truth)
    seq = CorpusSequence(sp, scene, rig, style, truth, None, root, sc, 0.0)
    if project:
        report_progress(progress, 0.95, "writing the project")
        make_project(seq)
        write_text_atomic(root / WING_NAME, json.dumps(analysis_wing(seq), indent=2) + "\n")
    write_text_atomic(man, json.dumps(expected, indent=2) + "\n")
    seq.seconds = time.perf_counter() - t0
    report_progress(progress, 1.0, "corpus sequence ready")
    return seq


def render_spec(sp: SequenceSpec, out_dir=None, **kw) -> CorpusSequence:
    """`render` of a spec (e.g. ``spec("le_veins", 2, wingbeat_frames=30)``)."""
    return render(sp, out_dir, **kw)


def _truth(sp: SequenceSpec, scene: FlightScene, rig: CameraRig) -> dict:
    tr = observe_flight(scene, rig, lighting=sp.lighting)
    tr["fps"] = np.array(scene.fps)
    tr["reference"] = np.array(sp.reference)
    tr["spec_json"] = np.array(json.dumps(_jsonable(asdict(sp))))
    tr["scene_json"] = np.array(json.dumps(_jsonable(scene.to_dict())))
    return tr


def load_truth(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """A corpus ``truth.npz`` (or the folder holding it) as a dict of arrays."""
    p = Path(path)
    if p.is_dir():
        p = p / "truth.npz"
    if not p.is_file():
        raise InputError("corpus truth file not found", path=p)
    with np.load(p, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def _spec_from_dict(d: dict) -> SequenceSpec:
    d = dict(d)
    d["reference"] = tuple(d["reference"])
    return SequenceSpec(**d)


def _load_if_complete(root: Path, expected: dict) -> CorpusSequence | None:
    try:
        found = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return None
    keys = ("format", "version", "complete", "spec", "n_frames", "scale", "cameras")
    if not isinstance(found, dict) or any(found.get(k) != expected[k] for k in keys):
        return None
    try:
        seq = load(root)
    except (InputError, OSError, ValueError, KeyError):
        return None
    if not all(
        seq.frame_path(c, f).is_file() for c in range(seq.n_cameras) for f in range(seq.n_frames)
    ):
        return None
    return seq


def load(root: str | os.PathLike) -> CorpusSequence:
    """A corpus folder written by `render` (frames stay on disk; see `CorpusSequence`)."""
    from wingdigitizer.io.calibration import load_calibration

    root = Path(root).expanduser().absolute()
    try:
        man = json.loads((root / "manifest.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        raise InputError(
            "not a complete corpus folder (no readable manifest.json)", path=root
        ) from None
    if man.get("format") != FORMAT_NAME:
        raise InputError("not a corpus folder", path=root / "manifest.json")
    sp = _spec_from_dict(man["spec"])
    scene = make_scene(sp, int(man["n_frames"]))
    rig = load_calibration(root / "calibration.json")
    return CorpusSequence(
        sp,
        scene,
        rig,
        make_style(sp),
        load_truth(root / "truth.npz"),
        None,
        root,
        float(man["scale"]),
        0.0,
    )


# ====================================================================== projects
def make_session(
    seq: CorpusSequence,
    *,
    reference: tuple[int, int] | None = None,
    click_noise_px: float = CLICK_NOISE_PX,
    seed: int = 0,
    tip: bool = True,
    body: bool = True,
    edges: bool = True,
    digitized_frames=None,
    sources=None,
):
    """A `Session` of the sequence as a user would start tracking it.

    Points: the features (group "wing", truth order), "tip" (group "wing"), the body
    points `BODY_POINT_NAMES` (group "body") and, with ``edges``, the root and the edge
    points of `edge_layout` (group "edges"; what `analysis_wing` needs besides the features).
    "Clicked" (truth + ``click_noise_px`` of seeded Gaussian noise per axis, provenance
    manual) where truth says they are visible: every feature in the frames
    ``digitized_frames`` (default the reference beat), the tip in every frame (``tip``), the
    body points in every frame (``body``), the edge points in every frame where they are in
    the image (``edges``; like the body points, not occluded). Undo history cleared.

    ``sources``: camera image folders (default: the sequence's, when rendered to disk).
    """
    from wingdigitizer.digitize.points import PointDef
    from wingdigitizer.digitize.session import Session

    tr = seq.truth
    feats = seq.point_names
    points = (
        [PointDef(n, "wing") for n in feats]
        + [PointDef("tip", "wing")]
        + [PointDef(n, "body") for n in BODY_POINT_NAMES]
    )
    if edges:
        e_names, e_wing = edge_layout(seq.scene)
        points += [PointDef(n, "edges") for n in e_names]
    if sources is None and seq.root is not None:
        sources = [str(d) for d in seq.camera_dirs]
    kw = {"sources": sources, "frame_offsets": [0] * seq.n_cameras} if sources else {}
    s = Session.from_rig(seq.rig, seq.n_frames, fps=float(seq.scene.fps), points=points, **kw)
    rng = np.random.default_rng([int(seed), 0xC11C])
    if digitized_frames is None:
        a, b = seq.reference if reference is None else reference
        digitized_frames = range(a, b)
    fr = np.asarray(list(digitized_frames), int)
    pts, cams, frs, xy = [], [], [], []
    if len(fr):
        c, fi, p = np.nonzero(tr["points_visible"][:, fr])
        pts.append(p)
        cams.append(c)
        frs.append(fr[fi])
        xy.append(tr["points_uv"][c, fr[fi], p])
    allf = np.arange(seq.n_frames)
    if tip:
        c, f = np.nonzero(tr["tip_visible"])
        pts.append(np.full(len(c), len(feats)))
        cams.append(c)
        frs.append(allf[f])
        xy.append(tr["tip_uv"][c, f])
    if body:
        c, f, p = np.nonzero(tr["body_points_visible"])
        pts.append(len(feats) + 1 + p)
        cams.append(c)
        frs.append(f)
        xy.append(tr["body_points_uv"][c, f, p])
    if edges:
        fa = allf.astype(float)
        Xe = seq.scene.wing_surface(fa[:, None], e_wing[None, :, 0], e_wing[None, :, 1])
        base = len(feats) + 1 + len(BODY_POINT_NAMES)
        for ci, cam in enumerate(seq.rig.cameras):
            uv = cam.project(Xe)
            f, p = np.nonzero(cam.in_image(uv) & np.isfinite(uv).all(-1))
            pts.append(base + p)
            cams.append(np.full(len(f), ci))
            frs.append(f)
            xy.append(uv[f, p])
    if pts:
        P, Cc, Fr, XY = map(np.concatenate, (pts, cams, frs, xy))
        XY = XY + rng.normal(scale=click_noise_px, size=XY.shape)
        s.set_many(P, Cc, Fr, XY, provenance="manual", label="Corpus clicks")
        s.reconstruct_all()
    s.clear_history()
    return s


def make_project(seq: CorpusSequence, path: str | os.PathLike | None = None, **kw) -> Path:
    """Write a project (default ``root / sequence.wdproj``) of a sequence rendered to disk:
    `make_session` (``kw``) with the camera folders as sources, saved and closed."""
    from wingdigitizer.io.project import close_project, save_project

    if seq.root is None:
        raise InputError(
            f"corpus sequence {seq.name} was rendered in memory; a project needs "
            "its frames on disk: render it with out_dir"
        )
    s = make_session(seq, **kw)
    try:
        return save_project(s, Path(path) if path is not None else seq.root / PROJECT_NAME)
    finally:
        close_project(s)


def edge_layout(scene) -> tuple[list[str], np.ndarray]:
    """The root and edge points a user digitizes for the analysis (`make_session`'s
    ``edges``): names ("root", "le01".., "te01..") and wing coordinates (n, 2) (s, c) mm, as
    `wingdigitizer.synthetic.wing_points.digitized_layout` places them."""
    from wingdigitizer.synthetic.wing_points import digitized_layout

    lay = digitized_layout(scene)
    names = [lay["root"], *lay["leading_edge"], *lay["trailing_edge"]]
    allnames = list(lay["names"])
    w = np.asarray(lay["wing"], float)[[allnames.index(n) for n in names]]
    return names, w


def analysis_wing(seq: CorpusSequence) -> dict:
    """The wing definition (`wingdigitizer.analysis.wingdef`, as a dict; ``wing.json`` of a
    rendered folder) of a corpus project: root, tip and edges of `edge_layout`, the features
    as surface points, the paper's three-point body (antennae base, labrum tip, abdomen tip =
    "tail"), chordlines perpendicular to the long axis in free flight (the hoverfly's) and
    parallel to the sagittal plane when tethered (the locust's)."""
    names, _ = edge_layout(seq.scene)
    le = [n for n in names if n.startswith("le")]
    te = [n for n in names if n.startswith("te")]
    free = seq.spec.free_flight
    return {
        "name": seq.name,
        "side": "right",
        "root": "root",
        "tip": "tip",
        "leading_edge": le,
        "trailing_edge": te,
        "surface": list(seq.point_names),
        "chordlines": "perpendicular-to-long-axis" if free else "parallel-to-sagittal-plane",
        "body": {
            "antennae_base": "antennae_base",
            "labrum_tip": "labrum_tip",
            "abdomen_tip": "tail",
        },
    }


# ====================================================================== scoring
def truth_errors(
    seq: CorpusSequence,
    xy: np.ndarray,
    frame_mask: np.ndarray | None = None,
    flagged: np.ndarray | None = None,
    wrong_px: float = 3.0,
) -> dict:
    """Score placed feature observations against truth.

    Parameters
    ----------
    xy : ndarray (C, F, N, 2)
        Placed positions of the features (NaN: not placed), truth order.
    frame_mask : ndarray (F,) bool, optional
        Frames scored (default all).
    flagged : ndarray (C, F, N) bool, optional
        Placements flagged for review.

    Returns
    -------
    dict
        ``recall_1px`` (truth-visible observations placed within 1 px, over all
        truth-visible ones), ``median_px`` (median error of the truth-visible placed ones),
        ``flagged_frac`` (of placements), ``unflagged_wrong_frac`` (placements not flagged
        that are > ``wrong_px`` from truth or where the feature is not visible, over
        unflagged placements), ``n_visible``, ``n_placed``, ``n_flagged``,
        ``n_unflagged_wrong``.
    """
    tr = seq.truth
    xy = np.asarray(xy, float)
    F = xy.shape[1]
    fm = np.ones(F, bool) if frame_mask is None else np.asarray(frame_mask, bool)
    vis = tr["points_visible"][:, :F] & fm[None, :, None]
    err = np.linalg.norm(xy - tr["points_uv"][:, :F], axis=-1)
    placed = np.isfinite(xy).all(-1) & fm[None, :, None]
    fl = np.zeros_like(placed) if flagged is None else (np.asarray(flagged, bool) & placed)
    wrong = placed & (~(err <= wrong_px) | ~vis)
    unfl = placed & ~fl
    ev = err[vis & placed]
    n_vis = int(vis.sum())
    return {
        "recall_1px": float((ev <= 1.0).sum() / n_vis) if n_vis else float("nan"),
        "median_px": float(np.median(ev)) if len(ev) else float("nan"),
        "flagged_frac": float(fl.sum() / placed.sum()) if placed.any() else 0.0,
        "unflagged_wrong_frac": float((wrong & unfl).sum() / unfl.sum()) if unfl.any() else 0.0,
        "n_visible": n_vis,
        "n_placed": int(placed.sum()),
        "n_flagged": int(fl.sum()),
        "n_unflagged_wrong": int((wrong & unfl).sum()),
    }


if __name__ == "__main__":  # the older command form; the command is wingdigitizer.cli.corpus
    from wingdigitizer.cli.corpus import main

    sys.exit(main())
