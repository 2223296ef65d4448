"""What both trackers share: options, the run report, frames, and writing a run into a session.

Rules every tracking run follows (issue #10):

- an observation that is manual, imported, epipolar or accepted is never
  replaced unless ``overwrite=True`` (tracked, predicted and interpolated ones
  are the trackers' own and are replaced); kept observations still take part
  in the triangulation that gates the new ones;
- a run is *one* undoable edit (`Session.set_many` inside `Session.batch`);
- every observation placed has provenance TRACKED; its match score (NCC at the
  found position, -1..1) is in the run's `TrackReport` and in
  `session_scores`;
- an observation whose RPE is above the threshold (default the session's,
  4 px) or whose score is below ``flag_score`` is placed with review state
  FLAGGED: it joins the session's outlier queue until someone accepts it;
- a camera where the prediction falls outside the image, whose template
  would not fit, or where the best match is below ``skip_score`` (the point is
  occluded or not there) is skipped for that point and frame;
- progress and cancel: on cancel what was done is written (one undoable
  edit) and `TrackingCancelled` (a `Cancelled`) is raised with the report.
"""

from __future__ import annotations

import time
import weakref
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from wingdigitizer.digitize.observations import Provenance, Review
from wingdigitizer.errors import Cancelled, InputError

__all__ = [
    "FrameProvider",
    "ArrayFrames",
    "TrackOptions",
    "TrackReport",
    "TrackingCancelled",
    "open_session_frames",
    "ReadAhead",
    "session_scores",
    "session_flag_reasons",
    "parse_frame_range",
    "apply_report",
]

#: Provenances a tracker may replace without being asked.
REPLACEABLE = (Provenance.NONE, Provenance.TRACKED, Provenance.PREDICTED, Provenance.INTERPOLATED)


class FrameProvider(Protocol):
    """Anything with ``get_camera(camera, frame) -> image or None`` (e.g. `SynchronizedFrames`)."""

    def get_camera(self, camera: int, frame: int) -> np.ndarray | None: ...


class ArrayFrames:
    """Frames in memory: one (n_frames, H, W) array (or sequence of images) per camera."""

    def __init__(self, frames: Sequence[Sequence[np.ndarray]]) -> None:
        self.frames = list(frames)

    def get_camera(self, camera: int, frame: int) -> np.ndarray | None:
        seq = self.frames[camera]
        return seq[frame] if 0 <= frame < len(seq) else None


@dataclass(frozen=True)
class TrackOptions:
    """Settings of a tracking run.

    Attributes
    ----------
    search_px : float
        Search radius around the prediction, px.
    template_px : int
        Template size (odd), px.
    method : "ssd" or "ncc"
        Matching criterion: least squared difference (paper) or normalized cross-correlation.
    rpe_threshold_px : float, optional
        Flag observations with a larger RPE; default the session's (4 px).
    flag_score : float
        Flag observations whose NCC score is below this.
    skip_score : float
        Do not place a match whose NCC score is below this (occluded or absent).
    flag_ambiguity : float
        Flag a match when another place in the search area matches nearly as well
        (`MatchResult.ambiguity` above this; 1 = a tie).
    flag_offset : float
        Flag a match further than this fraction of ``search_px`` from its prediction (a
        right match is rarely far from a good prediction; a neighbour is).
    overwrite : bool
        Replace manual, imported and accepted observations too.
    center_templates : bool
        Move template centres from the clicks to the feature's centre of symmetry where it
        has one (see `wingdigitizer.tracking.match.symmetric_centres`).
    workers : int
        Threads matching in parallel (the compiled matching and OpenCV release the GIL).
    thread_nice : int
        Niceness added to the matching threads (Linux; 0: none). With it, even one worker
        runs on a thread of its own at that lower priority, so that a window showing frames
        meanwhile comes first (the GUI runs with 10).
    """

    search_px: float = 8.0
    template_px: int = 11
    method: str = "ssd"
    rpe_threshold_px: float | None = None
    flag_score: float = 0.8
    skip_score: float = 0.6
    flag_ambiguity: float = 0.6
    flag_offset: float = 0.6
    overwrite: bool = False
    center_templates: bool = True
    workers: int = 2
    thread_nice: int = 0

    def __post_init__(self) -> None:
        from wingdigitizer.tracking.match import METHODS, check_template_size

        if self.method not in METHODS:
            raise InputError(f"unknown matching method {self.method!r}; use ssd or ncc")
        if not (self.search_px >= 1):
            raise InputError(f"the search radius must be at least 1 px, got {self.search_px}")
        object.__setattr__(self, "template_px", check_template_size(self.template_px))
        if not (-1 <= self.skip_score <= self.flag_score <= 1):
            raise InputError("scores must satisfy -1 <= skip_score <= flag_score <= 1")

    def doubtful(
        self, score: np.ndarray, ambiguity: np.ndarray, offset_px: np.ndarray
    ) -> np.ndarray:
        """Bool: matches to flag by score, ambiguity or distance from the prediction."""
        with np.errstate(invalid="ignore"):
            return (
                (score < self.flag_score)
                | (ambiguity > self.flag_ambiguity)
                | (offset_px > self.flag_offset * self.search_px)
            )


