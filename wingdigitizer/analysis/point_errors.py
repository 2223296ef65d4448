"""Errors of reconstructed points: RPE to mm by Monte Carlo (Walker et al. 2009, 3.2.3).

The RPE measures image error; a biologist needs the error in millimetres. The
seed paper reprojects every reconstructed point into the cameras that saw it,
adds Gaussian noise of several variances to those image coordinates,
triangulates again with the cameras fixed, and regresses the mean 3D change
on the mean RPE over all points (its figure 8). The slope converts a point's
RPE into an estimate of its 3D error.

Beyond the paper, `rpe_error_regression` also gives the slope that the
linearized (analytic) covariance of `CameraRig.reconstruct` implies for the
same points, so the two can be compared: they agree while the noise is small
against the geometry (the triangulation nearly linear) and part where it is
not, or where few cameras see a point.

`noisy_reconstructions` yields independent noisy re-triangulations for running
a whole analysis (filter, surface, angles) per draw; every draw has its own
seed derived from one base seed, so a run is reproducible and draws can go to
separate processes in any order. `monte_carlo` runs any analysis over such
draws in a process pool and keeps the mean and standard deviation of each of
its outputs. The wing's kinematics errors built on them are in
`wingdigitizer.analysis.montecarlo`.
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Iterator, Sequence
from dataclasses import dataclass

import numpy as np
from scipy.special import ellipe

from wingdigitizer.errors import InputError, check_cancel, report_progress
from wingdigitizer.geometry.rig import CameraRig

__all__ = [
    "DEFAULT_SIGMAS_PX",
    "MonteCarloResult",
    "RpeRegression",
    "draw_seed",
    "monte_carlo",
    "monte_carlo_draws",
    "monte_carlo_result",
    "noisy_observations",
    "noisy_reconstructions",
    "rpe_error_regression",
]

DEFAULT_SIGMAS_PX = (0.1, 0.25, 0.5, 0.75, 1.0, 1.5, 2.0)


@dataclass(frozen=True)
class RpeRegression:
    """The seed's figure 8: mean 3D error against mean RPE at each level of added noise.

    Attributes
    ----------
    sigma_px : ndarray (L,)
        Standard deviation of the added noise, px per axis.
    mean_rpe_px : ndarray (L,)
        Mean RPE of the re-triangulated observations at each level.
    mean_error_mm : ndarray (L,)
        Mean distance between the re-triangulated and the original points, mm.
    slope_mm_per_px : float
        Least-squares slope through the origin of ``mean_error_mm`` on ``mean_rpe_px``
        (both vanish without noise).
    r2 : float
        Coefficient of determination of that line.
    analytic_slope_mm_per_px : float
        The same ratio predicted by the linearized covariance of each point (expected 3D
        error magnitude over expected RPE magnitude, averaged as the Monte Carlo averages).
    n_points, n_observations : int
    """

    sigma_px: np.ndarray
    mean_rpe_px: np.ndarray
    mean_error_mm: np.ndarray
    slope_mm_per_px: float
    r2: float
    analytic_slope_mm_per_px: float
    n_points: int
    n_observations: int

    def error_mm(self, rpe_px: float | np.ndarray) -> np.ndarray:
        """Estimated 3D error (mm) of points with this RPE (px), by the regression."""
        return self.slope_mm_per_px * np.asarray(rpe_px, float)

    def sigma_for_rpe(self, rpe_px: float) -> float:
        """The added noise (px per axis) whose mean RPE equals ``rpe_px`` (interpolated)."""
        r, s = self.mean_rpe_px, self.sigma_px
        if not np.isfinite(rpe_px) or rpe_px < 0:
            raise InputError(f"the RPE must be a non-negative number of px, got {rpe_px}")
        # mean RPE is proportional to sigma for a nearly linear triangulation
        ratio = np.polyfit(s, r, 1)[0] if len(s) > 1 else r[0] / s[0]
        if r[0] <= rpe_px <= r[-1]:
            return float(np.interp(rpe_px, r, s))
        return float(rpe_px / ratio)

    def to_dict(self) -> dict:
        return {
            "sigma_px": self.sigma_px.tolist(),
            "mean_rpe_px": self.mean_rpe_px.tolist(),
            "mean_error_mm": self.mean_error_mm.tolist(),
            "slope_mm_per_px": self.slope_mm_per_px,
            "r2": self.r2,
            "analytic_slope_mm_per_px": self.analytic_slope_mm_per_px,
            "n_points": self.n_points,
            "n_observations": self.n_observations,
        }


def draw_seed(seed: int, draw: int) -> np.random.SeedSequence:
    """The seed of draw ``draw`` of a run seeded with ``seed`` (independent streams)."""
    return np.random.SeedSequence([int(seed), int(draw)])


def _check_points(rig: CameraRig, X: np.ndarray, seen: np.ndarray | None):
    X = np.asarray(X, float)
    if X.ndim < 2 or X.shape[-1] != 3:
        raise InputError(f"points must have shape (..., 3) mm, got {X.shape}")
    shape = X.shape[:-1]
    Xf = X.reshape(-1, 3)
    if seen is None:
        seen_f = np.ones((rig.n_cameras, Xf.shape[0]), bool)
    else:
        seen = np.asarray(seen, bool)
        if seen.shape != (rig.n_cameras, *shape):
            raise InputError(
                f"seen must have shape {(rig.n_cameras, *shape)} (cameras first), got {seen.shape}"
            )
        seen_f = seen.reshape(rig.n_cameras, -1)
    ok = np.all(np.isfinite(Xf), axis=1) & (seen_f.sum(0) >= 2)
    return Xf, seen_f & ok[None], ok, shape


def noisy_observations(
    rig: CameraRig,
    X: np.ndarray,
    seen: np.ndarray | None,
    sigma_px: float,
    rng: np.random.Generator,
) -> np.ndarray:
    """Reproject ``X`` (..., 3) into the cameras that saw each point and add N(0, sigma^2) px.

    Returns ``(n_cameras, ..., 2)`` pixels, NaN where a camera did not see the point.
    """
    if not np.isfinite(sigma_px) or sigma_px < 0:
        raise InputError(f"the noise must be a non-negative number of px, got {sigma_px}")
    Xf, seen_f, _ok, shape = _check_points(rig, X, seen)
    uv = rig.project(Xf)
    uv = uv + rng.normal(0.0, sigma_px, uv.shape)
    uv[~seen_f] = np.nan
    return uv.reshape(rig.n_cameras, *shape, 2)


def noisy_reconstructions(
    rig: CameraRig,
    X: np.ndarray,
    seen: np.ndarray | None,
    sigma_px: float,
    n_draws: int,
    *,
    seed: int = 0,
    start: int = 0,
) -> Iterator[np.ndarray]:
    """Yield ``n_draws`` re-triangulations of ``X`` from noisy reprojections (each ``X.shape``).

    Draw ``k`` uses `draw_seed` ``(seed, start + k)``, so that draws split over processes give
    the same numbers as one process.
    """
    if int(n_draws) < 1:
        raise InputError(f"the number of Monte Carlo draws must be at least 1, got {n_draws}")
    X = np.asarray(X, float)
    for k in range(int(n_draws)):
        rng = np.random.default_rng(draw_seed(seed, start + k))
        uv = noisy_observations(rig, X, seen, sigma_px, rng)
        Xn, _ = rig.triangulate(uv.reshape(rig.n_cameras, -1, 2))
        yield Xn.reshape(X.shape)


def _fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit vectors (a deterministic quadrature of the sphere)."""
    i = np.arange(n) + 0.5
    z = 1.0 - 2.0 * i / n
    phi = np.pi * (1.0 + 5.0**0.5) * i
    r = np.sqrt(1.0 - z * z)
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], 1)


