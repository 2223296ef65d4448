"""``--distortion auto``: each camera's lens model chosen by held-out error.

For every camera on its own, each candidate model (`CANDIDATES`: none, radial, brown,
rational; then the best of them with a free aspect ratio) is fitted to that camera's views
of the target and scored by K-fold cross-validation over the views (instants): the
camera's intrinsics are fitted on the other folds' views, each held-out view's pose alone
is fitted to its points with those intrinsics fixed, and the points of the held-out views
are the score. A model whose extra terms only fit the noise gains nothing on views it has
not seen, and one that follows the lens better than a simpler one gains on all of them.

The score of a candidate is the RMS of its held-out reprojection errors, each capped at
`CAP_SIGMA` robust standard deviations of the best candidate's held-out errors (the same
cap for every candidate of a camera), so that a gross detection error weighs the same in
every model and cannot decide the choice. The simplest candidate within `TOLERANCE` of the
lowest score is chosen. A candidate with an undetermined parameter (a principal distance,
principal point or aspect ratio whose standard error exceeds `MAX_RELATIVE_SE` of the
principal distance, or a radial map that folds back within the field the points cover) is
never chosen; it is listed with the reason.

The fits are OpenCV's ``calibrateCamera`` (Levenberg-Marquardt, the same lens models and
pixel convention as ours) on a thinned copy of the points (at most `POINTS_PER_VIEW` per
view, spread over the target), which is fast: the choice costs well under a second for 96
views of a 484-dot grid. The joint bundle adjustment then fits the chosen models.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from wingdigitizer.errors import CancelCallback, check_cancel

__all__ = ["CANDIDATES", "CameraChoice", "choose_models", "choose_models_planar", "richer_model"]

#: Candidate lens models, simplest first.
CANDIDATES = ("none", "radial", "brown", "rational")
#: A richer model must lower the held-out score by more than this fraction to be chosen.
TOLERANCE = 0.01
#: Held-out errors are capped at this many robust standard deviations.
CAP_SIGMA = 5.0
#: Standard error, as a fraction of the principal distance, above which a parameter is
#: undetermined (c, u0, v0, the aspect ratio's fy).
MAX_RELATIVE_SE = 0.05
#: Points per view used for the choice (thinned evenly over the target).
POINTS_PER_VIEW = 32
#: Views per camera used for the choice (spread evenly over the instants), and points per
#: held-out view scored.
MAX_VIEWS = 16
#: ... or as many views as hold this many (thinned) points.
POINT_BUDGET = 512
SCORED_PER_VIEW = 100
#: Folds of the cross-validation (fewer when a camera has fewer views).
FOLDS = 3
_RAYLEIGH_MEDIAN = float(np.sqrt(2.0 * np.log(2.0)))


def _f(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def pick_simplest(
    cands: Sequence[dict],
    errors: Sequence[np.ndarray],
    *,
    tolerance: float = TOLERANCE,
    significance: float = 2.0,
) -> int | None:
    """Index of the simplest candidate not worse than the best on the held-out errors.

    ``errors[j]`` holds candidate j's held-out errors, the same observations in the same
    order for every candidate (capped, NaN where missing). The best has the lowest mean
    squared error; a simpler candidate is taken unless its excess over the best, observation
    by observation, is both above ``tolerance`` of the best's RMS and significant (more than
    ``significance`` standard errors of the paired mean difference; 0 for the tolerance
    alone). Candidates with ``determined`` False
    are skipped. None if none is usable.
    """
    ok = [
        j
        for j, c in enumerate(cands)
        if c.get("determined", True) and errors[j] is not None and np.isfinite(errors[j]).any()
    ]
    if not ok:
        return None
    common = np.all([np.isfinite(errors[j]) for j in ok], axis=0)
    if not common.any():
        return None
    sq = {j: errors[j][common] ** 2 for j in ok}
    best = min(ok, key=lambda j: float(np.mean(sq[j])))
    best_ms = float(np.mean(sq[best]))
    for j in sorted(ok, key=lambda j: cands[j].get("n_parameters", 0)):
        d = sq[j] - sq[best]
        m = float(np.mean(d))
        se = float(np.std(d, ddof=1) / np.sqrt(d.size)) if d.size > 1 else 0.0
        within = np.sqrt(best_ms + m) <= (1.0 + tolerance) * np.sqrt(best_ms)
        if within or m <= significance * se:
            return j
    return best


def richer_model(model: str) -> str | None:
    """The next candidate after ``model`` (None after rational)."""
    i = CANDIDATES.index(model)
    return CANDIDATES[i + 1] if i + 1 < len(CANDIDATES) else None


@dataclass
class CameraChoice:
    """The choice for one camera: the model, the aspect ratio, and every candidate's figures."""

    camera: str
    model: str
    aspect: bool
    candidates: list[dict] = field(default_factory=list)
    note: str = ""
    skew: bool = False

    def to_dict(self) -> dict:
        return {
            "camera": self.camera,
            "model": self.model,
            "aspect": self.aspect,
            "skew": self.skew,
            "candidates": self.candidates,
            "note": self.note or None,
        }


