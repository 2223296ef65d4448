"""Open a session's camera sources for viewing, and check them against each other.

`open_frames` opens each camera's source with `wingdigitizer.media.open_source`,
puts them in one `FrameCache` (memory bound, read-ahead thread) behind a
`SynchronizedFrames` that applies the session's per-camera frame offsets,
and collects every problem a user should hear about (a missing or unreadable
source, frame counts that differ, an image size or camera count that does not
match the calibration, a compressed video with slow seeks) as `SourceProblem`
records instead of raising, so that one bad camera never stops the others
from showing. `check_sources` does the same checks for the New-project
dialog before any session exists.

Qt-free on purpose: it is the GUI's adapter over the media layer, testable
without a display. It does not decide what to do about a problem (the
window asks the user) and does not read frames itself.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Literal

from wingdigitizer.errors import InputError
from wingdigitizer.media import DEFAULT_CACHE_BYTES, FrameCache, FrameSource, SynchronizedFrames
from wingdigitizer.media import open_source as _open_source

ProblemKind = Literal[
    "missing", "unreadable", "frame_count", "image_size", "camera_count", "slow_seek", "no_source"
]


@dataclass(frozen=True)
class SourceProblem:
    """Something wrong with one camera's source (or with all of them).

    Attributes
    ----------
    kind : {"missing", "unreadable", "frame_count", "image_size", "camera_count",
            "slow_seek", "no_source"}
    camera : int or None
        The camera concerned (None: the whole set).
    message : str
        One sentence naming the file and the problem.
    fatal : bool
        True if the camera cannot be shown at all.
    """

    kind: ProblemKind
    camera: int | None
    message: str
    fatal: bool = False


@dataclass
class OpenedFrames:
    """The result of `open_frames`.

    Attributes
    ----------
    sync : SynchronizedFrames or None
        None when no camera could be opened.
    sources : list of (FrameSource or None)
        Per camera; None where it could not be opened (a stand-in is in ``sync``).
    problems : list of SourceProblem
    """

    sync: SynchronizedFrames | None
    sources: list[FrameSource | None]
    problems: list[SourceProblem] = field(default_factory=list)

    @property
    def cache(self) -> FrameCache | None:
        return None if self.sync is None else self.sync.cache

    def available(self, camera: int) -> bool:
        return self.sources[camera] is not None

    def close(self) -> None:
        """Stop read-ahead and close every source."""
        if self.sync is not None:
            self.sync.cache.close()
        for s in self.sources:
            if s is not None:
                s.close()


class _BlankSource(FrameSource):
    """Stand-in for a camera whose source is missing: frames of zeros of the right size.

    It keeps `SynchronizedFrames` indexable by camera; the window shows a
    placeholder text instead of its (black) frames.
    """

    def __init__(self, width: int, height: int, n_frames: int) -> None:
        super().__init__(
            "<missing>",
            n_frames=max(1, n_frames),
            width=max(1, width),
            height=max(1, height),
            dtype="uint8",
            bit_depth=8,
        )

    def _read(self, i: int):
        import numpy as np

        return np.zeros(self.frame_shape, self.dtype)


def open_source(path: str | os.PathLike) -> FrameSource:
    """`wingdigitizer.media.open_source` (kept here so tests can substitute a reader)."""
    return _open_source(path)


def _label(names: Sequence[str], c: int) -> str:
    return names[c] if c < len(names) else f"camera {c + 1}"


def check_sources(
    sources: Sequence[FrameSource | None],
    *,
    camera_names: Sequence[str] = (),
    calibration=None,
    offsets: Sequence[int] | None = None,
    n_frames: int | None = None,
) -> list[SourceProblem]:
    """Problems between opened sources and the calibration (no file access).

    Parameters
    ----------
    sources : sequence of (FrameSource or None)
        None for cameras that could not be opened (already reported).
    camera_names : sequence of str
        For messages.
    calibration : CameraRig, optional
        Its camera count and image sizes are checked against the sources.
    offsets : sequence of int, optional
        Per-camera frame offsets (frame counts are compared after applying them).
    n_frames : int, optional
        The open project's frame count (see `frame_count_problems`).
    """
    problems: list[SourceProblem] = []
    n = len(sources)
    if calibration is not None and calibration.n_cameras != n:
        problems.append(
            SourceProblem(
                "camera_count",
                None,
                f"the calibration has {calibration.n_cameras} cameras "
                f"({', '.join(calibration.names)}) but there are {n} camera sources",
                fatal=True,
            )
        )
    offs = [0] * n if offsets is None else [int(o) for o in offsets]
    problems += frame_count_problems(sources, camera_names, offs, n_frames)
    for c, s in enumerate(sources):
        if s is None:
            continue
        if calibration is not None and calibration.n_cameras == n:
            cw, ch = calibration[c].image_size
            if (cw, ch) != (s.width, s.height):
                problems.append(
                    SourceProblem(
                        "image_size",
                        c,
                        f"{s.path}: the images are {s.width}x{s.height} px but the calibration of "
                        f"{calibration.names[c]} is for {cw}x{ch} px; is this the right calibration "
                        "file, or the right camera order?",
                        fatal=True,
                    )
                )
    slow = [
        c
        for c, s in enumerate(sources)
        if s is not None and getattr(s, "seek_cost_hint", "fast") == "slow"
    ]
    if slow:  # one message for all of them (not one dialog per camera)
        listing = ", ".join(f"{_label(camera_names, c)} ({sources[c].path})" for c in slow)
        one = len(slow) == 1
        problems.append(
            SourceProblem(
                "slow_seek",
                slow[0] if one else None,
                f"{'This is a compressed video' if one else 'These are compressed videos'}: "
                f"{listing}; stepping backwards or jumping is slow. Convert "
                f"{'it' if one else 'them'} once into a fast frame cache "
                "(File > Convert video to frame cache).",
            )
        )
    return problems


def frame_count_problems(sources, camera_names, offsets, n_frames=None) -> list[SourceProblem]:
    """What the cameras' frame counts and offsets mean for the project's frames.

    Camera c's frame f is its recording's frame ``f + offsets[c]``, so camera c has
    ``n_frames(c) - offsets[c]`` frames; a new project has the fewest of them. With
    ``n_frames`` (an open project) only cameras that have fewer frames than the project
    are reported: longer recordings merely have frames that are not used.
    """
    have = {c: s.n_frames - offsets[c] for c, s in enumerate(sources) if s is not None}
    if not have or len(set(have.values())) == 1:
        return []
    shared = min(have.values())

    def name(c):
        return _label(camera_names, c)

    if n_frames is not None:
        return [
            SourceProblem(
                "frame_count",
                c,
                f"{name(c)}: its recording ends {n_frames - k} frame"
                f"{'s' * (n_frames - k != 1)} before the project does"
                + (f" (its offset is {offsets[c]})" if offsets[c] else "")
                + f"; the last {n_frames - k} frames show no image in {name(c)}",
            )
            for c, k in have.items()
            if k < n_frames
        ]
    short = [c for c, k in have.items() if k == shared]
    longer = [c for c in have if c not in short]
    raw = {c: sources[c].n_frames for c in have}
    extra = {c: have[c] - shared for c in longer}
    if len(set(extra.values())) == 1:
        k = next(iter(extra.values()))
        unused = (
            f"the last {k} frame{'s' * (k != 1)} of "
            f"{', '.join(name(c) for c in longer)} {'are' if k != 1 else 'is'} not used"
        )
    else:
        unused = (
            "the last frames of "
            + ", ".join(f"{name(c)} ({extra[c]})" for c in longer)
            + " are not used"
        )
    if len(set(raw.values())) == 1:  # same recordings: the offsets are the cause
        cause = "; ".join(
            f"the offset of {name(c)} ({offsets[c]}) leaves {name(c)} {offsets[c] - min(offsets)}"
            f" frame{'s' * (offsets[c] - min(offsets) != 1)} short at the end"
            for c in short
        )
    else:
        listing = ", ".join(f"{name(c)}: {raw[c]}" for c in have)
        cause = f"the cameras have different numbers of frames ({listing})"
        if any(offsets[c] for c in have):
            cause += " and offsets (" + ", ".join(f"{name(c)}: {offsets[c]}" for c in have) + ")"
    return [
        SourceProblem(
            "frame_count",
            None,
            f"{cause}. The project has the {shared} frames all cameras share: {unused} "
            "(nothing in the recordings is changed).",
        )
    ]


def open_frames(
    session, *, max_bytes: int = DEFAULT_CACHE_BYTES, workers: int | None = None
) -> OpenedFrames:
    """Open every camera source of ``session`` behind one cache with read-ahead.

    Parameters
    ----------
    session : wingdigitizer.digitize.Session
        Uses ``sources``, ``frame_offsets``, ``calibration``, ``camera_names``, ``n_frames``.
    max_bytes : int
        Memory bound of the frame cache.
    workers : int, optional
        Read-ahead threads (default: one per camera, decoders release the GIL).

    Returns
    -------
    OpenedFrames
        Never raises for a bad source: see ``problems``.
    """
    names = session.camera_names
    opened: list[FrameSource | None] = []
    problems: list[SourceProblem] = []
    for c, path in enumerate(session.sources):
        if path is None:
            problems.append(
                SourceProblem(
                    "no_source",
                    c,
                    f"{names[c]}: no video or image sequence is set for this camera",
                    fatal=True,
                )
            )
            opened.append(None)
            continue
        if not os.path.exists(path) and not any(ch in path for ch in "*?["):
            problems.append(
                SourceProblem(
                    "missing",
                    c,
                    f"{path}: the source of {names[c]} was not found (moved or on a "
                    "disconnected drive?); use File > Locate camera source",
                    fatal=True,
                )
            )
            opened.append(None)
            continue
        try:
            opened.append(open_source(path))
        except (InputError, OSError) as exc:
            problems.append(SourceProblem("unreadable", c, f"{names[c]}: {exc}", fatal=True))
            opened.append(None)
    problems += check_sources(
        opened,
        camera_names=names,
        calibration=session.calibration,
        offsets=session.frame_offsets,
        n_frames=session.n_frames,
    )
    if all(s is None for s in opened):
        return OpenedFrames(None, opened, problems)
    stand_ins: list[FrameSource] = []
    rig = session.calibration
    for c, s in enumerate(opened):
        if s is not None:
            stand_ins.append(s)
        else:
            w, h = rig[c].image_size if rig is not None and c < rig.n_cameras else (640, 480)
            stand_ins.append(_BlankSource(w, h, session.n_frames))
    cache = FrameCache(stand_ins, max_bytes=max_bytes, workers=workers or max(1, len(stand_ins)))
    sync = SynchronizedFrames(cache, list(session.frame_offsets))
    return OpenedFrames(sync, opened, problems)