_SPHERE = _fibonacci_sphere(600)


def _expected_norm_2d(cov: np.ndarray) -> np.ndarray:
    """E|r| for r ~ N(0, cov), cov (n, 2, 2): sqrt(2/pi) s1 E(1 - s2^2/s1^2), exactly."""
    w = np.clip(np.linalg.eigvalsh(cov), 0.0, None)  # ascending
    big = w[:, 1]
    with np.errstate(divide="ignore", invalid="ignore"):
        m = np.where(big > 0, 1.0 - w[:, 0] / big, 0.0)
    return np.sqrt(2.0 / np.pi) * np.sqrt(big) * ellipe(m)


def _expected_norm_3d(cov: np.ndarray) -> np.ndarray:
    """E|e| for e ~ N(0, cov), cov (n, 3, 3): E(chi_3) times the mean over directions."""
    w = np.clip(np.linalg.eigvalsh(cov), 0.0, None)
    directional = np.sqrt(w @ (_SPHERE**2).T).mean(1)  # E_u sqrt(sum w_i u_i^2)
    return 2.0 * np.sqrt(2.0 / np.pi) * directional


def _analytic_slope(rig: CameraRig, X: np.ndarray, seen: np.ndarray) -> float:
    """Mean expected 3D error over mean expected RPE at 1 px noise, linearized."""
    n = X.shape[0]
    nc = rig.n_cameras
    J = np.zeros((nc, n, 2, 3))
    for c, cam in enumerate(rig.cameras):
        _, dX, _ = cam.project_with_jacobians(X)
        J[c] = np.where(seen[c][:, None, None], dX, 0.0)
    A = np.einsum("cnki,cnkj->nij", J, J)  # J^T J per point
    C = np.linalg.inv(A)  # 3D covariance at 1 px
    # residual r = (I - J C J^T) noise: block (c, c) of the residual covariance
    JC = np.einsum("cnki,nij->cnkj", J, C)
    H = np.einsum("cnkj,cnlj->cnkl", JC, J)
    Rc = np.eye(2)[None, None] - H
    e3 = _expected_norm_3d(C)
    e2 = _expected_norm_2d(Rc[seen])
    return float(e3.mean() / e2.mean())


