"""Monte Carlo error analysis of 3D points and wing angles (seed section 3.2.3, issue #14).

Two estimates, both from the reconstructed points ``X`` and the cameras that saw them:

`rpe_regression` (the seed's figure 8): reproject ``X`` into every camera that saw each
point, add Gaussian noise of several standard deviations, re-triangulate, and regress the
3D error (distance to ``X``) on the reprojection error. Both are summarized as RMS values
(RMS over points and cameras), so that the slope can be compared exactly with the one the
analytic first-order covariance implies (`CameraRig.reconstruct`): a point seen by ``k``
cameras has RMS 3D error ``sqrt(trace C)`` and, by least squares, an expected sum of squared
residuals of ``(2k - 3) sigma^2`` over its ``k`` cameras.

`monte_carlo_kinematics`: ``n_draws`` reprojections with noise of the data set's
``sigma_px``, each triangulated and run through the same analysis (filter at the data's
cut-offs, surface, angles); the standard deviation over draws of incidence, twist and
camber per frame and station is the error estimate (the seed's table 2 reports the
largest over stations). Draws are independent and run in a process pool; each draw's
generator is seeded by ``(seed, draw)``, so a run is reproducible whatever the number of
workers.

Not here (yet): the error columns of the outputs, the GUI bands and plots, the deformable
template (issue #14 items 2-4).
"""

from __future__ import annotations

import concurrent.futures as cf
import multiprocessing as mp
import os
import threading
from dataclasses import dataclass

import numpy as np

from wingdigitizer.analysis.pipeline import analyze_points
from wingdigitizer.analysis.wingdef import WingDefinition
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)

__all__ = ["RpeRegression", "rpe_regression", "MonteCarloResult", "monte_carlo_kinematics",
           "reprojections"]  # fmt: skip


