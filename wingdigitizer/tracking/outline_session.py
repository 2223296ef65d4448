"""Outline matching on a `Session`: outline points, stored matches, frames from the sources.

The glue between `wingdigitizer.tracking.outline` (pure geometry and images)
and the session model, shared by the ``match-outline`` command and the GUI's
outline mode, so that both store a match the same way: the clicked camera's
(snapped) position as a manual observation, the other cameras' matches as
epipolar observations, in one undo step. Flagged matches are stored too (the
user decides), unmatched cameras are left as they were.

Flagged views are stored with review state FLAGGED, so they join the session's review
queue; why each was flagged is kept on the session and saved with the project
(`outline_flag_reasons`, `with_outline_reasons`: the queue shows it while the observation
is where the match put it).

`background_models` builds each camera's background model from frames spread over the
sequence (`outline_silhouette.background_model`), so that outline points are found on the
wing's silhouette, never on a vein inside it.

What this module does not do: draw, or decide which camera the user clicked.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any, cast

import numpy as np

from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.tracking.outline import EdgeImages, OutlineMatch, OutlineMatcher

if TYPE_CHECKING:
    from wingdigitizer.media.base import FrameSource

__all__ = [
    "BACKGROUND_FRAMES",
    "DEFAULT_OUTLINE_GROUP",
    "apply_match",
    "background_models",
    "ensure_outline_point",
    "matcher_for",
    "next_outline_name",
    "open_frame_sources",
    "outline_flag_reasons",
    "outline_points",
    "predict_outline_X",
    "previous_outline_X",
    "read_frame_images",
    "session_backgrounds",
    "with_outline_reasons",
]

DEFAULT_OUTLINE_GROUP = "outline"
#: Frames spread over the sequence for each camera's background model.
BACKGROUND_FRAMES = 15


def matcher_for(session: Session, **options) -> OutlineMatcher:
    """An `OutlineMatcher` on the session's calibration (InputError if it has none)."""
    rig = session.calibration
    if rig is None:
        raise InputError(
            "outline matching needs a calibration; the project has none (load or compute one first)"
        )
    return OutlineMatcher(rig, **options)


def outline_points(session: Session) -> tuple[int, ...]:
    """Indices of the session's outline points."""
    return tuple(i for i, p in enumerate(session.points) if p.kind == "outline")


def next_outline_name(session: Session, group: str = DEFAULT_OUTLINE_GROUP) -> str:
    """A new point name for the next outline point: ``o01``, ``o02``, ... (first unused)."""
    names = set(session.point_names)
    k = 1
    while f"o{k:02d}" in names:
        k += 1
    return f"o{k:02d}"


def ensure_outline_point(session: Session, name: str, group: str = DEFAULT_OUTLINE_GROUP) -> int:
    """Index of point ``name``, added as an outline point in ``group`` if missing. Undoable.

    Raises InputError if ``name`` is a feature point: outline matches never replace a
    feature's clicks.
    """
    if name in session.point_names:
        i = session.point_index(name)
        if session.point_kinds()[i] != "outline":
            raise InputError(
                f"point {name!r} is a feature point, not an outline point: give "
                "the outline click a name of its own (its clicks are kept)"
            )
        return i
    return session.add_point(name, group, kind="outline")


def apply_match(
    session: Session, point: int | str, frame: int, match: OutlineMatch, *, label: str | None = None
) -> int:
    """Store a match: every camera with a position, in one undo step. Returns the count.

    Raises InputError if the match failed (``match.ok`` is False): nothing is stored then.
    """
    if not match.ok:
        raise InputError(match.message)
    p = session.point_index(point)
    from wingdigitizer.digitize.observations import Provenance, Review

    cams, xys, provs, revs = [], [], [], []
    for v in match.views:
        if not v.found:
            continue
        cams.append(v.camera)
        xys.append(v.xy)
        provs.append(int(Provenance.MANUAL if v.camera == match.reference else Provenance.EPIPOLAR))
        # a flagged view (shallow crossing, disagreement) goes to the review queue
        revs.append(int(Review.FLAGGED if v.flag else Review.UNREVIEWED))
    if not cams:
        return 0
    name = session.point_names[p]
    n = session.set_many(
        p,
        cams,
        frame,
        np.array(xys),
        provenance=provs,
        review=cast(Any, revs),  # one code per observation (set_many takes an array)
        label=label or f"Outline point {name}",
    )
    # why each flagged view was flagged (saved with the project); "" forgets an old reason
    session.note_flag_reasons(
        "outline",
        [int(v.camera) for v in match.views],
        frame,
        p,
        [v.flag if v.found and v.flag else "" for v in match.views],
    )
    return n


def outline_flag_reasons(session: Session) -> dict[tuple[int, int, int], str]:
    """Why stored outline observations were flagged: (camera, frame, point) -> reason, for
    those still flagged where the match put them."""
    return session.flag_reasons("outline")


def with_outline_reasons(session: Session, queue: list) -> list:
    """The review queue (`Session.outliers`) with each flagged outline observation's reason
    ``"outline: ..."`` in place of ``"tracking"``, or of ``"rpe"`` where its RPE is above the
    threshold as well (a shallow crossing's view, off along the edge: the queue then shows
    the matcher's reason beside the residual, not only the residual)."""
    why = outline_flag_reasons(session)
    if not why:
        return list(queue)
    return [
        o._replace(reason=f"outline: {why[(o.camera, o.frame, o.point)]}")
        if o.reason in ("tracking", "rpe") and (o.camera, o.frame, o.point) in why
        else o
        for o in queue
    ]


