"""The numbers behind the Analysis panel's "errors" tab: the seed's figure 8 and RPE histograms.

`project_error_report(project)` takes a project file or an open `Session` (never changed:
out-of-date frames are reconstructed on a detached copy), and returns an `ErrorReport`:

* ``regression``: `wingdigitizer.analysis.point_errors.rpe_error_regression` on the project's
  reconstructed points (mean 3D error against mean RPE at each added noise level, the fitted
  line through the origin and the slope the analytic covariance implies);
* ``rpe``: per camera, the reprojection errors (px) of every reconstructed observation, for a
  histogram per camera; ``data_rms_rpe_px`` their RMS and ``data_error_mm`` the 3D error the
  regression predicts for it.
"""

from __future__ import annotations

import os
from dataclasses import dataclass

import numpy as np

from wingdigitizer.analysis.point_errors import RpeRegression, rpe_error_regression
from wingdigitizer.errors import CancelCallback, InputError, ProgressCallback, report_progress

__all__ = ["ErrorReport", "project_error_report", "rpe_histogram"]


@dataclass(frozen=True)
class ErrorReport:
    """See the module docstring."""

    regression: RpeRegression
    camera_names: tuple[str, ...]
    rpe: tuple[np.ndarray, ...]  # per camera (n_c,) px
    data_rms_rpe_px: float
    source: str | None = None

    @property
    def data_error_mm(self) -> float:
        """Mean 3D error predicted for the data's RMS RPE by the regression."""
        return float(self.regression.error_mm(self.data_rms_rpe_px))


def rpe_histogram(rpe: np.ndarray, bins: int = 30, top: float | None = None):
    """Counts and bin edges (px) of one camera's RPEs, over [0, top] (default: 99th
    percentile of all, at least 0.1 px)."""
    rpe = np.asarray(rpe, float)
    rpe = rpe[np.isfinite(rpe)]
    if top is None:
        top = max(0.1, float(np.percentile(rpe, 99))) if len(rpe) else 1.0
    return np.histogram(np.clip(rpe, 0, top), bins=bins, range=(0.0, top))


def project_error_report(
    project,
    *,
    sigmas_px=None,
    max_points: int = 20000,
    seed: int = 0,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> ErrorReport:
    """The figure-8 regression and per-camera RPEs of a project (file path or `Session`).

    ``max_points``: the regression uses at most this many reconstructed points (an evenly
    spaced subset; the slope is a mean over points, so a subset of 20,000 changes it by
    well under 1%); the RPE histograms use all.
    """
    from wingdigitizer.digitize.session import Session

    if isinstance(project, Session):
        session, source = project, getattr(project, "path", None)
    else:
        from wingdigitizer.io.project import load_project

        source = os.fspath(project)
        session = load_project(source, read_only=True)  # only read: no lock taken
    rig = session.calibration
    if rig is None:
        raise InputError("the project has no calibration: no reprojection errors", path=source)
    report_progress(progress, 0.0, "reconstructing 3D points")
    results = session.results()
    if not results.up_to_date.all():
        copy = Session.from_snapshot(session.snapshot())
        results = copy.reconstruct_all(cancel=cancel)
    X = np.asarray(results.X, float)  # (F, N, 3)
    seen = np.isfinite(np.asarray(session.xy, float)).all(-1) & np.isfinite(X).all(-1)[None]
    rpe = np.where(seen, np.asarray(results.rpe, float), np.nan)  # (C, F, N)
    per_cam = tuple(r[np.isfinite(r)] for r in rpe)
    if not any(len(r) for r in per_cam):
        raise InputError(
            "no point is reconstructed: digitize points in two or more cameras first", path=source
        )
    Xf = X.reshape(-1, 3)
    sf = seen.reshape(seen.shape[0], -1)
    ok = np.flatnonzero(np.isfinite(Xf).all(1) & (sf.sum(0) >= 2))
    if len(ok) > max_points:
        ok = ok[np.linspace(0, len(ok) - 1, max_points).astype(int)]
    kw = {} if sigmas_px is None else {"sigmas_px": sigmas_px}
    reg = rpe_error_regression(
        rig,
        Xf[ok],
        sf[:, ok],
        seed=seed,
        cancel=cancel,
        progress=None if progress is None else (lambda f, m: progress(0.1 + 0.9 * f, m)),
        **kw,
    )
    allr = np.concatenate(per_cam)
    report_progress(progress, 1.0, "errors done")
    return ErrorReport(
        regression=reg,
        camera_names=tuple(rig.names),
        rpe=per_cam,
        data_rms_rpe_px=float(np.sqrt(np.mean(allr**2))),
        source=source,
    )