@dataclass
class TrackReport:
    """What a tracking run did.

    Attributes
    ----------
    placed, flagged, skipped, kept : int
        Observations placed (flagged ones included); placed and flagged; (camera, frame,
        point) searched but not placed (poor match, outside the image, template off the
        edge); existing observations left as they were.
    seconds : float
    cameras, frames, points : ndarray of int
        Index of every placed observation.
    xy : ndarray (n, 2), px
    score : ndarray (n,), NCC
    rpe : ndarray (n,), px (NaN where not triangulated)
    flagged_mask : ndarray (n,) bool
    warnings : list of str
        E.g. no calibration, points the reference lacks, frames without the guide.
    stopped : list of (point name, frame, reason)
        Points the predictive tracker gave up on.
    missing_guide_frames : list of int
    lacking_points : list of str
    cancelled : bool
    reasons : list of str
        Per placed observation, why it is flagged ("" where it is not), e.g. "RPE 5.2 px
        above the threshold", "1.9 px from where the other cameras put it" (reference
        tracking; empty where a tracker gives no reasons).
    label : str
        The undo step's label ("Track with reference beat 30:60", "Track forward 0:150").
    """

    placed: int = 0
    flagged: int = 0
    skipped: int = 0
    kept: int = 0
    seconds: float = 0.0
    cameras: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))
    frames: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))
    points: np.ndarray = field(default_factory=lambda: np.zeros(0, np.intp))
    xy: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    score: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rpe: np.ndarray = field(default_factory=lambda: np.zeros(0))
    flagged_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    warnings: list[str] = field(default_factory=list)
    stopped: list[tuple[str, int, str]] = field(default_factory=list)
    missing_guide_frames: list[int] = field(default_factory=list)
    lacking_points: list[str] = field(default_factory=list)
    cancelled: bool = False
    label: str = ""
    reasons: list[str] = field(default_factory=list)

    def summary(self) -> str:
        """One line: placed, flagged, skipped, kept, seconds."""
        return (
            f"{self.placed} observations placed ({self.flagged} flagged for review), "
            f"{self.skipped} skipped, {self.kept} existing kept, {self.seconds:.1f} s"
            + (" (cancelled: what was done is kept)" if self.cancelled else "")
        )


class TrackingCancelled(Cancelled):
    """A tracking run was cancelled; what it had done was written. ``report`` says what."""

    def __init__(self, report: TrackReport) -> None:
        super().__init__("tracking cancelled by the user; the frames done so far were kept")
        self.report = report


