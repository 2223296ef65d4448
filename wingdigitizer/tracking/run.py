"""Track a project file and save it: what ``wingdigitizer track`` does, as a library function.

`track_project` opens a project, checks the options against it, runs `track_reference`
(a hand-digitized wingbeat and a guide point) or `track_predictive` (frame to frame) over the
project's own frames, reconstructs the 3D points and saves the project (in place, or to
``output``). The command line (`wingdigitizer.cli.track`) and the batch runner
(`wingdigitizer.batch`) call it; the GUI runs the trackers itself (in a worker process,
`wingdigitizer.tracking.process`), applying the run as one undoable edit.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

from wingdigitizer.errors import CancelCallback, InputError, ProgressCallback

__all__ = ["TrackRun", "track_project"]


@dataclass
class TrackRun:
    """What `track_project` did.

    Attributes
    ----------
    report : TrackReport
    saved : Path
        The project file written.
    review_queue : int
        Observations in the review queue afterwards (RPE and tracking flags).
    warnings : list of str
        Cameras shorter than the project, and the tracker's own warnings.
    cancelled : bool
        The run was cancelled; what it did was kept and saved.
    """

    report: object
    saved: Path
    review_queue: int
    warnings: list[str] = field(default_factory=list)
    cancelled: bool = False


def track_project(
    project: str | os.PathLike,
    *,
    output: str | os.PathLike | None = None,
    reference: str | None = None,
    guide: str | None = None,
    predictive: bool = False,
    points=None,
    frames: str | None = None,
    backward: bool = False,
    max_failures: int = 3,
    fill_back: bool = True,
    options=None,
    read_only: bool = False,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> TrackRun:
    """Track ``project`` and save it to ``output`` (default: in place).

    ``reference`` (``"A:B"``, frames A..B-1) with ``guide`` (a point digitized in every
    frame) runs the reference-wingbeat tracker over ``frames`` (default: every frame outside
    the reference); ``predictive=True`` tracks frame to frame over ``frames`` (default all),
    backwards with ``backward``, then back the other way into what it left empty or flagged
    unless ``fill_back`` is False. ``points``: names (a list or comma-separated text; default
    the tracker's). ``options``: a `TrackOptions`. ``read_only`` opens the project without
    taking its lock (then ``output`` must be another file): the batch runner never writes a
    project in place. A cancel keeps and saves what was done (``TrackRun.cancelled``).

    Raises
    ------
    InputError
        Bad options (naming the option), a missing video, an unknown point.
    """
    from wingdigitizer.io.project import close_project, load_project

    if output is None and read_only:
        raise InputError("a project opened read-only must be saved to another file (output)")
    session = load_project(project, read_only=read_only)
    try:
        return _track(
            session,
            project,
            output,
            reference=reference,
            guide=guide,
            predictive=predictive,
            points=points,
            frames=frames,
            backward=backward,
            max_failures=max_failures,
            fill_back=fill_back,
            options=options,
            progress=progress,
            cancel=cancel,
        )
    finally:
        close_project(session)


def _track(
    session,
    project,
    output,
    *,
    reference,
    guide,
    predictive,
    points,
    frames,
    backward,
    max_failures,
    options,
    progress,
    cancel,
    fill_back=True,
) -> TrackRun:
    from wingdigitizer.io.project import save_project
    from wingdigitizer.tracking import (
        ReadAhead,
        TrackingCancelled,
        TrackOptions,
        open_session_frames,
        track_predictive,
        track_reference,
    )
    from wingdigitizer.tracking.common import parse_frame_range

    if bool(reference) == bool(predictive):
        raise InputError("give either --reference A:B (with --guide) or --predictive")
    if reference and not guide:
        raise InputError(
            "--reference needs --guide NAME (the point digitized in every frame, e.g. the wing tip)"
        )
    if predictive and guide:
        raise InputError("--guide is for --reference tracking")
    nF = session.n_frames
    if isinstance(points, str):
        points = [n.strip() for n in points.split(",") if n.strip()]
    if points:
        unknown = [n for n in points if n not in session.point_names]
        if unknown:
            raise InputError(
                f"unknown point(s) {', '.join(unknown)}; the project has "
                f"{', '.join(session.point_names) or 'no points'}",
                path=project,
            )
    else:
        points = None
    if guide and guide not in session.point_names:
        raise InputError(f"unknown guide point {guide!r}", path=project)
    opts = options if options is not None else TrackOptions()
    # Check the ranges before the videos are opened.
    ref = parse_frame_range(reference, nF, "--reference") if reference else None
    rng = parse_frame_range(frames, nF, "--frames") if frames else None
    # Decoding bounds a run from files: two decoding threads at the process's priority read
    # ahead of the tracker.
    fr = open_session_frames(session, read_workers=2, read_nice=0)
    provider = ReadAhead(fr, -1 if (backward and not reference) else 1)
    warnings = [
        f"camera {cam} has {src.n_frames} frames, the project {nF}; frames past its "
        "end are skipped there"
        for cam, src in zip(session.camera_names, fr.sources, strict=True)
        if src.n_frames < nF
    ]
    if ref is not None and rng is None and ref[0] <= 0 and ref[1] >= nF:
        warnings.append(
            f"nothing to track: the reference {ref[0]}:{ref[1]} covers all {nF} "
            "frames of the project (give a shorter reference, or --frames)"
        )
    cancelled = False
    try:
        if reference:
            report = track_reference(
                session,
                provider,
                reference=ref,
                guide=guide,
                points=points,
                targets=rng,
                options=opts,
                progress=progress,
                cancel=cancel,
            )
        else:
            report = track_predictive(
                session,
                provider,
                points=points,
                frame_range=rng or (0, nF),
                direction=-1 if backward else 1,
                max_failures=max_failures,
                fill_back=fill_back,
                options=opts,
                progress=progress,
                cancel=cancel,
            )
    except TrackingCancelled as exc:
        report, cancelled = exc.report, True
    finally:
        fr.cache.close()
    if session.calibration is not None:
        session.reconstruct_all()
    out = save_project(session, output or project)
    n_queue = (
        len(session.outliers(compute=False))
        if session.calibration is not None
        else int((session.review == 2).sum())
    )
    return TrackRun(report, Path(out), n_queue, warnings + list(report.warnings), cancelled)
