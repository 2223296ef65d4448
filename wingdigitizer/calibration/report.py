"""The calibration report: what was estimated, how well, from which images, and what was left out.

`build_report` turns the pipeline's results into a JSON-ready dict (stored in
the calibration file under ``"report"``); `format_report` prints it for a
person. The fields are documented in docs/calibration.md. Lengths are mm,
image quantities px, angles degrees unless a name says otherwise.
"""

from __future__ import annotations

import datetime as _dt
from collections.abc import Sequence
from typing import Any

import numpy as np

from wingdigitizer.calibration.bundle import BundleResult
from wingdigitizer.calibration.initial import InitialEstimate
from wingdigitizer.calibration.observations import TargetObservations
from wingdigitizer.calibration.validate import HoldoutValidation, rpe_stats
from wingdigitizer.geometry.rig import CameraRig

__all__ = ["build_control_report", "build_report", "format_choices", "format_report"]

_MODEL_TEXT = {
    "none": "pinhole: one principal distance per camera, principal point at the image centre "
    "(the paper's model)",
    "radial": "principal distance, principal point, radial distortion k1, k2, k3",
    "brown": "principal distance, principal point, radial k1, k2, k3 and tangential p1, p2 "
    "(Brown 1966)",
    "rational": "principal distance, principal point, rational radial (k1, k2, k3)/(k4, k5, k6) "
    "and tangential p1, p2 (OpenCV's rational model)",
    "auto": "a lens model per camera, chosen by held-out error (see model.per_camera)",
}


def model_text(distortion: str, aspect: bool = False) -> str:
    """The report's description of a lens model (and of non-square pixels)."""
    text = _MODEL_TEXT[distortion]
    return text + ("; non-square pixels (aspect ratio a = fy/fx estimated)" if aspect else "")


def model_dict(distortion: str, aspect: bool, per_camera=None, selection=None) -> dict:
    """The report's ``model``: the model, and with ``auto`` each camera's and the choice."""
    out = {
        "distortion": distortion,
        "description": model_text(distortion, aspect),
        "aspect_ratio_estimated": bool(aspect),
    }
    if per_camera is not None:
        out["per_camera"] = {
            t[0]: {
                "distortion": t[1],
                "aspect_ratio_estimated": bool(t[2]),
                "skew_estimated": bool(t[3]) if len(t) > 3 else False,
            }
            for t in per_camera
        }
    if selection is not None:
        out["selection"] = selection
        out["selection_method"] = (
            "per camera, each candidate fitted on the other folds' instants and scored on the "
            "held-out instants' points (their poses fitted with the intrinsics fixed); the "
            "simplest candidate within 1% of the lowest held-out RMS is chosen, never one "
            "with an undetermined parameter"
        )
    return out


_WARN_C_RELATIVE = 0.001  # as wingdigitizer.calibration.pipeline
_MAX_LISTED_OUTLIERS = 500


def _f(v) -> float | None:
    v = float(v)
    return v if np.isfinite(v) else None


def _parameters(result: BundleResult, rig: CameraRig, frame_note: str) -> dict:
    out: dict[str, object] = {}
    for k, cam in enumerate(result.cameras):
        se = result.camera_std_errors(k)
        p = cam.params
        d: dict[str, object] = {}
        for j, name in enumerate(cam.param_names):
            d[name] = {
                "value": float(p[j]),
                "std_error": _f(se[j]),
                "estimated": bool(np.isfinite(se[j])),
            }
        w = rig[k]
        d["world"] = {
            "rotation_rodrigues": [float(v) for v in w.rotation],
            "perspective_centre_mm": [float(v) for v in w.perspective_centre],
        }
        out[cam.name] = d
    out["_frame"] = frame_note
    return out


def _optimizer(result: BundleResult) -> dict:
    return {
        "method": "Levenberg-Marquardt on the normal equations (Schur complement on the camera "
        "parameters), analytic Jacobian",
        "loss": result.loss,
        "loss_scale_px": result.loss_scale if result.loss != "linear" else None,
        "iterations": result.n_iterations,
        "converged": result.converged,
        "reason": result.reason,
        "max_step_in_standard_errors": _f(result.max_step_sigma),
        "gradient_cosine": _f(result.gradient_cosine),
        "initial_cost_px2": _f(result.initial_cost),
        "final_cost_px2": _f(result.cost),
        "n_parameters": len(result.free_names),
        "n_observations": result.n_observations,
        "n_residuals": 2 * result.n_observations,
        "sigma0_px": _f(result.sigma0),
        "rms_history_px": [float(v) for v in result.history],
    }