def _flags(model: str, aspect: bool) -> int:
    import cv2

    f = cv2.CALIB_USE_INTRINSIC_GUESS
    if not aspect:
        f |= cv2.CALIB_FIX_ASPECT_RATIO
    if model == "none":
        f |= (
            cv2.CALIB_FIX_PRINCIPAL_POINT
            | cv2.CALIB_ZERO_TANGENT_DIST
            | cv2.CALIB_FIX_K1
            | cv2.CALIB_FIX_K2
            | cv2.CALIB_FIX_K3
        )
    elif model == "radial":
        f |= cv2.CALIB_ZERO_TANGENT_DIST
    elif model == "rational":
        f |= cv2.CALIB_RATIONAL_MODEL
    return f


def _n_params(model: str, aspect: bool) -> int:
    return {"none": 1, "radial": 6, "brown": 8, "rational": 11}[model] + int(aspect)


def _radial_folds(dist: np.ndarray, r_max: float) -> bool:
    """Whether the radial map r -> r * factor(r) stops increasing within [0, r_max]."""
    d = np.zeros(8)
    d[: min(8, dist.size)] = dist[:8]
    k1, k2, _, _, k3, k4, k5, k6 = d  # OpenCV's order
    r = np.linspace(0.0, r_max, 200)
    r2 = r * r
    num = 1 + r2 * (k1 + r2 * (k2 + r2 * k3))
    den = 1 + r2 * (k4 + r2 * (k5 + r2 * k6))
    if np.any(den <= 0):
        return True
    rd = r * num / den
    return bool(np.any(np.diff(rd) <= 0) or np.any(rd < 0))


def _thin(n: int, limit: int) -> np.ndarray:
    if n <= limit:
        return np.arange(n)
    return np.unique(np.linspace(0, n - 1, limit).round().astype(int))