def parse_frame_range(text: str, n_frames: int, what: str = "frame range") -> tuple[int, int]:
    """``"A:B"`` (frames A..B-1, 0-based; either end may be omitted) -> (A, B), checked."""
    parts = str(text).split(":")
    if len(parts) != 2:
        raise InputError(f"{what} {text!r}: use A:B (frames A to B-1, 0-based)")
    try:
        a = int(parts[0]) if parts[0].strip() else 0
        b = int(parts[1]) if parts[1].strip() else n_frames
    except ValueError:
        raise InputError(f"{what} {text!r}: A and B must be whole numbers") from None
    if a < 0:
        a += n_frames
    if b < 0:
        b += n_frames
    if not (0 <= a < b <= n_frames):
        raise InputError(f"{what} {text!r} is empty or outside the project's frames 0:{n_frames}")
    return a, b


def open_session_frames(
    session, *, max_bytes: int | None = None, read_workers: int = 1, read_nice: int | None = None
):
    """`SynchronizedFrames` over the session's sources and offsets.

    ``read_workers`` and ``read_nice`` are the frame cache's background decoding threads and
    their niceness (`FrameCache`'s ``workers`` and ``worker_nice``; see `ReadAhead`).

    Raises
    ------
    InputError
        A camera has no source, or its source is missing (the message lists them).
    """
    from wingdigitizer.media import FrameCache, SynchronizedFrames
    from wingdigitizer.media.factory import open_source

    missing = [
        f"{session.camera_names[i]} ({src or 'no source set'})"
        for i, src in enumerate(session.sources)
        if not src
    ]
    missing += [f"{session.camera_names[i]} ({p})" for i, p in session.missing_sources]
    if missing:
        raise InputError(
            "cannot track without the videos: missing "
            + ", ".join(missing)
            + "; point the window at them (File > Locate camera source) or edit the project"
        )
    srcs = [open_source(s) for s in session.sources]
    kw = {} if max_bytes is None else {"max_bytes": max_bytes}
    if read_nice is not None:
        kw["worker_nice"] = int(read_nice)
    return SynchronizedFrames(
        FrameCache(srcs, workers=max(1, int(read_workers)), **kw), list(session.frame_offsets)
    )


