"""Rendered multi-camera wingbeat sequences with truth, held in memory (for tracking tests).

`render_sequence` renders a `~wingdigitizer.synthetic.wing.WingScene` through a
(optionally down-scaled) `~wingdigitizer.synthetic.rigs.locust_rig` with
`~wingdigitizer.synthetic.scene_render.SceneRenderer` and returns the frames as
one ``(n_frames, height, width)`` uint8 array per camera, with the image-space
truth of `~wingdigitizer.synthetic.scene_render.observe_truth`. Scaling the
rig (image size and principal distance together) keeps the geometry and the
field of view, so a half-size rig renders ~4x faster with the same scene.

The demo (`wingdigitizer.synthetic.demo`) writes the same kind of scene to
PNG files; this module writes nothing.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.synthetic.rigs import locust_rig
from wingdigitizer.synthetic.scene_render import RenderStyle, SceneRenderer, observe_truth
from wingdigitizer.synthetic.wing import WingScene

__all__ = ["RenderedSequence", "scaled_rig", "render_sequence"]


def scaled_rig(rig: CameraRig, scale: float) -> CameraRig:
    """The rig with every image ``scale`` times the size (same views; c and principal point
    scaled about the pixel-centre convention, distortion unchanged)."""
    cams = []
    for cam in rig.cameras:
        w, h = cam.image_size
        nw, nh = int(round(w * scale)), int(round(h * scale))
        pp = (np.asarray(cam.principal_point, float) + 0.5) * scale - 0.5
        cams.append(
            cam.replace(
                image_size=(nw, nh),
                principal_distance=cam.principal_distance * scale,
                principal_point=pp,
            )
        )
    return CameraRig(cams, rig.report)


@dataclass(frozen=True)
class RenderedSequence:
    """Frames and truth of a rendered sequence.

    Attributes
    ----------
    scene : WingScene
    rig : CameraRig
    frames : list of ndarray (n_frames, height, width) uint8, one per camera
    truth : dict of ndarray
        `observe_truth` keys (``markers_uv`` (C, F, N, 2), ``markers_visible`` (C, F, N),
        ``tip_uv`` (C, F, 2), ``tip_visible`` (C, F), ...) plus ``markers`` (F, N, 3) and
        ``tip`` (F, 3), mm.
    """

    scene: WingScene
    rig: CameraRig
    frames: list[np.ndarray]
    truth: dict[str, np.ndarray]

    @property
    def n_frames(self) -> int:
        return self.scene.n_frames

    def get_camera(self, camera: int, frame: int) -> np.ndarray | None:
        """Camera ``camera``'s image at ``frame`` (the `SynchronizedFrames` interface)."""
        if 0 <= frame < self.frames[camera].shape[0]:
            return self.frames[camera][frame]
        return None


def render_sequence(
    *,
    n_beats: float = 3,
    wingbeat_frames: float = 30,
    scale: float = 0.5,
    distortion: bool = True,
    seed: int = 0,
    start_phase: float = 0.68,
    variation: float = 1.0,
    style: RenderStyle | None = None,
) -> RenderedSequence:
    """Render a sequence in memory.

    Parameters
    ----------
    n_beats, wingbeat_frames : float
        Length and period of the sequence (frames = round(n_beats * wingbeat_frames)).
    scale : float
        Image scale relative to `locust_rig` (0.5: 512 x 512 and 640 x 256 px, ~0.2 mm/px,
        marker dots ~5 px across).
    distortion : bool
        Lenses with distortion (exercises the full lens model).
    seed, start_phase, variation : see `WingScene` (variation 1: beat-to-beat changes of
        amplitude, phase, pitch, twist and camber).
    style : RenderStyle, optional

    Returns
    -------
    RenderedSequence
    """
    scene = WingScene(
        n_beats=n_beats,
        wingbeat_frames=wingbeat_frames,
        seed=seed,
        start_phase=start_phase,
        variation=variation,
    )
    rig = scaled_rig(locust_rig(distortion=distortion), scale)
    renderer = SceneRenderer(scene, rig, style)
    frames = [np.empty((scene.n_frames, cam.height, cam.width), np.uint8) for cam in rig.cameras]
    for f in range(scene.n_frames):
        for c, img in enumerate(renderer.render_frame(f)):
            frames[c][f] = img
    truth = scene.truth()
    obs = observe_truth(scene, rig, truth)
    obs["markers"] = truth.markers
    obs["tip"] = truth.tip
    return RenderedSequence(scene, rig, frames, obs)


_CACHE: dict[tuple, RenderedSequence] = {}


def cached_sequence(**kwargs) -> RenderedSequence:
    """`render_sequence` once per set of keyword arguments in this process (test fixtures in
    several modules share the frames; treat them as read-only)."""
    key = tuple(sorted(kwargs.items()))
    if key not in _CACHE:
        _CACHE[key] = render_sequence(**kwargs)
    return _CACHE[key]


def digitize_from_truth(
    seq: RenderedSequence,
    session,
    frames,
    *,
    noise_px: float = 0.3,
    seed: int = 0,
    tip: bool = True,
    tip_frames=None,
) -> None:
    """Place the visible markers (points 0..29) of ``frames`` and the tip (point 30) in
    ``tip_frames`` (default every frame) from truth plus ``noise_px`` of seeded Gaussian noise
    per axis, provenance "manual", as one edit; then clear the undo history."""
    tr = seq.truth
    rng = np.random.default_rng([seed, 0x7AC])
    frames = np.asarray(list(frames), int)
    c, fi, p = np.nonzero(tr["markers_visible"][:, frames])
    f = frames[fi]
    xy = tr["markers_uv"][c, f, p] + rng.normal(0, noise_px, (len(c), 2))
    session.set_many(p, c, f, xy, provenance="manual")
    if tip:
        tf = np.arange(seq.n_frames) if tip_frames is None else np.asarray(list(tip_frames), int)
        c, fi = np.nonzero(tr["tip_visible"][:, tf])
        f = tf[fi]
        xy = tr["tip_uv"][c, f] + rng.normal(0, noise_px, (len(c), 2))
        session.set_many(np.full(len(c), 30), c, f, xy, provenance="manual")
    session.clear_history()
