"""Reference-wingbeat tracking (Walker, Thomas & Taylor 2009, section 2.5).

One wingbeat (frames A..B-1) is digitized by hand for the points to track,
and a *guide* point (the wing tip) in every frame to track. For each target
frame:

1. the guide's 3D position and its direction of motion (central difference
   of its positions, so that the upstroke and the downstroke, which pass
   through the same places, are told apart) are compared with those of the
   reference frames, in the state distance
   ``|G - G_r|^2 + |V - V_r|^2`` (mm, mm per frame); the closest reference
   frame and the neighbour on the guide's side of it are the two closest
   matching frames;
2. every point's expected 3D position is linearly interpolated between them
   (at the guide's fraction along the segment between the two reference guide
   positions), then turned about the wing hinge (the centre of the sphere
   the reference guide moves on, fitted) by the rotation that takes the
   interpolated guide to the observed one (beats differ in amplitude), and
   projected into each camera with the full lens model;
3. each point's template comes from the closer of the two reference frames in
   that camera (centred on the feature's centre of symmetry where it has one,
   so the click noise of the reference stays out of the results) and is
   searched for around the prediction (`wingdigitizer.tracking.match`);
4. the matches are triangulated together with any observation that is kept,
   and gated: RPE above the threshold or a poor score -> placed but FLAGGED.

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

_CHUNK = 8  # frames matched and triangulated together (cancel is checked between chunks)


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


def _reference_templates(frames: FrameProvider, xy_ref: np.ndarray, ref0: int,
                         opts: TrackOptions, pool: ThreadPoolExecutor | None = None,
                         ) -> tuple[np.ndarray, np.ndarray]:  # fmt: skip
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


def track_reference(session, frames: FrameProvider, *, reference: tuple[int, int],
                    guide: int | str, points=None, targets=None,
                    options: TrackOptions | None = None,
                    progress: ProgressCallback | None = None,
                    cancel: CancelCallback | None = None, apply: bool = True,
                    **option_kw) -> TrackReport:  # fmt: skip
    """Track points through the frames ``targets`` with a reference wingbeat.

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
        Points to track; default every point but the guide that the reference has.
    targets : sequence of int or (A, B), optional
        Frames to track; default every frame outside the reference.
    options : TrackOptions, optional
        Or its fields as keywords (``search_px=``, ``template_px=``, ``method=``, ...).
    progress, cancel : callbacks (see `wingdigitizer.errors`)
    apply : bool
        Write the result into the session (False: only return it; see `apply_report`).

    Returns
    -------
    TrackReport
        Also written into the session as one undoable edit ("Track with reference beat").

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
    nF = session.n_frames
    A, B = (int(reference[0]), int(reference[1]))
    if not (0 <= A < B <= nF) or B - A < 2:
        raise InputError(f"the reference beat {A}:{B} must be at least 2 frames within 0:{nF}")
    g = session.point_index(guide)
    if points is None:
        pts = [i for i in range(session.n_points) if i != g]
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
    report = TrackReport()
    rig = session.calibration
    thr = session.rpe_threshold_px if opts.rpe_threshold_px is None else opts.rpe_threshold_px
    with session.lock:
        xy_all = np.array(session.xy)  # copy
    C = session.n_cameras
    names = session.point_names
    if rig is None:
        report.warnings.append("no calibration: tracking in 2D per camera; nothing can be "
                               "gated by RPE (only by match score)")  # fmt: skip

    # ---- the reference beat
    xy_ref = xy_all[:, A:B][:, :, pts]  # (C, R, P, 2)
    has_ref = np.isfinite(xy_ref).all(-1)  # (C, R, P)
    if rig is not None:
        rec_ref = rig.triangulate(xy_ref.reshape(C, -1, 2))[0].reshape(B - A, len(pts), 3)
        usable = np.isfinite(rec_ref).all(-1).any(0)
        g_ref = rig.triangulate(xy_all[:, A:B, g])[0]
    else:
        usable = has_ref.any((0, 1))
        g_ref = None
    lacking = [names[p] for p, u in zip(pts, usable, strict=True) if not u]
    if lacking:
        report.lacking_points = lacking
        report.warnings.append(f"the reference beat {A}:{B} lacks {', '.join(lacking)}"
                               + (" (not in 2 cameras)" if rig is not None else "")
                               + ": not tracked")  # fmt: skip
    keep_p = np.flatnonzero(usable)
    if len(keep_p) == 0:
        raise InputError(f"the reference beat {A}:{B} has none of the points to track "
                         "digitized (in at least two cameras); digitize one wingbeat first")
    pts = [pts[i] for i in keep_p]
    xy_ref = xy_ref[:, :, keep_p]
    has_ref = has_ref[:, :, keep_p]
    P = len(pts)

    # ---- the guide in the target frames
    if rig is not None:
        g_all = np.full((nF, 3), np.nan)
        g_all[:] = rig.triangulate(xy_all[:, :, g])[0]
        if not np.isfinite(g_ref).all(1).sum() >= 2:
            raise InputError(f"the guide point {names[g]!r} is not digitized (in two cameras) in "
                             f"enough frames of the reference beat {A}:{B}")
        v_all = velocities(g_all)
        v_ref = velocities(g_ref)
        sphere = fit_sphere(g_ref)
        missing = [int(f) for f in tgt if not np.isfinite(g_all[f]).all()]
    else:
        g2 = xy_all[:, :, g]  # (C, F, 2)
        v2 = np.stack([velocities(g2[c]) for c in range(C)])
        missing = [int(f) for f in tgt if not np.isfinite(g2[:, f]).all(-1).any()]
    if missing:
        report.missing_guide_frames = missing
        report.warnings.append(f"the guide {names[g]!r} is missing in {len(missing)} target "
                               f"frame(s), skipped: {_ranges(missing)}")  # fmt: skip
        tgt = np.array([f for f in tgt if f not in set(missing)], int)
    if len(tgt) == 0 and missing:
        raise InputError(f"the guide point {names[g]!r} is not digitized in any frame to track; "
                         "digitize it (the wing tip) in every frame first")

    writable = replaceable_mask(session, opts.overwrite)
    pts_arr = np.asarray(pts, np.intp)
    out_c, out_f, out_p, out_xy, out_s, out_rpe, out_flag = [], [], [], [], [], [], []
    report_progress(progress, 0.0, "preparing reference templates")
    pool = worker_pool(opts)
    try:
        with single_threaded_opencv():
            T_ref, _centres = _reference_templates(frames, xy_ref, A, opts, pool)
    except BaseException:
        if pool:
            pool.shutdown(wait=True)
        raise

    def do_camera(c: int, f: int, pred: np.ndarray, tmpl: np.ndarray, want: np.ndarray):
        if not want.any():
            return None
        img = frames.get_camera(c, int(f))
        if img is None:
            return None
        img = M.plane(img)
        idx = np.flatnonzero(want)
        res = M.match(img, tmpl[idx], pred[idx], opts.search_px, opts.method)
        return idx, res

    def prepare(f: int, counts: dict):
        """Predictions, templates and where to search in frame f (None: no reference pair)."""
        write = writable[:, f][:, pts_arr]  # (C, P)
        existing = np.isfinite(xy_all[:, f][:, pts_arr]).all(-1)
        counts["kept"] += int((existing & ~write).sum())
        preds = np.full((C, P, 2), np.nan)
        tmpls = np.zeros((C, P, opts.template_px, opts.template_px), np.float32)
        want = np.zeros((C, P), bool)
        if rig is not None:
            pair = _closest_pair(g_all[f], v_all[f], g_ref, v_ref)
            if pair is None:
                return None
            r1, r2, w = pair
            X1, X2 = rec_ref[r1][keep_p], rec_ref[r2][keep_p]
            X = np.where(np.isfinite(X1).all(1, keepdims=True)
                         & np.isfinite(X2).all(1, keepdims=True),
                         (1 - w) * X1 + w * X2,
                         np.where(np.isfinite(X1).all(1, keepdims=True), X1, X2))  # fmt: skip
            gi = (1 - w) * g_ref[r1] + w * g_ref[r2]
            if sphere is not None and np.isfinite(gi).all():
                H = sphere[0]
                Rm = _rotation_between(gi - H, g_all[f] - H)
                X = H + (X - H) @ Rm.T
            uv = rig.project(X)  # (C, P, 2)
            rt, ro = (r1, r2) if w <= 0.5 else (r2, r1)
            for c in range(C):
                cam = rig[c]
                inside = cam.in_image(uv[c]) & np.isfinite(uv[c]).all(1)
                src = np.where(has_ref[c, rt], rt, np.where(has_ref[c, ro], ro, -1))
                want[c] = inside & (src >= 0) & write[c]
                counts["skipped"] += int((write[c] & ~want[c] & np.isfinite(X).all(1)).sum())
                preds[c] = uv[c]
                ii = np.flatnonzero(want[c])
                tmpls[c, ii] = T_ref[c, src[ii], ii]
        else:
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
                U = np.where((ok1 & ok2)[:, None], (1 - w) * U1 + w * U2,
                             np.where(ok1[:, None], U1, U2))  # fmt: skip
                U = U + (gc - ((1 - w) * G[r1] + w * G[r2]))  # follow the guide's offset
                img_shape = _shape(frames, c, int(f))
                inside = (np.isfinite(U).all(1) & (U[:, 0] >= -0.5) & (U[:, 1] >= -0.5)
                          & (U[:, 0] <= img_shape[1] - 0.5) & (U[:, 1] <= img_shape[0] - 0.5))
                rt, ro = (r1, r2) if w <= 0.5 else (r2, r1)
                src = np.where(has_ref[c, rt], rt, np.where(has_ref[c, ro], ro, -1))
                want[c] = inside & (src >= 0) & write[c]
                counts["skipped"] += int((write[c] & ~want[c] & (ok1 | ok2)).sum())
                preds[c] = U
                ii = np.flatnonzero(want[c])
                tmpls[c, ii] = T_ref[c, src[ii], ii]
        return preds, tmpls, want, write, existing

    def do_chunk(chunk: list[int]) -> tuple[dict, list]:
        """Match, triangulate and gate the frames ``chunk``: the counts and, per frame, the
        placed observations (cameras, points, xy, score, rpe, flag). Runs on a worker thread
        (the matching is compiled code without the GIL) or the caller's."""
        counts = {"kept": 0, "skipped": 0}
        preps = [(f, prepare(f, counts)) for f in chunk]
        preps = [(f, pr) for f, pr in preps if pr is not None]
        if not preps:
            return counts, []
        nf = len(preps)
        new = np.full((nf, C, P, 2), np.nan)
        score = np.full((nf, C, P), np.nan)
        amb = np.full((nf, C, P), np.nan)
        dpred = np.full((nf, C, P), np.nan)
        for q, (f, pr) in enumerate(preps):
            preds = pr[0]
            for c in range(C):
                r = do_camera(c, f, preds[c], pr[1][c], pr[2][c])
                if r is None:
                    continue
                idx, res = r
                good = res.ok & (res.score >= opts.skip_score)
                counts["skipped"] += int((~good).sum())
                ig = idx[good]
                new[q, c, ig] = res.xy[good]
                score[q, c, ig] = res.score[good]
                amb[q, c, ig] = res.ambiguity[good]
                dpred[q, c, ig] = np.linalg.norm(res.xy[good] - preds[c, ig], axis=1)
        placed = np.isfinite(new).all(-1)  # (nf, C, P)
        rpe = np.full((nf, C, P), np.nan)
        if rig is not None and placed.any():
            uvt = np.stack([np.where((pr[4] & ~pr[3])[..., None], xy_all[:, f][:, pts_arr],
                                     new[q]) for q, (f, pr) in enumerate(preps)])  # fmt: skip
            _, r_all = robust_triangulate(rig, uvt.transpose(1, 0, 2, 3).reshape(C, -1, 2),
                                          thr)  # fmt: skip
            rpe = r_all.reshape(C, nf, P).transpose(1, 0, 2)
        flag = placed & (opts.doubtful(score, amb, dpred) | (rpe > thr))
        rows = []
        for q, (f, _pr) in enumerate(preps):
            c_i, p_i = np.nonzero(placed[q])
            rows.append((f, c_i, pts_arr[p_i], new[q, c_i, p_i], score[q, c_i, p_i],
                         rpe[q, c_i, p_i], flag[q, c_i, p_i]))  # fmt: skip
        return counts, rows

    # Frames go in chunks of _CHUNK, each matched, triangulated (in one call: triangulation
    # costs mostly per call, not per point) and gated as a whole on one of the pool's threads;
    # results are taken in order, so that a cancel keeps a prefix of the frames.
    chunks = [[int(f) for f in tgt[k0:k0 + _CHUNK]] for k0 in range(0, len(tgt), _CHUNK)]
    cv_threads = single_threaded_opencv().__enter__()
    pending: deque = deque()
    try:
        done_frames = 0
        nxt = 0  # the next chunk to start
        for chunk in chunks:
            check_cancel(cancel)
            if pool is not None:
                while nxt < len(chunks) and len(pending) < 2 * opts.workers:
                    pending.append(pool.submit(do_chunk, chunks[nxt]))
                    nxt += 1
                counts, rows = pending.popleft().result()
            else:
                counts, rows = do_chunk(chunk)
            report.kept += counts["kept"]
            report.skipped += counts["skipped"]
            for f, c_i, p_i, xy_i, s_i, rpe_i, fl_i in rows:
                out_c.append(c_i)
                out_f.append(np.full(len(c_i), f))
                out_p.append(p_i)
                out_xy.append(xy_i)
                out_s.append(s_i)
                out_rpe.append(rpe_i)
                out_flag.append(fl_i)
            done_frames += len(chunk)
            report_progress(progress, done_frames / max(1, len(tgt)),
                            f"{done_frames} of {len(tgt)} frames")  # fmt: skip
    except Cancelled:
        for fut in pending:
            fut.cancel()
        _fill(report, out_c, out_f, out_p, out_xy, out_s, out_rpe, out_flag)
        report.cancelled = True
        commit(session, report, f"Track with reference beat {A}:{B} (cancelled)", t0, apply)
        raise TrackingCancelled(report) from None
    finally:
        for fut in pending:
            fut.cancel()
        if pool:
            pool.shutdown(wait=True)
        cv_threads.__exit__()
    _fill(report, out_c, out_f, out_p, out_xy, out_s, out_rpe, out_flag)
    commit(session, report, f"Track with reference beat {A}:{B}", t0, apply)
    report_progress(progress, 1.0, report.summary())
    return report


def _shape(frames: FrameProvider, c: int, f: int) -> tuple[int, int]:
    img = frames.get_camera(c, f)
    return (0, 0) if img is None else img.shape[:2]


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
    start = prev = None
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
