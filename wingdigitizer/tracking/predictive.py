"""Predictive tracking frame to frame, forward or backward (for variable kinematics).

The paper's hoverflies flapped too variably for a reference wingbeat (section
2.5); DLTdv8 tracks such sequences frame to frame. For each point, from the
frame where it is digitized:

- **prediction**: constant velocity in 3D from its last two 3D positions
  (the last one alone at the start), projected into every camera with the
  full lens model; where the point has no 3D position (no calibration, or
  fewer than two cameras had it), constant velocity in 2D in each camera;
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
- **stopping**: a point is stopped after ``max_failures`` consecutive frames
  without a good match in enough cameras (two with a calibration, one
  without); the report says where and why.

Observations that are kept (manual, accepted, ...) are used as they are and
restart the point's templates and history there.
"""

from __future__ import annotations

import time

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
    TrackingCancelled,
    TrackOptions,
    TrackReport,
    commit,
    replaceable_mask,
    robust_triangulate,
    single_threaded_opencv,
    worker_pool,
)
from wingdigitizer.tracking.reference import _fill, _match_radii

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
    **option_kw,
) -> TrackReport:
    """Track points frame to frame through ``frame_range`` (A, B), forward or backward.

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
    if direction not in (1, -1):
        raise InputError(f"direction must be +1 (forward) or -1 (backward), got {direction}")
    if int(max_failures) < 1:
        raise InputError(f"max_failures must be at least 1, got {max_failures}")
    nF, C = session.n_frames, session.n_cameras
    A, B = (0, nF) if frame_range is None else (int(frame_range[0]), int(frame_range[1]))
    if not (0 <= A < B <= nF):
        raise InputError(f"the frame range {A}:{B} is empty or outside the project's 0:{nF}")
    order = np.arange(A, B) if direction == 1 else np.arange(B - 1, A - 1, -1)
    names = session.point_names
    with session.lock:
        xy_all = np.array(session.xy)
    if points is None:
        pts = [
            p for p in range(session.n_points) if np.isfinite(xy_all[:, order[0], p]).all(-1).any()
        ]
        if not pts:
            raise InputError(
                f"no point is digitized in frame {order[0]}, where the run starts; "
                "digitize the points to track there (or choose them)"
            )
    else:
        pts = [session.point_index(p) for p in points]
    pts_arr = np.asarray(pts, np.intp)
    P = len(pts)
    rig = session.calibration
    thr = session.rpe_threshold_px if opts.rpe_threshold_px is None else opts.rpe_threshold_px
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

    t = opts.template_px
    T_last = np.zeros((C, P, t, t), np.float32)
    T_man = np.zeros((C, P, t, t), np.float32)
    tb = 3 * t
    T_big = np.zeros((C, P, tb, tb), np.float32)
    has_big = np.zeros((C, P), bool)
    has_last = np.zeros((C, P), bool)
    has_man = np.zeros((C, P), bool)
    started = np.zeros(P, bool)
    active = np.zeros(P, bool)
    failures = np.zeros(P, int)
    hist_X: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(P)]
    hist_uv: list[list[list[tuple[int, np.ndarray]]]] = [[[] for _ in range(P)] for _ in range(C)]
    best_score = np.full(P, np.nan)
    out_c, out_f, out_p, out_xy, out_s, out_rpe, out_flag = [], [], [], [], [], [], []
    pool = worker_pool(opts)
    first_search_px = opts.search_px * 4 if first_search_px is None else float(first_search_px)
    radius = np.full((C, P), float(opts.search_px))
    grey_cache: dict[tuple[int, int], np.ndarray] = {}
    X_prev = np.full((P, 3), np.nan)  # each point's latest 3D position (measured or estimated)
    hist_E: list[list[tuple[int, np.ndarray]]] = [[] for _ in range(P)]  # estimated 3D

    def grey(c: int, f: int) -> np.ndarray | None:
        key = (c, f)
        if key not in grey_cache:
            img = frames.get_camera(c, f)
            grey_cache[key] = None if img is None else M.plane(img)
        return grey_cache[key]

    def templates_at(
        c: int, f: int, idx: np.ndarray, centres: np.ndarray, max_shift: float = 1.0
    ) -> np.ndarray:
        img = grey(c, f)
        if opts.center_templates:
            centres, _ = M.symmetric_centres(img, centres, t, iterations=3, max_shift=max_shift)
        return M.patches(img, centres, t)

    def do_camera(c: int, f: int, pred: np.ndarray, want: np.ndarray):
        if not want.any():
            return None
        img = grey(c, f)
        if img is None:
            return None
        idx = np.flatnonzero(want)
        res = _match_radii(img, T_last[c, idx], pred[idx], radius[c, idx], opts.method)
        # Points with no velocity yet (one position known): search wider, once.
        wide = np.array([len(hist_X[i]) < 2 and len(hist_uv[c][i]) < 2 for i in idx], bool)
        if wide.any() and first_search_px > opts.search_px:
            # A template three times as wide sees the neighbourhood of the point (other
            # marks, veins, the outline): unique where the point's own template is not.
            j = np.flatnonzero(wide & has_big[c, idx])
            rw = M.match(img, T_big[c, idx[j]], pred[idx[j]], first_search_px, opts.method)
            xr = M.refine(img, T_last[c, idx[j]], rw.xy, opts.method)
            fin = np.isfinite(xr).all(1)
            sc = np.full(len(j), np.nan)
            if fin.any():
                sc[fin] = M.ncc(
                    M.patches(img, xr[fin], t), T_last[c, idx[j[fin]]], M._gauss_window(t)
                )
            res.xy[j], res.score[j], res.ok[j] = xr, sc, rw.ok & fin
            res.ambiguity[j] = np.nan  # the wide template's neighbours are not the point's
            radius[c, idx[j]] = first_search_px
            # The wing moves as a whole: where several points took their first step here,
            # their median displacement predicts each of them better than its own wide
            # search; a point whose match strays from it is searched for again there.
            with np.errstate(invalid="ignore"):
                sure = res.ok[j] & (res.score[j] >= opts.flag_score)
            if sure.sum() >= 3:
                d = np.median(res.xy[j[sure]] - pred[idx[j[sure]]], axis=0)
                guess = pred[idx[j]] + d
                stray = ~(np.linalg.norm(res.xy[j] - guess, axis=1) <= opts.search_px / 2)
                if stray.any():
                    k = j[stray]
                    rr = M.match(img, T_last[c, idx[k]], guess[stray], opts.search_px, opts.method)
                    better = rr.ok & ~(rr.score < np.nan_to_num(res.score[k], nan=-1) - 0.02)
                    kk = k[better]
                    res.xy[kk], res.score[kk], res.ok[kk] = (rr.xy[better], rr.score[better], True)
                    res.ambiguity[kk] = rr.ambiguity[better]
        # The original template, refined from there: taken when it matches well.
        man = has_man[c, idx] & res.ok
        if man.any():
            j = np.flatnonzero(man)
            Tm = T_man[c, idx[j]]
            xm = M.refine(img, Tm, res.xy[j], opts.method)
            sm = M.ncc(M.patches(img, xm, t), Tm, M._gauss_window(t))
            take = (sm >= opts.flag_score) & (sm >= res.score[j] - 0.02)
            res.xy[j[take]] = xm[take]
            res.score[j[take]] = np.maximum(sm[take], res.score[j[take]])
        return idx, res

    def seed(f: int) -> None:
        """Kept observations at frame f: (re)start templates and histories from them."""
        for c in range(C):
            have = kept_mask[c, f]
            if not have.any() or grey(c, f) is None:
                continue
            idx = np.flatnonzero(have)
            T = templates_at(c, f, idx, sub[c, f, idx], max_shift=_SEED_SHIFT_PX)
            T_last[c, idx] = T
            T_man[c, idx] = T
            T_big[c, idx] = M.patches(grey(c, f), sub[c, f, idx], tb)
            has_last[c, idx] = has_man[c, idx] = has_big[c, idx] = True
            for i in idx:
                _push(hist_uv[c][i], f, sub[c, f, i])

    def to_3d(f: int, use: np.ndarray) -> np.ndarray:
        """3D positions (P, 3) from the observations marked in ``use`` (C, P)."""
        if rig is None:
            return np.full((P, 3), np.nan)
        uv = np.where(use[..., None], sub[:, f], np.nan)
        return rig.triangulate(uv)[0]

    cv_threads = single_threaded_opencv().__enter__()
    try:
        for k, f in enumerate(order):
            f = int(f)
            if k % 4 == 0:
                check_cancel(cancel)
                report_progress(
                    progress,
                    k / len(order),
                    f"{k + 1} of {len(order)} frames, {int(active.sum())} points tracked",
                )
            kept_here = kept_mask[:, f]  # (C, P)
            new_start = ~started & kept_here.any(0)
            seed(f)
            started |= new_start
            active |= new_start
            # Points with kept observations here are not failing; their 3D joins the history.
            X_kept = to_3d(f, kept_here)
            todo = active & ~new_start
            preds = np.full((C, P, 2), np.nan)
            radius[:] = opts.search_px
            reacquire = np.zeros((C, P), bool)
            if todo.any():
                Xp = np.array([_extrapolate(hist_X[i], f) for i in range(P)])
                uvp = rig.project(Xp) if rig is not None else np.full((C, P, 2), np.nan)
                Xe = np.array([_extrapolate(hist_E[i], f) for i in range(P)])
                uve = rig.project(Xe) if rig is not None else np.full((C, P, 2), np.nan)
                for c in range(C):
                    for i in np.flatnonzero(todo):
                        # 2D where there is no 3D, or where this camera saw the point more
                        # recently than two cameras did (extrapolating stale 3D diverges);
                        # the wing's rigid-motion estimate where it is newer than both (the
                        # point left most cameras: found again wider, once it is back).
                        h2, h3, he = hist_uv[c][i], hist_X[i], hist_E[i]
                        if (
                            _age(he, f) < min(_age(h2, f), _age(h3, f))
                            and np.isfinite(uve[c, i]).all()
                        ):
                            uvp[c, i] = uve[c, i]
                            radius[c, i] = 2 * opts.search_px
                            reacquire[c, i] = True
                            continue
                        stale = bool(h2) and (not h3 or abs(f - h2[-1][0]) < abs(f - h3[-1][0]))
                        if not np.isfinite(uvp[c, i]).all() or stale:
                            u2 = _extrapolate(h2, f, dim=2)
                            if np.isfinite(u2).all():
                                uvp[c, i] = u2
                preds = uvp
            # A camera that never had the point borrows another camera's original template
            # (a marked spot looks alike from every side); its own replaces it once matched.
            for i in np.flatnonzero(todo & ~has_last.all(0) & has_man.any(0)):
                donor = int(np.flatnonzero(has_man[:, i])[0])
                for c in np.flatnonzero(~has_last[:, i]):
                    T_last[c, i] = T_man[donor, i]
                    has_last[c, i] = True
            want = np.zeros((C, P), bool)
            for c in range(C):
                img = grey(c, f)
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
                want[c] = todo & writable[c, f] & has_last[c] & inside
                report.skipped += int((todo & writable[c, f] & has_last[c] & ~inside).sum())
            report.kept += int((kept_here & todo[None]).sum())
            jobs = [(c, f, preds[c], want[c]) for c in range(C)]
            results = (
                list(pool.map(lambda a: do_camera(*a), jobs))
                if pool
                else [do_camera(*a) for a in jobs]
            )
            new = np.full((C, P, 2), np.nan)
            score = np.full((C, P), np.nan)
            amb = np.full((C, P), np.nan)
            dpred = np.full((C, P), np.nan)
            for c, r in enumerate(results):
                if r is None:
                    continue
                idx, res = r
                good = res.ok & (res.score >= opts.skip_score)
                report.skipped += int((~good).sum())
                ii = idx[good]
                new[c, ii] = res.xy[good]
                score[c, ii] = res.score[good]
                amb[c, ii] = res.ambiguity[good]
                dpred[c, ii] = np.linalg.norm(res.xy[good] - preds[c, ii], axis=1)
            placed = np.isfinite(new).all(-1)
            if rig is not None:
                report.skipped -= _second_pass(
                    rig,
                    f,
                    new,
                    score,
                    amb,
                    dpred,
                    preds,
                    want,
                    placed,
                    opts,
                    grey,
                    T_last,
                    T_man,
                    has_man,
                    thr,
                    t,
                )
                placed = np.isfinite(new).all(-1)
                _consistency_pass(
                    rig, f, new, score, amb, dpred, placed, kept_here, sub[:, f], opts, grey, t
                )
            sub[:, f][placed] = new[placed]
            rpe = np.full((C, P), np.nan)
            use = placed | kept_here
            if rig is not None and placed.any():
                _, rpe = robust_triangulate(rig, np.where(use[..., None], sub[:, f], np.nan), thr)
            doubt = placed & opts.doubtful(score, amb, dpred * opts.search_px / radius)
            flag = doubt | (placed & (rpe > thr))
            if rig is not None:
                # Seen in one camera only: nothing checks it (a neighbour looks the same), and
                # found again from the wing's estimated motion: the first frame back is doubtful.
                flag |= placed & (use.sum(0) < 2)[None] | (placed & reacquire)
            # What carries the track on: consistent observations (good score, RPE below the
            # threshold), even if flagged as ambiguous or far from the prediction for review.
            with np.errstate(invalid="ignore"):
                near = ~(dpred * opts.search_px / radius > opts.flag_offset * opts.search_px)
                good_obs = (placed & (score >= opts.flag_score) & ~(rpe > thr) & near) | kept_here
            # The 3D position that carries the prediction: good observations where two remain.
            X_state = to_3d(f, good_obs) if rig is not None else np.full((P, 3), np.nan)
            if rig is not None and _RIGID_REACQUIRE:
                X_est = _wing_moves_as_a_whole(
                    rig, X_state, X_prev, good_obs, sub[:, f], active & ~new_start
                )
                for i in np.flatnonzero(np.isfinite(X_est).all(1) & ~np.isfinite(X_state).all(1)):
                    _push(hist_E[i], f, X_est[i])
                X_prev = np.where(np.isfinite(X_est).all(1, keepdims=True), X_est, X_prev)
            need = 1  # with one camera left, the point goes on in 2D there
            for i in range(P):
                if not (active[i] or new_start[i]):
                    continue
                Xi = X_kept[i] if new_start[i] else X_state[i]
                if np.isfinite(Xi).all():
                    _push(hist_X[i], f, Xi)
                n_good = int(good_obs[:, i].sum())
                if new_start[i]:
                    continue
                if n_good >= need:
                    failures[i] = 0
                else:
                    failures[i] += 1
                    s = score[:, i]
                    best_score[i] = np.nanmax(s) if np.isfinite(s).any() else np.nan
                    if failures[i] >= max_failures:
                        active[i] = False
                        why = _lost_reason(
                            opts,
                            want[:, i],
                            score[:, i],
                            rpe[:, i],
                            dpred[:, i] / radius[:, i],
                            thr,
                            max_failures,
                        )
                        report.stopped.append((names[pts[i]], f, why))
            # Templates and 2D histories follow the good new observations.
            for c in range(C):
                upd = good_obs[c] & placed[c]
                if upd.any() and grey(c, f) is not None:
                    idx = np.flatnonzero(upd)
                    T_last[c, idx] = templates_at(c, f, idx, sub[c, f, idx])
                    has_last[c, idx] = True
                for i in np.flatnonzero(upd | (kept_here[c] & ~new_start)):
                    _push(hist_uv[c][i], f, sub[c, f, i])
            c_i, p_i = np.nonzero(placed)
            out_c.append(c_i)
            out_f.append(np.full(len(c_i), f))
            out_p.append(pts_arr[p_i])
            out_xy.append(new[c_i, p_i])
            out_s.append(score[c_i, p_i])
            out_rpe.append(rpe[c_i, p_i])
            out_flag.append(flag[c_i, p_i])
            # Frames behind the run are not needed again.
            for key in [key for key in grey_cache if key[1] == f - 2 * direction]:
                del grey_cache[key]
    except Cancelled:
        _fill(report, out_c, out_f, out_p, out_xy, out_s, out_rpe, out_flag)
        report.cancelled = True
        commit(session, report, f"{_label(direction)} {A}:{B} (cancelled)", t0, apply)
        raise TrackingCancelled(report) from None
    finally:
        cv_threads.__exit__()
        if pool:
            pool.shutdown(wait=True)
    _fill(report, out_c, out_f, out_p, out_xy, out_s, out_rpe, out_flag)
    commit(session, report, f"{_label(direction)} {A}:{B}", t0, apply)
    report_progress(progress, 1.0, report.summary())
    return report


def _second_pass(
    rig, f, new, score, amb, dpred, preds, want, placed, opts, grey, T_last, T_man, has_man, thr, t
) -> int:
    """Retry the cameras that found nothing, predicted from this frame's good matches.

    Where two or more cameras matched a point well, its 3D position now is known better than
    any extrapolation: projected into the cameras that failed, it is searched for (half the
    radius) with the camera's last template, its original one and a fresh template from the
    best camera this frame (after a turn of the wing the old ones no longer look alike).
    Fills ``new``, ``score``, ``amb``, ``dpred`` in place; returns the number placed.
    """
    C, P = placed.shape
    with np.errstate(invalid="ignore"):
        good = placed & (score >= opts.flag_score)
    retry = want & ~placed & (good.sum(0) >= 2)[None]
    if not retry.any():
        return 0
    cols = np.flatnonzero(retry.any(0))
    X, rpe = robust_triangulate(rig, np.where(good[:, cols, None], new[:, cols], np.nan), thr)
    ok = np.isfinite(X).all(1) & ~(np.nanmax(np.where(good[:, cols], rpe, 0), axis=0) > thr)
    if not ok.any():
        return 0
    cols, X = cols[ok], X[ok]
    n_wrong = 0
    uv = rig.project(X)  # (C, n, 2)
    n_placed = 0
    for c in range(C):
        sel = np.flatnonzero(retry[c, cols])
        img = grey(c, f)
        if sel.size == 0 or img is None:
            continue
        pts = cols[sel]
        pred = uv[c, sel]
        cands = [T_last[c, pts]]
        if has_man[c, pts].any():
            cands.append(np.where(has_man[c, pts][:, None, None], T_man[c, pts], T_last[c, pts]))
        donors = np.argmax(np.where(good[:, pts], score[:, pts], -np.inf), axis=0)
        fresh = np.zeros((len(pts), t, t), np.float32)
        for d in np.unique(donors):
            j = np.flatnonzero(donors == d)
            fresh[j] = M.patches(grey(int(d), f), new[int(d), pts[j]], t)
        cands.append(fresh)
        best = None
        for T in cands:
            r = M.match(img, T, pred, max(2.0, opts.search_px / 2), opts.method)
            sc = np.where(r.ok, r.score, -np.inf)
            if best is None:
                best = (r, sc)
            else:
                take = sc > best[1]
                for name in ("xy", "score", "ok", "ambiguity"):
                    getattr(best[0], name)[take] = getattr(r, name)[take]
                best = (best[0], np.where(take, sc, best[1]))
        r, sc = best
        fin = r.ok & (sc >= opts.skip_score)
        pi = pts[fin]
        new[c, pi] = r.xy[fin]
        score[c, pi] = r.score[fin]
        amb[c, pi] = r.ambiguity[fin]
        dpred[c, pi] = 0.0  # re-predicted from this frame: the offset test does not apply
        n_placed += int(fin.sum())
    return n_placed - n_wrong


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
    """
    C, P = placed.shape
    with np.errstate(invalid="ignore"):
        good = (placed & (score >= opts.flag_score)) | kept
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
        amb[c, pi] = r.ambiguity[take]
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
) -> np.ndarray:
    """3D positions for the active points that fewer than two cameras see well this frame.

    When the wing turns edge-on to most cameras, a point is left in one camera (or none) and
    has no 3D position; extrapolated from before, its prediction drifts off in the cameras
    that lost it, and when it comes back there it is not found. But the wing moves as a
    whole: the rigid motion that takes the points' latest 3D positions (``X_prev``) to where
    every camera's good observations now see them (a reprojection fit of the 6 pose
    parameters, with 4 or more points, three or more of them in each of two or more cameras)
    gives each such point a 3D estimate, carried into the next frame's predictions in the
    cameras that lost it. Returns ``X_state`` with those estimates filled in.
    """
    from scipy.optimize import least_squares

    lack = active & ~np.isfinite(X_state).all(1) & np.isfinite(X_prev).all(1)
    if not lack.any():
        return X_state
    use = good & np.isfinite(X_prev).all(1)[None] & np.isfinite(uv).all(-1)
    pts_used = use.any(0)
    # Two cameras seeing three or more of the points each: from one camera alone the depth
    # is poorly known (~10 px off on the corpus's fly), enough to find a neighbour instead.
    if pts_used.sum() < 4 or (use.sum(1) >= 3).sum() < 2:
        return X_state
    cams, idx = np.nonzero(use)
    Y = X_prev[idx]
    m = X_prev[pts_used].mean(0)
    target = uv[cams, idx]

    def moved(x, Z):
        from wingdigitizer.geometry.camera import rodrigues_to_matrix

        R = rodrigues_to_matrix(x[:3])
        return (Z - m) @ R.T + m + x[3:]

    def resid(x):
        Xm = moved(x, Y)
        out = np.empty((len(idx), 2))
        for c in np.unique(cams):
            k = cams == c
            out[k] = rig[int(c)].project(Xm[k]) - target[k]
        return out.ravel()

    try:
        sol = least_squares(resid, np.zeros(6), method="lm", max_nfev=60)
    except (ValueError, np.linalg.LinAlgError):
        return X_state
    r = np.abs(sol.fun).reshape(-1, 2)
    if not sol.success or not np.isfinite(sol.x).all() or np.median(np.hypot(*r.T)) > 3.0:
        return X_state  # the wing did not move rigidly enough to say
    out = X_state.copy()
    out[lack] = moved(sol.x, X_prev[lack])
    return out


def _age(hist: list, f: int) -> float:
    """Frames since the latest entry of a history (inf when empty)."""
    return abs(f - hist[-1][0]) if hist else np.inf


def _label(direction: int) -> str:
    return "Track forward" if direction == 1 else "Track backward"


def _push(hist: list, f: int, value: np.ndarray, keep: int = 3) -> None:
    hist.append((f, np.array(value, float)))
    if len(hist) > keep:
        del hist[0]
