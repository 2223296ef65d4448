"""The headless demo: the whole measuring pipeline on a synthetic scene with known truth.

It builds the paper's locust rig, puts points where a wing would be, adds
image noise of a known size to their projections (as a user's clicks
would have), triangulates them with the cameras fixed, and reports what a
biologist would ask: the RPE, the 3D error against the truth, and whether
each point's own error estimate (from its covariance) is honest.
It prints and returns numbers; it opens no window (that is `wingdigitizer demo`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from wingdigitizer.digitize.blame import blame
from wingdigitizer.synthetic import add_pixel_noise, locust_rig, random_points_in_volume, rig_volume


@dataclass(frozen=True)
class DemoResult:
    n_points: int
    n_observations: int
    noise_px: float
    rpe_mean_px: float
    rpe_rms_px: float
    error_mean_mm: float
    error_rms_mm: float
    predicted_rms_mm: float
    within_2sigma: float
    n_outliers: int
    flagged_observations: int
    flagged_points: int
    outliers_caught: int
    worst_is_wrong_camera: int
    #: The lenses of the rig the points were projected and triangulated with.
    lenses: str = ""

    def lines(self) -> list[str]:
        return [
            f"lenses                  {self.lenses}",
            f"points x frames         {self.n_points}",
            f"2D observations         {self.n_observations}",
            f"image noise added       {self.noise_px:.2f} px (per axis)",
            f"RPE mean / RMS          {self.rpe_mean_px:.3f} / {self.rpe_rms_px:.3f} px",
            f"3D error mean / RMS     {self.error_mean_mm * 1000:.1f} / "
            f"{self.error_rms_mm * 1000:.1f} um (against truth)",
            f"predicted RMS error     {self.predicted_rms_mm * 1000:.1f} um "
            f"(per-point covariance, sigma estimated from each point's residuals)",
            f"truth within 2 sigma    {self.within_2sigma * 100:.1f} % (ideal 3D Gaussian: 73.9 %)",
            f"RPE > 4 px gate         {self.flagged_observations} observations in "
            f"{self.flagged_points} points flagged; {self.outliers_caught} of the "
            f"{self.n_outliers} deliberate 15 px mis-clicks caught, only the mis-clicked "
            f"camera flagged in {self.worst_is_wrong_camera} (leave-one-camera-out blame)",
        ]


def run_headless_demo(
    *,
    n_points: int = 30,
    n_frames: int = 150,
    noise_px: float = 0.5,
    n_outliers: int = 20,
    seed: int = 0,
) -> DemoResult:
    """Triangulate a synthetic point cloud seen by the locust rig and score it against truth."""
    from wingdigitizer.errors import InputError

    if not 0 <= noise_px <= 1000:  # also refuses NaN
        raise InputError(f"the image noise must be between 0 and 1000 px, got {noise_px}")
    rng = np.random.default_rng(seed)
    # The rig of the demo's calibration.json (`wingdigitizer.synthetic.demo`: locust_rig(),
    # pinhole): what is printed about the lenses is what the demo's files hold.
    rig = locust_rig()
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(n_points * n_frames, centre=centre, radius=radius * 0.7, rng=rng)
    uv = add_pixel_noise(rig.project(X), noise_px, rng)
    # Each point is missed by one random camera a quarter of the time (occlusion).
    miss = rng.random(X.shape[0]) < 0.25
    cam = rng.integers(0, rig.n_cameras, X.shape[0])
    uv[cam[miss], np.flatnonzero(miss)] = np.nan
    # A few deliberate mis-clicks, 15 px off in one camera, for the 4 px RPE gate to find.
    # The gate needs at least three views to tell which camera is wrong.
    n_views = np.isfinite(uv[..., 0]).sum(0)
    wrong = rng.choice(np.flatnonzero(n_views == rig.n_cameras), n_outliers, replace=False)
    uv[0, wrong] += 15.0 / np.sqrt(2.0)
    rec = rig.reconstruct(uv)
    err = np.linalg.norm(rec.X - X, axis=1)
    ok = np.ones(X.shape[0], bool)
    ok[wrong] = False
    rpe = rec.rpe[:, ok]
    flagged = blame(rig, uv, 4.0, X=rec.X, rpe=rec.rpe).flagged
    flagged_points = np.flatnonzero(flagged.any(0))
    only_wrong_camera = flagged[0] & (flagged.sum(0) == 1)
    # Mahalanobis distance of the truth from each estimate, with the noise level known.
    rec_known = rig.reconstruct(uv[:, ok], sigma=noise_px)
    d = rec_known.X - X[ok]
    m2 = np.einsum("ni,nij,nj->n", d, np.linalg.inv(rec_known.covariance), d)
    return DemoResult(
        n_points=int(X.shape[0]),
        n_observations=int(np.isfinite(uv[..., 0]).sum()),
        noise_px=noise_px,
        rpe_mean_px=float(np.nanmean(rpe)),
        rpe_rms_px=float(np.sqrt(np.nanmean(rpe**2))),
        error_mean_mm=float(np.mean(err[ok])),
        error_rms_mm=float(np.sqrt(np.mean(err[ok] ** 2))),
        predicted_rms_mm=float(np.sqrt(np.nanmean(rec.error_mm[ok] ** 2))),
        within_2sigma=float(np.mean(m2 < 4.0)),
        n_outliers=n_outliers,
        flagged_observations=int(flagged.sum()),
        flagged_points=int(len(flagged_points)),
        outliers_caught=int(np.isin(wrong, flagged_points).sum()),
        worst_is_wrong_camera=int(only_wrong_camera[wrong].sum()),
        lenses=lens_description(rig),
    )


def lens_description(rig) -> str:
    """What the rig's lenses are, from its cameras (so that what the demo says is true)."""
    if not any(c.has_distortion for c in rig.cameras):
        return "pinhole (no distortion)"
    k1 = [float(c.distortion[0]) for c in rig.cameras]
    return (
        f"distorted (radial k1 {min(k1):.3g} to {max(k1):.3g}; undistorted by the camera "
        "model, not ignored)"
    )