def background_models(
    frames_of: Callable[[int, int], np.ndarray | None],
    n_cameras: int,
    n_frames: int,
    *,
    count: int = BACKGROUND_FRAMES,
    progress=None,
    cancel=None,
) -> list[np.ndarray | None]:
    """Each camera's background model from ``count`` frames spread over the sequence.

    ``frames_of(camera, frame)`` returns a synchronized frame's image (None where there is
    none). A camera with fewer than `outline_silhouette.MIN_BACKGROUND_FRAMES` images gets
    None (its outline points are then found on any edge, and flagged as unchecked).
    ``progress(fraction, text)`` and ``cancel()`` (True stops: `InputError`) as for long jobs.
    """
    from wingdigitizer.tracking.outline_silhouette import MIN_BACKGROUND_FRAMES, background_model

    frames = np.unique(np.linspace(0, max(n_frames - 1, 0), max(1, int(count))).round().astype(int))
    out: list[np.ndarray | None] = []
    for c in range(n_cameras):
        imgs = []
        for j, f in enumerate(frames):
            if cancel is not None and cancel():
                raise InputError("the background model was cancelled")
            im = frames_of(c, int(f))
            if im is not None:
                imgs.append(np.asarray(im))
            if progress is not None:
                progress(
                    (c * len(frames) + j + 1) / (n_cameras * len(frames)),
                    f"background model: camera {c + 1} of {n_cameras}",
                )
        out.append(background_model(imgs) if len(imgs) >= MIN_BACKGROUND_FRAMES else None)
    return out


def session_backgrounds(session: Session, sources: Sequence, **kw) -> list[np.ndarray | None]:
    """`background_models` from the session's frame sources (`open_frame_sources`)."""

    def frames_of(c: int, frame: int):
        src = sources[c] if c < len(sources) else None
        if src is None:
            return None
        vf = session.video_frame(c, frame)
        return src.read(vf) if 0 <= vf < len(src) else None

    return background_models(frames_of, session.n_cameras, session.n_frames, **kw)


def previous_outline_X(
    session: Session, frame: int, points: Sequence[int] | None = None, back: int = 1
) -> np.ndarray:
    """3D positions (n, 3) mm of outline points on ``frame - back`` (NaN where unknown)."""
    pts = list(outline_points(session) if points is None else points)
    if frame - back < 0 or not pts or session.calibration is None:
        return np.full((len(pts), 3), np.nan)
    res = session.reconstruct_frame(frame - back)
    return np.asarray(res.X)[pts]


def _rigid(A: np.ndarray, B: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising |R a + t - b| over point pairs (Kabsch); A, B (n, 3)."""
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def predict_outline_X(
    session: Session, frame: int, points: Sequence[int] | None = None
) -> tuple[np.ndarray, str]:
    """Where outline points should be on ``frame``, from the frames before, (n, 3) mm.

    The best of: the motion of the landmarks (feature points with 3D positions on both
    ``frame - 1`` and ``frame``, at least 3, fitted as a rigid motion and applied to the
    outline points); the outline points' own velocity (``frame - 2`` to ``frame - 1``); or
    simply their previous positions. Returns the prediction and which one it used.
    """
    pts = list(outline_points(session) if points is None else points)
    prev = previous_outline_X(session, frame, pts)
    if not np.isfinite(prev).any():
        return prev, "none"
    feats = [i for i, p in enumerate(session.points) if p.kind == "feature"]
    if feats:
        a = np.asarray(session.reconstruct_frame(frame - 1).X)[feats]
        b = np.asarray(session.reconstruct_frame(frame).X)[feats]
        ok = np.isfinite(a).all(1) & np.isfinite(b).all(1)
        if ok.sum() >= 3 and np.linalg.matrix_rank(a[ok] - a[ok].mean(0), tol=1e-3) >= 2:
            R, t = _rigid(a[ok], b[ok])
            return prev @ R.T + t, "landmarks"
    before = previous_outline_X(session, frame, pts, back=2)
    if np.isfinite(before).any():
        return np.where(np.isfinite(before), 2 * prev - before, prev), "velocity"
    return prev, "previous"


def open_frame_sources(session: Session) -> list[FrameSource | None]:
    """One open `FrameSource` per camera (None where the session has no source)."""
    from wingdigitizer.media.factory import open_source

    out: list[FrameSource | None] = []
    for c, path in enumerate(session.sources):
        if path is None:
            out.append(None)
            continue
        try:
            out.append(open_source(path))
        except InputError as exc:
            raise InputError(
                f"camera {session.camera_names[c]!r}: cannot open its frames: {exc}"
            ) from None
    return out


def read_frame_images(
    session: Session, sources: Sequence, frame: int, *, backgrounds: Sequence | None = None
) -> EdgeImages:
    """The images of synchronized ``frame`` (camera offsets applied), checked against the rig
    (with each camera's background model, `session_backgrounds`, where given)."""
    rig = session.calibration
    if rig is None:
        raise InputError("outline matching needs a calibration; the project has none")
    imgs: list[np.ndarray | None] = []
    for c, src in enumerate(sources):
        if src is None:
            imgs.append(None)
            continue
        vf = session.video_frame(c, frame)
        if not 0 <= vf < len(src):
            imgs.append(None)
            continue
        imgs.append(src.read(vf))
    return EdgeImages(rig, imgs, frame=frame, backgrounds=backgrounds)