def rpe_error_regression(
    rig: CameraRig,
    X: np.ndarray,
    seen: np.ndarray | None = None,
    *,
    sigmas_px: Sequence[float] = DEFAULT_SIGMAS_PX,
    draws_per_level: int = 1,
    seed: int = 0,
    progress: Callable[[float, str], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> RpeRegression:
    """Regress mean 3D error on mean RPE by Monte Carlo (the seed's figure 8).

    Parameters
    ----------
    rig : CameraRig
    X : ndarray of shape (..., 3), mm
        Reconstructed points (e.g. ``Session.results().X``); NaN rows are skipped.
    seen : ndarray of shape (n_cameras, ...), bool, optional
        Which cameras observed each point (default: all). Noise goes only there.
    sigmas_px : sequence of float
        Noise levels, px per axis (at least two, positive).
    draws_per_level : int
        Noisy copies of every point per level.
    seed : int
        Seeds every draw (`draw_seed`).
    """
    sig = np.asarray(sigmas_px, float)
    if sig.ndim != 1 or sig.size < 2 or not np.all(np.isfinite(sig)) or np.any(sig <= 0):
        raise InputError(f"give at least two positive noise levels in px, got {list(sig)}")
    if int(draws_per_level) < 1:
        raise InputError(f"draws per level must be at least 1, got {draws_per_level}")
    Xf, seen_f, ok, _ = _check_points(rig, X, seen)
    if not ok.any():
        raise InputError("no point is seen by two or more cameras: nothing to analyse")
    Xg, sg = Xf[ok], seen_f[:, ok]
    sig = np.sort(sig)
    mean_rpe = np.zeros(sig.size)
    mean_err = np.zeros(sig.size)
    total = sig.size * int(draws_per_level)
    k = 0
    for i, s in enumerate(sig):
        rpes, errs = [], []
        for _ in range(int(draws_per_level)):
            check_cancel(cancel)
            rng = np.random.default_rng(draw_seed(seed, k))
            uv = noisy_observations(rig, Xg, sg, float(s), rng)
            Xn, rpe = rig.triangulate(uv)
            errs.append(np.linalg.norm(Xn - Xg, axis=1))
            rpes.append(rpe[sg])
            k += 1
            report_progress(progress, k / total, f"noise level {i + 1} of {sig.size}")
        mean_rpe[i] = float(np.nanmean(np.concatenate(rpes)))
        mean_err[i] = float(np.nanmean(np.concatenate(errs)))
    slope = float(mean_rpe @ mean_err / (mean_rpe @ mean_rpe))
    resid = mean_err - slope * mean_rpe
    tot = mean_err - mean_err.mean()
    r2 = float(1.0 - resid @ resid / (tot @ tot)) if tot @ tot > 0 else 1.0
    return RpeRegression(
        sigma_px=sig,
        mean_rpe_px=mean_rpe,
        mean_error_mm=mean_err,
        slope_mm_per_px=slope,
        r2=r2,
        analytic_slope_mm_per_px=_analytic_slope(rig, Xg, sg),
        n_points=int(ok.sum()),
        n_observations=int(sg.sum()),
    )


# ============================================================== whole-analysis draws
@dataclass(frozen=True)
class MonteCarloResult:
    """Spread of an analysis over noisy draws.

    Attributes
    ----------
    mean, sd : dict of str -> ndarray
        Per output of the analysis function: the mean and standard deviation (ddof=1) over
        the draws, NaN where fewer than two draws gave a finite value.
    n_draws : int
    sigma_px : float
        The noise added to the reprojections, px per axis.
    seed : int
    """

    mean: dict
    sd: dict
    n_draws: int
    sigma_px: float
    seed: int


class _Moments:
    """Running count, sum and sum of squares per key (finite values only)."""

    def __init__(self) -> None:
        self.n: dict[str, np.ndarray] = {}
        self.s: dict[str, np.ndarray] = {}
        self.ss: dict[str, np.ndarray] = {}

    def add(self, out: dict) -> None:
        for key, val in out.items():
            v = np.asarray(val, float)
            fin = np.isfinite(v)
            z = np.where(fin, v, 0.0)
            if key not in self.n:
                self.n[key] = np.zeros(v.shape)
                self.s[key] = np.zeros(v.shape)
                self.ss[key] = np.zeros(v.shape)
            self.n[key] += fin
            self.s[key] += z
            self.ss[key] += z * z

    def result(self) -> tuple[dict, dict]:
        mean, sd = {}, {}
        for key, n in self.n.items():
            with np.errstate(invalid="ignore", divide="ignore"):
                m = self.s[key] / n
                var = (self.ss[key] - n * m * m) / (n - 1)
            mean[key] = np.where(n > 0, m, np.nan)
            sd[key] = np.where(n > 1, np.sqrt(np.clip(var, 0.0, None)), np.nan)
        return mean, sd


_JOB: dict = {}


def _job_init(analyze, rig, X, seen, sigma, seed) -> None:
    try:
        import cv2

        cv2.setNumThreads(1)
    except ImportError:  # pragma: no cover
        pass
    _JOB.update(analyze=analyze, rig=rig, X=X, seen=seen, sigma=sigma, seed=seed)


def _job_run(start: int, count: int) -> list[dict]:
    j = _JOB
    return monte_carlo_draws(
        j["analyze"], j["rig"], j["X"], j["seen"], j["sigma"], start, count, seed=j["seed"]
    )


def monte_carlo_draws(
    analyze: Callable[[np.ndarray], dict],
    rig: CameraRig,
    X: np.ndarray,
    seen: np.ndarray | None,
    sigma_px: float,
    start: int,
    count: int,
    *,
    seed: int = 0,
) -> list[dict]:
    """The outputs of draws ``start`` .. ``start + count - 1`` of a `monte_carlo` run (one
    ``analyze(X_draw)`` dict per draw, in draw order).

    Draw ``k`` is seeded by `draw_seed` ``(seed, k)`` whoever runs it: a run split into any
    pieces, in any processes or on any machines, gives the same outputs; `monte_carlo_result`
    adds them up in draw order."""
    return [
        analyze(Xn)
        for Xn in noisy_reconstructions(rig, X, seen, sigma_px, count, seed=seed, start=start)
    ]


def monte_carlo_result(
    outputs: Iterable[dict], *, sigma_px: float, seed: int = 0
) -> MonteCarloResult:
    """The `MonteCarloResult` of a run's draw outputs (`monte_carlo_draws`), which must come
    in draw order, 0, 1, 2, ...: their count, sum and sum of squares are accumulated one draw
    after another, so the result is the same, to the last bit, however the draws were split
    up and wherever they ran."""
    acc = _Moments()
    n = 0
    for out in outputs:
        acc.add(out)
        n += 1
    if n < 2:
        raise InputError(f"a Monte Carlo error needs at least 2 draws, got {n}")
    mean, sd = acc.result()
    return MonteCarloResult(mean=mean, sd=sd, n_draws=n, sigma_px=float(sigma_px), seed=int(seed))


def monte_carlo(
    analyze: Callable[[np.ndarray], dict],
    rig: CameraRig,
    X: np.ndarray,
    seen: np.ndarray | None,
    sigma_px: float,
    n_draws: int = 100,
    *,
    seed: int = 0,
    workers: int | None = None,
    progress: Callable[[float, str], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> MonteCarloResult:
    """Run ``analyze`` on ``n_draws`` noisy re-triangulations of ``X`` and report its spread.

    Parameters
    ----------
    analyze : callable
        ``analyze(X_draw) -> {name: array}`` with ``X_draw`` shaped like ``X``; it must be
        picklable (a module-level function or a `functools.partial` of one) to run in worker
        processes. The arrays' shapes must not depend on the draw.
    rig, X, seen, sigma_px
        As for `noisy_reconstructions`: the reconstructed points, which cameras saw them,
        and the noise (px per axis; e.g. `RpeRegression.sigma_for_rpe` of the data's RPE).
    n_draws : int
        At least 2.
    seed : int
        Every draw's generator derives from it (`draw_seed`), and the draws' outputs are
        added up in draw order (`monte_carlo_result`): the result does not depend on
        ``workers`` or on how the draws were split, to the last bit. `monte_carlo_draws`
        runs a part of the draws (on a cluster, say), `monte_carlo_result` adds them up.
    workers : int, optional
        Processes (default: the CPU count, at most 8); 1 runs in this process.
    """
    import concurrent.futures as cf
    import os

    from wingdigitizer.parallel import pool_context

    if int(n_draws) < 2:
        raise InputError(f"a Monte Carlo error needs at least 2 draws, got {n_draws}")
    if not np.isfinite(sigma_px) or sigma_px <= 0:
        raise InputError(f"the noise must be a positive number of px, got {sigma_px}")
    n_draws = int(n_draws)
    X = np.asarray(X, float)
    if workers is None:
        workers = min(8, os.cpu_count() or 1)
    workers = max(1, min(int(workers), n_draws))
    # chunks small enough for progress and cancel, large enough to amortize the transfer
    n_chunks = min(n_draws, 4 * workers if workers > 1 else max(1, n_draws // 5))
    bounds = np.linspace(0, n_draws, n_chunks + 1).round().astype(int)
    chunks = [(int(a), int(b - a)) for a, b in zip(bounds[:-1], bounds[1:], strict=True) if b > a]
    acc = _Moments()
    done = 0
    report_progress(progress, 0.0, f"Monte Carlo: 0 of {n_draws} draws")

    def add(outputs: list[dict]) -> None:
        nonlocal done
        for out in outputs:  # strictly in draw order (`monte_carlo_result`)
            acc.add(out)
        done += len(outputs)
        report_progress(progress, done / n_draws, f"Monte Carlo: {done} of {n_draws} draws")

    if workers == 1:
        _job_init(analyze, rig, X, seen, float(sigma_px), int(seed))
        try:
            for start, count in chunks:
                check_cancel(cancel)
                add(_job_run(start, count))
        finally:
            _JOB.clear()
    else:
        with cf.ProcessPoolExecutor(
            workers,
            mp_context=pool_context(),
            initializer=_job_init,
            initargs=(analyze, rig, X, seen, float(sigma_px), int(seed)),
        ) as pool:
            futures = {pool.submit(_job_run, a, n): a for a, n in chunks}
            # chunks that end before an earlier one wait here: the draws are added in order
            early: dict[int, list[dict]] = {}
            nxt = 0
            try:
                for fut in cf.as_completed(futures):
                    early[futures[fut]] = fut.result()
                    while nxt in early:
                        outputs = early.pop(nxt)
                        nxt += len(outputs)
                        add(outputs)
                    check_cancel(cancel)
            except BaseException:
                for fut in futures:
                    fut.cancel()
                raise
    mean, sd = acc.result()
    return MonteCarloResult(
        mean=mean, sd=sd, n_draws=n_draws, sigma_px=float(sigma_px), seed=int(seed)
    )