class ReadAhead:
    """A frame provider that keeps the background decoding of a `SynchronizedFrames` ahead of
    the frames the tracker asks for: from image files or video, decoding (not matching) bounds
    a run, and on the cache's threads it overlaps the matching instead of waiting for it.

    Every ``count // 2`` frames (or on a jump) it queues the next ``count`` frames of every
    camera in ``direction`` (`SynchronizedFrames.read_ahead`, bounded by half the cache).
    The command line uses it; the GUI does not (its cache reads ahead for the display).
    """

    def __init__(self, frames, direction: int = 1, count: int = 16) -> None:
        import threading

        self.frames = frames
        self.direction = 1 if direction >= 0 else -1
        self.count = max(2, int(count))
        self._mark: int | None = None
        self._lock = threading.Lock()

    def get_camera(self, camera: int, frame: int) -> np.ndarray | None:
        with self._lock:
            m = self._mark
            if m is None or (frame - m) * self.direction >= 0 or abs(frame - m) > self.count:
                self.frames.read_ahead(int(frame), self.direction, count=self.count)
                self._mark = int(frame) + self.direction * (self.count // 2)
        return self.frames.get_camera(camera, frame)


# Scores of tracked observations, per session (not saved in the project file: the review
# state FLAGGED is): for each (camera, frame, point) the position the tracker placed and its
# score, valid only while the observation is still tracked at that position. Kept as compact
# arrays (`_ScoreStore`, 28 bytes an observation), not one dict entry per observation (~300).
_SCORES: weakref.WeakKeyDictionary = weakref.WeakKeyDictionary()

_F_BITS, _P_BITS = 26, 24  # key = (camera << 50) | (frame << 24) | point


class _ScoreStore:
    """Scores of one session's tracked observations: sorted int64 keys (camera, frame,
    point), float64 positions, float32 scores; a later run's entry replaces an earlier one."""

    __slots__ = ("key", "x", "y", "score")

    def __init__(self) -> None:
        self.key = np.zeros(0, np.int64)
        self.x = np.zeros(0)
        self.y = np.zeros(0)
        self.score = np.zeros(0, np.float32)

    @staticmethod
    def keys(c, f, p) -> np.ndarray:
        return (
            (np.asarray(c, np.int64) << (_F_BITS + _P_BITS))
            | (np.asarray(f, np.int64) << _P_BITS)
            | np.asarray(p, np.int64)
        )

    def add(self, c, f, p, x, y, score) -> None:
        key = np.concatenate([self.key, self.keys(c, f, p)])
        # the last of equal keys wins: unique over the reversed order keeps it
        uniq, first = np.unique(key[::-1], return_index=True)
        take = len(key) - 1 - first
        self.key = uniq
        self.x = np.concatenate([self.x, np.asarray(x, float)])[take]
        self.y = np.concatenate([self.y, np.asarray(y, float)])[take]
        self.score = np.concatenate([self.score, np.asarray(score, np.float32)])[take]

    def cfp(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        k = self.key
        return (
            k >> (_F_BITS + _P_BITS),
            (k >> _P_BITS) & ((1 << _F_BITS) - 1),
            k & ((1 << _P_BITS) - 1),
        )

    @property
    def nbytes(self) -> int:
        return self.key.nbytes + self.x.nbytes + self.y.nbytes + self.score.nbytes


def session_scores(session) -> dict[tuple[int, int, int], float]:
    """Match scores of the session's tracked observations still as the tracker placed them."""
    store = _SCORES.get(session)
    if store is None or not len(store.key):
        return {}
    c, f, p = store.cfp()
    xy, prov = session.xy, session.provenance
    inside = (c < xy.shape[0]) & (f < xy.shape[1]) & (p < xy.shape[2])
    c, f, p = c[inside], f[inside], p[inside]
    still = (
        (prov[c, f, p] == Provenance.TRACKED)
        & (xy[c, f, p, 0] == store.x[inside])
        & (xy[c, f, p, 1] == store.y[inside])
    )
    sc = store.score[inside][still].astype(float)
    return dict(
        zip(
            zip(c[still].tolist(), f[still].tolist(), p[still].tolist(), strict=True),
            sc.tolist(),
            strict=True,
        )
    )


def worker_pool(opts: TrackOptions):
    """The trackers' thread pool: ``opts.workers`` threads, niced by ``opts.thread_nice``;
    None (compute on the caller's thread) for one worker at normal priority."""
    from concurrent.futures import ThreadPoolExecutor

    from wingdigitizer.media.cache import _lower_this_thread_priority

    n = max(1, int(opts.workers))
    nice = max(0, int(opts.thread_nice))
    if n == 1 and nice == 0:
        return None
    if nice:
        return ThreadPoolExecutor(
            n,
            thread_name_prefix="tracking",
            initializer=_lower_this_thread_priority,
            initargs=(nice,),
        )
    return ThreadPoolExecutor(n, thread_name_prefix="tracking")


class single_threaded_opencv:
    """Context: OpenCV's own threads off (the trackers run cameras on their own threads; on
    small regions OpenCV's parallel loops cost more than they save: ~45 -> ~26 us a match)."""

    def __enter__(self):
        import cv2

        self._n = cv2.getNumThreads()
        cv2.setNumThreads(1)
        return self

    def __exit__(self, *exc):
        import cv2

        cv2.setNumThreads(self._n)


def replaceable_mask(session, overwrite: bool) -> np.ndarray:
    """Bool (n_cameras, n_frames, n_points): where a tracker may write."""
    prov = session.provenance
    if overwrite:
        return np.ones(prov.shape, bool)
    ok = np.isin(prov, np.array(REPLACEABLE, np.uint8))
    return ok & (session.review != Review.ACCEPTED)


def commit(session, report: TrackReport, label: str, t0: float, write: bool = True) -> None:
    """Finish a report (counts, label, seconds) and, if ``write``, apply it to the session."""
    report.label = label
    report.placed = len(report.cameras)
    report.flagged = int(report.flagged_mask.sum())
    if write:
        apply_report(session, report)
    report.seconds = time.perf_counter() - t0


def apply_report(session, report: TrackReport) -> int:
    """Write a run's observations into the session as one undoable edit (``report.label``).

    The trackers do it themselves unless called with ``apply=False`` (the GUI computes on a
    worker thread and applies on its own thread, where the session is edited). Returns the
    number of observations that changed.
    """
    n = len(report.cameras)
    if not n:
        return 0
    label = report.label or "Track"
    with session.batch(label):
        # One patch, each observation with its own review state (the undo step then holds
        # every observation once, not the flagged ones twice).
        fl = np.asarray(report.flagged_mask, bool)
        review = (
            np.where(fl, np.uint8(Review.FLAGGED), np.uint8(Review.UNREVIEWED))
            if fl.any()
            else None
        )
        changed = session.set_many(
            report.points,
            report.cameras,
            report.frames,
            report.xy,
            provenance=Provenance.TRACKED,
            review=review,
            label=label,
        )
    store = _SCORES.get(session)
    if store is None:
        store = _SCORES[session] = _ScoreStore()
    xy = session.xy
    c, f, p = report.cameras, report.frames, report.points
    store.add(c, f, p, xy[c, f, p, 0], xy[c, f, p, 1], report.score)
    _remember_reasons(session, report)
    return changed


def _remember_reasons(session, report: TrackReport) -> None:
    """Keep why the tracker flagged observations on the session (`Session.note_flag_reasons`:
    saved with the project; valid while the observation is the tracker's, unchanged and
    still flagged)."""
    if len(report.reasons) != len(report.cameras):
        return
    k = np.flatnonzero(report.flagged_mask)
    why = [report.reasons[i] for i in k.tolist()]
    session.note_flag_reasons("tracker", report.cameras[k], report.frames[k], report.points[k], why)


def session_flag_reasons(session) -> dict[tuple[int, int, int], str]:
    """Why the tracker flagged each of the session's flagged tracked observations still as it
    placed them: {(camera, frame, point): reason} (the review queue shows them; saved with
    the project, so they are back after reopening it)."""
    prov = session.provenance
    return {
        k: why
        for k, why in session.flag_reasons("tracker").items()
        if prov[k] == Provenance.TRACKED
    }


def robust_triangulate(rig, uv: np.ndarray, threshold: float) -> tuple[np.ndarray, np.ndarray]:
    """Triangulate (n_cameras, n, 2) px, leaving out the worst view while an RPE is above
    ``threshold`` and more than two views remain (one wrong match then does not drag the
    point and with it the RPE of the right ones).

    Returns X (n, 3) mm and, per observation, its distance (n_cameras, n) px to the
    projection of X (the RPE for the views used; NaN where there is no observation).
    """
    uv = np.asarray(uv, float)
    use = np.isfinite(uv).all(-1)
    X, rpe = rig.triangulate(uv)
    for _ in range(uv.shape[0] - 2):
        with np.errstate(invalid="ignore"):
            worst = np.nanargmax(np.where(use, np.nan_to_num(rpe, nan=-1.0), -1.0), axis=0)
            bad = (np.nanmax(np.where(use, rpe, -np.inf), axis=0) > threshold) & (use.sum(0) > 2)
        if not bad.any():
            break
        cols = np.flatnonzero(bad)
        use[worst[cols], cols] = False
        Xs, _ = rig.triangulate(np.where(use[:, cols, None], uv[:, cols], np.nan))
        X[cols] = Xs
        proj = rig.project(X[cols])
        rpe[:, cols] = np.linalg.norm(proj - uv[:, cols], axis=-1)
    fin = np.isfinite(X).all(1)
    if fin.any():
        proj = rig.project(X[fin])
        rpe[:, fin] = np.linalg.norm(proj - uv[:, fin], axis=-1)
    rpe[~np.isfinite(uv).all(-1)] = np.nan
    return X, rpe