def reprojections(rig, X: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Projections (C, n, 2) px of points ``X`` (n, 3) into the cameras that saw them
    (``visible`` (C, n) bool; NaN elsewhere and for NaN points)."""
    uv = rig.project(np.asarray(X, float))
    ok = np.asarray(visible, bool) & np.isfinite(X).all(-1)[None]
    return np.where(ok[..., None], uv, np.nan)


@dataclass(frozen=True)
class RpeRegression:
    """3D error against reprojection error (RMS values), per noise level.

    Attributes
    ----------
    sigma_px : ndarray (S,)
        Noise added (per image axis), px.
    rms_rpe_px, rms_error_mm : ndarray (S,)
    slope : float
        mm of RMS 3D error per px of RMS RPE (least squares through the origin).
    analytic_slope : float
        The slope implied by the first-order covariance of `CameraRig.reconstruct`.
    n_points : int
    """

    sigma_px: np.ndarray
    rms_rpe_px: np.ndarray
    rms_error_mm: np.ndarray
    slope: float
    analytic_slope: float
    n_points: int

    def error_at(self, rpe_px: float) -> float:
        """RMS 3D error (mm) predicted for an RMS RPE (px)."""
        return self.slope * float(rpe_px)


def rpe_regression(rig, X: np.ndarray, visible: np.ndarray, *,
                   sigmas=(0.1, 0.2, 0.3, 0.5, 0.8), seed: int = 0) -> RpeRegression:  # fmt: skip
    """The seed's figure 8 for one data set (see the module docstring).

    Parameters
    ----------
    rig : CameraRig
    X : ndarray (n, 3), mm
        Reconstructed points (any number; NaN rows ignored).
    visible : ndarray (C, n) of bool
        Which cameras saw each point.
    sigmas : sequence of float
        Noise levels, px per axis.
    """
    X = np.asarray(X, float).reshape(-1, 3)
    vis = np.asarray(visible, bool).reshape(rig.n_cameras, -1)
    k = vis.sum(0)
    keep = np.isfinite(X).all(1) & (k >= 2)
    X, vis, k = X[keep], vis[:, keep], k[keep]
    if len(X) < 3:
        raise InputError("the Monte Carlo error analysis needs points seen by at least two "
                         "cameras")  # fmt: skip
    uv0 = reprojections(rig, X, vis)
    rng = np.random.default_rng([seed, 0xF18])
    rms_rpe, rms_err = [], []
    for s in sigmas:
        noisy = uv0 + rng.normal(0.0, s, uv0.shape)
        X1, rpe = rig.triangulate(noisy)
        rms_err.append(float(np.sqrt(np.nanmean(np.sum((X1 - X) ** 2, -1)))))
        rms_rpe.append(float(np.sqrt(np.nanmean(rpe[vis] ** 2))))
    rms_rpe_a, rms_err_a = np.array(rms_rpe), np.array(rms_err)
    slope = float(rms_rpe_a @ rms_err_a / (rms_rpe_a @ rms_rpe_a))
    rec = rig.reconstruct(uv0, sigma=1.0)
    # Per unit sigma: mean squared 3D error = mean trace C; mean squared RPE per observation
    # = sum (2k - 3) / sum k.
    analytic = float(np.sqrt(np.mean(rec.error_mm**2) / (np.sum(2 * k - 3) / np.sum(k))))
    return RpeRegression(np.asarray(sigmas, float), rms_rpe_a, rms_err_a, slope, analytic,
                         int(len(X)))  # fmt: skip


@dataclass(frozen=True)
class MonteCarloResult:
    """Spread of the kinematics over Monte Carlo draws (``F`` frames, ``K`` stations).

    Attributes
    ----------
    n_draws : int
    sigma_px : float
    incidence_sd, twist_sd : ndarray (F, K), deg
    camber_sd : ndarray (F, K), percentage points
    incidence, twist, camber : ndarray (n_draws, F, K)
        Every draw's values.
    seed : int
    """

    n_draws: int
    sigma_px: float
    incidence_sd: np.ndarray
    twist_sd: np.ndarray
    camber_sd: np.ndarray
    incidence: np.ndarray
    twist: np.ndarray
    camber: np.ndarray
    seed: int

    def worst_sd(self) -> dict[str, float]:
        """The seed's table 2: the largest (over stations) of the RMS-over-frames SD."""
        out = {}
        for key in ("incidence_sd", "twist_sd", "camber_sd"):
            a = getattr(self, key)
            out[key] = float(np.nanmax(np.sqrt(np.nanmean(a**2, 0))))
        return out


_JOB: dict = {}


def _init(state: dict) -> None:
    _JOB.clear()
    _JOB.update(state)


def _circular_sd(a: np.ndarray) -> np.ndarray:
    # Angles near +-180 wrap; take the spread about the circular mean.
    r = np.radians(a)
    m = np.arctan2(np.nanmean(np.sin(r), 0), np.nanmean(np.cos(r), 0))
    d = np.degrees(np.angle(np.exp(1j * (r - m))))
    return np.sqrt(np.nanmean(d**2, 0) * len(a) / max(len(a) - 1, 1))


def _draw(i: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
    st = _JOB
    rng = np.random.default_rng([st["seed"], int(i)])
    uv0 = st["uv0"]  # (C, F * P, 2)
    noisy = uv0 + rng.normal(0.0, st["sigma"], uv0.shape)
    X, _ = st["rig"].triangulate(noisy)
    F, P = st["shape"]
    X = X.reshape(F, P, 3)
    r = analyze_points(st["names"], X, st["wing"], fps=st["fps"], cutoff=st["cutoff"],
                       max_gap=st["max_gap"], n_span=8, n_chord=8)  # fmt: skip
    return int(i), r.incidence, r.twist, r.camber


def _context():
    methods = mp.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return mp.get_context("fork")
    return mp.get_context("spawn")


def monte_carlo_kinematics(rig, X: np.ndarray, visible: np.ndarray, names, wing: WingDefinition,
                           *, fps: float, sigma_px: float, cutoff, n_draws: int = 100,
                           max_gap: int = 3, seed: int = 0, workers: int | None = None,
                           progress: ProgressCallback | None = None,
                           cancel: CancelCallback | None = None) -> MonteCarloResult:  # fmt: skip
    """Standard deviations of incidence, twist and camber by Monte Carlo.

    Parameters
    ----------
    rig : CameraRig
    X : ndarray (F, N, 3), mm
        The reconstructed (unfiltered) points of the data set.
    visible : ndarray (C, F, N) of bool
        Which cameras saw each point in each frame.
    names : sequence of str (N,)
    wing : WingDefinition
    fps : float
    sigma_px : float
        Image noise per axis, px (e.g. from the data set's RPE through `rpe_regression`).
    cutoff : float, ndarray (P, 3), or "auto"
        Filter cut-off for every draw; pass the data's (``result.filtered.cutoff_hz``, per
        point of ``wing.all_points``) so that each draw is filtered like the data (and
        quickly).
    n_draws : int
        Draws (>= 2).
    workers : int, optional
        Processes (default: the CPU count, at most 2 here); 1 runs in this process.
    """
    if int(n_draws) < 2:
        raise InputError(f"the Monte Carlo error analysis needs at least 2 draws, got {n_draws}")
    if not sigma_px > 0:
        raise InputError(f"the Monte Carlo noise must be positive, got {sigma_px} px")
    X = np.asarray(X, float)
    F, N, _ = X.shape
    vis = np.asarray(visible, bool)
    if vis.shape != (rig.n_cameras, F, N):
        raise InputError(f"visibility must have shape ({rig.n_cameras}, {F}, {N}), got "
                         f"{vis.shape}")  # fmt: skip
    names = [str(n) for n in names]
    uv0 = reprojections(rig, X.reshape(-1, 3), vis.reshape(rig.n_cameras, -1))
    wing_cut = cutoff  # per point: in the order of wing.all_points, as FilterResult.cutoff_hz
    state = {"rig": rig, "uv0": uv0, "shape": (F, N), "names": names, "wing": wing,
             "fps": float(fps), "cutoff": wing_cut, "max_gap": int(max_gap),
             "sigma": float(sigma_px), "seed": int(seed)}  # fmt: skip
    n = int(n_draws)
    workers = min(2, os.cpu_count() or 1) if workers is None else max(1, int(workers))
    out: dict[int, tuple] = {}
    report_progress(progress, 0.0, f"Monte Carlo: 0 of {n} draws")
    if workers > 1:
        with cf.ProcessPoolExecutor(workers, mp_context=_context(), initializer=_init,
                                    initargs=(state,)) as pool:  # fmt: skip
            pending = {pool.submit(_draw, i) for i in range(n)}
            try:
                while pending:
                    done, pending = cf.wait(pending, timeout=0.5,
                                            return_when=cf.FIRST_COMPLETED)  # fmt: skip
                    for fut in done:
                        i, a, b, c = fut.result()
                        out[i] = (a, b, c)
                    report_progress(progress, len(out) / n, f"Monte Carlo: {len(out)} of {n} draws")
                    check_cancel(cancel)
            except BaseException:
                for fut in pending:
                    fut.cancel()
                raise
    else:
        _init(state)
        try:
            for i in range(n):
                check_cancel(cancel)
                _, a, b, c = _draw(i)
                out[i] = (a, b, c)
                report_progress(progress, len(out) / n, f"Monte Carlo: {len(out)} of {n} draws")
        finally:
            _JOB.clear()
    inc = np.stack([out[i][0] for i in range(n)])
    tw = np.stack([out[i][1] for i in range(n)])
    cam = np.stack([out[i][2] for i in range(n)])
    with np.errstate(invalid="ignore"), _quiet():
        return MonteCarloResult(n_draws=n, sigma_px=float(sigma_px), incidence_sd=_circular_sd(inc),
                                twist_sd=_circular_sd(tw), camber_sd=np.nanstd(cam, 0, ddof=1),
                                incidence=inc, twist=tw, camber=cam, seed=int(seed))  # fmt: skip


class _quiet:
    """Silence numpy's all-NaN slice warnings (skipped frames) inside a block."""

    def __enter__(self):
        import warnings

        self._w = warnings.catch_warnings()
        self._w.__enter__()
        warnings.simplefilter("ignore", RuntimeWarning)

    def __exit__(self, *exc):
        return self._w.__exit__(*exc)