def _principal_distance_warnings(result: BundleResult) -> list[str]:
    out = []
    for k, cam in enumerate(result.cameras):
        se = result.camera_std_errors(k)[0]
        c = cam.principal_distance
        if np.isfinite(se) and se > _WARN_C_RELATIVE * c:
            out.append(
                f"principal distance of {cam.name} is poorly determined: c = {c:.1f} +- {se:.1f} "
                f"px ({100 * se / c:.1f}%); the target's views are too nearly parallel to each other "
                "or to the sensor: add views with the target tilted 20-45 degrees in different "
                "directions"
            )
    return out


def build_report(
    *,
    obs: TargetObservations,
    used: TargetObservations,
    init: InitialEstimate,
    result: BundleResult,
    rig: CameraRig,
    distortion: str,
    valid: np.ndarray,
    base_valid: np.ndarray,
    rejected: np.ndarray,
    threshold: float | None,
    skipped: Sequence[tuple[int, int, str]],
    dropped: Sequence[tuple[int, int, str]],
    hold: np.ndarray,
    hold_fit: BundleResult | None,
    validation: HoldoutValidation | None,
    bias: dict,
    size_check: dict | None,
    origin_grid: str | None,
    input_description: dict | None,
    loss: str,
    aspect: bool = False,
    readmitted: Sequence[tuple[int, int, str]] = (),
    per_camera_models: Sequence[tuple] | None = None,
    model_selection: list | None = None,
    rpe_all: np.ndarray | None = None,
) -> dict:
    """The report of a grid calibration (see docs/calibration.md for the fields).

    ``rpe_all`` (the shape of ``rejected``): every detection's RPE against the final
    solution, for the rejected ones' listed RPE (else NaN for them).
    """
    from wingdigitizer import __version__

    names = used.instant_names
    cams = used.camera_names
    lab = used.labels
    rpe = result.rpe
    per_image = []
    for k, i in zip(*np.nonzero(base_valid.any(-1)), strict=True):
        st = rpe_stats(np.where(valid[k, i], rpe[k, i], np.nan))
        st.update(
            {
                "camera": cams[k],
                "instant": names[i],
                "image": used.source(k, i),
                "n_rejected": int(rejected[k, i].sum()),
                "symmetry": int(init.symmetry[k, i]),
            }
        )
        per_image.append(st)
    outl = []
    r_out = rpe if rpe_all is None else rpe_all
    for k, i, j in zip(*np.nonzero(rejected), strict=True):
        outl.append(
            [
                cams[k],
                names[i],
                *(lab[j].tolist() if lab is not None else [int(j)]),
                float(r_out[k, i, j]) if np.isfinite(r_out[k, i, j]) else None,
            ]
        )
    outl.sort(key=lambda r: -(r[-1] or 0))
    trimmed = [
        {
            "camera": cams[k],
            "instant": names[i],
            "image": used.source(k, i),
            "n_rejected": int(rejected[k, i].sum()),
            "n_points": int(base_valid[k, i].sum()),
            "reason": f"detections with RPE above {threshold:.3f} px rejected as outliers"
            if threshold is not None
            else "detections of a re-admitted image that did not fit "
            "the solved rig (beyond 3 sigma0) left out",
        }
        for k, i in zip(*np.nonzero(rejected.any(-1) & valid.any(-1)), strict=True)
    ]
    skipped_out = [
        {"camera": cams[k], "instant": names[i], "image": obs.source(k, i), "reason": r}
        for k, i, r in skipped
    ]
    skipped_out += [
        {"camera": cams[k], "instant": names[i], "image": obs.source(k, i), "reason": r}
        for k, i, r in dropped
    ]
    warnings = _principal_distance_warnings(result)
    if not result.converged:
        warnings.append(f"the adjustment did not converge ({result.reason})")
    by_radius = rpe_by_radius(result.cameras, used.uv, valid, rejected, rpe)
    warnings += _model_warnings(
        base_valid,
        rejected,
        by_radius,
        distortion,
        [used.source(k, i) for k, i in np.ndindex(*base_valid.shape[:2])],
        base_valid.shape[1],
    )
    sem_ppm = (1e6 * validation.spacing_sem / validation.pitch) if validation is not None else 0
    # the scale error less the spacing's expected noise bias (validate.py)
    scale_ppm = (
        None
        if validation is None
        else (
            validation.scale_error_corrected_ppm
            if np.isfinite(validation.scale_error_corrected_ppm)
            else validation.scale_error_ppm
        )
    )
    if scale_ppm is not None and abs(scale_ppm) > max(500, 3 * sem_ppm):
        warnings.append(
            f"held-out dot spacing is {scale_ppm:+.0f} ppm from the "
            "nominal pitch (its expected noise bias removed)"
        )
    n_c = len(cams)
    if origin_grid:
        frame = (
            f"grid of instant {origin_grid!r}: origin at dot (0, 0), x along its rows "
            "(increasing column), y along its columns, z normal to the grid"
        )
    else:
        frame = "camera 1's frame: its perspective centre at the origin, identity rotation"
    pitch = None
    if used.grid_shape is not None and used.n_points > 1:
        pitch = float(np.linalg.norm(used.points[1] - used.points[0]))
    bias_out = dict(bias)
    if bias.get("applicable") and obs.dot_diameter is not None:
        dpx = []
        for k, cam in enumerate(result.cameras):
            depth = []
            for i in np.flatnonzero(valid[k].any(-1)):
                from wingdigitizer.geometry.rotation import rodrigues_to_matrix

                Xc = (
                    rodrigues_to_matrix(result.poses[i, :3]) @ used.points.mean(0)
                    + result.poses[i, 3:]
                )
                depth.append(cam.to_camera_frame(Xc)[2])
            d = cam.principal_distance * obs.dot_diameter / float(np.median(depth))
            dpx.append(
                {
                    "camera": cam.name,
                    "dot_diameter_px": d,
                    "rule_of_thumb_px": d * d / (8.0 * cam.principal_distance),
                }
            )
        bias_out["per_camera"] = dpx
        bias_out["note"] = (
            "the image of a circular dot's centre is not the projection of its centre: about "
            "d^2/(8c) px at 45 degrees for a dot of d px and principal distance c px; computed "
            "exactly from the fitted poses and corrected when its largest value exceeds a tenth "
            "of the measured noise"
        )
    report: dict[str, Any] = {
        "method": "bundle adjustment on a grid of known geometry (Walker, Thomas & Taylor 2009, "
        "section 2.4)",
        "software": f"wingdigitizer {__version__}",
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "input": input_description or {"kind": "observations"},
        "target": {
            "kind": "grid",
            "rows": used.grid_shape[0] if used.grid_shape else None,
            "cols": used.grid_shape[1] if used.grid_shape else None,
            "pitch_mm": pitch,
            "dot_diameter_mm": obs.dot_diameter,
        },
        "model": model_dict(distortion, aspect, per_camera_models, model_selection),
        "world_frame": frame,
        "cameras": list(cams),
        "instants": {
            "total": used.n_instants,
            "adjusted": [names[i] for i in np.flatnonzero(valid.any(axis=(0, 2)))],
            "held_out": [names[i] for i in hold],
        },
        "images_skipped": skipped_out,
        "images_readmitted": [
            {"camera": cams[k], "instant": names[i], "image": obs.source(k, i), "reason": r}
            for k, i, r in readmitted
        ],
        "images_trimmed": trimmed,
        "outliers": {
            "rejection": threshold is not None,
            "threshold_px": _f(threshold) if threshold is not None else None,
            "n_rejected": int(rejected.sum()),
            "n_detections": int(base_valid.sum()),
            "rejected": outl[:_MAX_LISTED_OUTLIERS],
            "rejected_columns": ["camera", "instant", "row", "col", "rpe_px"],
        },
        "optimizer": _optimizer(result),
        "rpe": {
            "all": rpe_stats(np.where(valid, rpe, np.nan)),
            "per_camera": {
                cams[k]: rpe_stats(np.where(valid[k], rpe[k], np.nan)) for k in range(n_c)
            },
            "per_image": per_image,
            "by_radius": by_radius,
        },
        "parameters": _parameters(
            result,
            rig,
            "values and standard errors in camera 1's frame "
            "(the adjustment's); 'world' gives the pose in the world frame",
        ),
        "perspective_bias": bias_out,
        "dot_size_check": size_check,
        "validation": None,
        "warnings": warnings,
    }
    board = (input_description or {}).get("board")
    if board:
        report["target"] = {**report["target"], **board}
    if validation is not None:
        v = validation.to_dict()
        if hold_fit is not None:
            v["rpe_grid_fit"] = rpe_stats(hold_fit.rpe)
        report["validation"] = v
    elif hold_fit is not None:
        report["validation"] = {
            "instants": [names[i] for i in hold],
            "rpe_grid_fit": rpe_stats(hold_fit.rpe),
            "note": "one camera: held-out grids fitted by pose only (no triangulation)",
        }
    return report