def choose_models_planar(
    uv: np.ndarray,
    points: np.ndarray,
    valid: np.ndarray,
    camera_names: Sequence[str],
    image_sizes: Sequence[tuple[int, int]],
    principal_distances: Sequence[float],
    *,
    views: np.ndarray | None = None,
    cancel: CancelCallback | None = None,
) -> list[CameraChoice]:
    """Each camera's lens model by cross-validation over its views of a planar target.

    Parameters
    ----------
    uv : ndarray (n_cameras, n_instants, n_points, 2), px
    points : ndarray (n_points, 3), mm, z = 0 (the target's plane)
    valid : ndarray (n_cameras, n_instants, n_points), bool
    camera_names, image_sizes : per camera
    principal_distances : per camera, px: the start (e.g. from the pinhole adjustment)
    views : ndarray (n_instants,), bool, optional
        Instants that may be used (default all).
    """
    import cv2

    nc, ni = uv.shape[:2]
    views = np.ones(ni, bool) if views is None else np.asarray(views, bool)
    obj = np.asarray(points, float).copy()
    obj[:, 2] = 0.0

    def one(k: int) -> CameraChoice:
        check_cancel(cancel)
        name = camera_names[k]
        w, h = image_sizes[k]
        per_view = []
        for i in np.flatnonzero(views):
            m = np.flatnonzero(valid[k, i] & np.isfinite(uv[k, i]).all(-1))
            if m.size >= 8:
                per_view.append(m)
        vidx = [
            i
            for i in np.flatnonzero(views)
            if (valid[k, i] & np.isfinite(uv[k, i]).all(-1)).sum() >= 8
        ]
        # At most MAX_VIEWS views, more when they have few points (a small board's).
        med = int(np.median([len(m) for m in per_view])) if per_view else 1
        keep = _thin(len(vidx), max(MAX_VIEWS, POINT_BUDGET // max(min(med, POINTS_PER_VIEW), 1)))
        vidx = [vidx[j] for j in keep]
        per_view = [per_view[j] for j in keep]
        if len(vidx) < 3:
            return CameraChoice(
                name,
                "none",
                False,
                [],
                f"{len(vidx)} views of 8 or more "
                "points: too few to compare models; the paper's pinhole model "
                "is used",
            )
        per_view = [m[_thin(len(m), SCORED_PER_VIEW)] for m in per_view]
        objs = [obj[m].astype(np.float32) for m in per_view]
        imgs = [uv[k, i, m].astype(np.float32) for i, m in zip(vidx, per_view, strict=True)]
        thin = [_thin(len(m), POINTS_PER_VIEW) for m in per_view]
        objs_t = [o[t] for o, t in zip(objs, thin, strict=True)]
        imgs_t = [p[t] for p, t in zip(imgs, thin, strict=True)]
        c0 = float(principal_distances[k])
        K0 = np.array([[c0, 0, (w - 1) / 2.0], [0, c0, (h - 1) / 2.0], [0, 0, 1]])
        allpix = np.concatenate(imgs)
        r_obs = float(np.max(np.hypot(allpix[:, 0] - K0[0, 2], allpix[:, 1] - K0[1, 2]))) / c0
        n_folds = min(FOLDS, len(vidx))
        fold_of = np.arange(len(vidx)) % n_folds
        crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 100, 1e-7)
        cands: list[dict] = []
        raw: dict[tuple[str, bool], np.ndarray] = {}

        def start_for(model: str, aspect: bool, K_start, d_start):
            nd = 8 if model == "rational" else 5
            d0 = np.zeros(nd)
            d0[: min(nd, d_start.size)] = d_start[: min(nd, d_start.size)]
            K_in = K_start.copy()
            if model == "none":
                K_in[0, 2], K_in[1, 2] = K0[0, 2], K0[1, 2]
                d0[:] = 0.0
            if not aspect:
                K_in[1, 1] = K_in[0, 0]
            return K_in, d0

        def evaluate(model: str, aspect: bool, starts) -> tuple[dict, list]:
            """Cross-validation over the views: fitted on the other folds, scored on one."""
            flags = _flags(model, aspect)
            rec = {
                "model": model,
                "aspect": aspect,
                "n_parameters": _n_params(model, aspect),
                "determined": True,
            }
            errs, fits, folds_fold = [], [], False
            for f in range(n_folds):
                tr = np.flatnonzero(fold_of != f)
                te = np.flatnonzero(fold_of == f)
                K_in, d0 = start_for(model, aspect, *starts[f])
                try:
                    _, Kf, df, _, _ = cv2.calibrateCamera(
                        [objs_t[j] for j in tr],
                        [imgs_t[j] for j in tr],
                        (w, h),
                        K_in,
                        d0,
                        flags=flags,
                        criteria=crit,
                    )
                except cv2.error:
                    errs.append(np.full(sum(len(objs[j]) for j in te), np.inf))
                    fits.append(starts[f])
                    continue
                df = df.ravel()
                fits.append((Kf, df))
                if model != "none" and _radial_folds(df, 1.15 * r_obs * c0 / Kf[0, 0]):
                    folds_fold = True
                for j in te:
                    ok, rv, tv = cv2.solvePnP(objs[j], imgs[j], Kf, df)
                    if not ok:
                        errs.append(np.full(len(objs[j]), np.inf))
                        continue
                    pr, _ = cv2.projectPoints(objs[j], rv, tv, Kf, df)
                    errs.append(np.linalg.norm(pr.reshape(-1, 2) - imgs[j], axis=1))
            if folds_fold:
                rec["determined"] = False
                rec["reason"] = (
                    "undetermined: its radial map folds back within the field the points cover"
                )
            raw[(model, aspect)] = np.concatenate(errs)
            return rec, fits

        def determined(rec: dict, fits) -> bool:
            """The standard errors of a fit on all the views (checked for the choice only)."""
            model, aspect = rec["model"], rec["aspect"]
            K_in, d0 = start_for(model, aspect, *fits[0])
            try:
                rms, K, dist, _, _, std_in, _, _ = cv2.calibrateCameraExtended(
                    objs_t, imgs_t, (w, h), K_in, d0, flags=_flags(model, aspect), criteria=crit
                )
            except cv2.error as e:
                rec["determined"] = False
                rec["reason"] = f"OpenCV could not fit it ({str(e).splitlines()[-1][:80]})"
                return False
            std_in = std_in.ravel()
            fx = float(K[0, 0])
            rec["in_sample_rms_px"] = float(rms)
            rec["fx_px"] = fx
            why = []
            if not np.isfinite(std_in[:4]).all() or std_in[0] > MAX_RELATIVE_SE * fx:
                why.append(f"principal distance {fx:.0f} +- {std_in[0]:.0f} px")
            if model != "none" and max(std_in[2], std_in[3]) > MAX_RELATIVE_SE * fx:
                why.append(f"principal point +- {max(std_in[2], std_in[3]):.0f} px")
            if aspect and std_in[1] > MAX_RELATIVE_SE * fx:
                why.append(f"aspect ratio (fy +- {std_in[1]:.0f} px)")
            if not np.isfinite(dist).all() or not np.isfinite(K).all():
                why.append("non-finite estimate")
            if why:
                rec["determined"] = False
                rec["reason"] = "undetermined: " + "; ".join(why)
            return not why

        starts = [(K0, np.zeros(5))] * n_folds
        fits_of = {}
        for model in CANDIDATES:
            rec, fits = evaluate(model, False, starts)
            cands.append(rec)
            fits_of[(model, False)] = fits
            if rec["determined"]:
                starts = fits  # the next, richer model starts from this one, fold by fold
        # The aspect ratio, on the best model so far (by median held-out error).
        ok_c = [c for c in cands if c["determined"]]
        if ok_c:
            best = min(ok_c, key=lambda c: float(np.median(raw[(c["model"], False)])))
            rec, fits = evaluate(best["model"], True, fits_of[(best["model"], False)])
            cands.append(rec)
            fits_of[(best["model"], True)] = fits
        # The common cap: CAP_SIGMA robust sigmas of the best candidate's held-out errors.
        meds = [float(np.median(e)) for e in raw.values()]
        finite = [m for m in meds if np.isfinite(m)]
        sigma = (min(finite) if finite else 1.0) / _RAYLEIGH_MEDIAN
        cap = CAP_SIGMA * sigma
        for c in cands:
            e = raw[(c["model"], c["aspect"])]
            c["held_out_rms_px"] = _f(np.sqrt(np.mean(np.minimum(e, cap) ** 2)))
            c["held_out_median_px"] = _f(np.median(e))
            c["n_held_out"] = int(e.size)
        pick = None
        capped = [np.minimum(raw[(c["model"], c["aspect"])], cap) for c in cands]
        while True:
            j = pick_simplest(cands, capped)
            if j is None:
                break
            pick = cands[j]
            if determined(pick, fits_of[(pick["model"], pick["aspect"])]):
                break
            pick = None
        if pick is None:
            choice = CameraChoice(
                name,
                "none",
                False,
                [],
                "no candidate was determined; the paper's pinhole model is used",
            )
        else:
            choice = CameraChoice(
                name,
                pick["model"],
                bool(pick["aspect"]),
                [],
                f"{len(vidx)} views, {n_folds}-fold cross-validation over "
                f"views; held-out errors capped at {cap:.3f} px",
            )
        for c in cands:
            c["chosen"] = (c["model"], c["aspect"]) == (choice.model, choice.aspect)
        choice.candidates = cands
        return choice

    # OpenCV's fits release the GIL: the cameras run in threads, one per core.
    import os
    from concurrent.futures import ThreadPoolExecutor

    workers = max(1, min(nc, os.cpu_count() or 1))
    if workers == 1:
        return [one(k) for k in range(nc)]
    with ThreadPoolExecutor(workers) as ex:
        return list(ex.map(one, range(nc)))


def choose_models(*args, **kw) -> list[CameraChoice]:
    """Alias of `choose_models_planar` (the planar-target choice)."""
    return choose_models_planar(*args, **kw)


def choose_models_control(
    points: np.ndarray,
    uv: np.ndarray,
    valid: np.ndarray,
    cameras,
    *,
    folds: int = 5,
    cancel: CancelCallback | None = None,
) -> list[CameraChoice]:
    """Each camera's lens model for a 3D control object in one pose, by cross-validation
    over the control points: the camera (intrinsics and pose) is fitted to the other folds'
    points from its start (``cameras``, e.g. the robust DLT's) and scored on the held-out
    points' reprojection. ``uv`` (n_cameras, n_points, 2), ``valid`` (n_cameras, n_points).
    """
    import cv2

    out = []
    crit = (cv2.TERM_CRITERIA_COUNT + cv2.TERM_CRITERIA_EPS, 50, 1e-9)
    for k, cam in enumerate(cameras):
        check_cancel(cancel)
        m = np.flatnonzero(valid[k] & np.isfinite(uv[k]).all(-1))
        obj = np.asarray(points, float)[m].astype(np.float32)
        img = uv[k, m].astype(np.float32)
        w, h = cam.image_size
        K0, _ = cam.opencv_intrinsics()
        K0 = K0.copy()
        K0[0, 1] = 0.0
        R = cam.R
        rv0 = cv2.Rodrigues(R)[0]
        tv0 = (-R @ cam.perspective_centre).reshape(3, 1)
        n_f = min(folds, max(2, len(m) // 6))
        fold_of = np.arange(len(m)) % n_f
        planar = np.ptp(obj[:, 2]) < 1e-9 * max(float(np.ptp(obj)), 1.0)
        cands: list[dict[str, object]] = []
        errs: list[np.ndarray] = []
        for model in CANDIDATES:
            for aspect in (False, True):
                if aspect and model == "none":
                    continue
                n_par = _n_params(model, aspect)
                rec: dict[str, object] = {
                    "model": model,
                    "aspect": aspect,
                    "skew": False,
                    "n_parameters": n_par,
                    "determined": True,
                }
                e = np.full(len(m), np.nan)
                flags = _flags(model, aspect)
                for f in range(n_f):
                    tr, te = fold_of != f, fold_of == f
                    if 2 * tr.sum() <= n_par + 6 + 4:
                        rec.update(determined=False, reason="too few points for its parameters")
                        break
                    Kin = K0.copy()
                    if not aspect:
                        Kin[1, 1] = Kin[0, 0]
                    try:
                        if planar:
                            raise cv2.error("planar")
                        _, Kf, df, rvs, tvs = cv2.calibrateCamera(
                            [obj[tr]],
                            [img[tr]],
                            (w, h),
                            Kin,
                            np.zeros(8 if model == "rational" else 5),
                            flags=flags,
                            criteria=crit,
                        )
                    except cv2.error:
                        rec.update(determined=False, reason="OpenCV could not fit it")
                        break
                    pr, _ = cv2.projectPoints(obj[te], rvs[0], tvs[0], Kf, df)
                    e[te] = np.linalg.norm(pr.reshape(-1, 2) - img[te], axis=1)
                    if model != "none" and _radial_folds(
                        df.ravel(),
                        1.15
                        * float(np.max(np.hypot(img[:, 0] - Kf[0, 2], img[:, 1] - Kf[1, 2])))
                        / Kf[0, 0],
                    ):
                        rec.update(
                            determined=False,
                            reason="undetermined: its radial map folds "
                            "back within the field the points cover",
                        )
                    if not (abs(Kf[0, 0] / K0[0, 0] - 1) < 0.5):
                        rec.update(
                            determined=False,
                            reason=f"undetermined: principal distance "
                            f"{Kf[0, 0]:.0f} px in one fold (start {K0[0, 0]:.0f})",
                        )
                cands.append(rec)
                errs.append(e)
        # A skew (with the aspect ratio: MyPTV's affine image correction), which OpenCV's
        # calibrateCamera cannot fit: our own camera model, fitted fold by fold.
        for model in CANDIDATES[1:]:
            rec, e = _skew_candidate(cam, model, np.asarray(points, float)[m], uv[k, m], fold_of)
            cands.append(rec)
            errs.append(e)
        del rv0, tv0
        fin = [x for x in errs if np.isfinite(x).any()]
        sigma = (min(float(np.nanmedian(x)) for x in fin) if fin else 1.0) / _RAYLEIGH_MEDIAN
        cap = CAP_SIGMA * sigma
        capped = [np.minimum(x, cap) for x in errs]
        for c, x in zip(cands, capped, strict=True):
            c["held_out_rms_px"] = _f(np.sqrt(np.nanmean(x**2))) if np.isfinite(x).any() else None
            c["n_held_out"] = int(np.isfinite(x).sum())
        j = pick_simplest(cands, capped)
        if j is None:
            choice = CameraChoice(
                cam.name,
                "none",
                False,
                [],
                "no candidate could be scored; the pinhole model is used",
            )
        else:
            choice = CameraChoice(
                cam.name,
                str(cands[j]["model"]),
                bool(cands[j]["aspect"]),
                [],
                f"{len(m)} points, {n_f}-fold cross-validation over the "
                f"points; held-out errors capped at {cap:.3f} px",
                skew=bool(cands[j]["skew"]),
            )
        for c in cands:
            c["chosen"] = (c["model"], c["aspect"], c["skew"]) == (
                choice.model,
                choice.aspect,
                choice.skew,
            )
        choice.candidates = cands
        out.append(choice)
    return out


def _skew_candidate(
    cam, model: str, X: np.ndarray, uv: np.ndarray, fold_of: np.ndarray
) -> tuple[dict[str, object], np.ndarray]:
    """A control camera with ``model``, a free aspect ratio and a free skew, scored by
    cross-validation over the points (``fold_of``): the record and the held-out errors.

    Each fold's fit (Levenberg-Marquardt on our analytic Jacobians, from ``cam``'s pose and
    principal distance) must determine every intrinsic parameter: c, u0, v0 within
    `MAX_RELATIVE_SE` of c, a and s within `MAX_RELATIVE_SE`, and a radial map that does
    not fold back within the field.
    """
    from scipy.optimize import least_squares

    from wingdigitizer.calibration.result import _free_mask

    n_par = _n_params(model, True) + 1
    rec: dict[str, object] = {
        "model": model,
        "aspect": True,
        "skew": True,
        "n_parameters": n_par,
        "determined": True,
    }
    e = np.full(len(X), np.nan)
    start = cam.with_lens_model(
        "rational" if model == "rational" else "brown", aspect_in_params=True, skew_in_params=True
    )
    free = _free_mask([start], model, fix_first_pose=False, aspect=True, skew=True)[0]
    names = np.array(start.param_names)[free]
    for f in np.unique(fold_of):
        tr, te = fold_of != f, fold_of == f
        if 2 * tr.sum() <= n_par + 6 + 4:
            rec.update(determined=False, reason="too few points for its parameters")
            break
        p0 = start.params

        def fun(q, tr=tr, p0=p0):
            p = p0.copy()
            p[free] = q
            return (start.with_params(p).project(X[tr]) - uv[tr]).ravel()

        def jac(q, tr=tr, p0=p0):
            p = p0.copy()
            p[free] = q
            _, _, J = start.with_params(p).project_with_jacobians(X[tr])
            return J[..., free].reshape(-1, int(free.sum()))

        sol = least_squares(fun, p0[free], jac=jac, method="lm", x_scale="jac", max_nfev=200)
        p = p0.copy()
        p[free] = sol.x
        fitted = start.with_params(p)
        if not np.all(np.isfinite(sol.x)):
            rec.update(determined=False, reason="the fit failed")
            break
        e[te] = np.linalg.norm(fitted.project(X[te]) - uv[te], axis=1)
        J = sol.jac
        dof = J.shape[0] - J.shape[1]
        s0 = float(np.sqrt(np.sum(sol.fun**2) / max(dof, 1)))
        try:
            with np.errstate(invalid="ignore"):  # a negative variance: not determined
                se = s0 * np.sqrt(np.diag(np.linalg.inv(J.T @ J)))
        except np.linalg.LinAlgError:
            se = np.full(J.shape[1], np.inf)
        c = fitted.principal_distance
        for name, sd in zip(names, se, strict=True):
            ref = c if name in ("c", "u0", "v0") else 1.0 if name in ("a", "s") else None
            if ref is not None and not sd <= MAX_RELATIVE_SE * ref:
                rec.update(
                    determined=False,
                    reason=f"undetermined: {name} +- {sd:.3g} in one fold",
                )
        _, dist_cv = fitted.opencv_intrinsics()
        r_max = 1.15 * float(np.max(np.hypot(*(uv - fitted.principal_point).T))) / c
        if _radial_folds(np.ravel(dist_cv), r_max):
            rec.update(
                determined=False,
                reason="undetermined: its radial map folds back within the field the points cover",
            )
        if not rec["determined"]:
            break
    return rec, e
