"""Reference-wingbeat tracking (Walker, Thomas & Taylor 2009, section 2.5).

One wingbeat (frames A..B-1) is digitized by hand for the points to track,
and a *guide* point (the wing tip) in every frame to track; where three or
more points of group "body" are digitized too (the paper's hoverflies flew
freely), the body's pose in every frame carries the prediction. For each
target frame (`track_reference` runs the steps of this module in order):

1. the guide's position and its direction of motion, *in the body's frame*
   (central difference of its positions, so that the upstroke and the
   downstroke, which pass through the same places, are told apart), are
   compared with those of the reference frames in the state distance
   ``|G - G_r|^2 + |V - V_r|^2`` (mm, mm per frame); the closest reference
   frame and the neighbour on the guide's side of it are the two closest
   matching frames (a beat of another phase or period finds its own);
2. every point's expected position is linearly interpolated between them,
   turned about the wing hinge (the centre of the sphere the reference guide
   moves on, fitted in the body frame) by the rotation that takes the
   interpolated guide to the observed one (beats differ in amplitude and
   stroke plane), carried into the world by the body's pose and projected
   into each camera with the full lens model; its uncertainty (the spread
   between the two reference frames, a tenth of the hinge rotation's effect,
   the point's recent match residuals) sets the search radius (3 standard
   deviations), which is doubled once where nothing good is found;
3. each point's template comes from the reference frame, of the closest and
   its neighbours, that saw the point from the direction (in wing
   coordinates) closest to the predicted one (centred on the feature's centre
   of symmetry where it has one, so the click noise of the reference stays
   out of the results); a point seen nearly edge-on (the surface normal,
   from its neighbours, almost across the line of sight) is not searched;
4. the cameras decide together: a match that agrees within 1.5 px with where
   two or more other cameras' good matches put the point is confirmed; a
   camera that disagrees, or found nothing, is searched again there; then all
   are triangulated with any observation that is kept, and gated: RPE above
   the threshold, disagreement, a poor, ambiguous or far (unconfirmed) match
   or an edge-on view -> placed but FLAGGED, with the reason in the report.

Without a calibration the same is done in 2D, per camera (guide position and
direction in the image; points interpolated in the image), with a warning
that nothing can be gated by RPE.
"""

from __future__ import annotations

import time
from collections import deque
from concurrent.futures import ThreadPoolExecutor

import numpy as np