def build_control_report(
    *,
    obs: TargetObservations,
    result: BundleResult,
    rig: CameraRig,
    distortion: str,
    rejected: np.ndarray,
    threshold: float | None,
    table: str,
    units: str = "mm",
    robust_start: dict | None = None,
    aspect: bool = False,
    per_camera_models=None,
    model_selection=None,
) -> dict:
    """The report of a control-object calibration."""
    from wingdigitizer import __version__

    cams = obs.camera_names
    valid = result.valid
    rpe = result.rpe
    X, _ = rig.triangulate(np.where(valid[:, 0, :, None], obs.uv[:, 0], np.nan))
    err = np.linalg.norm(X - obs.points, axis=1)
    ok = np.isfinite(err)
    report = {
        "method": "DLT resection of each camera, then bundle adjustment with the control points "
        "fixed",
        "software": f"wingdigitizer {__version__}",
        "created": _dt.datetime.now(_dt.UTC).isoformat(timespec="seconds"),
        "input": {
            "kind": "control object",
            "file": table,
            "units": units,
            "note": "control coordinates converted to mm" if units != "mm" else None,
        },
        "target": {"kind": "control", "n_points": obs.n_points},
        "model": model_dict(distortion, aspect, per_camera_models, model_selection),
        "robust_start": robust_start,
        "world_frame": "the control object's frame",
        "cameras": list(cams),
        "outliers": {
            "rejection": threshold is not None,
            "threshold_px": threshold,
            "n_rejected": int(rejected.sum()),
            "n_detections": int(obs.seen.sum()),
            "rejected": [
                [cams[k], int(j), float(rpe[k, 0, j]) if np.isfinite(rpe[k, 0, j]) else None]
                for k, _, j in zip(*np.nonzero(rejected), strict=True)
            ],
            "rejected_columns": ["camera", "point", "rpe_px"],
        },
        "optimizer": _optimizer(result),
        "rpe": {
            "all": rpe_stats(np.where(valid, rpe, np.nan)),
            "per_camera": {
                cams[k]: rpe_stats(np.where(valid[k], rpe[k], np.nan)) for k in range(len(cams))
            },
            "by_radius": rpe_by_radius(result.cameras, obs.uv, valid, rejected, rpe),
        },
        "parameters": _parameters(result, rig, "the control object's frame"),
        "validation": {
            "control_points_triangulated": int(ok.sum()),
            "rms_3d_error_mm": _f(np.sqrt(np.mean(err[ok] ** 2))) if ok.any() else None,
            "max_3d_error_mm": _f(err[ok].max()) if ok.any() else None,
            "expected_3d_error_mm": _expected_3d_error(rig, obs.points, valid[:, 0], rpe[:, 0]),
            "note": "in-sample: the same points fixed the cameras; expected: the RPE scaled by "
            "each observation's mm per px and sqrt(1.5 / views), the error that image noise "
            "alone would give with well spread cameras",
        },
        "warnings": _principal_distance_warnings(result)
        + ([] if result.converged else [f"the adjustment did not converge ({result.reason})"]),
    }
    return report


