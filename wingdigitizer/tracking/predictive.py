"""Predictive tracking frame to frame, forward or backward (for variable kinematics).

The paper's hoverflies flapped too variably for a reference wingbeat (section
2.5); DLTdv8 tracks such sequences frame to frame. For each point, from the
frame where it is digitized:

- **prediction**: constant acceleration in 3D through its last three 3D positions
  (constant velocity through two, the last one alone at the start), projected into every
  camera with the full lens model; where the point has no 3D position (no calibration, or
  fewer than two cameras had it), the same in 2D in each camera;
- **templates**: the last observation placed in that camera, *and* the
  original hand-digitized one (the latest kept observation): the match found
  with the last template is refined with the original one, and the
  original's result is taken when it matches well - so the track does not
  drift while the wing still looks as it did;
- **gating** as in every run (see `wingdigitizer.tracking.common`): poor or
  ambiguous matches, matches far from the prediction and RPE above the
  threshold are placed but flagged, and the 3D position that carries the
  prediction forward leaves flagged observations out where two good ones
  remain; a camera where the match is very poor (the point is occluded
  there) is skipped, its prediction carried by the other cameras;
- **the wing moves as a whole**: points that most cameras lost (the wing turning edge-on to
  them) are carried by the wing's rigid motion fitted to the points still seen, searched for
  where it puts them and found again when their side of the wing turns back into view;
  cameras that found nothing are searched again where the others put the point, with
  templates warped into their view by the surface's local orientation; edge-on views are
  not searched;
- **the cameras that kept the point decide** (`_established_first`): when the wing turns
  edge-on to three cameras at once, the one left sees every feature but cannot say how far
  along its line of sight; a camera coming back that only that one confirms is placed but
  flagged, and does not carry the track, until a third view agrees; two points on one spot
  are doubtful too;
- **the wing keeps its shape** (`_off_shape`): the points' 3D positions are fitted with the
  shape they started with (following its slow bending); a point that took a neighbour's
  place in every camera at once is a neighbour's spacing off it, flagged, and started again
  where the shape puts it, and points no two cameras fix are carried there;
- **stopping**: a point is stopped after ``max_failures`` consecutive frames
  without a good match in any camera and without the wing's motion to carry it; the report
  says where and why;
- **the fill back** (``fill_back``, default on; `_back_run`, `_merge_back`): after the run,
  a second run the other way through the same frames, with what the first placed unflagged
  kept as it is, searches what the first left empty or flagged - from where each point was
  found again, backwards, as a user of DLTdv8 tracks back from where a point is found again
  (templates and predictions from the frames after, the same gates, consistency and shape
  checks). Its placements fill the empty observations and replace flagged ones it did not
  flag; an unflagged placement of the first run is never replaced.

Observations that are kept (manual, accepted, ...) are used as they are and
restart the point's templates and history there (also a point that was stopped).

`track_predictive` is a sequence of named steps, each a function of this module: `_check_run`
and `_new_run` (the run's state, `_Run`), then per frame `_start_points` (kept observations
start or restart points and their templates), `_predict` (where each point should be in each
camera), `_lend_templates`, `_searchable` (which cameras to search), `_match_cameras`
(`_match_camera` per camera), `_wing_now` (the wing's 3D positions from the first pass; a
camera finding a point again checked against them), `_second_pass` and `_consistency_pass`
(cameras re-searched from the others' matches; `_established_first` before the latter),
`_gate` (RPE, flags, the observations that carry the track on), `_off_shape` (the wing's
shape), `_carry_wing` (the wing's rigid motion for points most cameras lost; with one
camera, held to the last frame's motion), `_reset_off_shape`, `_advance_points`
(failures, stopping) and `_follow` (templates and histories follow the good observations;
the frame's placements are collected). Then `_back_run`, the same steps per frame the other
way, and `_merge_back` (`_edge_on_after_all` flags what it adds where both runs'
observations say the view is edge-on).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from wingdigitizer.errors import (
    CancelCallback,
    Cancelled,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.geometry.extrapolation import extrapolate as _extrapolate  # shared predictor
from wingdigitizer.tracking import match as M
from wingdigitizer.tracking.common import (
    FrameProvider,
    ReadAhead,
    TrackingCancelled,
    TrackOptions,
    TrackReport,
    commit,
    replaceable_mask,
    robust_triangulate,
    single_threaded_opencv,
    worker_pool,
)
from wingdigitizer.tracking.reference import (
    REASON_AMBIGUOUS,
    REASON_EDGE,
    REASON_RPE,
    REASON_SCORE,
    _fill,
    _match_radii,
)

__all__ = ["track_predictive"]

#: How far a hand click may be from the centre of its spot for the template to be centred
#: there (clicks with 0.3 px of noise per axis are more than 1 px off one time in 250).
_SEED_SHIFT_PX = 1.5
#: An observation further than this from where the point's other good observations put it
#: is matched again there (`_consistency_pass`).
_CONSISTENT_PX = 1.0
#: Points that most cameras lost are carried by the wing's rigid motion (see
#: `_wing_moves_as_a_whole`).
_RIGID_REACQUIRE = True
#: A camera that sees the surface at a point more edge-on than this (|cos| of the angle
#: between the line of sight and the normal) is not searched: the feature is a sliver there
#: and a match would drift; the point is found again there once the wing turns back.
_EDGE_ON_COS = 0.15
#: Why a placement is flagged (`TrackReport.reasons`), by code (`_gate`, `_step`); the
#: first cause in `_WHY_ORDER` that applies is given.
_WHY_TEXT = {
    1: REASON_RPE,
    2: REASON_SCORE,
    3: REASON_AMBIGUOUS,
    4: "{:.1f} px from the prediction",
    5: "seen by this camera only on this frame: no other camera checks it",
    6: "found again from the wing's estimated motion (its first frame back)",
    7: REASON_EDGE,
    8: "much darker or brighter around it than its template: seen through the body or its shadow?",
    9: "found again here, but the cameras that kept the point disagree (or another point is on the same spot)",
    10: "off the wing's shape from the digitized frame: on a neighbour's place? (started again there)",
}
#: Lowest priority first: a later cause overwrites an earlier one.
_WHY_ORDER = (10, 9, 8, 7, 6, 5, 4, 3, 2, 1)

#: Placements seen more edge-on than this are flagged.
_FLAG_COS = 0.25
#: A placement whose surroundings' mean grey level changed by more than this factor from
#: its template's is flagged (`_dimmed`).
_DIM_RATIO = 0.6
#: Points one camera must see for the wing's rigid motion to be fitted from it alone.
_PNP_POINTS = 6
#: A point found again from the wing's estimated motion must land this close (px) to where
#: the wing's rigid motion, fitted to the points still tracked, puts it (`_wing_now`).
_REACQUIRE_PX = 3.0
#: A camera finding a point again must agree this well (px, reprojection error) with the
#: cameras that kept it (`_wing_now`).
_AGREE_PX = 2.0
#: A match far from its prediction still carries the track when it lies this close (px) to
#: where two or more other cameras put the point.
_CONFIRM_PX = 1.0
#: ... and is searched for only where its side of the wing is seen at least this face-on.
_REACQUIRE_COS = 0.25
#: How much the wing's rigid motion may change from one frame to the next (rad, mm) for
#: the motion model that carries it while one camera alone sees it (`_wing_moves_as_a_whole`):
#: a wingbeat of 50 frames and 1 rad amplitude changes its angular velocity by ~0.016 rad a
#: frame, a point 3 mm from the centre its velocity by ~0.05 mm.
_PRIOR_RAD = 0.02
_PRIOR_MM = 0.05
#: A point further than this (times the median spacing of neighbouring points) from where
#: the wing's shape puts it has taken a neighbour's place (`_off_shape`).
_SHAPE_TOL = 0.25
#: ... and the shape follows the wing's bending only from a fit to this fraction of the
#: points (`_off_shape`).
_SHAPE_MOST = 0.75
#: Two points placed closer than this (px) in one camera are on one feature: the one
#: coming back there is doubtful (`_established_first`).
_APART_PX = 2.0

History = list[tuple[int, np.ndarray]]


@dataclass
class _Run:
    """What a predictive run knows and carries from frame to frame.

    ``C`` cameras, ``P`` points of the run (``pts``: their session indices), ``F`` frames
    of the session. ``sub`` (C, F, P, 2) is the working copy of the points' observations:
    kept ones as they are, tracked ones written in as they are found. Per (camera, point):
    the last template placed (``T_last``), the original hand-digitized one (``T_man``), a
    template three times as large for the first step (``T_big``), the search radius. Per
    point: started / active / consecutive failures; histories of its 3D positions
    (``hist_X``, measured; ``hist_E``, estimated from the wing's rigid motion) and of its 2D
    positions per camera (``hist_uv``); ``X_prev`` its latest 3D position, measured or
    estimated.
    """

    session: Any
    frames: FrameProvider
    rig: Any
    opts: TrackOptions
    thr: float
    names: list[str]
    pts: list[int]
    A: int
    B: int
    direction: int
    order: np.ndarray
    max_failures: int
    first_search_px: float
    writable: np.ndarray
    sub: np.ndarray
    kept_mask: np.ndarray
    report: TrackReport
    pool: Any
    T_last: np.ndarray
    T_man: np.ndarray
    T_big: np.ndarray
    has_last: np.ndarray
    has_man: np.ndarray
    has_big: np.ndarray
    radius: np.ndarray
    started: np.ndarray
    active: np.ndarray
    failures: np.ndarray
    X_prev: np.ndarray
    hist_X: list[History]
    hist_E: list[History]
    hist_uv: list[list[History]]
    #: The points' 3D positions where they started (P, 3; NaN: not yet), the wing's shape
    #: (`_off_shape`).
    shape0: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    #: The wing's latest rigid motion from one frame to the next (R (3, 3), b (3,): X' = R X
    #: + b; None: not known), the prior of `_wing_moves_as_a_whole` for the next frame.
    motion: tuple[np.ndarray, np.ndarray] | None = None
    normals: np.ndarray = field(default_factory=lambda: np.zeros((0, 3)))
    cos_view: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    dimmed: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), bool))
    #: This frame's flags' causes (C, P; `_WHY_TEXT` codes, 0: not flagged) and the
    #: placements' distances from the prediction (px), for `TrackReport.reasons`.
    why: np.ndarray = field(default_factory=lambda: np.zeros((0, 0), np.int8))
    offset: np.ndarray = field(default_factory=lambda: np.zeros((0, 0)))
    out: dict[str, list] = field(default_factory=dict)
    grey_cache: dict[tuple[int, int], np.ndarray | None] = field(default_factory=dict)

    @property
    def C(self) -> int:
        return int(self.sub.shape[0])

    @property
    def P(self) -> int:
        return len(self.pts)

    @property
    def t(self) -> int:
        return int(self.opts.template_px)

    @property
    def pts_arr(self) -> np.ndarray:
        return np.asarray(self.pts, np.intp)

    def grey(self, c: int, f: int) -> np.ndarray | None:
        """Camera ``c``'s frame ``f`` as a float plane (cached; None where there is none)."""
        key = (c, f)
        if key not in self.grey_cache:
            img = self.frames.get_camera(c, f)
            self.grey_cache[key] = None if img is None else M.plane(img)
        return self.grey_cache[key]

    def templates_at(self, c: int, f: int, centres: np.ndarray, max_shift: float = 1.0):
        """Templates (n, t, t) of camera ``c``'s frame ``f`` at ``centres`` (n, 2), centred on
        the feature's centre of symmetry (within ``max_shift`` px) where it has one."""
        img = self.grey(c, f)
        if img is None:
            raise ValueError(f"camera {c} has no frame {f} to take templates from")
        if self.opts.center_templates:
            centres, _ = M.symmetric_centres(
                img, centres, self.t, iterations=3, max_shift=max_shift
            )
        return M.patches(img, centres, self.t)


@dataclass
class _Matches:
    """One frame's matches (C, P): positions ``new`` (NaN where nothing was placed), NCC
    ``score``, ``amb`` (ambiguity), ``dpred`` (px from the prediction)."""

    new: np.ndarray
    score: np.ndarray
    amb: np.ndarray
    dpred: np.ndarray

    @property
    def placed(self) -> np.ndarray:
        return np.isfinite(self.new).all(-1)


def track_predictive(
    session,
    frames: FrameProvider,
    *,
    points=None,
    frame_range: tuple[int, int] | None = None,
    direction: int = 1,
    max_failures: int = 3,
    first_search_px: float | None = None,
    options: TrackOptions | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    apply: bool = True,
    fill_back: bool = True,
    **option_kw,
) -> TrackReport:
    """Track points frame to frame through ``frame_range`` (A, B), forward or backward.

    The run is `_check_run`, `_new_run`, then `_track_frame` for every frame in order (its
    steps are listed in the module's docstring).

    Parameters
    ----------
    session : Session
    frames : FrameProvider
    points : sequence of (int or str), optional
        Default: every point digitized in the first frame of the run.
    frame_range : (A, B), optional
        Frames A..B-1 (default all). Forward runs start from A, backward from B-1; each
        point starts from its first observation in that order.
    direction : +1 or -1
    max_failures : int
        Consecutive failed frames after which a point is stopped.
    first_search_px : float, optional
        Search radius of a point's first step, when only its start position is known (no
        velocity yet); default 4 x ``search_px``.
    options : TrackOptions, optional (or its fields as keywords)
    progress, cancel : callbacks
    apply : bool
        Write the result into the session (False: only return it; see `apply_report`).
    fill_back : bool
        After the run, track back the other way from where each point was found again
        into what the run left empty or flagged (`_back_run`, `_merge_back`; default True).

    Returns
    -------
    TrackReport
        Written into the session as one undoable edit ("Track forward/backward").

    Raises
    ------
    InputError
        Bad range or direction; none of the points is digitized anywhere in the range.
    TrackingCancelled
        On cancel, after writing what was done.
    """
    t0 = time.perf_counter()
    if options is not None and option_kw:
        raise InputError("give either options= or option keywords, not both")
    opts = options if options is not None else TrackOptions(**option_kw)
    A, B, order, pts = _check_run(session, points, frame_range, direction, max_failures)
    first = 4 * opts.search_px if first_search_px is None else float(first_search_px)
    run = _new_run(session, frames, opts, A, B, direction, order, pts, max_failures, first)
    label = f"{_label(direction)} {A}:{B}"
    cv_threads = single_threaded_opencv().__enter__()
    share = 0.5 if fill_back else 1.0
    back: _Run | None = None
    try:
        for k, f in enumerate(order):
            if k % 4 == 0:
                check_cancel(cancel)
                report_progress(
                    progress,
                    share * k / len(order),
                    f"{k + 1} of {len(order)} frames, {int(run.active.sum())} points tracked",
                )
            _track_frame(run, int(f))
        back = _back_run(run) if fill_back else None
        if back is not None:
            for k, f in enumerate(back.order):
                if k % 4 == 0:
                    check_cancel(cancel)
                    report_progress(
                        progress,
                        0.5 + 0.5 * k / len(order),
                        f"tracking back: {k + 1} of {len(order)} frames",
                    )
                _track_frame(back, int(f))
    except Cancelled:
        if back is not None:
            _merge_back(run, back)
            _stops_after_fill_back(run)
        _finish(run)
        run.report.cancelled = True
        commit(session, run.report, f"{label} (cancelled)", t0, apply)
        raise TrackingCancelled(run.report) from None
    finally:
        cv_threads.__exit__()
        if run.pool:
            run.pool.shutdown(wait=True)
        if back is not None and back.pool:
            back.pool.shutdown(wait=True)
    if back is not None:
        _merge_back(run, back)
        _stops_after_fill_back(run)
    _finish(run)
    commit(session, run.report, label, t0, apply)
    report_progress(progress, 1.0, run.report.summary())
    return run.report


# ===================================================================== the steps
def _check_run(session, points, frame_range, direction: int, max_failures: int):
    """The run's frames and points, checked.

    Returns (A, B, order, pts): the range, its frames in the order tracked (forward from A
    or backward from B-1) and the session indices of the points (default: every point
    digitized in the run's first frame). Raises `InputError` on a bad direction, range or
    ``max_failures``, or when no point is digitized where the run starts.
    """
    if direction not in (1, -1):
        raise InputError(f"direction must be +1 (forward) or -1 (backward), got {direction}")
    if int(max_failures) < 1:
        raise InputError(f"max_failures must be at least 1, got {max_failures}")
    nF = session.n_frames
    A, B = (0, nF) if frame_range is None else (int(frame_range[0]), int(frame_range[1]))
    if not (0 <= A < B <= nF):
        raise InputError(f"the frame range {A}:{B} is empty or outside the project's 0:{nF}")
    order = np.arange(A, B) if direction == 1 else np.arange(B - 1, A - 1, -1)
    if points is not None:
        return A, B, order, [session.point_index(p) for p in points]
    with session.lock:
        first = np.isfinite(np.asarray(session.xy)[:, order[0]]).all(-1).any(0)
    pts = [int(p) for p in np.flatnonzero(first)]
    if not pts:
        raise InputError(
            f"no point is digitized in frame {order[0]}, where the run starts; "
            "digitize the points to track there (or choose them)"
        )
    return A, B, order, pts


def _new_run(
    session, frames, opts, A, B, direction, order, pts, max_failures, first_search_px
) -> _Run:
    """The run's state before its first frame (`_Run`): the observations' working copy,
    which of them the run may replace, empty templates and histories.

    Warns (in the report) of no calibration and of points never digitized in the range;
    raises `InputError` when none of the points is digitized (and kept) in it.
    """
    names = session.point_names
    with session.lock:
        xy_all = np.array(session.xy)
    pts_arr = np.asarray(pts, np.intp)
    P, C = len(pts), session.n_cameras
    rig = session.calibration
    report = TrackReport()
    if rig is None:
        report.warnings.append(
            "no calibration: tracking in 2D per camera; nothing can be "
            "gated by RPE (only by match score)"
        )
    writable = replaceable_mask(session, opts.overwrite)[:, :, pts_arr]  # (C, F, P)
    sub = xy_all[:, :, pts_arr]  # (C, F, P, 2) working copy (tracked results go in here)
    kept_mask = np.isfinite(sub).all(-1) & ~writable
    never = [names[p] for i, p in enumerate(pts) if not kept_mask[:, A:B, i].any()]
    if len(never) == P:
        raise InputError(
            f"none of the points is digitized (and kept) in frames {A}:{B}; "
            "digitize them in the frame where tracking starts"
        )
    if never:
        report.warnings.append(f"not digitized in {A}:{B}, not tracked: {', '.join(never)}")
    t, tb = opts.template_px, 3 * opts.template_px
    return _Run(
        session=session,
        frames=frames,
        rig=rig,
        opts=opts,
        thr=session.rpe_threshold_px if opts.rpe_threshold_px is None else opts.rpe_threshold_px,
        names=list(names),
        pts=list(pts),
        A=A,
        B=B,
        direction=direction,
        order=order,
        max_failures=int(max_failures),
        first_search_px=float(first_search_px),
        writable=writable,
        sub=sub,
        kept_mask=kept_mask,
        report=report,
        pool=worker_pool(opts),
        T_last=np.zeros((C, P, t, t), np.float32),
        T_man=np.zeros((C, P, t, t), np.float32),
        T_big=np.zeros((C, P, tb, tb), np.float32),
        has_last=np.zeros((C, P), bool),
        has_man=np.zeros((C, P), bool),
        has_big=np.zeros((C, P), bool),
        radius=np.full((C, P), float(opts.search_px)),
        started=np.zeros(P, bool),
        active=np.zeros(P, bool),
        failures=np.zeros(P, int),
        X_prev=np.full((P, 3), np.nan),
        hist_X=[[] for _ in range(P)],
        hist_E=[[] for _ in range(P)],
        hist_uv=[[[] for _ in range(P)] for _ in range(C)],
        normals=np.full((P, 3), np.nan),
        shape0=np.full((P, 3), np.nan),
        out={k: [] for k in ("c", "f", "p", "xy", "s", "rpe", "flag", "why", "off")},
    )


def _track_frame(run: _Run, f: int) -> None:
    """One frame: predict, search, decide, carry on (the steps below, in order)."""
    kept_here, new_start, X_kept = _start_points(run, f)
    todo = run.active & ~new_start
    run.normals = _normals_of(run.X_prev)
    preds, reacquire = _predict(run, f, todo)
    _lend_templates(run, todo)
    want = _searchable(run, f, preds, todo, reacquire)
    run.report.kept += int((kept_here & todo[None]).sum())
    m = _match_cameras(run, f, preds, want)
    doubt = None
    if run.rig is not None:
        X_wing = _wing_now(run, f, m, kept_here, todo, reacquire)
        run.report.skipped -= _second_pass(run, f, m, todo, want, X_wing)
        doubt = _established_first(run, f, m, kept_here, reacquire)
        _consistency_pass(
            run.rig,
            f,
            m.new,
            m.score,
            m.amb,
            m.dpred,
            m.placed,
            kept_here,
            run.sub[:, f],
            run.opts,
            run.grey,
            run.t,
            exclude=doubt,
        )
    placed = m.placed
    run.sub[:, f][placed] = m.new[placed]
    rpe, flag, good_obs = _gate(run, f, m, kept_here, reacquire, doubt)
    off, X_fit = _off_shape(run, f, _to_3d(run, f, good_obs), new_start)
    wrong = np.zeros_like(placed)
    if off.any():
        # The cameras that put the point where the shape does keep it.
        with np.errstate(invalid="ignore"):
            d = np.linalg.norm(run.rig.project(X_fit) - run.sub[:, f], axis=-1)
        wrong = placed & off[None] & ~(d <= _REACQUIRE_PX) & ~kept_here
        flag |= placed & off[None]
        run.why[placed & off[None] & (run.why == 0)] = 10
        good_obs &= ~wrong
    X_state = _carry_wing(run, f, good_obs, new_start)
    _reset_off_shape(run, f, off, wrong, X_fit, good_obs)
    # Points no camera pair fixed this frame are where the wing's shape, fitted to those
    # that were, puts them (then not stopped: found again from there).
    lost = run.active & ~new_start & ~np.isfinite(X_state).all(1) & np.isfinite(X_fit).all(1)
    for i in np.flatnonzero(lost & ~off):
        run.hist_E[i][:] = [h for h in run.hist_E[i] if h[0] != f]
        _push(run.hist_E[i], f, X_fit[i])
        run.X_prev[i] = X_fit[i]
    _advance_points(run, f, good_obs, new_start, X_kept, X_state, want, m, rpe)
    _follow(run, f, good_obs, placed, kept_here, new_start)
    _collect(run, f, m, rpe, flag)


def _wing_now(run: _Run, f: int, m: _Matches, kept_here, todo, reacquire):
    """Every point's 3D position (P, 3) at frame ``f`` from the first pass's good matches
    (and the kept observations): triangulated where two cameras have it, from the wing's
    rigid motion (`_wing_moves_as_a_whole`) where fewer do; NaN where neither says.

    A camera that finds a point again (it had no good observation of it in the last two
    frames, `_stale`) must agree with the cameras that kept it - within `_AGREE_PX` of where
    they put it in 3D - or, where none did, land within `_REACQUIRE_PX` of where the wing's
    rigid motion fitted to the points still tracked puts it: a neighbour that looks the
    same does not. Matches that do not are removed from ``m`` (the second pass searches
    those cameras again).
    """
    rig = run.rig
    stale = _stale(run, f) | reacquire
    with np.errstate(invalid="ignore"):
        good = m.placed & (m.score >= run.opts.flag_score) & ~(m.dpred > run.radius)
    good = (good & ~stale) | kept_here
    uv = np.where(m.placed[..., None], m.new, run.sub[:, f])
    live = todo | kept_here.any(0)
    back = stale & m.placed & ~kept_here
    if back.any():
        nan = np.full_like(run.X_prev, np.nan)
        X_r = _wing_moves_as_a_whole(
            rig, nan, run.X_prev, good, uv, live, everything=True, prior=run.motion
        )
        drop = np.zeros_like(back)
        there = np.full(m.new.shape, np.nan)  # where the wing's motion puts a dropped one
        for c, i in zip(*np.nonzero(back), strict=True):
            others = good[:, i].copy()
            others[c] = False
            if others.any():
                w = np.where(others[:, None], uv[:, i], np.nan)
                w[c] = m.new[c, i]
                _, r = rig.triangulate(w[:, None])
                drop[c, i] = not (np.nanmax(r) <= _AGREE_PX)
            elif np.isfinite(X_r[i]).all():
                there[c, i] = rig[int(c)].project(X_r[i][None])[0]
                drop[c, i] = not (np.linalg.norm(there[c, i] - m.new[c, i]) <= _REACQUIRE_PX)
        m.new[drop] = np.nan
        for arr in (m.score, m.amb, m.dpred):
            arr[drop] = np.nan
        _search_where_the_wing_puts_it(run, f, m, drop & np.isfinite(there).all(-1), there)
        reacquire |= drop & m.placed
    X = rig.triangulate(np.where(good[..., None], uv, np.nan))[0]
    X[good.sum(0) < 2] = np.nan
    return _wing_moves_as_a_whole(rig, X, run.X_prev, good, uv, live, prior=run.motion)


def _search_where_the_wing_puts_it(
    run: _Run, f: int, m: _Matches, sel: np.ndarray, there: np.ndarray
) -> None:
    """Cameras whose match of a point found again was dropped (`_wing_now`: it lay further
    than `_REACQUIRE_PX` from where the wing's rigid motion puts the point, ``there``
    (C, P, 2)) are searched again within `_REACQUIRE_PX` of that place (``sel`` (C, P)),
    with the camera's last and original templates.

    The wider search around the point's own prediction finds a neighbour that looks the
    same (the bare membrane's junction spots do) scoring better than the point, seen a
    little differently since the camera last had it; the wing's motion, fitted to the
    points the camera still tracks, puts it within a px or two. Taken where it scores at
    least ``flag_score``; in place in ``m`` (placed but flagged as found again, `_gate`).
    """
    opts = run.opts
    for c in np.flatnonzero(sel.any(1)):
        img = run.grey(int(c), f)
        if img is None:
            continue
        pts = np.flatnonzero(sel[c])
        cands = [run.T_last[c, pts]]
        if run.has_man[c, pts].any():
            hm = run.has_man[c, pts][:, None, None]
            cands.append(np.where(hm, run.T_man[c, pts], run.T_last[c, pts]))
        r = _best_of(img, cands, there[c, pts], _REACQUIRE_PX, opts.method)
        with np.errstate(invalid="ignore"):
            take = r.ok & (r.score >= opts.flag_score)
            take &= np.linalg.norm(r.xy - there[c, pts], axis=1) <= _REACQUIRE_PX
        pi = pts[take]
        m.new[c, pi] = r.xy[take]
        m.score[c, pi] = r.score[take]
        m.amb[c, pi] = _ambiguity(r)[take]
        m.dpred[c, pi] = 0.0  # re-predicted from this frame's wing motion


def _stale(run: _Run, f: int, frames: int = 2) -> np.ndarray:
    """(C, P) bool: cameras without a good observation of the point in the last ``frames``
    frames (or ever)."""
    return np.array(
        [[_age(run.hist_uv[c][i], f) > frames for i in range(run.P)] for c in range(run.C)],
        bool,
    ).reshape(run.C, run.P)


def _start_points(run: _Run, f: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Kept observations at frame ``f``: they (re)start their points' templates and 2D
    histories (hand clicks up to `_SEED_SHIFT_PX` off the centre of their spot are centred).

    Returns (kept_here (C, P), new_start (P,): points starting (again) here, X_kept (P, 3): their
    3D positions from the kept observations) and marks the new points started and active.
    """
    kept_here = run.kept_mask[:, f]
    # A point given up (or never started) starts again from a kept observation: its
    # histories are from before the gap.
    new_start = ~run.active & kept_here.any(0)
    for i in np.flatnonzero(new_start & run.started):
        run.hist_X[i].clear()
        run.hist_E[i].clear()
        for c in range(run.C):
            run.hist_uv[c][i].clear()
        run.failures[i] = 0
    tb = 3 * run.t
    for c in range(run.C):
        have = kept_here[c]
        img = run.grey(c, f)
        if not have.any() or img is None:
            continue
        idx = np.flatnonzero(have)
        T = run.templates_at(c, f, run.sub[c, f, idx], max_shift=_SEED_SHIFT_PX)
        run.T_last[c, idx] = T
        run.T_man[c, idx] = T
        run.T_big[c, idx] = M.patches(img, run.sub[c, f, idx], tb)
        run.has_last[c, idx] = run.has_man[c, idx] = run.has_big[c, idx] = True
        for i in idx:
            _push(run.hist_uv[c][i], f, run.sub[c, f, i])
    run.started |= new_start
    run.active |= new_start
    X_kept = _to_3d(run, f, kept_here)
    first = new_start & ~np.isfinite(run.shape0).all(1)
    run.shape0[first] = X_kept[first]
    return kept_here, new_start, X_kept


def _to_3d(run: _Run, f: int, use: np.ndarray) -> np.ndarray:
    """3D positions (P, 3) from the observations of frame ``f`` marked in ``use`` (C, P)."""
    if run.rig is None:
        return np.full((run.P, 3), np.nan)
    uv = np.where(use[..., None], run.sub[:, f], np.nan)
    return run.rig.triangulate(uv)[0]


def _predict(run: _Run, f: int, todo: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where each point of ``todo`` (P,) should be in each camera at frame ``f``.

    From its 3D history (extrapolated, projected); in 2D in a camera that saw the point
    more recently than two cameras did (extrapolating stale 3D diverges) or where there is
    no 3D; from the wing's rigid-motion estimate (`_carry_wing`) where that is newer than
    both (the point left most cameras: searched for at twice the radius once it is back).
    Returns predictions (C, P, 2) (NaN: none) and ``reacquire`` (C, P), the cameras
    predicted from the wing's motion. Sets ``run.radius``.
    """
    C, P, opts, rig = run.C, run.P, run.opts, run.rig
    preds = np.full((C, P, 2), np.nan)
    run.radius[:] = opts.search_px
    reacquire = np.zeros((C, P), bool)
    if not todo.any():
        return preds, reacquire
    Xp = np.array([_predict_3d(run, i, f) for i in range(P)])
    uvp = rig.project(Xp) if rig is not None else np.full((C, P, 2), np.nan)
    Xe = np.array([_extrapolate(run.hist_E[i], f) for i in range(P)])
    uve = rig.project(Xe) if rig is not None else np.full((C, P, 2), np.nan)
    for c in range(C):
        for i in np.flatnonzero(todo):
            h2, h3, he = run.hist_uv[c][i], run.hist_X[i], run.hist_E[i]
            if _age(he, f) < min(_age(h2, f), _age(h3, f)) and np.isfinite(uve[c, i]).all():
                uvp[c, i] = uve[c, i]
                run.radius[c, i] = 2 * opts.search_px
                reacquire[c, i] = True
                continue
            stale = bool(h2) and (
                not h3
                or abs(f - h2[-1][0]) < abs(f - h3[-1][0])
                # As recent, but the 3D history has a gap (the point was seen in one camera
                # for a while) where this camera's has none: extrapolated across the gap, the
                # 3D one misses by more than the feature spacing.
                or len(_recent(h3)) < len(_recent(h2))
            )
            if not np.isfinite(uvp[c, i]).all() or stale:
                u2 = _extrapolate(h2, f, dim=2)
                if np.isfinite(u2).all():
                    uvp[c, i] = u2
            elif len(_recent(h2)) >= 3 and _age(h2, f) <= 1:
                # This camera tracked the point the last three frames: where the 3D
                # prediction (through positions that fewer cameras fixed) strays from its
                # own track by half the search radius, the track is believed.
                u2 = _extrapolate(_recent(h2), f, dim=2)
                if np.linalg.norm(u2 - uvp[c, i]) > opts.search_px / 2:
                    uvp[c, i] = u2
    return uvp, reacquire


def _lend_templates(run: _Run, todo: np.ndarray) -> None:
    """A camera that never had a point borrows another camera's original template (a
    marked spot looks alike from every side); its own replaces it once matched."""
    for i in np.flatnonzero(todo & ~run.has_last.all(0) & run.has_man.any(0)):
        donor = int(np.flatnonzero(run.has_man[:, i])[0])
        for c in np.flatnonzero(~run.has_last[:, i]):
            run.T_last[c, i] = run.T_man[donor, i]
            run.has_last[c, i] = True


def _searchable(run: _Run, f: int, preds, todo, reacquire) -> np.ndarray:
    """(C, P) bool: the (camera, point) pairs to search at frame ``f``: points of ``todo``
    the run may write there, with a template and a prediction inside the image (the others
    count as skipped). Not searched either: cameras that see the surface at the point more
    edge-on than `_EDGE_ON_COS` (from the points' latest 3D positions and their normals;
    `_REACQUIRE_COS` for a point coming back, predicted from the wing's motion)."""
    want = np.zeros((run.C, run.P), bool)
    cosv = run.cos_view = (
        _view_cos(run.rig, run.X_prev, run.normals)
        if run.rig is not None
        else np.full((run.C, run.P), np.nan)
    )
    # A camera that had the point in the last frame is searched whatever the orientation
    # of a wing whose pose is only estimated (from one camera: its tilt is what that camera
    # sees least) says.
    tracking = ~_stale(run, f, frames=1)
    estimated = np.array(
        [_age(run.hist_E[i], f) < _age(run.hist_X[i], f) for i in range(run.P)], bool
    )
    for c in range(run.C):
        img = run.grey(c, f)
        if img is None:
            continue
        H, W = img.shape
        u = preds[c]
        inside = (
            np.isfinite(u).all(1)
            & (u[:, 0] >= -0.5)
            & (u[:, 1] >= -0.5)
            & (u[:, 0] <= W - 0.5)
            & (u[:, 1] <= H - 0.5)
        )
        edge = cosv[c] < np.where(reacquire[c], _REACQUIRE_COS, _EDGE_ON_COS)
        edge &= ~(tracking[c] & estimated)
        can = todo & run.writable[c, f] & run.has_last[c] & ~edge
        want[c] = can & inside
        run.report.skipped += int((can & ~inside).sum())
    return want


def _match_cameras(run: _Run, f: int, preds: np.ndarray, want: np.ndarray) -> _Matches:
    """Every camera's search (`_match_camera`, on the run's threads): the matches scoring
    at least ``skip_score`` (the others count as skipped)."""
    C, P = run.C, run.P
    jobs = [(c, f, preds[c], want[c]) for c in range(C)]
    if run.pool:
        results = list(run.pool.map(lambda a: _match_camera(run, *a), jobs))
    else:
        results = [_match_camera(run, *a) for a in jobs]
    m = _Matches(*(np.full(s, np.nan) for s in ((C, P, 2), (C, P), (C, P), (C, P))))
    for c, r in enumerate(results):
        if r is None:
            continue
        idx, res = r
        good = res.ok & (res.score >= run.opts.skip_score)
        run.report.skipped += int((~good).sum())
        ii = idx[good]
        m.new[c, ii] = res.xy[good]
        m.score[c, ii] = res.score[good]
        m.amb[c, ii] = res.ambiguity[good]
        m.dpred[c, ii] = np.linalg.norm(res.xy[good] - preds[c, ii], axis=1)
    return m


def _match_camera(run: _Run, c: int, f: int, pred: np.ndarray, want: np.ndarray):
    """Camera ``c``'s search at frame ``f`` for the points of ``want`` (P,) around ``pred``
    (P, 2): the last template within each point's radius; a point's first step (no velocity
    yet) with the template three times as large, `first_search_px` wide, then the wing's
    median motion; the original template refined from there, taken when it matches well.

    Returns (idx, `MatchResult` for those points), or None when nothing is searched.
    """
    if not want.any():
        return None
    img = run.grey(c, f)
    if img is None:
        return None
    opts, t = run.opts, run.t
    idx = np.flatnonzero(want)
    res = _match_radii(img, run.T_last[c, idx], pred[idx], run.radius[c, idx], opts.method)
    wide = np.array(
        [len(run.hist_X[i]) < 2 and len(run.hist_uv[c][i]) < 2 and not run.hist_E[i] for i in idx],
        bool,
    )
    if wide.any() and run.first_search_px > opts.search_px:
        _first_step(run, c, img, idx, pred, res, wide)
    # The original template, refined from there: taken when it matches well.
    man = run.has_man[c, idx] & res.ok
    if man.any():
        j = np.flatnonzero(man)
        Tm = run.T_man[c, idx[j]]
        xm = M.refine(img, Tm, res.xy[j], opts.method)
        sm = M.ncc(M.patches(img, xm, t), Tm, M._gauss_window(t))
        take = (sm >= opts.flag_score) & (sm >= res.score[j] - 0.02)
        res.xy[j[take]] = xm[take]
        res.score[j[take]] = np.maximum(sm[take], res.score[j[take]])
    return idx, res


def _first_step(run: _Run, c: int, img, idx, pred, res, wide) -> None:
    """A point's first step (``wide``: no velocity yet), in place in ``res``.

    A template three times as wide sees the neighbourhood of the point (other marks, veins,
    the outline): unique where the point's own template is not; searched `first_search_px`
    wide. The wing moves as a whole: where several points took their first step here, their
    median displacement predicts each of them better than its own wide search; a point
    whose match strays from it is searched for again there.
    """
    opts, t = run.opts, run.t
    j = np.flatnonzero(wide & run.has_big[c, idx])
    rw = M.match(img, run.T_big[c, idx[j]], pred[idx[j]], run.first_search_px, opts.method)
    xr = M.refine(img, run.T_last[c, idx[j]], rw.xy, opts.method)
    fin = np.isfinite(xr).all(1)
    sc = np.full(len(j), np.nan)
    if fin.any():
        sc[fin] = M.ncc(M.patches(img, xr[fin], t), run.T_last[c, idx[j[fin]]], M._gauss_window(t))
    res.xy[j], res.score[j], res.ok[j] = xr, sc, rw.ok & fin
    res.ambiguity[j] = np.nan  # the wide template's neighbours are not the point's
    run.radius[c, idx[j]] = run.first_search_px
    with np.errstate(invalid="ignore"):
        sure = res.ok[j] & (res.score[j] >= opts.flag_score)
    if sure.sum() < 3:
        return
    d = np.median(res.xy[j[sure]] - pred[idx[j[sure]]], axis=0)
    guess = pred[idx[j]] + d
    stray = ~(np.linalg.norm(res.xy[j] - guess, axis=1) <= opts.search_px / 2)
    if stray.any():
        k = j[stray]
        rr = M.match(img, run.T_last[c, idx[k]], guess[stray], opts.search_px, opts.method)
        better = rr.ok & ~(rr.score < np.nan_to_num(res.score[k], nan=-1) - 0.02)
        kk = k[better]
        res.xy[kk], res.score[kk], res.ok[kk] = (rr.xy[better], rr.score[better], True)
        res.ambiguity[kk] = _ambiguity(rr)[better]


def _established_first(
    run: _Run, f: int, m: _Matches, kept_here: np.ndarray, reacquire: np.ndarray
) -> np.ndarray:
    """(C, P) bool: placements that are placed but flagged and do not carry the track on
    (`_gate`): cameras finding a point again that the cameras still tracking it do not
    confirm, and points placed on top of another point.

    When the wing turns edge-on to most cameras, the features crowd together along the
    lines of sight of the one camera left, and a camera finding a point again matches a
    neighbour that looks the same (vein junctions do) as readily as the point itself: with
    one camera still tracking it, the two views agree wherever the match lies on that
    camera's line of sight (an epipolar ambiguity), and two cameras finding the same wrong
    neighbour outvote the right one in 3D. So a camera that tracked the point without a
    break (a good observation in the last two frames, `_stale`) is believed first:

    - with two or more such cameras, a returning camera must land within `_AGREE_PX` of
      where they put the point;
    - with one, the returning cameras must agree with it and with each other (max RPE
      within `_AGREE_PX`); a single returning camera only where no other match as good
      lies along that camera's line of sight (`_rivals_on_line`): otherwise the third view
      decides, frames later;
    - two points placed within `_APART_PX` of each other in one camera: the returning one
      (both, if neither tracked it without a break) is doubtful.

    Doubtful placements still count as placed (they are flagged for review); the track
    carries on from the cameras that are sure.
    """
    rig, opts = run.rig, run.opts
    C, P = run.C, run.P
    doubt = np.zeros((C, P), bool)
    placed = m.placed
    if not placed.any():
        return doubt
    stale = _stale(run, f) | reacquire
    with np.errstate(invalid="ignore"):
        strong = placed & (m.score >= opts.flag_score)
    est = (strong & ~stale) | kept_here
    back = strong & stale & ~kept_here
    uv = np.where(placed[..., None], m.new, run.sub[:, f])
    single: list[tuple[int, int, int]] = []  # (returning camera, point, tracking camera)
    for i in map(int, np.flatnonzero(back.any(0))):
        E, S = np.flatnonzero(est[:, i]), np.flatnonzero(back[:, i])
        if E.size == 0:
            continue  # `_wing_now` checked these against the wing's rigid motion
        if E.size >= 2:
            X = rig.triangulate(np.where(est[:, i, None], uv[:, i], np.nan)[:, None])[0]
            for cb in map(int, S):
                d = np.linalg.norm(rig[cb].project(X)[0] - uv[cb, i])
                doubt[cb, i] = not (d <= _AGREE_PX)
            continue
        if S.size == 1:
            single.append((int(S[0]), int(i), int(E[0])))
            continue
        use = est[:, i] | back[:, i]
        _, r = rig.triangulate(np.where(use[:, None], uv[:, i], np.nan)[:, None])
        if not (np.nanmax(r) <= _AGREE_PX):
            doubt[S, i] = True
    for cs in sorted({s[0] for s in single}):
        js = [(i, e) for cc, i, e in single if cc == cs]
        pts = np.array([i for i, _ in js], np.intp)
        donors = np.array([e for _, e in js], np.intp)
        doubt[cs, pts] = _rivals_on_line(run, f, cs, pts, donors, uv)
    # Two points on one spot: the one coming back (or both) is doubtful.
    for c in range(C):
        idx = np.flatnonzero(placed[c] | kept_here[c])
        if idx.size < 2:
            continue
        d = np.linalg.norm(uv[c, idx, None] - uv[c, None, idx], axis=-1)
        np.fill_diagonal(d, np.inf)
        for a, b in zip(*np.nonzero(np.triu(d < _APART_PX)), strict=True):
            ia, ib = int(idx[a]), int(idx[b])
            ea, eb = bool(est[c, ia]), bool(est[c, ib])
            if ea == eb:
                doubt[c, ia] = doubt[c, ib] = True
            else:
                doubt[c, ib if ea else ia] = True
    return doubt & placed


def _rivals_on_line(
    run: _Run,
    f: int,
    c: int,
    pts: np.ndarray,
    donors: np.ndarray,
    uv: np.ndarray,
    span_px: float = 24.0,
    step_px: float = 3.0,
    apart_px: float = 3.0,
) -> np.ndarray:
    """(n,) bool: for points ``pts`` found again in camera ``c`` and tracked by one other
    camera (``donors``), whether another match as good lies along the donor's line of sight
    in camera ``c`` (within ``span_px`` of the match and more than ``apart_px`` from it):
    then the two views cannot tell the point from that neighbour."""
    rig, opts, t = run.rig, run.opts, run.t
    img = run.grey(c, f)
    n = len(pts)
    out = np.zeros(n, bool)
    if img is None or n == 0:
        return out
    here = uv[c, pts]
    T = [run.T_last[c, pts]]
    if run.has_man[c, pts].any():
        hm = run.has_man[c, pts][:, None, None]
        T.append(np.where(hm, run.T_man[c, pts], run.T_last[c, pts]))
    fresh = np.zeros((n, t, t), np.float32)
    for d in np.unique(donors):
        j = np.flatnonzero(donors == d)
        gd = run.grey(int(d), f)
        if gd is not None:
            fresh[j] = M.patches(gd, uv[int(d), pts[j]], t)
    T.append(fresh)
    own = _best_of(img, T, here, 1.0, opts.method)
    level = np.minimum(np.nan_to_num(own.score, nan=1.0), 1.0) - 0.05
    for d in np.unique(donors):
        j = np.flatnonzero(donors == d)
        cam = rig[int(d)]
        o = np.asarray(cam.perspective_centre, float)
        ray = cam.rays(uv[int(d), pts[j]])
        w = np.full((rig.n_cameras, len(j), 2), np.nan)
        w[int(d)] = uv[int(d), pts[j]]
        w[c] = here[j]
        X0 = rig.triangulate(w)[0]
        lam0 = np.sum((X0 - o) * ray, 1)
        a = rig[c].project(o + (lam0 - 0.5)[:, None] * ray)
        b = rig[c].project(o + (lam0 + 0.5)[:, None] * ray)
        px_mm = np.linalg.norm(b - a, axis=1)
        ok = np.isfinite(px_mm) & (px_mm > 1e-6)
        k_max = int(np.ceil(span_px / step_px))
        for k in range(-k_max, k_max + 1):
            if k == 0:
                continue
            lam = lam0 + k * step_px / np.where(ok, px_mm, np.nan)
            pred = rig[c].project(o + lam[:, None] * ray)
            r = _best_of(img, [Tk[j] for Tk in T], pred, step_px, opts.method)
            with np.errstate(invalid="ignore"):
                hit = r.ok & (r.score >= opts.flag_score) & (r.score >= level[j])
                hit &= np.linalg.norm(r.xy - here[j], axis=1) > apart_px
            if not hit.any():
                continue
            q = np.flatnonzero(hit)
            w2 = w[:, q].copy()
            w2[c] = r.xy[q]
            _, rpe = rig.triangulate(w2)
            on_line = np.nanmax(rpe, axis=0) <= _AGREE_PX
            out[j[q[on_line]]] = True
    return out


def _gate(
    run: _Run,
    f: int,
    m: _Matches,
    kept_here: np.ndarray,
    reacquire: np.ndarray,
    doubt: np.ndarray | None = None,
):
    """Which placements to flag, and which observations carry the track on.

    RPE from a robust triangulation of the placed and kept observations; flagged: doubtful
    (score, ambiguity, offset from the prediction), RPE above the threshold, seen in one
    camera only (nothing checks it; a neighbour looks the same), or found again from the
    wing's estimated motion (the first frame back is doubtful), or seen nearly edge-on
    (|cos| below `_FLAG_COS`: the feature is a sliver, maybe gone), or much darker or
    brighter than its template (`_dimmed`: seen through the body's shadow). Returns (rpe, flag,
    good_obs), each (C, P); good_obs: consistent observations (good score, RPE below the
    threshold, near the prediction - or far from it but within `_CONFIRM_PX` of where two or
    more other cameras put it, `_others_put_it`), even if flagged as ambiguous, and the kept
    ones.
    """
    opts, rig, thr = run.opts, run.rig, run.thr
    placed = m.placed
    rpe = np.full((run.C, run.P), np.nan)
    use = placed | kept_here
    if rig is not None and placed.any():
        _, rpe = robust_triangulate(rig, np.where(use[..., None], run.sub[:, f], np.nan), thr)
    offset = m.dpred * opts.search_px / run.radius
    flag = (placed & opts.doubtful(m.score, m.amb, offset)) | (placed & (rpe > thr))
    if rig is not None:
        flag |= placed & (use.sum(0) < 2)[None] | (placed & reacquire)
        flag |= placed & (run.cos_view < _FLAG_COS)
    run.dimmed = _dimmed(run, f, placed)
    flag |= run.dimmed
    with np.errstate(invalid="ignore"):
        near = ~(offset > opts.flag_offset * opts.search_px)
        # Far from a poor prediction but where the other cameras put it: right.
        agree = (
            _others_put_it(rig, run.sub[:, f], use) <= _CONFIRM_PX
            if rig is not None
            else np.zeros_like(placed)
        )
        good_obs = (
            placed & (m.score >= opts.flag_score) & ~(rpe > thr) & (near | agree)
        ) | kept_here
    if doubt is not None:
        flag |= placed & doubt
        good_obs &= ~(doubt & ~kept_here)
    with np.errstate(invalid="ignore"):
        causes = {
            1: rpe > thr,
            2: m.score < opts.flag_score,
            3: m.amb > opts.flag_ambiguity,
            4: offset > opts.flag_offset * opts.search_px,
            8: run.dimmed,
        }
    if rig is not None:
        causes[5] = np.broadcast_to((use.sum(0) < 2)[None], placed.shape)
        causes[6] = reacquire
        causes[7] = run.cos_view < _FLAG_COS
    if doubt is not None:
        causes[9] = doubt
    why = np.zeros((run.C, run.P), np.int8)
    for code in _WHY_ORDER:
        if code in causes:
            why[flag & np.asarray(causes[code], bool)] = code
    run.why = why
    run.offset = offset
    return rpe, flag, good_obs


def _off_shape(
    run: _Run, f: int, X: np.ndarray, new_start: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """(off (P,) bool, X_fit (P, 3)): the points whose 3D positions this frame (``X``, from
    the good observations) do not fit the wing's shape, and where the shape puts them.

    A wing is nearly rigid (on the corpus the distances between its features change by less
    than 4% of the spacing of neighbours over a flight), and a point that took a
    neighbour's place - in every camera at once, so that nothing else notices - is a spacing
    of neighbours off its shape. The rigid motion that takes the points' shape
    (``run.shape0``: their starting positions, then where they last fitted it, so that it
    follows the wing's slow bending) to ``X`` is fitted (Kabsch), the worst-fitting point
    left out while one is off by more than `_SHAPE_TOL` times the median spacing of
    neighbours (at least 5 points, half of those known, kept). Nothing is off with fewer
    than 5 points known.
    """
    P = run.P
    off = np.zeros(P, bool)
    X_fit = np.full((P, 3), np.nan)
    S0 = run.shape0
    ok = np.isfinite(X).all(1) & np.isfinite(S0).all(1) & run.active & ~new_start
    idx = np.flatnonzero(ok)
    if idx.size < 5:
        return off, X_fit
    known = np.flatnonzero(np.isfinite(S0).all(1))
    d = np.linalg.norm(S0[known, None] - S0[None, known], axis=-1)
    np.fill_diagonal(d, np.inf)
    tol = _SHAPE_TOL * float(np.median(d.min(1)))
    keep = np.ones(idx.size, bool)
    res = np.zeros(idx.size)
    fit = None
    while keep.sum() >= max(5, (idx.size + 1) // 2):
        fit = _motion_between(S0[idx[keep]], X[idx[keep]])
        if fit is None:
            return off, X_fit
        R, b = fit
        res = np.linalg.norm(S0[idx] @ R.T + b - X[idx], axis=1)
        worst = int(np.argmax(np.where(keep, res, -1.0)))
        if res[worst] <= tol:
            break
        keep[worst] = False
    else:
        return off, X_fit  # no consensus: the shape cannot say
    if fit is None:
        return off, X_fit
    R, b = fit
    X_fit = S0 @ R.T + b
    off[idx] = res > tol
    # The shape follows the wing's slow bending: the points that fit it well now are where
    # it has them from here on - only from a fit to most of the points (a fit to a few,
    # some of them on a neighbour, bends the shape towards them, and a point creeping
    # off along one camera's line of sight is then followed instead of seen).
    if keep.sum() >= max(5, int(np.ceil(_SHAPE_MOST * known.size))):
        fits = idx[res <= 0.5 * tol]
        S0[fits] = (X[fits] - b) @ R
    return off, X_fit


def _reset_off_shape(
    run: _Run, f: int, off: np.ndarray, wrong: np.ndarray, X_fit: np.ndarray, good_obs
) -> None:
    """Points off the wing's shape (`_off_shape`) start again: their 3D history is dropped,
    and so is the 2D one of the cameras that put them elsewhere than the shape does
    (``wrong`` (C, P): on a neighbour); where fewer than two cameras remain, the shape's
    position becomes their estimate, and those cameras find them again from there."""
    for i in np.flatnonzero(off & np.isfinite(X_fit).all(1)):
        run.hist_X[i].clear()
        for c in np.flatnonzero(wrong[:, i]):
            run.hist_uv[c][i].clear()
        if good_obs[:, i].sum() < 2:
            run.hist_E[i][:] = [(f, np.array(X_fit[i], float))]
            run.X_prev[i] = X_fit[i]


def _dimmed(run: _Run, f: int, placed: np.ndarray) -> np.ndarray:
    """(C, P) bool: placements whose surroundings are much darker or brighter (mean grey
    level outside `_DIM_RATIO` .. 1 / `_DIM_RATIO` of) the template they were found with:
    a feature seen through the body (back-lit, it passes a fifth of the light) or its
    shadow still matches - the correlation ignores the gain - but may not be there."""
    out = np.zeros_like(placed)
    for c in range(run.C):
        img = run.grey(c, f)
        idx = np.flatnonzero(placed[c])
        if img is None or idx.size == 0:
            continue
        now = M.patches(img, run.sub[c, f, idx], run.t).mean((1, 2))
        was = run.T_last[c, idx].mean((1, 2))
        with np.errstate(invalid="ignore", divide="ignore"):
            r = now / was
        out[c, idx] = (r < _DIM_RATIO) | (r > 1 / _DIM_RATIO)
    return out


def _others_put_it(rig, uv: np.ndarray, use: np.ndarray) -> np.ndarray:
    """(C, P) px: each observation's distance from where the point's other observations put
    it (their triangulation, projected into its camera: leave one out); NaN where fewer than
    two others are used (``use`` (C, P) of ``uv`` (C, P, 2))."""
    C, P = use.shape
    out = np.full((C, P), np.nan)
    cols = np.flatnonzero(use.sum(0) >= 3)
    if cols.size == 0:
        return out
    w = np.where(use[:, cols, None], uv[:, cols], np.nan)
    for c in range(C):
        k = np.flatnonzero(use[c, cols])
        if k.size == 0:
            continue
        o = w[:, k].copy()
        o[c] = np.nan
        X = rig.triangulate(o)[0]
        out[c, cols[k]] = np.linalg.norm(rig[c].project(X) - w[c, k], axis=1)
    return out


def _carry_wing(run: _Run, f: int, good_obs: np.ndarray, new_start: np.ndarray) -> np.ndarray:
    """The points' 3D positions at frame ``f`` (P, 3): triangulated from the good
    observations where two remain; for the active points most cameras lost, the wing's
    rigid motion (`_wing_moves_as_a_whole`) gives an estimate, kept in ``hist_E`` (a
    prediction for the cameras that lost them). Returns the triangulated ones (NaN where
    fewer than two cameras); updates ``run.X_prev``.
    """
    if run.rig is None:
        return np.full((run.P, 3), np.nan)
    X_state = _to_3d(run, f, good_obs)
    if _RIGID_REACQUIRE:
        fitted: list = []
        X_est = _wing_moves_as_a_whole(
            run.rig,
            X_state,
            run.X_prev,
            good_obs,
            run.sub[:, f],
            run.active & ~new_start,
            prior=run.motion,
            fitted=fitted,
        )
        run.motion = fitted[0] if fitted else _motion_between(run.X_prev, X_state)
        for i in np.flatnonzero(np.isfinite(X_est).all(1) & ~np.isfinite(X_state).all(1)):
            _push(run.hist_E[i], f, X_est[i])
        run.X_prev = np.where(np.isfinite(X_est).all(1, keepdims=True), X_est, run.X_prev)
    return X_state


def _advance_points(run, f, good_obs, new_start, X_kept, X_state, want, m, rpe) -> None:
    """Each point's 3D history, failures and stopping after frame ``f``.

    A point with a good observation in at least one camera (with one camera left, it goes on
    in 2D there) is not failing; one without for ``max_failures`` frames in a row is
    stopped, the reason (`_lost_reason`) in ``report.stopped`` - unless the wing's rigid
    motion still carries it (`_carry_wing`): it is then searched for where that puts it,
    and found again when the feature comes back into view.
    """
    need = 1
    for i in range(run.P):
        if not (run.active[i] or new_start[i]):
            continue
        Xi = X_kept[i] if new_start[i] else X_state[i]
        if np.isfinite(Xi).all():
            _push(run.hist_X[i], f, Xi)
        if new_start[i]:
            continue
        if int(good_obs[:, i].sum()) >= need:
            run.failures[i] = 0
            continue
        run.failures[i] += 1
        carried = bool(run.hist_E[i]) and run.hist_E[i][-1][0] == f
        if run.failures[i] >= run.max_failures and not carried:
            run.active[i] = False
            why = _lost_reason(
                run.opts,
                want[:, i],
                m.score[:, i],
                rpe[:, i],
                m.dpred[:, i] / run.radius[:, i],
                run.thr,
                run.max_failures,
            )
            run.report.stopped.append((run.names[run.pts[i]], f, why))


def _follow(run, f, good_obs, placed, kept_here, new_start) -> None:
    """Templates and 2D histories follow the good new observations of frame ``f`` (and the
    kept ones of points already started)."""
    for c in range(run.C):
        upd = good_obs[c] & placed[c] & ~run.dimmed[c]  # a dimmed view keeps the old one
        if upd.any() and run.grey(c, f) is not None:
            idx = np.flatnonzero(upd)
            run.T_last[c, idx] = run.templates_at(c, f, run.sub[c, f, idx])
            run.has_last[c, idx] = True
        for i in np.flatnonzero(upd | (kept_here[c] & ~new_start)):
            _push(run.hist_uv[c][i], f, run.sub[c, f, i])


def _collect(run: _Run, f: int, m: _Matches, rpe: np.ndarray, flag: np.ndarray) -> None:
    """Frame ``f``'s placements into the run's output; frames behind the run leave the
    image cache."""
    c_i, p_i = np.nonzero(m.placed)
    o = run.out
    o["c"].append(c_i)
    o["f"].append(np.full(len(c_i), f))
    o["p"].append(run.pts_arr[p_i])
    o["xy"].append(m.new[c_i, p_i])
    o["s"].append(m.score[c_i, p_i])
    o["rpe"].append(rpe[c_i, p_i])
    o["flag"].append(flag[c_i, p_i])
    o["why"].append(np.where(flag[c_i, p_i], run.why[c_i, p_i], 0))
    o["off"].append(run.offset[c_i, p_i])
    for key in [key for key in run.grey_cache if key[1] == f - 2 * run.direction]:
        del run.grey_cache[key]


def _placements(run: _Run) -> dict[str, np.ndarray]:
    """The run's placements so far (``run.out``), as arrays."""
    o = run.out
    if not o["c"]:
        z = np.zeros(0, np.intp)
        return {"c": z, "f": z, "p": z, "xy": np.zeros((0, 2)), "s": np.zeros(0),
                "rpe": np.zeros(0), "flag": np.zeros(0, bool), "why": np.zeros(0, np.int8),
                "off": np.zeros(0)}  # fmt: skip
    return {k: np.concatenate(v) for k, v in o.items()}


def _back_run(run: _Run) -> _Run | None:
    """A run the other way through the same frames (the fill back), or None when there is
    nothing to fill.

    What the run placed and did not flag is kept as it is (like a hand click: it restarts
    the point's templates and history wherever it is); what it left empty or flagged, where
    it may write, is searched again, from the frames where the point was found again
    backwards - templates from the good frames after, the prediction from the frames
    after, the same gates, consistency and shape checks.
    """
    o = _placements(run)
    C, F, P = run.writable.shape
    flagged = np.zeros((C, F, P), bool)
    pidx = {int(p): i for i, p in enumerate(run.pts)}
    ii = np.array([pidx[int(p)] for p in o["p"]], np.intp)
    flagged[o["c"], o["f"], ii] = o["flag"]
    sub = run.sub.copy()
    sub[flagged] = np.nan
    writable = run.writable & (flagged | ~np.isfinite(run.sub).all(-1))
    kept = np.isfinite(sub).all(-1) & ~writable
    order = run.order[::-1].copy()
    inside = np.zeros(F, bool)
    inside[order] = True
    if not (writable & inside[None, :, None]).any() or not kept[:, inside].any():
        return None
    frames = run.frames
    if isinstance(frames, ReadAhead):  # decoding ahead the other way
        frames = ReadAhead(frames.frames, -frames.direction, frames.count)
    back = _new_run(
        run.session,
        frames,
        run.opts,
        run.A,
        run.B,
        -run.direction,
        order,
        run.pts,
        run.max_failures,
        run.first_search_px,
    )
    back.sub, back.writable, back.kept_mask = sub, writable, kept
    back.grey_cache = {}
    return back


def _merge_back(run: _Run, back: _Run) -> None:
    """The fill back: the placements of the run back (``back``) into ``run.out`` where the
    run left the observation empty, or flagged it and the run back did not; a placement
    the run did not flag is never replaced (it was kept in the run back)."""
    a, b = _placements(run), _placements(back)
    if b["c"].size == 0:
        return
    F, P = run.sub.shape[1], int(max(run.pts)) + 1
    key_a = (a["c"] * F + a["f"]) * P + a["p"]
    key_b = (b["c"] * F + b["f"]) * P + b["p"]
    row = {int(k): j for j, k in enumerate(key_a.tolist())}
    replace = np.zeros(len(key_b), bool)
    add = np.zeros(len(key_b), bool)
    at = np.full(len(key_b), -1)
    for j, k in enumerate(key_b.tolist()):
        r = row.get(int(k))
        if r is None:
            add[j] = True
        elif a["flag"][r] and not b["flag"][j]:
            replace[j], at[j] = True, r
    _edge_on_after_all(run, back, b, add | replace)
    for k in a:
        a[k][at[replace]] = b[k][replace]
    run.out = {k: [a[k], b[k][add]] for k in a}


def _stops_after_fill_back(run: _Run) -> None:
    """``report.stopped`` as the two runs leave it: a stop of the run is where a point was
    lost, from its first failed frame on, until a kept observation restarts it (or the
    range ends). Where the fill back found the point again in every frame of that span
    (an unflagged placement in a camera), the stop is dropped; where frames stay empty,
    the reason says how many, of how many, the fill back left."""
    if not run.report.stopped:
        return
    o = _placements(run)
    P = len(run.pts)
    F = run.sub.shape[1]
    pidx = {int(p): i for i, p in enumerate(run.pts)}
    found = np.array(run.kept_mask.any(0), bool)  # (F, P): a kept observation in a camera
    good = ~o["flag"]
    if good.any():
        ii = np.array([pidx[int(p)] for p in o["p"][good]], np.intp)
        found[o["f"][good], ii] = True
    kept_any = np.asarray(run.kept_mask.any(0), bool)
    pos = np.full(F, -1)
    pos[run.order] = np.arange(len(run.order))
    local = {run.names[p]: i for i, p in enumerate(run.pts)}
    still = []
    for name, f, why in run.report.stopped:
        i, k = local.get(name), int(pos[f]) if 0 <= f < F else -1
        if i is None or k < 0 or i >= P:
            still.append((name, f, why))
            continue
        k0 = max(0, k - (run.max_failures - 1))  # the first failed frame
        span = []
        for g in run.order[k0:]:
            if g != run.order[k0] and kept_any[g, i]:
                break  # a kept observation restarts the point here
            span.append(int(g))
        lost = int((~found[span, i]).sum())
        if lost == 0:
            continue
        if lost < len(span):
            n = len(span)
            why = f"{why}; the fill back found it again in {n - lost} of the {n} frames after"
        still.append((name, f, why))
    run.report.stopped = still


def _edge_on_after_all(run: _Run, back: _Run, b: dict, new: np.ndarray) -> None:
    """The run back's placements taken (``new`` of ``b``) flagged where, with both runs'
    observations of the frame, the camera sees the surface at the point more edge-on than
    `_FLAG_COS` (the run back judged it from its own estimate of the wing's pose, which
    in a frame the first run mostly left empty is only estimated)."""
    if run.rig is None or not new.any():
        return
    pidx = {int(p): i for i, p in enumerate(run.pts)}
    for f in np.unique(b["f"][new]):
        rows = np.flatnonzero(new & (b["f"] == f))
        X, _ = robust_triangulate(run.rig, back.sub[:, int(f)], run.thr)
        cosv = _view_cos(run.rig, X, _normals_of(X))
        ii = np.array([pidx[int(p)] for p in b["p"][rows]], np.intp)
        with np.errstate(invalid="ignore"):
            edge = cosv[b["c"][rows], ii] < _FLAG_COS
        r = rows[edge & ~b["flag"][rows]]
        b["flag"][r] = True
        b["why"][r] = 7


def _finish(run: _Run) -> None:
    """The collected placements into the report."""
    o = run.out
    _fill(run.report, o["c"], o["f"], o["p"], o["xy"], o["s"], o["rpe"], o["flag"])
    if o["why"]:
        run.report.reasons = _reasons(
            np.concatenate(o["why"]), run.report.rpe, run.report.score, np.concatenate(o["off"])
        )


def _reasons(why, rpe, score, offset) -> list[str]:
    """Each placement's reason in words ("" where it is not flagged)."""
    out = []
    for code, r, sc, off in zip(
        why.tolist(), rpe.tolist(), score.tolist(), offset.tolist(), strict=True
    ):
        if code == 1:
            out.append(REASON_RPE.format(r))
        elif code == 2:
            out.append(REASON_SCORE.format(sc))
        elif code == 4:
            out.append(_WHY_TEXT[4].format(off))
        else:
            out.append(_WHY_TEXT.get(code, ""))
    return out


def _normals_of(X: np.ndarray, k: int = 6) -> np.ndarray:
    """Unit normals (P, 3) of the surface through the points ``X`` (P, 3): the
    least-variance direction of each point's ``k`` nearest neighbours (and itself). NaN where
    fewer than 4 points are known or the neighbourhood is nearly a line."""
    P = len(X)
    out = np.full((P, 3), np.nan)
    fin = np.flatnonzero(np.isfinite(X).all(1))
    if len(fin) < 4:
        return out
    Y = X[fin]
    kk = min(k, len(fin) - 1)
    d = np.linalg.norm(Y[:, None] - Y[None], axis=-1)
    nb = np.argsort(d, axis=1)[:, : kk + 1]
    Z = Y[nb] - Y[nb].mean(1, keepdims=True)
    w, v = np.linalg.eigh(np.einsum("nki,nkj->nij", Z, Z))
    ok = w[:, 1] > 4 * np.maximum(w[:, 0], 1e-12)
    out[fin[ok]] = v[ok, :, 0]
    return out


def _view_cos(rig, X: np.ndarray, nrm: np.ndarray) -> np.ndarray:
    """(C, P) |cos| of the angle between each camera's line of sight to ``X`` (P, 3) and the
    surface normals ``nrm`` (P, 3): 1 face-on, 0 edge-on; NaN where either is unknown."""
    out = np.full((rig.n_cameras, len(X)), np.nan)
    for c in range(rig.n_cameras):
        ray = X - np.asarray(rig[c].perspective_centre, float)
        with np.errstate(invalid="ignore", divide="ignore"):
            out[c] = np.abs(np.sum(ray * nrm, 1)) / np.linalg.norm(ray, axis=1)
    return out


def _view_warp(rig, img, cd: int, ct: int, X, nrm, centres, t: int, h_mm: float = 0.02):
    """Templates (n, t, t) of camera ``cd``'s image ``img`` at ``centres`` (n, 2), warped
    into camera ``ct``'s view of the surface at ``X`` (n, 3) with normals ``nrm`` (n, 3).

    The surface's tangent plane at each point maps between the two views by a local affine
    map (the Jacobians of both projections, with the full lens model, by central differences
    ``h_mm`` along the plane): the template samples the donor image at the target's pixel
    offsets carried through it (bilinear). A feature seen at another angle, or from the
    other side of the wing (a mirror image), then looks as this camera sees it. Zero
    templates where the map is not defined (no normal; the target edge-on).
    """
    n = len(X)
    out = np.zeros((n, t, t), np.float32)
    ok = np.isfinite(X).all(1) & np.isfinite(nrm).all(1) & np.isfinite(centres).all(1)
    if not ok.any():
        return out
    Xo, No, Co = X[ok], nrm[ok], centres[ok]
    helper = np.where(np.abs(No[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    e1 = np.cross(No, helper)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(No, e1)
    steps = np.stack([e1, -e1, e2, -e2], 1) * h_mm  # (m, 4, 3)
    Q = (Xo[:, None] + steps).reshape(-1, 3)

    def jac(c):
        u = rig[c].project(Q).reshape(-1, 4, 2)
        return np.stack([u[:, 0] - u[:, 1], u[:, 2] - u[:, 3]], -1) / (2 * h_mm)  # (m, 2, 2)

    Jd, Jt = jac(cd), jac(ct)
    det = np.linalg.det(Jt)
    good = np.abs(det) > 1e-6 * np.maximum(np.abs(Jd).max((1, 2)) ** 2, 1e-12)
    Aff = np.zeros_like(Jd)
    Aff[good] = Jd[good] @ np.linalg.inv(Jt[good])  # target offsets -> donor offsets
    hw = (t - 1) / 2.0
    gy, gx = np.mgrid[0:t, 0:t]
    q = np.stack([gx.ravel() - hw, gy.ravel() - hw], 1)  # (t*t, 2) (x, y)
    pos = Co[:, None] + np.einsum("mij,kj->mki", Aff, q)  # (m, t*t, 2)
    H, W = img.shape
    x = np.clip(pos[..., 0], 0, W - 1.001)
    y = np.clip(pos[..., 1], 0, H - 1.001)
    x0, y0 = np.floor(x).astype(np.intp), np.floor(y).astype(np.intp)
    fx, fy = x - x0, y - y0
    v = (
        img[y0, x0] * (1 - fx) * (1 - fy)
        + img[y0, x0 + 1] * fx * (1 - fy)
        + img[y0 + 1, x0] * (1 - fx) * fy
        + img[y0 + 1, x0 + 1] * fx * fy
    )
    res = v.reshape(-1, t, t).astype(np.float32)
    res[~good] = 0.0
    out[ok] = res
    return out


def _epipolar_search(
    run: _Run,
    img,
    c: int,
    donors,
    uv_d,
    X0,
    cands,
    span_px: float = 24.0,
    step_px: float = 4.0,
    agree_px: float = 1.5,
) -> M.MatchResult:
    """Points seen well by one camera only (``donors`` (n,), at ``uv_d`` (n, 2)), searched for
    in camera ``c`` along the image of that camera's line of sight.

    Their depth along the line is the uncertain part of the estimate ``X0`` (n, 3) (the
    wing's rigid motion fitted from one camera): the line's image is sampled every
    ``step_px`` within ``span_px`` either side of ``X0``'s projection, each sample searched
    (radius ``step_px``) with every candidate template of ``cands``; the best match is kept
    where the two cameras then agree in 3D (reprojection error below ``agree_px`` in both).
    """
    rig = run.rig
    n = len(donors)
    out = M.MatchResult(
        np.full((n, 2), np.nan), np.full(n, np.nan), np.zeros(n, bool), np.full(n, np.nan)
    )
    best = np.full(n, -np.inf)
    for d in np.unique(donors):
        j = np.flatnonzero(donors == d)
        cam = rig[int(d)]
        o = np.asarray(cam.perspective_centre, float)
        ray = cam.rays(uv_d[j])  # (m, 3)
        lam0 = np.sum((X0[j] - o) * ray, 1)
        a = rig[c].project(o + (lam0 - 0.5)[:, None] * ray)
        b = rig[c].project(o + (lam0 + 0.5)[:, None] * ray)
        px_mm = np.linalg.norm(b - a, axis=1)
        ok = np.isfinite(px_mm) & (px_mm > 1e-6)
        if not ok.any():
            continue
        j, ray, lam0, px_mm = j[ok], ray[ok], lam0[ok], px_mm[ok]
        k_max = int(np.ceil(span_px / step_px))
        for k in range(-k_max, k_max + 1):
            lam = lam0 + k * step_px / px_mm
            pred = rig[c].project(o + lam[:, None] * ray)
            r = _best_of(img, [T[j] for T in cands], pred, step_px, run.opts.method)
            sc = np.where(r.ok, r.score, -np.inf)
            take = sc > best[j]
            jj = j[take]
            out.xy[jj], out.score[jj], out.ok[jj] = r.xy[take], r.score[take], True
            _ambiguity(out)[jj] = _ambiguity(r)[take]
            best[jj] = sc[take]
    fin = out.ok & np.isfinite(out.xy).all(1)
    if fin.any():
        kf = np.flatnonzero(fin)
        uv = np.full((rig.n_cameras, len(kf), 2), np.nan)
        uv[donors[kf], np.arange(len(kf))] = uv_d[kf]
        uv[c, np.arange(len(kf))] = out.xy[kf]
        _, rpe = rig.triangulate(uv)
        worst = np.nanmax(rpe, axis=0)
        out.ok[kf[~(worst <= agree_px)]] = False
    return out


def _second_pass(run: _Run, f: int, m: _Matches, todo, want, X_wing: np.ndarray) -> int:
    """Retry the cameras that found nothing, predicted from this frame's good matches.

    Where two or more cameras matched a point well, its 3D position now is known better than
    any extrapolation; where one did, the wing's rigid motion fitted to every point's good
    matches this frame (``X_wing`` (P, 3), `_wing_moves_as_a_whole`) gives it. Projected into
    the cameras that failed (and see the point's side of the wing at more than
    `_EDGE_ON_COS`), it is searched for (half the radius) with the camera's last template,
    its original one, and a template of the point from the best camera this frame: as it is,
    and warped into this camera's view by the surface's local orientation (`_view_warp`:
    after a turn of the wing, or seen from the other side, the old ones no longer look
    alike). Fills ``m`` in place; returns the number placed of those ``want`` (C, P) had
    searched (the others were never counted as skipped).
    """
    rig, opts, t = run.rig, run.opts, run.t
    placed = m.placed
    with np.errstate(invalid="ignore"):
        good = placed & (m.score >= opts.flag_score)
    n_good = good.sum(0)
    retry = run.writable[:, f] & ~placed & (todo & (n_good >= 1))[None]
    if not retry.any():
        return 0
    cols = np.flatnonzero(retry.any(0))
    X, rpe = robust_triangulate(rig, np.where(good[:, cols, None], m.new[:, cols], np.nan), run.thr)
    bad = np.nanmax(np.where(good[:, cols], rpe, 0), axis=0) > run.thr
    X[bad | (n_good[cols] < 2)] = np.nan
    X = np.where(np.isfinite(X).all(1, keepdims=True), X, X_wing[cols])
    X = np.where(np.isfinite(X).all(1, keepdims=True), X, run.X_prev[cols])
    ok = np.isfinite(X).all(1)
    if not ok.any():
        return 0
    cols, X = cols[ok], X[ok]
    nrm = run.normals[cols]
    uv = rig.project(X)  # (C, n, 2)
    cosv = _view_cos(rig, X, nrm)
    n_placed = 0
    for c in range(run.C):
        img = run.grey(c, f)
        if img is None:
            continue
        H, W = img.shape
        inside = np.isfinite(uv[c]).all(1) & (uv[c] >= 0).all(1)
        inside &= (uv[c, :, 0] <= W - 1) & (uv[c, :, 1] <= H - 1)
        sel = np.flatnonzero(retry[c, cols] & inside & ~(cosv[c] < _EDGE_ON_COS))
        if sel.size == 0:
            continue
        pts = cols[sel]
        pred = uv[c, sel]
        cands = [run.T_last[c, pts]]
        if run.has_man[c, pts].any():
            hm = run.has_man[c, pts][:, None, None]
            cands.append(np.where(hm, run.T_man[c, pts], run.T_last[c, pts]))
        donors = np.argmax(np.where(good[:, pts], m.score[:, pts], -np.inf), axis=0)
        fresh = np.zeros((len(pts), t, t), np.float32)
        warped = np.zeros((len(pts), t, t), np.float32)
        for d in np.unique(donors):
            j = np.flatnonzero(donors == d)
            gd = run.grey(int(d), f)
            if gd is None:
                continue
            fresh[j] = M.patches(gd, m.new[int(d), pts[j]], t)
            warped[j] = _view_warp(
                rig, gd, int(d), c, X[sel[j]], nrm[sel[j]], m.new[int(d), pts[j]], t
            )
        cands += [fresh, warped]
        r = _best_of(img, cands, pred, max(2.0, opts.search_px / 2), opts.method)
        with np.errstate(invalid="ignore"):
            fin = r.ok & (r.score >= opts.skip_score)
        one = n_good[pts] == 1
        if one.any():
            # One camera has the point: its depth along that camera's line of sight is what
            # is uncertain, so it is searched for along the line's image here.
            j = np.flatnonzero(one)
            re = _epipolar_search(
                run,
                img,
                c,
                donors[j],
                m.new[donors[j], pts[j]],
                X[sel[j]],
                [T[j] for T in cands],
            )
            r.xy[j], r.score[j], _ambiguity(r)[j] = re.xy, re.score, _ambiguity(re)
            with np.errstate(invalid="ignore"):
                fin[j] = re.ok & (re.score >= opts.flag_score)
        pi = pts[fin]
        m.new[c, pi] = r.xy[fin]
        m.score[c, pi] = r.score[fin]
        m.amb[c, pi] = _ambiguity(r)[fin]
        m.dpred[c, pi] = 0.0  # re-predicted from this frame: the offset test does not apply
        n_placed += int(want[c, pi].sum())  # the others were not counted as skipped
    return n_placed


def _consistency_pass(
    rig,
    f,
    new,
    score,
    amb,
    dpred,
    placed,
    kept,
    sub_f,
    opts,
    grey,
    t,
    tol_px: float = _CONSISTENT_PX,
    exclude: np.ndarray | None = None,
) -> None:
    """Re-match observations that the other cameras disagree with, by more than ``tol_px``.

    A template centred a little off the feature (a click off its spot, a spot next to
    another mark) matches well but a little off, and the offset creeps on frame after frame;
    the RPE gate (4 px) does not see it, and the 3D prediction it feeds is off too. Where a
    point has at least three good observations (score >= ``flag_score``, or kept), each is
    compared with its position triangulated from the others (leave one out) and projected
    into its camera; where they are further apart than ``tol_px``, the camera is searched
    again there with a template of the feature from the best other camera this frame (a
    marked spot looks alike from every side), and the new match is taken when it scores well
    and lands at most half as far from the others' position. In place, like `_second_pass`.
    Observations marked in ``exclude`` (C, P) (`_established_first`'s doubtful ones) neither
    decide for the others nor are re-matched: two cameras that found the same wrong
    neighbour would otherwise move the camera that kept the point onto it.
    """
    C, P = placed.shape
    with np.errstate(invalid="ignore"):
        good = (placed & (score >= opts.flag_score)) | kept
    if exclude is not None:
        good &= ~(exclude & ~kept)
    cols = np.flatnonzero((good.sum(0) >= 3) & placed.any(0))
    if cols.size == 0:
        return
    uv = np.where(placed[:, cols, None], new[:, cols], sub_f[:, cols])
    uv = np.where(good[:, cols, None], uv, np.nan)
    n = cols.size
    loo = np.repeat(uv[:, None], C, axis=1)  # (C views, C left out, n, 2)
    for c in range(C):
        loo[c, c] = np.nan
    X, _ = rig.triangulate(loo.reshape(C, C * n, 2))
    X = X.reshape(C, n, 3)
    with np.errstate(invalid="ignore"):
        own_score = np.where(placed[:, cols], score[:, cols], 1.0)  # kept ones score as 1
    for c in range(C):
        proj = rig[c].project(X[c])  # (n, 2): camera c from the others
        resid = np.linalg.norm(new[c, cols] - proj, axis=1)
        bad = placed[c, cols] & good[c, cols] & (resid > tol_px)
        img = grey(c, f)
        if not bad.any() or img is None:
            continue
        sel = np.flatnonzero(bad)
        pts = cols[sel]
        sc = np.where(good[:, pts], own_score[:, sel], -np.inf)
        sc[c] = -np.inf
        donors = np.argmax(sc, axis=0)
        fresh = np.zeros((len(pts), t, t), np.float32)
        for d in np.unique(donors):
            j = np.flatnonzero(donors == d)
            gd = grey(int(d), f)
            if gd is not None:
                fresh[j] = M.patches(gd, uv[int(d), sel[j]], t)
        r = M.match(img, fresh, proj[sel], max(2.0, opts.search_px / 2), opts.method)
        with np.errstate(invalid="ignore"):
            take = (
                r.ok
                & (r.score >= opts.flag_score)
                & (np.linalg.norm(r.xy - proj[sel], axis=1) <= 0.5 * resid[sel])
            )
        pi = pts[take]
        new[c, pi] = r.xy[take]
        score[c, pi] = np.maximum(r.score[take], 0.0)
        amb[c, pi] = _ambiguity(r)[take]
        dpred[c, pi] = 0.0  # re-predicted from this frame's other cameras


def _lost_reason(
    opts: TrackOptions,
    want: np.ndarray,
    score: np.ndarray,
    rpe: np.ndarray,
    offset: np.ndarray,
    thr: float,
    max_failures: int,
) -> str:
    """Why a point was given up, in words (per camera: ``score`` NaN where nothing was placed,
    ``offset`` the distance from the prediction as a fraction of the search radius)."""
    if not want.any():
        return "the predicted position left every image"
    lost = f"no good match for {max_failures} frame{'s' if max_failures != 1 else ''} in a row: "
    scale = "scores are the correlation with the point's template, 1 = identical"
    ok = np.isfinite(score)
    if not ok.any():
        return (
            lost + "no camera found anything like the point's template (every candidate "
            f"scored below {opts.skip_score:.2f}; {scale})"
        )
    best = float(np.nanmax(score))
    if best < opts.flag_score:
        return (
            lost + f"the best match scored {best:.2f}, below the {opts.flag_score:.2f} a "
            f"match needs ({scale})"
        )
    with np.errstate(invalid="ignore"):
        strong = ok & (score >= opts.flag_score)
        bad_rpe = strong & (rpe > thr)
        far = strong & (offset > opts.flag_offset)
    if bad_rpe.any():
        r = float(np.nanmin(rpe[bad_rpe]))
        return (
            lost + f"the matches (best score {best:.2f}) disagree between the cameras, a "
            f"reprojection error of {r:.1f} px or more, above the {thr:g} px threshold"
        )
    if far.any():
        d = float(np.nanmin(offset[far]))
        return (
            lost + f"the best match (score {best:.2f}) was {100 * d:.0f}% of the search "
            f"radius away from the predicted position (more than "
            f"{100 * opts.flag_offset:.0f}% is taken for a neighbour)"
        )
    return lost + "no match both strong and consistent with the other cameras"


def _wing_moves_as_a_whole(
    rig,
    X_state: np.ndarray,
    X_prev: np.ndarray,
    good: np.ndarray,
    uv: np.ndarray,
    active: np.ndarray,
    everything: bool = False,
    prior: tuple[np.ndarray, np.ndarray] | None = None,
    fitted: list | None = None,
) -> np.ndarray:
    """3D positions for the active points that fewer than two cameras see well this frame.

    When the wing turns edge-on to most cameras, a point is left in one camera (or none) and
    has no 3D position; extrapolated from before, its prediction drifts off in the cameras
    that lost it, and when it comes back there it is not found. But the wing moves as a
    whole: the rigid motion that takes the points' latest 3D positions (``X_prev``) to where
    every camera's good observations now see them (a reprojection fit of the 6 pose
    parameters, with 4 or more points, three or more of them in each of two or more cameras)
    gives each such point a 3D estimate, carried into the next frame's predictions in the
    cameras that lost it. Returns ``X_state`` with those estimates filled in
    (``everything``: the rigidly moved position of every active point, NaN where the fit
    is not possible).

    With one camera alone (six or more points in it, fewer than three in every other), the
    pose is poorly known along the directions that camera hardly sees - the wing's tilt seen
    face-on, its depth - and a fit to that camera alone wanders off there frame after frame
    (tens of px in the other cameras after ten frames). So the fit then also keeps the
    motion close to ``prior`` (the last frame's motion, R, b: constant angular and linear
    velocity), weighted as a change of `_PRIOR_RAD` rad and `_PRIOR_MM` mm a frame against
    0.3 px in the image: the camera decides what it sees, the motion model the rest.
    ``fitted``: the motion found is appended there (R, b).
    """
    from scipy.optimize import least_squares

    from wingdigitizer.geometry.camera import matrix_to_rodrigues, rodrigues_to_matrix

    lack = active & ~np.isfinite(X_state).all(1) & np.isfinite(X_prev).all(1)
    if everything:
        lack = active & np.isfinite(X_prev).all(1)
        X_state = np.full_like(X_prev, np.nan)
    if not lack.any():
        return X_state
    use = good & np.isfinite(X_prev).all(1)[None] & np.isfinite(uv).all(-1)
    pts_used = use.any(0)
    # Two cameras seeing three or more of the points each, or one seeing six or more (the
    # wing's known shape then fixes its pose, as in a camera resection; with fewer, from one
    # camera the depth is poorly known, enough to find a neighbour instead).
    per_cam = use.sum(1)
    if pts_used.sum() < 4 or not ((per_cam >= 3).sum() >= 2 or (per_cam >= _PNP_POINTS).any()):
        return X_state
    cams, idx = np.nonzero(use)
    Y = X_prev[idx]
    m = X_prev[pts_used].mean(0)
    target = uv[cams, idx]
    one_camera = (per_cam >= 3).sum() < 2
    x0 = np.zeros(6)
    if one_camera and prior is not None and np.isfinite(prior[0]).all():
        # The prior motion in this fit's terms (rotation about m, then a translation).
        Rp, bp = prior
        x0 = np.concatenate([matrix_to_rodrigues(Rp), bp + m @ Rp.T - m])
    weights = np.array([0.3 / _PRIOR_RAD] * 3 + [0.3 / _PRIOR_MM] * 3)
    n_img = 2 * len(idx)

    def moved(x, Z):
        R = rodrigues_to_matrix(x[:3])
        return (Z - m) @ R.T + m + x[3:]

    def resid(x):
        Xm = moved(x, Y)
        out = np.empty((len(idx), 2))
        for c in np.unique(cams):
            k = cams == c
            out[k] = rig[int(c)].project(Xm[k]) - target[k]
        if one_camera and prior is not None:
            return np.concatenate([out.ravel(), weights * (x - x0)])
        return out.ravel()

    try:
        sol = least_squares(resid, x0, method="lm", max_nfev=60)
    except (ValueError, np.linalg.LinAlgError):
        return X_state
    r = np.abs(sol.fun[:n_img]).reshape(-1, 2)
    if not sol.success or not np.isfinite(sol.x).all() or np.median(np.hypot(*r.T)) > 3.0:
        return X_state  # the wing did not move rigidly enough to say
    if fitted is not None:
        R = rodrigues_to_matrix(sol.x[:3])
        fitted.append((R, m + sol.x[3:] - m @ R.T))
    out = X_state.copy()
    out[lack] = moved(sol.x, X_prev[lack])
    return out


def _motion_between(X0: np.ndarray, X1: np.ndarray) -> tuple[np.ndarray, np.ndarray] | None:
    """The rigid motion (R, b: X1 = R X0 + b) that best takes the points known in both
    (P, 3) from ``X0`` to ``X1`` (Kabsch), None with fewer than 4 such points."""
    ok = np.isfinite(X0).all(1) & np.isfinite(X1).all(1)
    if ok.sum() < 4:
        return None
    A, B = X0[ok], X1[ok]
    ca, cb = A.mean(0), B.mean(0)
    U, _, Vt = np.linalg.svd((A - ca).T @ (B - cb))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, cb - R @ ca


def _best_of(img, templates: list, pred: np.ndarray, radius: float, method: str):
    """Each point's best-scoring match (a `MatchResult`) over several candidate templates
    (a list of (n, t, t) arrays), searched ``radius`` around ``pred`` (n, 2)."""
    out = None
    best = np.zeros(0)
    for T in templates:
        r = M.match(img, T, pred, radius, method)
        r.ambiguity = _ambiguity(r)
        sc = np.where(r.ok, r.score, -np.inf)
        if out is None:
            out, best = r, sc
            continue
        take = sc > best
        out.xy[take], out.score[take], out.ok[take] = r.xy[take], r.score[take], r.ok[take]
        _ambiguity(out)[take] = r.ambiguity[take]
        best = np.where(take, sc, best)
    if out is None:
        raise ValueError("no candidate templates")
    return out


def _ambiguity(r: M.MatchResult) -> np.ndarray:
    """``r.ambiguity``, or NaN per match where the search gave none."""
    if r.ambiguity is None:
        r.ambiguity = np.full(len(r.score), np.nan)
    return r.ambiguity


def _age(hist: list, f: int) -> float:
    """Frames since the latest entry of a history (inf when empty)."""
    return abs(f - hist[-1][0]) if hist else np.inf


def _recent(hist: list, max_gap: int = 2) -> list:
    """The trailing entries of a history with no more than ``max_gap`` frames between
    neighbours (extrapolating through entries far apart in time misses)."""
    if not hist:
        return []
    out = [hist[-1]]
    for h in reversed(hist[:-1]):
        if abs(out[0][0] - h[0]) > max_gap:
            break
        out.insert(0, h)
    return out


def _predict_3d(run: _Run, i: int, f: int) -> np.ndarray:
    """Point ``i``'s 3D prediction at frame ``f``: extrapolated from its history
    (`_history_3d`); for a point measured again last frame after a gap, where it was then
    moved by the wing's latest rigid motion (``run.motion``: the whole wing's velocity; its
    estimates through the gap, fitted from one camera, are off in depth, and extrapolated
    through them the prediction misses in the cameras that just found it again)."""
    h = _recent(run.hist_X[i])
    if len(h) == 1 and _age(h, f) == 1 and run.motion is not None and run.hist_E[i]:
        R, b = run.motion
        if np.isfinite(R).all() and np.isfinite(b).all():
            return R @ h[0][1] + b
    return _extrapolate(_history_3d(run, i), f)


def _history_3d(run: _Run, i: int) -> list:
    """Point ``i``'s 3D history for its prediction: its measured positions without a gap
    (`_recent`) where there are two or more, else those merged with the wing's
    rigid-motion estimates (`_merged`)."""
    h = _recent(run.hist_X[i])
    return h if len(h) >= 2 else _merged(run.hist_X[i], run.hist_E[i], run.direction)


def _merged(hist_X: list, hist_E: list, direction: int = 1, keep: int = 3) -> list:
    """A point's 3D history for its prediction: the measured positions (``hist_X``) and,
    in the frames without one, the wing's rigid-motion estimates (``hist_E``), the last
    ``keep`` of them without a gap (`_recent`), in the run's order (``direction``). Without
    the estimates, a point seen by one camera for a while is extrapolated through positions
    from before and after the gap."""
    have = {h[0] for h in hist_X}
    both = sorted(
        list(hist_X) + [h for h in hist_E if h[0] not in have], key=lambda h: direction * h[0]
    )
    return _recent(both[-keep:])


def _label(direction: int) -> str:
    return "Track forward" if direction == 1 else "Track backward"


def _push(hist: list, f: int, value: np.ndarray, keep: int = 3) -> None:
    hist.append((f, np.array(value, float)))
    if len(hist) > keep:
        del hist[0]