from wingdigitizer.errors import (
    CancelCallback,
    Cancelled,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.tracking import _kernels
from wingdigitizer.tracking import match as M
from wingdigitizer.tracking.common import (
    FrameProvider,
    TrackingCancelled,
    TrackOptions,
    TrackReport,
    commit,
    replaceable_mask,
    robust_triangulate,
    single_threaded_opencv,
    worker_pool,
)

__all__ = ["track_reference", "fit_sphere", "velocities"]

#: Frames matched and triangulated together (cancel is checked between chunks). 16, not 8:
#: the chunk-wide steps (leave-one-out, triangulation, normals) then cost less a frame.
_CHUNK = 16


def velocities(P: np.ndarray) -> np.ndarray:
    """Per-frame velocity (n, d) of positions (n, d) of consecutive frames (NaN = unknown):
    central differences, one-sided where a neighbour is missing."""
    P = np.asarray(P, float)
    V = np.full_like(P, np.nan)
    n = len(P)
    if n < 2:
        return V
    ok = np.isfinite(P).all(1)
    prev = np.zeros_like(ok)
    nxt = np.zeros_like(ok)
    prev[1:] = ok[:-1]
    nxt[:-1] = ok[1:]
    both = ok & prev & nxt
    i = np.flatnonzero(both)
    V[i] = 0.5 * (P[i + 1] - P[i - 1])
    i = np.flatnonzero(ok & nxt & ~prev)
    V[i] = P[i + 1] - P[i]
    i = np.flatnonzero(ok & prev & ~nxt)
    V[i] = P[i] - P[i - 1]
    return V


def fit_sphere(P: np.ndarray) -> tuple[np.ndarray, float] | None:
    """Least-squares sphere (centre, radius) through points (n, 3); None if ill-posed."""
    P = np.asarray(P, float)
    P = P[np.isfinite(P).all(1)]
    if len(P) < 6:
        return None
    A = np.c_[2 * P, np.ones(len(P))]
    b = (P * P).sum(1)
    sol, *_ = np.linalg.lstsq(A, b, rcond=None)
    s = np.linalg.svd(A, compute_uv=False)
    if s[-1] < 1e-6 * s[0]:
        return None
    centre = sol[:3]
    r2 = sol[3] + centre @ centre
    if r2 <= 0:
        return None
    r = float(np.sqrt(r2))
    extent = float(np.ptp(P, axis=0).max())
    if r > 10 * extent:  # nearly flat path: the centre means nothing
        return None
    return centre, r


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation (3, 3) taking direction a to direction b."""
    a = a / np.linalg.norm(a)
    b = b / np.linalg.norm(b)
    v = np.cross(a, b)
    s = np.linalg.norm(v)
    c = float(a @ b)
    if s < 1e-12:
        return np.eye(3)
    k = v / s
    K = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    ang = np.arctan2(s, c)
    return np.eye(3) + np.sin(ang) * K + (1 - np.cos(ang)) * (K @ K)


def _closest_pair(g: np.ndarray, v: np.ndarray, G: np.ndarray, V: np.ndarray):
    """Closest reference frame r1, its neighbour r2 and the fraction w of the way r1 -> r2.

    g, v : (d,) guide position and velocity of the target (v may be NaN)
    G, V : (R, d) reference guide positions and velocities (NaN rows = unknown)
    Returns (r1, r2, w) or None if no reference frame has the guide.
    """
    d2 = ((G - g) ** 2).sum(1)
    if np.isfinite(v).all():
        dv = ((V - v) ** 2).sum(1)
        d2 = d2 + np.where(np.isfinite(dv), dv, 0.0)
    d2 = np.where(np.isfinite(d2), d2, np.inf)
    r1 = int(np.argmin(d2))
    if not np.isfinite(d2[r1]):
        return None
    best = (r1, r1, 0.0, np.inf)
    for r2 in (r1 - 1, r1 + 1):
        if not (0 <= r2 < len(G)) or not np.isfinite(G[r2]).all():
            continue
        seg = G[r2] - G[r1]
        L2 = float(seg @ seg)
        if L2 <= 0:
            continue
        w = float(np.clip((g - G[r1]) @ seg / L2, 0.0, 1.0))
        dist = float(((G[r1] + w * seg - g) ** 2).sum())
        if dist < best[3]:
            best = (r1, r2, w, dist)
    return best[0], best[1], best[2]


def _reference_templates(
    frames: FrameProvider,
    xy_ref: np.ndarray,
    ref0: int,
    opts: TrackOptions,
    pool: ThreadPoolExecutor | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Templates (C, R, P, t, t) and their centres (C, R, P, 2) of the reference observations
    (cameras on ``pool``'s threads if given)."""
    C, R, P, _ = xy_ref.shape
    t = opts.template_px
    T = np.zeros((C, R, P, t, t), np.float32)
    centres = xy_ref.copy()

    def camera(c: int) -> None:
        for r in range(R):
            have = np.isfinite(xy_ref[c, r]).all(1)
            if not have.any():
                continue
            img = frames.get_camera(c, ref0 + r)
            if img is None:
                centres[c, r] = np.nan
                continue
            img = M.plane(img)
            cen = xy_ref[c, r, have]
            if opts.center_templates:
                cen, _ = M.symmetric_centres(img, cen, t)
            centres[c, r, have] = cen
            T[c, r, have] = M.patches(img, cen, t)

    for _ in pool.map(camera, range(C)) if pool is not None else map(camera, range(C)):
        pass
    return T, centres


#: Search radius bounds as multiples of `TrackOptions.search_px` (8 px: 4 to 24 px), the
#: radius in standard deviations of the prediction, and the widened retry's factor.
_MIN_RADIUS = 0.5
_MAX_RADIUS = 3.0
_RADIUS_SIGMAS = 3.0
_WIDEN = 2.0
#: An unconfirmed match further than this many standard deviations from its prediction is
#: flagged (at the default ``flag_offset`` 0.6; scaled with it).
_FAR_SIGMAS = 4.0
#: Cameras agree on a point when each is within this of where the others put it, px.
_AGREE_PX = 1.5
#: Estimated |cos| between a line of sight and the wing's normal below which a point is not
#: searched (seen edge-on: a spot is a line), and below which a match is flagged.
_EDGE_SKIP = 0.15
_EDGE_FLAG = 0.25
#: A match is dropped where the frame's own surface says it is seen more edge-on than this.
_EDGE_DROP = 0.17
#: The guide further off the reference beat's sphere about the hinge than this many times
#: the reference's own RMS distance from it (and than 1% of the sphere's radius): the
#: prediction is off (the body moved).
_GUIDE_OFF = 8.0
#: Reference frames either side of the closest one whose templates compete on viewing
#: direction.
_VIEW_WINDOW = 3

#: A confirmed match scoring below the flag score and more than max(_LOW_SCORE, _LOW_DEVS x
#: its typical deviation) below the point's typical score in that camera is flagged.
_LOW_SCORE = 0.05
_LOW_DEVS = 4.0

#: Why a tracked observation is flagged (`TrackReport.reasons`).
REASON_RPE = "RPE {:.1f} px above the threshold"
REASON_DISAGREE = "{:.1f} px from where the other cameras put it"
REASON_SCORE = "poor match (score {:.2f})"
REASON_AMBIGUOUS = "ambiguous: another place in the search area matches nearly as well"
REASON_FAR = "{:.1f} px from the prediction ({:.1f} standard deviations)"
REASON_EDGE = "the wing is seen nearly edge-on here"
REASON_LOW = (
    "matches its template worse than it usually does (score {:.2f}, usually {:.2f}): partly hidden?"
)
REASON_GUIDE = (
    "the guide is {:.2f} mm off the reference beat's sphere about the hinge: has "
    'the body moved? (digitize 3 body points, group "body")'
)


def track_reference(
    session,
    frames: FrameProvider,
    *,
    reference: tuple[int, int],
    guide: int | str,
    points=None,
    targets=None,
    options: TrackOptions | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    apply: bool = True,
    **option_kw,
) -> TrackReport:
    """Track points through the frames ``targets`` with a reference wingbeat.

    The run is a sequence of steps (each a function of this module): `_check_run` (ranges,
    points), `_reference_beat` (the reference's 2D and 3D points), `_body_poses` (the body's
    pose per frame from the points of group "body", when at least three are digitized),
    `_guide_states` (the guide in the body frame, its velocity, the hinge),
    `_reference_model` (templates, surface normals, wing orientations of the reference
    frames), then per chunk of frames `_predict` (3D prediction, its uncertainty, the
    template closest in viewing direction), `_match_frame` (search, widened retry) and
    `_decide_together` (3D agreement between the cameras, re-matching a camera that
    disagrees, flags with reasons).

    Parameters
    ----------
    session : Session
        Has the reference beat digitized and the guide in the target frames.
    frames : FrameProvider
        ``get_camera(camera, frame)``: e.g. `open_session_frames` (session) or `ArrayFrames`.
    reference : (A, B)
        The reference wingbeat, frames A..B-1.
    guide : int or str
        The guide point (the wing tip).
    points : sequence of (int or str), optional
        Points to track; default every point but the guide (and the body points) that the
        reference has.
    targets : sequence of int or (A, B), optional
        Frames to track; default every frame outside the reference.
    options : TrackOptions, optional
        Or its fields as keywords (``search_px=``, ``template_px=``, ``method=``, ...).
        ``search_px`` is the base of the search radius: each point's radius is 3 standard
        deviations of its prediction, within 0.5 to 3 x ``search_px``, doubled once where
        nothing good is found.
    progress, cancel : callbacks (see `wingdigitizer.errors`)
    apply : bool
        Write the result into the session (False: only return it; see `apply_report`).

    Returns
    -------
    TrackReport
        Also written into the session as one undoable edit ("Track with reference beat");
        ``reasons`` says why each flagged observation is flagged.

    Raises
    ------
    InputError
        Bad ranges, unknown points, a reference beat that has none of the points, a guide
        missing from every target frame.
    TrackingCancelled
        On cancel, after writing what was done.
    """
    t0 = time.perf_counter()
    opts = options if options is not None else TrackOptions(**option_kw)
    if options is not None and option_kw:
        raise InputError("give either options= or option keywords, not both")
    A, B, g, pts, tgt = _check_run(session, reference, guide, points, targets)
    report = TrackReport()
    rig = session.calibration
    thr = session.rpe_threshold_px if opts.rpe_threshold_px is None else opts.rpe_threshold_px
    with session.lock:
        xy_all = np.array(session.xy)  # copy
    if rig is None:
        report.warnings.append(
            "no calibration: tracking in 2D per camera; nothing can be "
            "gated by RPE (only by match score)"
        )
    beat = _reference_beat(session, rig, xy_all, A, B, pts, g, report)
    pts = beat["pts"]
    body = _body_poses(session, rig, xy_all, A, B, exclude=set(pts) | {g})
    if body["names"]:
        report.warnings.append(
            "predicting in the body's frame (from " + ", ".join(body["names"]) + ")"
        )
    guide_st = _guide_states(session, rig, xy_all, A, B, g, tgt, body, report)
    tgt = guide_st["targets"]

    writable = replaceable_mask(session, opts.overwrite)
    report_progress(progress, 0.0, "preparing reference templates")
    pool = worker_pool(opts)
    try:
        with single_threaded_opencv():
            model = _reference_model(frames, rig, beat, body, guide_st, A, opts, pool)
    except BaseException:
        if pool:
            pool.shutdown(wait=True)
        raise
    ctx = {
        "session": session,
        "frames": frames,
        "rig": rig,
        "opts": opts,
        "thr": thr,
        "xy_all": xy_all,
        "writable": writable,
        "beat": beat,
        "body": body,
        "guide": guide_st,
        "model": model,
        "A": A,
        "B": B,
        "resid": np.full((session.n_cameras, len(pts)), 1.0),
        "score_typ": np.full((session.n_cameras, len(pts)), np.nan),
        "score_dev": np.full((session.n_cameras, len(pts)), np.nan),
    }

    # Frames go in chunks of _CHUNK, each predicted, matched, decided and gated as a whole on
    # one of the pool's threads; results are taken in order, so that a cancel keeps a prefix
    # of the frames, and each taken chunk updates the points' recent residuals.
    chunks = [[int(f) for f in tgt[k0 : k0 + _CHUNK]] for k0 in range(0, len(tgt), _CHUNK)]
    rows_all: list = []
    cv_threads = single_threaded_opencv().__enter__()
    pending: deque = deque()
    try:
        done_frames = 0
        nxt = 0
        for chunk in chunks:
            check_cancel(cancel)
            if pool is not None:
                while nxt < len(chunks) and len(pending) < 2 * opts.workers:
                    pending.append(pool.submit(_track_chunk, ctx, chunks[nxt]))
                    nxt += 1
                counts, rows = pending.popleft().result()
            else:
                counts, rows = _track_chunk(ctx, chunk)
            report.kept += counts["kept"]
            report.skipped += counts["skipped"]
            _update_residuals(ctx, rows)
            rows_all.extend(rows)
            done_frames += len(chunk)
            report_progress(
                progress, done_frames / max(1, len(tgt)), f"{done_frames} of {len(tgt)} frames"
            )
    except Cancelled:
        for fut in pending:
            fut.cancel()
        _fill_rows(report, rows_all)
        report.cancelled = True
        commit(session, report, f"Track with reference beat {A}:{B} (cancelled)", t0, apply)
        raise TrackingCancelled(report) from None
    finally:
        for fut in pending:
            fut.cancel()
        if pool:
            pool.shutdown(wait=True)
        cv_threads.__exit__()
    _fill_rows(report, rows_all)
    commit(session, report, f"Track with reference beat {A}:{B}", t0, apply)
    report_progress(progress, 1.0, report.summary())
    return report


# ===================================================================== the steps
def _check_run(session, reference, guide, points, targets):
    """Step 1: the reference range (A, B), the guide's index, the points and target frames."""
    nF = session.n_frames
    A, B = (int(reference[0]), int(reference[1]))
    if not (0 <= A < B <= nF) or B - A < 2:
        raise InputError(f"the reference beat {A}:{B} must be at least 2 frames within 0:{nF}")
    g = session.point_index(guide)
    if points is None:
        body = {i for i, pd in enumerate(session.points) if _is_body(pd)}
        pts = [i for i in range(session.n_points) if i != g and i not in body]
    else:
        pts = [session.point_index(p) for p in points]
        pts = [p for p in pts if p != g]
    if targets is None:
        tgt = np.r_[np.arange(0, A), np.arange(B, nF)]
    elif isinstance(targets, tuple) and len(targets) == 2:
        tgt = np.arange(int(targets[0]), int(targets[1]))
    else:
        tgt = np.asarray(list(targets), int)
    if len(tgt) and (tgt.min() < 0 or tgt.max() >= nF):
        raise InputError(f"target frames must be within 0:{nF}")
    tgt = tgt[(tgt < A) | (tgt >= B)]  # never re-track the reference itself
    return A, B, g, pts, tgt


def _is_body(pd) -> bool:
    return str(getattr(pd, "group", "")).strip().lower() == "body"


def _reference_beat(session, rig, xy_all, A, B, pts, g, report) -> dict:
    """Step 2: the reference observations (C, R, P, 2), their 3D positions (R, P, 3) and the
    points the reference has (in two cameras with a calibration); warns about the others."""
    C = session.n_cameras
    names = session.point_names
    xy_ref = xy_all[:, A:B][:, :, pts]
    has_ref = np.isfinite(xy_ref).all(-1)
    if rig is not None:
        rec_ref = rig.triangulate(xy_ref.reshape(C, -1, 2))[0].reshape(B - A, len(pts), 3)
        usable = np.isfinite(rec_ref).all(-1).any(0)
    else:
        rec_ref = None
        usable = has_ref.any((0, 1))
    lacking = [names[p] for p, u in zip(pts, usable, strict=True) if not u]
    if lacking:
        report.lacking_points = lacking
        report.warnings.append(
            f"the reference beat {A}:{B} lacks {', '.join(lacking)}"
            + (" (not in 2 cameras)" if rig is not None else "")
            + ": not tracked"
        )
    keep = np.flatnonzero(usable)
    if len(keep) == 0:
        raise InputError(
            f"the reference beat {A}:{B} has none of the points to track "
            "digitized (in at least two cameras); digitize one wingbeat first"
        )
    return {
        "pts": [pts[i] for i in keep],
        "xy_ref": xy_ref[:, :, keep],
        "has_ref": has_ref[:, :, keep],
        "rec_ref": None if rec_ref is None else rec_ref[:, keep],
    }


def _kabsch(P: np.ndarray, Q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Rotation R and translation t with ``Q ~ P R^T + t`` (least squares; P, Q (n, 3))."""
    mp, mq = P.mean(0), Q.mean(0)
    U, _, Vt = np.linalg.svd((P - mp).T @ (Q - mq))
    d = np.sign(np.linalg.det(Vt.T @ U.T))
    R = Vt.T @ np.diag([1.0, 1.0, d]) @ U.T
    return R, mq - R @ mp


def _body_poses(session, rig, xy_all, A, B, exclude) -> dict:
    """Step 3: the body's pose per frame, ``X_world = R X_body + t`` (R (F, 3, 3), t (F, 3)),
    from the points of group "body" (three or more, not in a line, triangulated), relative to
    the reference frame where most of them are digitized; frames without a pose take the
    nearest frame's. Identity (and no ``names``) when there are no body points: the world
    frame is the body frame (a tethered insect)."""
    F = session.n_frames
    out = {"R": np.broadcast_to(np.eye(3), (F, 3, 3)).copy(), "t": np.zeros((F, 3)), "names": []}
    body = [i for i, pd in enumerate(session.points) if _is_body(pd) and i not in exclude]
    if rig is None or len(body) < 3:
        return out
    C = session.n_cameras
    Xb = rig.triangulate(xy_all[:, :, body].reshape(C, -1, 2))[0].reshape(F, len(body), 3)
    fin = np.isfinite(Xb).all(-1)
    f0 = A + int(np.argmax(fin[A:B].sum(1)))
    if fin[f0].sum() < 3:
        return out
    R = np.full((F, 3, 3), np.nan)
    t = np.full((F, 3), np.nan)
    for f in range(F):
        sel = fin[f] & fin[f0]
        if sel.sum() < 3:
            continue
        P0 = Xb[f0, sel]
        sv = np.linalg.svd(P0 - P0.mean(0), compute_uv=False)
        if sv[1] < 1e-3 * sv[0]:
            continue  # in a line: the roll about it is unknown
        R[f], t[f] = _kabsch(P0, Xb[f, sel])
    ok = np.asarray(np.isfinite(t).all(1))
    if not ok[A:B].any():
        return out
    idx = np.flatnonzero(ok)
    k = np.clip(np.searchsorted(idx, np.arange(F)), 1, max(1, len(idx) - 1))
    lo, hi = idx[np.clip(k - 1, 0, len(idx) - 1)], idx[np.clip(k, 0, len(idx) - 1)]
    near = np.where(np.abs(np.arange(F) - lo) <= np.abs(hi - np.arange(F)), lo, hi)
    out["R"], out["t"] = R[near], t[near]
    out["names"] = [session.point_names[i] for i in body]
    return out


def _to_body(body: dict, frames: np.ndarray, X: np.ndarray) -> np.ndarray:
    """World points X (n, ..., 3) at ``frames`` (n,) into the body frame."""
    R, t = body["R"][frames], body["t"][frames]
    extra = X.ndim - 2
    t = t.reshape(t.shape[:1] + (1,) * extra + (3,))
    d = X - t
    return np.einsum("n...j,nji->n...i", d, R)  # R^T (X - t)


def _guide_states(session, rig, xy_all, A, B, g, tgt, body, report) -> dict:
    """Step 4: the guide in the body frame in every frame, its velocity, the hinge (centre of
    the sphere the reference guide moves on, body frame); drops target frames without it."""
    names = session.point_names
    C = session.n_cameras
    out: dict = {}
    if rig is not None:
        g_all = rig.triangulate(xy_all[:, :, g])[0]
        g_c = _to_body(body, np.arange(session.n_frames), g_all)
        g_ref = g_c[A:B]
        if not np.isfinite(g_ref).all(1).sum() >= 2:
            raise InputError(
                f"the guide point {names[g]!r} is not digitized (in two cameras) in "
                f"enough frames of the reference beat {A}:{B}"
            )
        v_c = velocities(g_c)
        sphere = fit_sphere(g_ref)
        spread = np.nan
        if sphere is not None:
            d = np.linalg.norm(g_ref - sphere[0], axis=1) - sphere[1]
            spread = float(np.sqrt(np.nanmean(d * d)))
        out.update(g=g_c, v=v_c, g_ref=g_ref, v_ref=v_c[A:B], sphere=sphere, spread=spread)
        missing = [int(f) for f in tgt if not np.isfinite(g_c[f]).all()]
    else:
        g2 = xy_all[:, :, g]
        out.update(g2=g2, v2=np.stack([velocities(g2[c]) for c in range(C)]))
        missing = [int(f) for f in tgt if not np.isfinite(g2[:, f]).all(-1).any()]
    if missing:
        report.missing_guide_frames = missing
        report.warnings.append(
            f"the guide {names[g]!r} is missing in {len(missing)} target "
            f"frame(s), skipped: {_ranges(missing)}"
        )
        tgt = np.array([f for f in tgt if f not in set(missing)], int)
    if len(tgt) == 0 and missing:
        raise InputError(
            f"the guide point {names[g]!r} is not digitized in any frame to track; "
            "digitize it (the wing tip) in every frame first"
        )
    out["targets"] = tgt
    return out


def _normals(X: np.ndarray, k: int = 8) -> np.ndarray:
    """Unit normals (R, P, 3) of the surface through each frame's points (R, P, 3).

    For each point, its ``k`` nearest neighbours give a first normal (their least-variance
    direction); a quadratic height field over that plane, fitted to them, gives the normal
    at the point itself (its gradient there): a cambered, twisted wing's normal to ~0.2 deg
    (median; 1.4 deg at the 90th percentile on the corpus's wings, against 2 and 6 deg from
    the plane alone). NaN where the neighbourhood is in a line or fewer than 7 points are
    known.
    """
    Rn, P, _ = X.shape
    out = np.full((Rn, P, 3), np.nan)
    fin_all = np.isfinite(X).all(-1)
    nfin = fin_all.sum(1)
    # Frames with more than k points known: all at once (their unknown points are never
    # anyone's neighbours); the others one by one.
    full = np.flatnonzero(nfin > k)
    if len(full) and _kernels.available():  # the same fit, compiled
        _kernels.normals_frames(X, fin_all, full, k, out)
    elif len(full):
        Xf = np.where(fin_all[full, :, None], X[full], 0.0)
        sq = np.einsum("rpi,rpi->rp", Xf, Xf)
        d = sq[:, :, None] + sq[:, None, :] - 2 * np.einsum("rpi,rqi->rpq", Xf, Xf)
        d[:, np.arange(P), np.arange(P)] = -1.0  # the point itself first
        d = np.where(fin_all[full, None, :], d, np.inf)
        nb = np.argpartition(d, k, axis=2)[:, :, : k + 1]  # (n, P, k+1), any order
        r_i, p_i = np.nonzero(fin_all[full])
        Z = Xf[r_i[:, None], nb[r_i, p_i]] - Xf[r_i, p_i][:, None]  # (m, k+1, 3)
        g, good = _normals_fit(Z)
        out[full[r_i[good]], p_i[good]] = g[good]
    for r in np.flatnonzero((nfin >= 7) & (nfin <= k)):
        fin = np.flatnonzero(fin_all[r])
        Y = X[r, fin]
        kk = min(k, len(fin) - 1)
        d = np.linalg.norm(Y[:, None] - Y[None], axis=-1)
        nb = np.argsort(d, axis=1, kind="stable")[:, : kk + 1]
        g, good = _normals_fit(Y[nb] - Y[:, None])  # (n, k+1, 3), relative to the point
        out[r, fin[good]] = g[good]
    return out


def _normals_fit(Z: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """`_normals`' fit for each point's neighbourhood Z (n, k+1, 3) (relative to the point):
    the unit normals (n, 3) and where the neighbourhood is not in a line (n,)."""
    Zc = Z - Z.mean(1, keepdims=True)
    w, v = np.linalg.eigh(np.einsum("nki,nkj->nij", Zc, Zc))
    good = w[:, 1] > 4 * np.maximum(w[:, 0], 1e-12)
    n0, e1, e2 = v[:, :, 0], v[:, :, 2], v[:, :, 1]
    uu, vv, hh = (np.einsum("nki,ni->nk", Z, e) for e in (e1, e2, n0))
    A = np.stack([uu * uu, uu * vv, vv * vv, uu, vv, np.ones_like(uu)], -1)
    AtA = np.einsum("nki,nkj->nij", A, A) + 1e-9 * np.eye(6)
    sol = np.linalg.solve(AtA, np.einsum("nki,nk->ni", A, hh)[..., None])[..., 0]
    g = n0 - sol[:, 3:4] * e1 - sol[:, 4:5] * e2
    g /= np.linalg.norm(g, axis=1, keepdims=True)
    return g, good


def _fill_reference(rec_c: np.ndarray, g_ref: np.ndarray, hinge) -> np.ndarray:
    """The reference points (R, P, 3, body frame) where a reference frame lacks them (seen in
    fewer than two cameras: the wing edge-on to the others), carried from the nearest frame
    that has them by the wing's motion between the two: the rigid motion of the points both
    have (three or more, not in a line), else the rotation about the hinge that takes the
    guide from one to the other. Without this a point seen by one camera only through part
    of the reference beat had no prediction there, in any camera."""
    R_n = rec_c.shape[0]
    fin = np.isfinite(rec_c).all(-1)
    out = rec_c.copy()
    for r in range(R_n):
        miss = ~fin[r]
        if not miss.any() or not fin[r].any() and hinge is None:
            continue
        for r2 in sorted(range(R_n), key=lambda q: abs(q - r)):
            take = miss & fin[r2]
            if r2 == r or not take.any():
                continue
            both = fin[r] & fin[r2]
            Rm = None
            if both.sum() >= 3:
                P0 = rec_c[r2, both]
                sv = np.linalg.svd(P0 - P0.mean(0), compute_uv=False)
                if sv[1] > 0.1 * sv[0]:
                    Rm, t = _kabsch(P0, rec_c[r, both])
            if Rm is None:
                if hinge is None or not (
                    np.isfinite(g_ref[r]).all() and np.isfinite(g_ref[r2]).all()
                ):
                    continue
                Rm = _rotation_between(g_ref[r2] - hinge, g_ref[r] - hinge)
                t = hinge - Rm @ hinge
            out[r, take] = rec_c[r2, take] @ Rm.T + t
            miss &= ~take
            if not miss.any():
                break
    return out


def _reference_model(frames, rig, beat, body, guide_st, A, opts, pool) -> dict:
    """Step 5: templates of the reference observations (centred on the features' centres of
    symmetry) and, with a calibration, the reference points in the body frame, their surface
    normals, each reference frame's wing orientation and every camera's viewing direction
    of every point in wing coordinates (for choosing templates by viewing direction)."""
    T_ref, _centres = _reference_templates(frames, beat["xy_ref"], A, opts, pool)
    model = {"T": T_ref}
    if rig is None:
        return model
    rec = beat["rec_ref"]
    R_n = rec.shape[0]
    rf = np.arange(A, A + R_n)
    rec_c = _to_body(body, rf, rec)
    hinge = guide_st["sphere"][0] if guide_st.get("sphere") is not None else None
    rec_c = _fill_reference(rec_c, guide_st["g_ref"], hinge)
    R_b, t_b = body["R"][rf], body["t"][rf]
    rec = np.einsum("rij,rpj->rpi", R_b, rec_c) + t_b[:, None]
    model["rec_c"] = rec_c
    model["normals"] = _normals(rec_c)
    # Wing orientation of each reference frame relative to the frame with most points.
    fin = np.isfinite(rec_c).all(-1)
    r0 = int(np.argmax(fin.sum(1)))
    Q = np.full((R_n, 3, 3), np.nan)
    for r in range(R_n):
        sel = fin[r] & fin[r0]
        if sel.sum() >= 3:
            Q[r] = _kabsch(rec_c[r0, sel], rec_c[r, sel])[0]
    model["Q"] = Q
    # Viewing direction of camera c at point p in frame r, in wing coordinates (C, R, P, 3).
    Rw = np.einsum("rij,rjk->rik", body["R"][rf], Q)  # wing -> world
    u = np.full((rig.n_cameras,) + rec.shape, np.nan)
    for c, cam in enumerate(rig.cameras):
        d = rec - np.asarray(cam.perspective_centre, float)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        u[c] = np.einsum("rpj,rjk->rpk", d, Rw)
    model["u_ref"] = u
    return model


def _predict(ctx: dict, f: int, counts: dict):
    """Step 6: where every point is expected in frame f and how well that is known.

    The guide (body frame) picks the two closest reference frames; the points are
    interpolated between them, turned about the hinge by the rotation that takes the
    interpolated guide to the observed one (beats differ in amplitude and stroke plane), and
    carried into the world by the body's pose. The uncertainty (px, per camera and point) adds
    the spread between the two reference frames, a tenth of the hinge rotation's effect and
    the point's recent match residual; the search radius is 3 of it. The template is the
    reference frame, of the closest and its neighbours, whose viewing direction of the point
    (in wing coordinates) is closest. A point seen nearly edge-on is not searched.

    Returns None when no reference frame has the guide, else a dict (C, P arrays).
    """
    rig, opts, beat, body, gs, model = (
        ctx[k] for k in ("rig", "opts", "beat", "body", "guide", "model")
    )
    pts_arr = np.asarray(beat["pts"], np.intp)
    C, P = rig.n_cameras, len(pts_arr)
    write = ctx["writable"][:, f][:, pts_arr]
    existing = np.isfinite(ctx["xy_all"][:, f][:, pts_arr]).all(-1)
    counts["kept"] += int((existing & ~write).sum())
    pair = _closest_pair(gs["g"][f], gs["v"][f], gs["g_ref"], gs["v_ref"])
    if pair is None:
        return None
    r1, r2, w = pair
    rec_c = model["rec_c"]
    X1, X2 = rec_c[r1], rec_c[r2]
    ok1 = np.isfinite(X1).all(1, keepdims=True)
    ok2 = np.isfinite(X2).all(1, keepdims=True)
    Xc = np.where(ok1 & ok2, (1 - w) * X1 + w * X2, np.where(ok1, X1, X2))
    gi = (1 - w) * gs["g_ref"][r1] + w * gs["g_ref"][r2]
    Rm = np.eye(3)
    H = np.zeros(3)
    if gs["sphere"] is not None and np.isfinite(gi).all():
        H = gs["sphere"][0]
        Rm = _rotation_between(gi - H, gs["g"][f] - H)
    Rb, tb = body["R"][f], body["t"][f]

    def world(Y):
        return (H + (Y - H) @ Rm.T) @ Rb.T + tb

    X = world(Xc)
    # The guide's distance from the hinge: off the reference's sphere (by more than
    # `_GUIDE_OFF` times the reference's own spread), the body moved or the wing bent: the prediction is off by as
    # much, and says so.
    off = np.zeros(3)
    if gs["sphere"] is not None:
        rad_now = gs["g"][f] - H
        off = (
            rad_now
            / max(np.linalg.norm(rad_now), 1e-12)
            * (np.linalg.norm(rad_now) - np.linalg.norm(gi - H))
        )
    off_mm = float(np.linalg.norm(off))
    guide_off = False
    if gs["sphere"] is not None and np.isfinite(gs["spread"]):
        # (at least 1% of the hinge-to-guide distance: a guide on an exact sphere has no spread)
        guide_off = off_mm > max(_GUIDE_OFF * gs["spread"], 0.01 * gs["sphere"][1])
    # Every projection the prediction needs, in one call.
    uv, uv_off, uv1, uv2, uvn = np.moveaxis(
        rig.project(np.stack([X, X + off @ Rb.T, world(X1), world(X2), Xc @ Rb.T + tb])), 1, 0
    )
    doff = np.nan_to_num(np.linalg.norm(uv_off - uv, axis=-1))
    d12 = np.nan_to_num(np.linalg.norm(uv1 - uv2, axis=-1))
    drot = np.nan_to_num(np.linalg.norm(uv - uvn, axis=-1))
    sigma = np.sqrt(
        (0.15 * d12) ** 2
        + (0.1 * drot) ** 2
        + ctx["resid"] ** 2
        + 0.25
        + (doff**2 if guide_off else 0.0)
    )
    lo, hi = _MIN_RADIUS * opts.search_px, _MAX_RADIUS * opts.search_px
    radius = np.clip(np.ceil(_RADIUS_SIGMAS * sigma), max(2.0, np.ceil(lo)), np.ceil(hi))
    # Surface normal and obliquity.
    nrm = model["normals"]
    n1, n2 = nrm[r1], nrm[r2]
    n2 = np.where((np.sum(n1 * n2, -1) < 0)[:, None], -n2, n2)
    n = np.where(
        np.isfinite(n1).all(1, keepdims=True) & np.isfinite(n2).all(1, keepdims=True),
        (1 - w) * n1 + w * n2,
        np.where(np.isfinite(n1).all(1, keepdims=True), n1, n2),
    )
    n = n @ Rm.T @ Rb.T
    n /= np.linalg.norm(n, axis=-1, keepdims=True)
    # Template choice by viewing direction (wing coordinates).
    rt, ro = (r1, r2) if w <= 0.5 else (r2, r1)
    Qw = Rb @ Rm @ (model["Q"][rt] if np.isfinite(model["Q"][rt]).all() else np.eye(3))
    has_ref = beat["has_ref"]
    R_n = has_ref.shape[1]
    window = np.arange(max(0, rt - _VIEW_WINDOW), min(R_n, rt + _VIEW_WINDOW + 1))
    # Every camera at once (C, P): lines of sight, obliquity, viewing directions.
    centres = np.array([cam.perspective_centre for cam in rig.cameras], float)
    d = X[None] - centres[:, None]
    d /= np.linalg.norm(d, axis=-1, keepdims=True)
    cosv = np.abs(np.sum(d * n, -1))
    u_t = (d.reshape(-1, 3) @ Qw).reshape(C, P, 3)  # viewing directions in wing coordinates
    dots = np.einsum("crpk,cpk->crp", model["u_ref"][:, window], u_t)
    dots = np.where(has_ref[:, window] & np.isfinite(dots), dots, -np.inf)
    best = window[np.argmax(dots, axis=1)]
    first = np.where(has_ref[:, rt], rt, np.where(has_ref[:, ro], ro, -1))
    src = np.where(np.isfinite(dots.max(1)), best, first)
    alt = np.where(src != first, first, np.where(has_ref[:, ro] & (src != ro), ro, -1))
    inside = np.stack([cam.in_image(uv[c]) for c, cam in enumerate(rig.cameras)])
    inside &= np.isfinite(uv).all(-1)
    seen = ~(cosv < _EDGE_SKIP)
    # Searched where one of the two closest reference frames saw the point in this camera.
    want = inside & (first >= 0) & (src >= 0) & write & seen
    edge = ~(cosv >= _EDGE_FLAG)
    counts["skipped"] += int((write & ~want & np.isfinite(X).all(1)).sum())
    return {
        "uv": uv,
        "sigma": sigma,
        "radius": radius,
        "src": src,
        "alt": alt,
        "want": want,
        "write": write,
        "existing": existing,
        "edge": edge,
        "cosv": cosv,
        "X": X,
        "hinge": H @ Rb.T + tb if gs["sphere"] is not None else None,
        "guide_w": gs["g"][f] @ Rb.T + tb,
        "guide_off": off_mm if guide_off else 0.0,
    }


def _match_radii(img, T, pred, radii, method):
    """`match` with a radius per template (px, rounded up)."""
    if len(T) == 0:
        return M.MatchResult(np.zeros((0, 2)), np.zeros(0), np.zeros(0, bool), np.zeros(0))
    return M.match(img, T, pred, np.ceil(np.asarray(radii, float)), method)


def _match_frame(ctx: dict, f: int, pr: dict, only: np.ndarray | None = None) -> dict:
    """Step 7: search every wanted (camera, point) of frame f around its prediction, near
    first: within 1.5 standard deviations of the prediction (at least 3 px), then, where
    nothing good is found there (a poor score or another place nearly as good), within the
    point's full radius (3 standard deviations), then within twice that and with the other
    template (the reference frame closest in state when the first was chosen by viewing
    direction); a later search's match is taken where it scores better. Near first, because
    neighbouring features look alike: the one closest to a good prediction is the one.
    ``wide`` marks matches found only by the widened search (flagged unless the cameras
    confirm them). ``only`` (C, P): search only these."""
    opts, frames, model = ctx["opts"], ctx["frames"], ctx["model"]
    T_ref = model["T"]
    C, P = pr["want"].shape
    res: dict = {k: np.full((C, P), np.nan) for k in ("score", "amb", "dpred")}
    res["xy"] = np.full((C, P, 2), np.nan)
    res["wide"] = np.zeros((C, P), bool)
    skipped = 0
    cap = np.ceil(_MAX_RADIUS * opts.search_px * _WIDEN)
    for c in range(C):
        want = pr["want"][c] if only is None else pr["want"][c] & only[c]
        if not want.any():
            continue
        img = frames.get_camera(c, int(f))
        if img is None:
            continue
        img = M.plane(img)
        idx = np.flatnonzero(want)
        pred = pr["uv"][c, idx]
        rad = pr["radius"][c, idx]
        near = np.minimum(np.maximum(3.0, np.ceil(0.5 * rad)), rad)
        a = pr["alt"][c, idx]
        if _kernels.available():  # the same searches, in one compiled call
            xy, sc, am, ok, wide = _kernels.match_staged(
                img,
                T_ref[c],
                pr["src"][c, idx],
                a,
                idx,
                pred,
                np.ceil(rad),
                np.ceil(near),
                np.ceil(np.minimum(np.ceil(rad * _WIDEN), cap)),
                opts.flag_score,
                opts.flag_ambiguity,
                opts.method,
                3,
                0.01,
                M._MAX_REFINE_SHIFT_PX,
                M._gauss_window(T_ref.shape[-1]),
            )
            r = M.MatchResult(xy, sc, ok, am)
            res["wide"][c, idx] = wide
        else:
            r = _match_stages(img, T_ref, c, idx, pr, pred, rad, near, a, cap, opts, res)
        assert r.ambiguity is not None  # (both paths give one)
        good = r.ok & (r.score >= opts.skip_score)
        skipped += int((~good).sum())
        ig = idx[good]
        res["xy"][c, ig] = r.xy[good]
        res["score"][c, ig] = r.score[good]
        res["amb"][c, ig] = r.ambiguity[good]
        res["dpred"][c, ig] = np.linalg.norm(r.xy[good] - pred[good], axis=1)
    res["skipped"] = skipped
    return res


def _match_stages(img, T_ref, c, idx, pr, pred, rad, near, a, cap, opts, res):
    """`_match_frame`'s searches of camera c without the compiled kernels (numpy)."""
    T = T_ref[c, pr["src"][c, idx], idx]
    r = _match_radii(img, T, pred, near, opts.method)
    stages = [
        (T, rad, False),
        (T, np.minimum(np.ceil(rad * _WIDEN), cap), True),
        (np.where((a >= 0)[:, None, None], T_ref[c, np.maximum(a, 0), idx], T), rad, False),
    ]
    for k, (Tc, rc, is_wide) in enumerate(stages):
        with np.errstate(invalid="ignore"):
            poor = ~r.ok | ~(r.score >= opts.flag_score)
            if k == 0:  # a wider area cannot make a match less ambiguous, only find it
                poor |= r.ambiguity > opts.flag_ambiguity
            if k == 2:
                poor &= a >= 0  # there is another template to try
        if not poor.any():
            break
        j = np.flatnonzero(poor)
        rr = _match_radii(img, Tc[j], pred[j], rc[j], opts.method)
        with np.errstate(invalid="ignore"):
            better = rr.ok & (
                np.nan_to_num(rr.score, nan=-2) > np.nan_to_num(r.score[j], nan=-2) + 0.01
            )
        jj = j[better]
        r.xy[jj], r.score[jj], r.ok[jj] = rr.xy[better], rr.score[better], True
        r.ambiguity[jj] = rr.ambiguity[better]
        res["wide"][c, idx[jj]] = is_wide
    return r


def _leave_one_out(rig, uv: np.ndarray, good: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each camera c, where the *other* cameras' good observations put each point.

    uv (C, n, 2), good (C, n) -> proj (C, n, 2) (NaN where fewer than two others are good)
    and the worst residual of those others (C, n) (their own agreement).

    The linear solution (`CameraRig.triangulate`'s, ``refine=False``): for a 1.5 px
    agreement it is the refined one (to 0.01-0.02 px median, 0.15 px at most, with 0.3 px of
    noise on the demo's rig), at half the cost. Each camera's rays are normalized and their
    normal equations formed once, then summed over the others for each camera left out
    (not C triangulations of C x n observations)."""
    from wingdigitizer.geometry.rig import _accumulate_sym, _solve_sym3

    C, n = good.shape
    A_k = np.zeros((C, 6, n))
    b_k = np.zeros((C, 3, n))
    for k, cam in enumerate(rig.cameras):
        w = good[k]
        if not w.any():
            continue
        xy = cam.normalize(np.where(w[:, None], uv[k], cam.principal_point))
        R, Xo = cam.R, cam.perspective_centre
        for coord, row in ((0, R[0]), (1, R[1])):
            a = np.where(w, xy[:, coord], 0.0)[:, None] * R[2] - row  # (n, 3)
            a *= w[:, None]
            rhs = a @ Xo
            _accumulate_sym(A_k[k], a[:, 0], a[:, 1], a[:, 2])
            b_k[k] += a.T * rhs
    n_good = good.sum(0)
    proj = np.full((C, n, 2), np.nan)
    worst = np.full((C, n), np.nan)
    for c in range(C):
        others = [k for k in range(C) if k != c]
        X = _solve_sym3(A_k[others].sum(0), b_k[others].sum(0)).T
        X[n_good - good[c] < 2] = np.nan
        fin = np.isfinite(X).all(1)
        if not fin.any():
            continue
        P = rig.project(X[fin])  # (C, m, 2)
        proj[c, fin] = P[c]
        e = np.linalg.norm(P[others] - uv[others][:, fin], axis=-1)
        e = np.where(good[others][:, fin], e, -1.0)
        with np.errstate(invalid="ignore"):
            wv = np.nanmax(np.where(np.isfinite(e), e, -1.0), axis=0)
        worst[c, fin] = np.where(wv < 0, np.nan, wv)
    return proj, worst


def _decide_together(ctx: dict, preps: list, mats: list) -> list:
    """Step 8: the cameras decide together on each point of the frames of a chunk.

    A match is *confirmed* when it lies within `_AGREE_PX` of where two or more other
    cameras' good matches (score and ambiguity within the flag limits, or kept
    observations) put the point, themselves agreeing; a confirmed match is not flagged for
    its score, ambiguity or distance from the prediction. A camera that disagrees with
    agreeing others, or that found nothing, is searched again at the others' position
    (small radius; its template, the other template, and a fresh one from the best other
    camera) and the match taken if it agrees. Then every placed observation is triangulated
    with the kept ones (leaving out the worst view while one is above the RPE threshold)
    and flagged, with its reason, for RPE above the threshold, disagreement with the other
    cameras, a poor or ambiguous match, a match far (in standard deviations) from its
    prediction, or a wing seen nearly edge-on.

    Returns per frame (f, cameras, points, xy, score, rpe, flagged, reasons, dpred, sigma).
    """
    rig, opts, thr, frames, model = (ctx[k] for k in ("rig", "opts", "thr", "frames", "model"))
    pts_arr = np.asarray(ctx["beat"]["pts"], np.intp)
    xy_all = ctx["xy_all"]
    nf = len(preps)
    C, P = preps[0][1]["want"].shape
    new = np.stack([m["xy"] for m in mats])  # (nf, C, P, 2)
    score = np.stack([m["score"] for m in mats])
    amb = np.stack([m["amb"] for m in mats])
    dpred = np.stack([m["dpred"] for m in mats])
    wide = np.stack([m["wide"] for m in mats])
    sigma = np.stack([pr["sigma"] for _, pr in preps])
    kept = np.stack([pr["existing"] & ~pr["write"] for _, pr in preps])
    kept_xy = np.stack([xy_all[:, f][:, pts_arr] for f, _ in preps])
    with np.errstate(invalid="ignore"):
        good = (
            np.isfinite(new).all(-1) & (score >= opts.flag_score) & ~(amb > opts.flag_ambiguity)
        ) | kept
    uv = np.where(kept[..., None], kept_xy, new)
    # Leave one out, the whole chunk in one triangulation.
    flat = lambda a: a.transpose(1, 0, 2, *range(3, a.ndim)).reshape(C, nf * P, *a.shape[3:])  # noqa: E731
    unflat = lambda a: a.reshape(C, nf, P, *a.shape[2:]).transpose(1, 0, 2, *range(3, a.ndim + 1))  # noqa: E731
    proj, others = _leave_one_out(rig, flat(uv), flat(good))
    proj, others = unflat(proj), unflat(others)
    resid = np.linalg.norm(new - proj, axis=-1)
    with np.errstate(invalid="ignore"):
        agreeing = others <= _AGREE_PX
        placed = np.isfinite(new).all(-1)
        confirmed = placed & agreeing & (resid <= _AGREE_PX)
        redo = (placed & agreeing & (resid > _AGREE_PX)) | (
            ~placed & agreeing & np.stack([pr["want"] for _, pr in preps])
        )
    # Re-match the cameras that disagree (or found nothing) at the others' position.
    T_ref = model["T"]
    for q, (f, pr) in enumerate(preps):
        fresh_all = None
        for c in range(C):
            j = np.flatnonzero(redo[q, c])
            if j.size == 0:
                continue
            img = frames.get_camera(c, int(f))
            if img is None:
                continue
            img = M.plane(img)
            at = proj[q, c, j]
            cands = [T_ref[c, np.maximum(pr["src"][c, j], 0), j]]
            a = pr["alt"][c, j]
            cands.append(np.where((a >= 0)[:, None, None], T_ref[c, np.maximum(a, 0), j], cands[0]))
            sq = score[q][:, j]
            sc_o = np.where(good[q][:, j], np.where(np.isnan(sq), 1.0, sq), -np.inf)
            sc_o[c] = -np.inf
            donor = np.argmax(sc_o, axis=0)
            if fresh_all is None:  # every camera's patches at its observations, once a frame
                t = opts.template_px
                fresh_all = np.zeros((C, P, t, t), np.float32)
                for d in range(C):
                    gd = frames.get_camera(d, int(f))
                    if gd is not None:
                        fresh_all[d] = M.patches(M.plane(gd), uv[q, d], t)
            cands.append(fresh_all[donor, j])
            # The candidates in one search: (3 n) templates, each at its point's position.
            nj = len(j)
            r = M.match(img, np.concatenate(cands), np.tile(at, (len(cands), 1)), 3.0, opts.method)
            with np.errstate(invalid="ignore"):
                ok = (
                    r.ok
                    & (r.score >= opts.skip_score)
                    & (np.linalg.norm(r.xy - np.tile(at, (len(cands), 1)), axis=1) <= _AGREE_PX)
                )
            sc = np.where(ok, r.score, -np.inf).reshape(len(cands), nj)
            pick = np.argmax(sc, axis=0)
            rows_ = pick * nj + np.arange(nj)
            best_s = sc[pick, np.arange(nj)]
            best_xy = np.where(np.isfinite(best_s)[:, None], r.xy[rows_], np.nan)
            best_a = np.full(len(rows_), np.nan) if r.ambiguity is None else r.ambiguity[rows_]
            took = np.isfinite(best_xy).all(1)
            jt = j[took]
            new[q, c, jt] = best_xy[took]
            score[q, c, jt] = best_s[took]
            amb[q, c, jt] = best_a[took]
            dpred[q, c, jt] = np.linalg.norm(best_xy[took] - pr["uv"][c, jt], axis=1)
            confirmed[q, c, jt] = True
            wide[q, c, jt] = False
            resid[q, c, jt] = np.linalg.norm(best_xy[took] - proj[q, c, jt], axis=1)
    placed = np.isfinite(new).all(-1)
    # RPE with the kept observations, the chunk in one call.
    rpe = np.full((nf, C, P), np.nan)
    edge = np.stack([pr["edge"] for _, pr in preps])
    if placed.any():
        uvt = np.where(kept[..., None], kept_xy, new)
        X_all, r_all = robust_triangulate(rig, flat(uvt), thr)
        rpe = unflat(r_all)
        # Obliquity again, from the surface through this frame's own 3D points (the
        # prediction's normal misses the beat's own pitch and stroke-plane changes): a
        # match seen more edge-on than the limits is dropped or flagged.
        cos_now = _obliquity(rig, X_all.reshape(nf, P, 3))
        with np.errstate(invalid="ignore"):
            drop = placed & (cos_now < _EDGE_DROP)
            edge = np.where(np.isfinite(cos_now), cos_now < _EDGE_FLAG, edge)
        new[drop] = np.nan
        placed &= ~drop
        rpe[drop] = np.nan
    with np.errstate(invalid="ignore"):
        nsig = dpred / np.maximum(sigma, 1e-9)
        f_rpe = placed & (rpe > thr)
        f_dis = placed & ~confirmed & agreeing & (resid > _AGREE_PX)
        f_score = placed & ~confirmed & (score < opts.flag_score)
        f_amb = placed & ~confirmed & (amb > opts.flag_ambiguity)
        # Far: beyond the radius the prediction's uncertainty gave, or found only by the
        # widened search (a neighbour is further away than a right match usually is).
        # (A consistent shift of every camera is no confirmation: the prediction is off as a
        # whole, and the cameras agree on a neighbour.)
        f_far = placed & ((nsig > _FAR_SIGMAS * opts.flag_offset / 0.6) | (wide & ~confirmed))
        f_edge = placed & edge
    f_guide = placed & np.array([pr["guide_off"] > 0 for _, pr in preps])[:, None, None]
    # A confirmed match below the flag score that matches its template clearly worse than
    # the point's confirmed matches in this camera usually do: the cameras agree, but on a
    # feature partly hidden (the body's edge across it) or changed. (On locust_marked it
    # takes the unflagged placements the truth calls hidden from 0.47% to 0.25%, flagging
    # 0.3% more; without "below the flag score" 0.06%, but it flagged 13% of fly_bare_edge's
    # right matches, whose scores wander with the view through noise 3.)
    typ = ctx["score_typ"][None]
    with np.errstate(invalid="ignore"):
        f_low = (
            placed
            & confirmed
            & (score < opts.flag_score)
            & (score < typ - np.maximum(_LOW_SCORE, _LOW_DEVS * ctx["score_dev"][None]))
        )
    flag = f_rpe | f_dis | f_score | f_amb | f_far | f_edge | f_guide | f_low
    rows = []
    for q, (f, _pr) in enumerate(preps):
        c_i, p_i = np.nonzero(placed[q])
        reasons = [""] * len(c_i)
        for kf in np.flatnonzero(flag[q, c_i, p_i]).tolist():
            c, p = int(c_i[kf]), int(p_i[kf])
            if f_rpe[q, c, p]:
                reasons[kf] = REASON_RPE.format(rpe[q, c, p])
            elif f_dis[q, c, p]:
                reasons[kf] = REASON_DISAGREE.format(resid[q, c, p])
            elif f_score[q, c, p]:
                reasons[kf] = REASON_SCORE.format(score[q, c, p])
            elif f_amb[q, c, p]:
                reasons[kf] = REASON_AMBIGUOUS
            elif f_far[q, c, p]:
                reasons[kf] = REASON_FAR.format(dpred[q, c, p], nsig[q, c, p])
            elif f_edge[q, c, p]:
                reasons[kf] = REASON_EDGE
            elif f_low[q, c, p]:
                reasons[kf] = REASON_LOW.format(score[q, c, p], ctx["score_typ"][c, p])
            else:
                reasons[kf] = REASON_GUIDE.format(_pr["guide_off"])
        rows.append(
            (
                f,
                c_i,
                pts_arr[p_i],
                new[q, c_i, p_i],
                score[q, c_i, p_i],
                rpe[q, c_i, p_i],
                flag[q, c_i, p_i],
                reasons,
                np.where(confirmed[q, c_i, p_i], dpred[q, c_i, p_i], np.nan),
                p_i,
            )
        )
    return rows


def _obliquity(rig, X: np.ndarray) -> np.ndarray:
    """|cos| (nf, C, P) between each camera's line of sight and the surface normal at each
    point, the normals from each frame's points X (nf, P, 3) (`_normals`; NaN where unknown)."""
    n = _normals(X)
    out = np.full((X.shape[0], rig.n_cameras, X.shape[1]), np.nan)
    for c, cam in enumerate(rig.cameras):
        d = X - np.asarray(cam.perspective_centre, float)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        out[:, c] = np.abs(np.sum(d * n, -1))
    return out


def _track_chunk(ctx: dict, chunk: list[int]) -> tuple[dict, list]:
    """Predict, match and decide the frames ``chunk`` (on a worker thread or the caller's)."""
    counts = {"kept": 0, "skipped": 0}
    if ctx["rig"] is None:
        return _track_chunk_2d(ctx, chunk, counts)
    preps = [(f, _predict(ctx, f, counts)) for f in chunk]
    preps = [(f, pr) for f, pr in preps if pr is not None]
    if not preps:
        return counts, []
    mats = [_match_frame(ctx, f, pr) for f, pr in preps]
    for q, (f, pr) in enumerate(preps):
        uv_before = pr["uv"]
        if _correct_prediction(ctx, pr, mats[q]):
            # Matched again: the points whose prediction moved by more than half a px, or
            # that were not matched well.
            m = mats[q]
            with np.errstate(invalid="ignore"):
                redo = (np.linalg.norm(pr["uv"] - uv_before, axis=-1) > 0.5) | ~(
                    (m["score"] >= ctx["opts"].flag_score)
                    & ~(m["amb"] > ctx["opts"].flag_ambiguity)
                )
            m2 = _match_frame(ctx, f, pr, redo)
            for k in ("xy", "score", "amb", "dpred", "wide"):
                m[k][redo] = m2[k][redo]
            m["skipped"] = int((pr["want"] & ~np.isfinite(m["score"])).sum())
    counts["skipped"] += sum(m["skipped"] for m in mats)
    return counts, _decide_together(ctx, preps, mats)


#: The frame's own matches correct its prediction: the wing's rotation about the line from
#: the hinge to the guide, within +-_CORRECT_DEG, fitted to the good matches (a loss
#: truncated at _CORRECT_TRUNC px); taken when it moves some prediction by more than
#: _CORRECT_PX and at least halves the loss.
_CORRECT_DEG = 30.0
_CORRECT_TRUNC = 3.0
_CORRECT_PX = 1.0


def _correct_prediction(ctx: dict, pr: dict, mat: dict) -> bool:
    """Step 7b: the frame's own good matches correct the prediction's rotation about the
    wing's long axis.

    The reference beat and the guide fix where the wing is but not its rotation about the
    line from the hinge to the guide (the wing's pitch), which at the stroke reversals runs
    early or late from beat to beat: 5-20 px at the points behind the leading edge. That one
    angle is fitted to the frame's good matches (score and ambiguity within the flag limits,
    in any camera; a squared reprojection error truncated at `_CORRECT_TRUNC` px, so a match
    on a neighbour does not pull it): each point's image path as a quadratic in the angle
    searched on a 1-degree grid, then the exact loss at the best and either side and
    the vertex of their parabola; nothing is fitted unless two or more, and a tenth or more,
    of the good matches lie more than 1.5 px from their predictions. Changes ``pr`` in place (predictions, their
    uncertainty from the fit's residuals, radii); True when some prediction moved by more
    than `_CORRECT_PX` (the frame is then matched again)."""
    rig, opts = ctx["rig"], ctx["opts"]
    H, G, X0 = pr["hinge"], pr["guide_w"], pr["X"]
    if H is None or not (np.isfinite(H).all() and np.isfinite(G).all()):
        return False
    with np.errstate(invalid="ignore"):
        good = (
            np.isfinite(mat["xy"]).all(-1)
            & (mat["score"] >= opts.flag_score)
            & ~(mat["amb"] > opts.flag_ambiguity)
        )
    j = np.flatnonzero(good.any(0) & np.isfinite(X0).all(1))
    if len(j) < 2:
        return False
    axis = (G - H) / max(float(np.linalg.norm(G - H)), 1e-12)
    K = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])

    def rotated(theta: np.ndarray, Y: np.ndarray) -> np.ndarray:  # (k,) deg, (n, 3) -> (k, n, 3)
        a = np.deg2rad(theta)[:, None, None]
        Rt = np.eye(3) + np.sin(a) * K + (1 - np.cos(a)) * (K @ K)  # (k, 3, 3)
        return H + np.einsum("kij,nj->kni", Rt, Y - H)

    obs = mat["xy"][:, j]  # (C, n, 2)
    gj = good[:, j]
    t2 = _CORRECT_TRUNC**2
    uv0 = pr["uv"][:, j]
    # Nothing to correct unless two or more, and a tenth or more, of the good matches lie
    # more than 1.5 px from their predictions (a rotation shows in many points at once; a
    # few matches off are a neighbour's or an edge's).
    with np.errstate(invalid="ignore"):
        e0 = np.sum((uv0 - obs) ** 2, -1)
    n_off = int((gj & (e0 > 1.5**2)).sum())
    if n_off < max(2, 0.1 * gj.sum()):
        return False

    def trunc(e2: np.ndarray) -> np.ndarray:  # (C, k, n) -> (k,)
        e2 = np.where(gj[:, None], np.minimum(np.nan_to_num(e2, nan=t2), t2), 0.0)
        return e2.sum((0, 2))

    # Each point's image path as a quadratic in the angle (from +-10 degrees), searched on a
    # 1-degree grid; then exactly at the best and 1 degree either side, and the vertex of
    # the parabola through those.
    pm = np.moveaxis(rig.project(rotated(np.array([-10.0, 10.0]), X0[j])), 1, 0)  # (2, C, n, 2)
    a1 = (pm[1] - pm[0]) / 20.0
    a2 = (pm[1] + pm[0] - 2 * uv0) / 200.0
    grid = np.arange(-_CORRECT_DEG, _CORRECT_DEG + 0.01, 1.0)
    # The good matches' squared errors |uv0 - obs + g a1 + g^2 a2|^2 are quartics in the
    # angle g: their coefficients once, then evaluated on the grid (not the whole image
    # path of every point at every angle).
    dd, b1, b2 = (uv0 - obs)[gj], a1[gj], a2[gj]  # (m, 2)
    q0 = np.einsum("mi,mi->m", dd, dd)
    q1 = 2.0 * np.einsum("mi,mi->m", dd, b1)
    q2 = np.einsum("mi,mi->m", b1, b1) + 2.0 * np.einsum("mi,mi->m", dd, b2)
    q3 = 2.0 * np.einsum("mi,mi->m", b1, b2)
    q4 = np.einsum("mi,mi->m", b2, b2)
    g = grid[:, None]
    Lg = np.minimum(q0 + g * (q1 + g * (q2 + g * (q3 + g * q4))), t2).sum(1)
    th0 = grid[int(np.argmin(Lg))]
    tri = th0 + np.array([-1.0, 0.0, 1.0])
    L = trunc(np.sum((rig.project(rotated(tri, X0[j])) - obs[:, None]) ** 2, -1))
    th = th0
    den = L[0] - 2 * L[1] + L[2]
    if den > 0:
        th = th0 + float(np.clip(0.5 * (L[0] - L[2]) / den, -1.0, 1.0))
    L0 = float(trunc(e0[:, None])[0])
    if not float(L.min()) <= 0.5 * L0:
        return False
    Xn = rotated(np.array([th]), X0)[0]
    uv_new = rig.project(Xn)
    shift = np.linalg.norm(uv_new - pr["uv"], axis=-1)
    if not (np.nanmax(shift) > _CORRECT_PX):
        return False
    # The fit's residual (px) of the matches it kept: part of every point's uncertainty.
    uv_j = uv_new[:, j]
    e2 = np.sum((uv_j - obs) ** 2, -1)
    inl = gj & (e2 < t2)
    rms = float(np.sqrt(np.mean(e2[inl]))) if inl.any() else _CORRECT_TRUNC
    sigma = np.sqrt(ctx["resid"] ** 2 + 0.25 + (2.0 * rms) ** 2)
    fin = np.isfinite(uv_new).all(-1)
    pr["uv"] = np.where(fin[..., None], uv_new, pr["uv"])
    pr["X"] = Xn
    pr["sigma"] = np.where(fin, np.minimum(sigma, pr["sigma"]), pr["sigma"])
    lo, hi = _MIN_RADIUS * opts.search_px, _MAX_RADIUS * opts.search_px
    pr["radius"] = np.clip(
        np.ceil(_RADIUS_SIGMAS * pr["sigma"]), max(2.0, np.ceil(lo)), np.ceil(hi)
    )
    return True


def _update_residuals(ctx: dict, rows: list) -> None:
    """The points' recent match residuals (px, per camera): a running RMS of how far the
    confirmed matches lay from their predictions (part of the next predictions'
    uncertainty)."""
    resid = ctx["resid"]
    for row in rows:
        c_i, d, p_i = row[1], row[8], row[9]
        ok = np.isfinite(d)
        if ok.any():
            c, p = c_i[ok], p_i[ok]
            resid[c, p] = np.sqrt(0.7 * resid[c, p] ** 2 + 0.3 * d[ok] ** 2)
            # The typical score of the point's confirmed, unflagged matches in this camera,
            # and its typical deviation from it (running means).
            good = ~row[6][ok]
            c, p, sc = c[good], p[good], row[4][ok][good]
            typ, dev = ctx["score_typ"], ctx["score_dev"]
            new = ~np.isfinite(typ[c, p])
            typ[c[new], p[new]] = sc[new]
            dev[c[new], p[new]] = 0.01
            o = ~new
            co, po = c[o], p[o]
            dev[co, po] = 0.8 * dev[co, po] + 0.2 * np.abs(sc[o] - typ[co, po])
            typ[co, po] = 0.8 * typ[co, po] + 0.2 * sc[o]


def _track_chunk_2d(ctx: dict, chunk: list[int], counts: dict) -> tuple[dict, list]:
    """Without a calibration: per camera in 2D (guide position and direction in the image,
    points interpolated in the image and moved with the guide's offset), a fixed search
    radius, flags by score, ambiguity and distance from the prediction."""
    opts, frames, beat, gs, model = (ctx[k] for k in ("opts", "frames", "beat", "guide", "model"))
    xy_ref, has_ref, T_ref = beat["xy_ref"], beat["has_ref"], model["T"]
    pts_arr = np.asarray(beat["pts"], np.intp)
    C, R_n, P, _ = xy_ref.shape
    A, B = ctx["A"], ctx["B"]
    g2, v2 = gs["g2"], gs["v2"]
    rows = []
    for f in chunk:
        write = ctx["writable"][:, f][:, pts_arr]
        existing = np.isfinite(ctx["xy_all"][:, f][:, pts_arr]).all(-1)
        counts["kept"] += int((existing & ~write).sum())
        c_l, p_l, xy_l, s_l, fl_l, why_l = [], [], [], [], [], []
        for c in range(C):
            gc = g2[c, f]
            if not np.isfinite(gc).all():
                continue
            G = g2[c, A:B]
            pair = _closest_pair(gc, v2[c, f], G, v2[c, A:B])
            if pair is None:
                continue
            r1, r2, w = pair
            U1, U2 = xy_ref[c, r1], xy_ref[c, r2]
            ok1, ok2 = np.isfinite(U1).all(1), np.isfinite(U2).all(1)
            U = np.where(
                (ok1 & ok2)[:, None], (1 - w) * U1 + w * U2, np.where(ok1[:, None], U1, U2)
            )
            U = U + (gc - ((1 - w) * G[r1] + w * G[r2]))  # follow the guide's offset
            img = frames.get_camera(c, int(f))
            if img is None:
                continue
            img = M.plane(img)
            H, W = img.shape[:2]
            inside = (
                np.isfinite(U).all(1)
                & (U[:, 0] >= -0.5)
                & (U[:, 1] >= -0.5)
                & (U[:, 0] <= W - 0.5)
                & (U[:, 1] <= H - 0.5)
            )
            rt, ro = (r1, r2) if w <= 0.5 else (r2, r1)
            src = np.where(has_ref[c, rt], rt, np.where(has_ref[c, ro], ro, -1))
            want = inside & (src >= 0) & write[c]
            counts["skipped"] += int((write[c] & ~want & (ok1 | ok2)).sum())
            idx = np.flatnonzero(want)
            if idx.size == 0:
                continue
            res = M.match(img, T_ref[c, src[idx], idx], U[idx], opts.search_px, opts.method)
            good = res.ok & (res.score >= opts.skip_score)
            counts["skipped"] += int((~good).sum())
            ig = idx[good]
            d = np.linalg.norm(res.xy[good] - U[ig], axis=1)
            sc = res.score[good]
            am = np.full(len(sc), np.nan) if res.ambiguity is None else res.ambiguity[good]
            with np.errstate(invalid="ignore"):
                fs, fa = sc < opts.flag_score, am > opts.flag_ambiguity
                ff = d > opts.flag_offset * opts.search_px
            c_l.append(np.full(len(ig), c))
            p_l.append(ig)
            xy_l.append(res.xy[good])
            s_l.append(sc)
            fl_l.append(fs | fa | ff)
            why_l += [
                REASON_SCORE.format(s)
                if a
                else REASON_AMBIGUOUS
                if b
                else REASON_FAR.format(dd, dd / max(opts.search_px / 3, 1e-9))
                if e
                else ""
                for s, a, b, e, dd in zip(sc, fs, fa, ff, d, strict=True)
            ]
        if c_l:
            p_i = np.concatenate(p_l)
            rows.append(
                (
                    f,
                    np.concatenate(c_l),
                    pts_arr[p_i],
                    np.concatenate(xy_l),
                    np.concatenate(s_l),
                    np.full(len(p_i), np.nan),
                    np.concatenate(fl_l),
                    why_l,
                    np.full(len(p_i), np.nan),
                    p_i,
                )
            )
    return counts, rows


def _fill_rows(report: TrackReport, rows: list) -> None:
    """The report's arrays from the chunks' rows."""
    if not rows:
        return
    _fill(
        report,
        [r[1] for r in rows],
        [np.full(len(r[1]), r[0]) for r in rows],
        [r[2] for r in rows],
        [r[3] for r in rows],
        [r[4] for r in rows],
        [r[5] for r in rows],
        [r[6] for r in rows],
    )
    report.reasons = [w for r in rows for w in r[7]]


def _fill(report, cs, fs, ps, xys, ss, rpes, flags) -> None:
    if cs:
        report.cameras = np.concatenate(cs).astype(np.intp)
        report.frames = np.concatenate(fs).astype(np.intp)
        report.points = np.concatenate(ps).astype(np.intp)
        report.xy = np.concatenate(xys).reshape(-1, 2)
        report.score = np.concatenate(ss)
        report.rpe = np.concatenate(rpes)
        report.flagged_mask = np.concatenate(flags).astype(bool)


def _ranges(frames: list[int]) -> str:
    """``[1, 2, 3, 7]`` -> ``"1-3, 7"``."""
    out = []
    start: int | None = None
    prev = 0
    for f in frames:
        if start is None:
            start = prev = f
        elif f == prev + 1:
            prev = f
        else:
            out.append(f"{start}" if start == prev else f"{start}-{prev}")
            start = prev = f
    if start is not None:
        out.append(f"{start}" if start == prev else f"{start}-{prev}")
    return ", ".join(out)