def _expected_3d_error(
    rig: CameraRig, points: np.ndarray, valid: np.ndarray, rpe: np.ndarray
) -> float | None:
    """RMS 3D error (mm) that the RPE implies for points triangulated by these cameras."""
    num, n = 0.0, 0
    views = valid.sum(0)
    for k, cam in enumerate(rig.cameras):
        m = valid[k] & np.isfinite(rpe[k]) & (views >= 2)
        if not m.any():
            continue
        depth = cam.to_camera_frame(points[m])[:, 2]
        mmpx = np.abs(depth) / cam.principal_distance
        num += float(np.sum((rpe[k][m] * mmpx) ** 2 * 1.5 / views[m]))
        n += int(m.sum())
    return _f(np.sqrt(num / n)) if n else None


#: Edges of the radius bins of `rpe_by_radius`, as fractions of the half-diagonal.
RADIUS_BINS = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
#: An image losing more than this fraction of its points to rejection makes a warning.
TRIM_WARN_FRACTION = 0.05


def rpe_by_radius(
    cameras, uv: np.ndarray, valid: np.ndarray, rejected: np.ndarray, rpe: np.ndarray
) -> dict:
    """RMS RPE and rejections against the distance from the principal point, per camera.

    The radius is in fractions of the image's half-diagonal (bins `RADIUS_BINS`, the last
    open-ended). A lens model that cannot follow the lens shows as RPE growing with the
    radius, or as rejections piling up in the outer bins.

    Parameters
    ----------
    cameras : sequence of Camera
    uv : ndarray of shape (n_cameras, ..., 2), px
    valid, rejected : ndarray of shape (n_cameras, ...), bool
    rpe : ndarray of shape (n_cameras, ...), px
    """
    per_camera: dict[str, list[dict]] = {}
    out = {"bin_edges_half_diagonal": list(RADIUS_BINS), "per_camera": per_camera}
    for k, cam in enumerate(cameras):
        half = 0.5 * float(np.hypot(*cam.image_size))
        with np.errstate(invalid="ignore"):
            r = np.linalg.norm(uv[k] - cam.principal_point, axis=-1) / half
        b = np.clip(np.digitize(r, RADIUS_BINS[1:-1]), 0, len(RADIUS_BINS) - 2)
        rows = []
        for j in range(len(RADIUS_BINS) - 1):
            m = valid[k] & (b == j)
            rj = rejected[k] & (b == j)
            e = rpe[k][m]
            e = e[np.isfinite(e)]
            rows.append(
                {
                    "n": int(m.sum()),
                    "rms_px": _f(np.sqrt(np.mean(e**2))) if e.size else None,
                    "n_rejected": int(rj.sum()),
                }
            )
        per_camera[cam.name] = rows
    return out


def _model_warnings(
    base_valid, rejected, by_radius: dict, distortion: str, sources, n_instants: int
) -> list[str]:
    """Say that the lens model may be wrong when rejection trims images or grows with radius."""
    out = []
    n_pts = base_valid.sum(-1)
    frac = rejected.sum(-1) / np.maximum(n_pts, 1)
    heavy = np.argwhere(frac > TRIM_WARN_FRACTION)
    suggestion = "the lens model may be insufficient (see rpe.by_radius in the report): try " + (
        "--distortion rational"
        if distortion != "rational"
        else "checking the detections at the image's edge"
    )
    if len(heavy):
        k, i = max(heavy.tolist(), key=lambda ki: frac[ki[0], ki[1]])
        out.append(
            f"{len(heavy)} image(s) lost more than {100 * TRIM_WARN_FRACTION:.0f}% of "
            f"their points to outlier rejection (worst {sources[k * n_instants + i]}: "
            f"{100 * frac[k, i]:.0f}%); {suggestion}"
        )
    for cam, rows in by_radius["per_camera"].items():
        inner = [r["rms_px"] for r in rows[:2] if r["rms_px"] is not None]
        outer = [r["rms_px"] for r in rows[3:] if r["rms_px"] is not None and r["n"] >= 10]
        n_rej_out = sum(r["n_rejected"] for r in rows[3:])
        n_out = sum(r["n"] + r["n_rejected"] for r in rows[3:])
        if inner and outer and max(outer) > 2.0 * max(min(inner), 1e-9) and max(outer) > 0.3:
            out.append(
                f"{cam}: RPE grows with the distance from the image centre (RMS "
                f"{min(inner):.2f} px near it, {max(outer):.2f} px at the edge); "
                f"{suggestion}"
            )
        elif n_out and n_rej_out > 0.05 * n_out and n_rej_out > 20:
            out.append(
                f"{cam}: {n_rej_out} of {n_out} points far from the image centre were "
                f"rejected as outliers; {suggestion}"
            )
    return out


def _fmt(v, spec=".4f") -> str:
    return "-" if v is None else format(v, spec)


def format_report(report: dict) -> str:
    """A calibration report as text for a terminal."""
    L = []
    L.append(f"Calibration report ({report.get('software', 'wingdigitizer')})")
    L.append(f"  method: {report.get('method')}")
    L.append(f"  model: {report['model']['distortion']} ({report['model']['description']})")
    sel = report["model"].get("selection")
    if sel:
        L.append("  lens model per camera (held-out RMS of every candidate; chosen in []):")
        L += ["  " + line for line in format_choices(sel)]
    L.append(f"  world frame: {report.get('world_frame')}")
    tgt = report.get("target", {})
    if tgt.get("kind") == "grid":
        L.append(
            f"  target: {tgt.get('rows')}x{tgt.get('cols')} grid, pitch "
            f"{_fmt(tgt.get('pitch_mm'), 'g')} mm, dots {_fmt(tgt.get('dot_diameter_mm'), 'g')}"
            " mm"
        )
    elif tgt.get("kind") in ("chessboard", "charuco"):
        L.append(
            f"  target: {tgt['kind']}, {tgt.get('rows')}x{tgt.get('cols')} inner corners, "
            f"squares {_fmt(tgt.get('square_mm'), 'g')} mm"
            + (
                f", markers {_fmt(tgt.get('marker_mm'), 'g')} mm ({tgt.get('dictionary')})"
                if tgt["kind"] == "charuco"
                else ""
            )
        )
    inst = report.get("instants")
    if inst:
        L.append(
            f"  instants: {inst['total']} in all, {len(inst['adjusted'])} adjusted, "
            f"{len(inst['held_out'])} held out ({', '.join(inst['held_out']) or 'none'})"
        )
    opt = report["optimizer"]
    L.append(
        f"  adjustment: {opt['n_parameters']} parameters, {opt['n_residuals']} residuals, "
        f"{opt['iterations']} iterations, {'converged' if opt['converged'] else 'NOT converged'}"
        f" ({opt['reason']}); largest remaining step "
        f"{_fmt(opt['max_step_in_standard_errors'], '.2g')} standard errors"
    )
    a = report["rpe"]["all"]
    L.append(
        f"  RPE (px): mean {_fmt(a['mean'])}, RMS {_fmt(a['rms'])}, max {_fmt(a['max'])} "
        f"over {a['n']} detections; sigma0 {_fmt(opt['sigma0_px'])} px per axis"
    )
    L.append("  per camera:")
    for name, st in report["rpe"]["per_camera"].items():
        L.append(
            f"    {name:>10}: mean {_fmt(st['mean'])}, RMS {_fmt(st['rms'])}, "
            f"max {_fmt(st['max'])} ({st['n']} detections)"
        )
    L.append("  parameters (value +- standard error):")
    for name, d in report["parameters"].items():
        if name.startswith("_"):
            continue
        parts = []
        for p, e in d.items():
            if p == "world":
                continue
            if e["estimated"]:
                spec = ".6g" if p.startswith(("k", "p")) else ".4f"
                parts.append(f"{p} {format(e['value'], spec)} +- {format(e['std_error'], '.2g')}")
        L.append(f"    {name:>10}: " + "; ".join(parts))
        C = d["world"]["perspective_centre_mm"]
        L.append(
            f"    {'':>10}  perspective centre ({C[0]:.3f}, {C[1]:.3f}, {C[2]:.3f}) mm "
            "in the world frame"
        )
    if report["parameters"].get("_frame"):
        L.append(f"    ({report['parameters']['_frame']})")
    pb = report.get("perspective_bias") or {}
    if pb.get("applicable"):
        L.append(
            f"  dot perspective bias: largest {pb['max_px']:.4f} px, RMS {pb['rms_px']:.4f} "
            f"px vs noise {pb['noise_px']:.4f} px: "
            f"{'corrected' if pb['corrected'] else 'negligible, not corrected'}"
        )
        for c in pb.get("per_camera", []):
            L.append(
                f"    {c['camera']:>10}: dots ~{c['dot_diameter_px']:.1f} px, d^2/(8c) = "
                f"{c['rule_of_thumb_px']:.4f} px"
            )
    v = report.get("validation")
    if v and "mean_spacing_mm" in v:
        corr = ", ".join(_fmt(c, "+.3f") for c in v["correlation_with_xyz"])
        L.append(
            f"  validation on held-out grids ({', '.join(v['instants'])}): "
            f"{v['n_dots']} dots, {v['n_pairs']} neighbour pairs"
        )
        L.append(
            f"    mean dot spacing {v['mean_spacing_mm']:.5f} mm (nominal "
            f"{v['nominal_pitch_mm']:g}; {v['scale_error_ppm']:+.1f} ppm, standard error "
            f"{1e6 * v['mean_spacing_sem_mm'] / v['nominal_pitch_mm']:.1f} ppm)"
        )
        if v.get("expected_noise_bias_ppm") is not None:
            L.append(
                f"    of which expected from the held-out dots' noise "
                f"({v['noise_px']:.3f} px): {v['expected_noise_bias_ppm']:+.1f} ppm (a noisy "
                f"spacing reads long); corrected scale error "
                f"{v['scale_error_corrected_ppm']:+.1f} ppm"
            )
        L.append(f"    correlation of spacing with x, y, z: {corr}")
        r = v["rpe"]
        L.append(
            f"    held-out RPE (px): mean {_fmt(r['mean'])}, RMS {_fmt(r['rms'])}, "
            f"max {_fmt(r['max'])}"
        )
    elif v and "rms_3d_error_mm" in v:
        L.append(
            f"  control points triangulated: {v['control_points_triangulated']}, RMS 3D "
            f"error {_fmt(v['rms_3d_error_mm'])} mm ({v['note']})"
        )
    elif v:
        r = v["rpe_grid_fit"]
        L.append(
            f"  held-out grids ({', '.join(v['instants'])}) fitted with the cameras fixed: "
            f"RPE RMS {_fmt(r['rms'])} px, max {_fmt(r['max'])} px"
        )
    rs = report.get("robust_start")
    if rs:
        for st in rs["starts"]:
            L.append(
                f"  start {st['camera']}: {st['method']}, {st['n_outliers']} of "
                f"{st['n_points']} points set aside (further than {st['threshold_px']:.1f} "
                f"px), RMS {st['rms_px']:.2f} px"
            )
        if rs["n_set_aside"]:
            L.append(
                f"  {rs['n_taken_back']} of the {rs['n_set_aside']} points set aside at the "
                "start fitted the adjusted cameras and were taken back"
            )
    out = report.get("outliers", {})
    if out.get("rejection"):
        L.append(
            f"  outliers: {out['n_rejected']} of {out['n_detections']} detections rejected "
            f"(RPE above {_fmt(out['threshold_px'])} px)"
        )
    for s in report.get("images_skipped", []):
        L.append(f"  skipped {s['image']}: {s['reason']}")
    for s in report.get("images_readmitted", []):
        L.append(f"  re-admitted {s['image']}: {s['reason']}")
    br = (report.get("rpe") or {}).get("by_radius")
    if br:
        edges = br["bin_edges_half_diagonal"]
        L.append("  RPE RMS (px) against radius (fraction of the half-diagonal; rejected in []):")
        head = "  ".join(
            f"{edges[j]:.1f}-{edges[j + 1]:.1f}" if j < len(edges) - 2 else f">{edges[j]:.1f}"
            for j in range(len(edges) - 1)
        )
        L.append(f"    {'':>10}  {head}")
        for cam, rows in br["per_camera"].items():
            cells = "  ".join(f"{_fmt(r['rms_px'], '.3f'):>5}[{r['n_rejected']}]" for r in rows)
            L.append(f"    {cam:>10}: {cells}")
    for s in report.get("images_trimmed", []):
        L.append(f"  trimmed {s['image']}: {s['n_rejected']} of {s['n_points']} points rejected")
    for w in report.get("warnings", []):
        L.append(f"  WARNING: {w}")
    return "\n".join(L)


def format_choices(choices: Sequence) -> list[str]:
    """Lines for the report: each camera's candidates' held-out figures beside the choice
    (`wingdigitizer.calibration.model_select.CameraChoice` objects or their dicts)."""
    lines = []
    for ch in choices:
        d = ch if isinstance(ch, dict) else ch.to_dict()
        parts = []
        for c in d["candidates"]:
            tag = (
                c["model"] + ("+aspect" if c["aspect"] else "") + ("+skew" if c.get("skew") else "")
            )
            fig = c.get("held_out_rms_px")
            txt = f"{tag} {fig:.4f}" if fig is not None else f"{tag} -"
            if not c.get("determined", True):
                txt += " (undetermined)"
            if c.get("chosen"):
                txt = f"[{txt}]"
            parts.append(txt)
        model = (
            d["model"] + (" + aspect" if d["aspect"] else "") + (" + skew" if d.get("skew") else "")
        )
        note = f" ({d['note']})" if d.get("note") else ""
        lines.append(
            f"{d['camera']:>10}: {model}; held-out RMS (px): {', '.join(parts) or '-'}{note}"
        )
    return lines
