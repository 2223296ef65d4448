"""Monte Carlo errors of the wing's kinematics (Walker et al. 2009, section 3.2.3).

The point errors this builds on (the RPE-to-mm regression of the seed's figure 8, the noisy
re-triangulations `noisy_reconstructions` and the process-pool runner `monte_carlo`) are in
`wingdigitizer.analysis.point_errors`, whose names this module re-exports.
`monte_carlo_kinematics` runs such draws for the wing's incidence, twist and camber (the
seed's table 2 and the error bands of its figure 10). A draw is a
`WingDraw` (filter, then the surfaces and angles of all frames at once,
`wingdigitizer.analysis.batch`) or, with a template, a `TemplateWingDraw`.

`analytic_kinematics_sd` gives the same SDs without draws: the points' first-order
covariance (`CameraRig.reconstruct`) through the filter (`filtered_covariance`, exact for
frame-to-frame independent errors) and through the surfaces and angles by their Jacobian
(forward differences over the batched surfaces). docs/analysis.md compares the two.

The draws see only the click noise. `systematic_errors` estimates what they miss, the
filter's own error (the signal it removed, put back) and the camber field's (leave-one-out),
and `with_systematic` adds both in quadrature (`analyze_project` does, issue 23);
`KinematicsErrors.components` keeps each part.
"""

from __future__ import annotations

import warnings
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from wingdigitizer.analysis.point_errors import (  # re-exported: the point errors' old home
    MonteCarloResult,
    RpeRegression,
    draw_seed,
    monte_carlo,
    monte_carlo_draws,
    monte_carlo_result,
    noisy_observations,
    noisy_reconstructions,
    rpe_error_regression,
)
from wingdigitizer.errors import InputError, check_cancel
from wingdigitizer.geometry.rig import CameraRig

__all__ = [
    "KinematicsErrors",
    "TemplateWingDraw",
    "WingDraw",
    "analytic_kinematics_sd",
    "filtered_covariance",
    "MonteCarloResult",
    "data_noise_px",
    "monte_carlo",
    "monte_carlo_kinematics",
    "KinematicsDraws",
    "kinematics_draws",
    "kinematics_errors",
    "monte_carlo_draws",
    "monte_carlo_result",
    "systematic_errors",
    "systematic_base",
    "filter_noise_share",
    "with_systematic",
    "reprojections",
    "RpeRegression",
    "draw_seed",
    "noisy_observations",
    "noisy_reconstructions",
    "rpe_error_regression",
]


#: Noise levels (px per axis) of the regression unless given: the paper's RPEs were 0.5-0.9 px.
# ====================================================== wing kinematics (issue 14)
def reprojections(rig: CameraRig, X: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Projections ``(n_cameras, n, 2)`` px of points ``X`` (n, 3) into the cameras that saw
    them (``visible`` (n_cameras, n) bool); NaN elsewhere and for NaN points."""
    X = np.asarray(X, float)
    uv = rig.project(X)
    ok = np.asarray(visible, bool) & np.isfinite(X).all(-1)[None]
    return np.where(ok[..., None], uv, np.nan)


def data_noise_px(rpe: np.ndarray, n_views: np.ndarray) -> tuple[float, float]:
    """The image noise (px per axis) that explains a data set's RPEs, and their RMS.

    Least squares leaves ``(2k - 3) sigma^2`` of squared residual over a point's ``k``
    cameras, so ``sigma = rms_rpe / sqrt(sum(2k - 3) / sum(k))`` over points seen by 2+.

    Parameters
    ----------
    rpe : ndarray (n_cameras, n), px; NaN where unseen
    n_views : ndarray (n,), int
    """
    rpe = np.asarray(rpe, float)
    k = np.asarray(n_views)
    ok = (k >= 2)[None] & np.isfinite(rpe)
    if not ok.any():
        raise InputError("no point seen by two cameras: no Monte Carlo error analysis")
    rms = float(np.sqrt(np.mean(rpe[ok] ** 2)))
    kk = k[k >= 2]
    return rms / float(np.sqrt(np.sum(2 * kk - 3) / np.sum(kk))), rms


@dataclass(frozen=True)
class KinematicsErrors:
    """Standard deviations of the wing angles over Monte Carlo draws (F frames, K stations).

    Attributes
    ----------
    n_draws : int
    sigma_px : float
        Image noise of the draws, px per axis.
    incidence_sd, twist_sd : ndarray (F, K), deg
        Circular standard deviations (angles near +-180 deg wrap), ``sqrt(-2 ln R)`` with
        the small-sample factor ``sqrt(n / (n - 1))``.
    camber_sd : ndarray (F, K), percentage points
    seed : int
    analytic : dict or None
        The same SDs by linearisation (`analytic_kinematics_sd`): ``incidence_sd``,
        ``twist_sd``, ``camber_sd`` (F, K), if computed.
    components : dict or None
        With `with_systematic`: what the SDs cover, (F, K) each: ``noise_*`` the Monte Carlo
        draws' (click noise through filter, surfaces and angles), ``filter_*`` the filter's
        own error (the angles' change when the signal the filter removed is put back,
        `systematic_errors`), ``model_*`` the surface model's (camber only: the
        leave-one-out misfit of the camber field near each station); the SDs are then
        ``sqrt(noise^2 + filter^2 + model^2)``.
    camber_loo2 : ndarray (F, K) or None
        Mean over the draws of the camber field's squared leave-one-out misfit near each
        station, mm^2 (`systematic_errors` takes the noise's share of it from there).
    """

    n_draws: int
    sigma_px: float
    incidence_sd: np.ndarray
    twist_sd: np.ndarray
    camber_sd: np.ndarray
    seed: int
    analytic: dict | None = None
    components: dict | None = None
    camber_loo2: np.ndarray | None = None
    camber_gap_sd: np.ndarray | None = None
    camber_diff_sd: np.ndarray | None = None
    camber_alt_sd: np.ndarray | None = None

    def worst_sd(self, analytic: bool = False) -> dict[str, float]:
        """The seed's table 2: the largest over stations of the RMS-over-frames SD (of the
        analytic SDs with ``analytic``; NaN without them)."""
        out = {}
        for key in ("incidence_sd", "twist_sd", "camber_sd"):
            if analytic and self.analytic is None:
                out[key] = float("nan")
                continue
            a = self.analytic[key] if analytic and self.analytic else getattr(self, key)
            if not np.isfinite(a).any():
                out[key] = float("nan")
                continue
            with np.errstate(invalid="ignore"), warnings.catch_warnings():
                warnings.simplefilter("ignore", RuntimeWarning)  # all-NaN stations
                out[key] = float(np.nanmax(np.sqrt(np.nanmean(a**2, 0))))
        return out


class WingDraw:
    """One Monte Carlo draw's analysis of a wing: filter at fixed cut-offs, spline surfaces
    and station angles of all frames at once (`wingdigitizer.analysis.batch`), as values
    whose moments the draws accumulate (sin and cos of the angles, camber).

    Built once per run (its per-run invariants: the columns, the filter's cut-offs, the
    batched geometry's set-up) and called on every draw ``X`` (F, N, 3) in the columns
    ``names``; picklable, so worker processes get it once.
    """

    def __init__(
        self, names, wing, *, fps: float, cutoff, max_gap: int = 3, convention: str = "matlab"
    ) -> None:
        from wingdigitizer.analysis.batch import BatchAngles
        from wingdigitizer.analysis.wing_frame import _WORLD_Z

        names = [str(n) for n in names]
        self.pnames = list(wing.all_points)
        self.cols = [names.index(n) for n in self.pnames]
        self.idx = {n: i for i, n in enumerate(self.pnames)}
        self.wing, self.fps, self.cutoff, self.max_gap = wing, float(fps), cutoff, int(max_gap)
        self.convention = convention
        self.vertical = _WORLD_Z if wing.vertical is None else np.asarray(wing.vertical, float)
        self.batch = BatchAngles(wing, self.pnames, self.vertical)

    @property
    def camber_at(self):
        """(F, K) int or None: where each draw reads its camber (`BatchAngles.camber_at`)."""
        return self.batch.camber_at

    @camber_at.setter
    def camber_at(self, value) -> None:
        self.batch.camber_at = value

    @property
    def camber_alt_at(self):
        """(F, K) int or None: where each draw reads the second extreme (`BatchAngles`)."""
        return self.batch.camber_alt_at

    @camber_alt_at.setter
    def camber_alt_at(self, value) -> None:
        self.batch.camber_alt_at = value

    def filtered(self, X: np.ndarray) -> np.ndarray:
        """The draw's filtered points (F, P, 3) in the columns `pnames`."""
        from wingdigitizer.analysis.filtering import filter_trajectories

        return filter_trajectories(
            np.asarray(X, float)[:, self.cols],
            self.fps,
            cutoff=self.cutoff,
            names=self.pnames,
            max_gap=self.max_gap,
            convention=self.convention,
        ).X

    def angles(self, Xf: np.ndarray) -> dict:
        """Station angles of filtered points ``Xf`` (F, P, 3) (`BatchAngles` output)."""
        from wingdigitizer.analysis.wing_frame import sagittal_normals

        sag, _ = sagittal_normals(self.wing, Xf, self.idx, self.vertical)
        return self.batch(Xf, sag)

    def __call__(self, X: np.ndarray) -> dict:
        r = self.angles(self.filtered(X))
        inc, tw = np.radians(r["incidence"]), np.radians(r["twist"])
        out = {
            "inc_sin": np.sin(inc),
            "inc_cos": np.cos(inc),
            "tw_sin": np.sin(tw),
            "tw_cos": np.cos(tw),
            "camber": r["camber"],
        }
        if "camber_local_rms" in r:  # the camber field's leave-one-out misfit (squared)
            out["camber_loo2"] = r["camber_local_rms"] ** 2
        if "camber_alt" in r:  # how far the first extreme stands above the second
            out["camber_gap"] = np.abs(r["camber"]) - np.abs(r["camber_alt"])
            out["camber_diff"] = r["camber"] - r["camber_alt"]
            out["camber_alt"] = r["camber_alt"]
        return out


class TemplateWingDraw(WingDraw):
    """`WingDraw` with the deformable template (``analyze --template``): each draw is
    filtered, the template fitted per frame (warm-started from the undisturbed data's fit,
    ``start``, so a frame takes a few iterations) and the angles measured on the model as
    `wingdigitizer.analysis.template_analysis` does for the data."""

    def __init__(
        self,
        names,
        wing,
        template,
        *,
        fps: float,
        cutoff,
        max_gap: int = 3,
        options=None,
        start=None,
        convention: str = "matlab",
    ) -> None:
        from wingdigitizer.analysis.template_analysis import template_columns
        from wingdigitizer.analysis.template_fit import TemplateModel

        super().__init__(
            names, wing, fps=fps, cutoff=cutoff, max_gap=max_gap, convention=convention
        )
        names = [str(n) for n in names]
        t_cols, _ = template_columns(template, names, wing)
        self.pnames += [names[c] for c in t_cols if names[c] not in self.pnames]
        self.cols = [names.index(n) for n in self.pnames]
        self.idx = {n: i for i, n in enumerate(self.pnames)}
        self.f_cols, self.o_cols = template_columns(template, self.pnames, wing)
        self.template, self.options = template, options
        self.model = TemplateModel(template, options)
        self.start = None if start is None else np.asarray(start, float)

    def angles(self, Xf: np.ndarray) -> dict:
        from wingdigitizer.analysis.angles import station_angles
        from wingdigitizer.analysis.template_analysis import template_surfaces
        from wingdigitizer.analysis.template_fit import fit_template_sequence
        from wingdigitizer.analysis.wing_frame import sagittal_normals

        sag, _ = sagittal_normals(self.wing, Xf, self.idx, self.vertical)
        fit = fit_template_sequence(
            self.template,
            Xf[:, self.f_cols],
            Xf[:, self.o_cols] if self.o_cols else None,
            options=self.options,
            start=self.start,
            model=self.model,
        )
        surfs = template_surfaces(fit, Xf[:, self.idx[self.wing.root]], self.wing, sag)
        F, K = Xf.shape[0], len(self.wing.stations)
        out = {k: np.full((F, K), np.nan) for k in ("incidence", "twist", "camber", "chord")}
        out["camber_alt"] = np.full((F, K), np.nan)
        out["camber_xi_index"] = np.full((F, K), -1)
        out["camber_alt_xi_index"] = np.full((F, K), -1)
        at, alt = self.camber_at, self.camber_alt_at
        for i, surf in enumerate(surfs):
            if isinstance(surf, str):
                continue
            a = station_angles(
                surf,
                self.wing.stations,
                self.vertical,
                self.wing.incidence,
                None if at is None else np.asarray(at)[i],
                None if alt is None else np.asarray(alt)[i],
            )
            for k in out:
                out[k][i] = a[k]
        return out


def filter_noise_share(cutoff_hz, fps: float, convention: str = "matlab") -> float:
    """The share of the filtered click noise's variance that the filter-error estimate of
    `systematic_errors` carries with it.

    That estimate puts back ``sum_k=1..3 (1 - H)^k y`` of the filtered points ``y = H (s + n)``:
    its noise part is ``G n`` with ``G = H (1 - H) (1 + (1 - H) + (1 - H)^2) = (1 - H)(1 - (1 -
    H)^3)``, ``H`` the two-pass response ``|h|^2``. An angle at a frame depends on the points of
    that frame only, so for noise white over frames the estimate's noise variance is the
    Monte Carlo's (``H n``) times ``q = int G^2 df / int H^2 df``, the same for every point
    filtered at one cut-off (0.08-0.12 for 40-200 Hz at 974 fps). The mean ``q`` over the
    finite entries of ``cutoff_hz`` (any shape, Hz; 0 if none).
    """
    from scipy import signal

    from wingdigitizer.analysis.filtering import butterworth_coefficients

    c = np.asarray(cutoff_hz, float).ravel()
    c = c[np.isfinite(c)]
    if not c.size:
        return 0.0
    fcs, counts = np.unique(np.round(c, 6), return_counts=True)
    qs = []
    for fc in fcs:
        b, a = butterworth_coefficients(float(fc), float(fps), convention)
        _, h = signal.freqz(b, a, worN=8192)
        H = np.abs(h) ** 2
        G = (1.0 - H) * (1.0 - (1.0 - H) ** 3)
        qs.append(float(np.sum(G**2) / np.sum(H**2)))
    return float(np.average(qs, weights=counts))


def systematic_errors(
    result, camber_loo2=None, noise_sd=None, gap_sd=None, diff_sd=None, alt_sd=None, base=None
) -> dict:
    """The errors a Monte Carlo of the click noise does not see, per frame and station (F, K):

    * ``filter_incidence``, ``filter_twist``, ``filter_camber``: the filter's distortion of the
      signal: with ``H`` the zero-phase filter (same cut-offs and convention) and ``y = H s``
      the filtered points, the signal it removed is ``(1 - H) s = sum_n>=1 (1 - H)^n y``;
      three terms of the series are added back to ``y`` and the angles measured again (exact
      to 1/8 where ``H >= 1/2``, the signal's band; where ``H`` is small ``y`` holds little and
      three terms cannot amplify its noise);
    * ``model_camber``: the smooth camber field's own error near each station: the RMS of
      its leave-one-out residuals (each interior point predicted by the fit without it,
      ``r_i / (1 - h_ii)``) within 0.1 of the span of the station, less what the points' own
      noise (their filtered error, normal component) puts into them (``sigma^2 / (1 - h_ii)``),
      over the local chord, in percentage points. Zero with
      the interpolating surface (it passes through the points) and without interior points.

    With ``camber_loo2`` (F, K), the Monte Carlo draws' mean squared leave-one-out misfit
    (`KinematicsErrors.camber_loo2`), the noise's share is measured instead: a draw adds
    the data's noise once more, so ``noise^2 = camber_loo2 - L^2`` and the model's
    ``L^2 - noise^2 = 2 L^2 - camber_loo2`` (``L`` the data's local misfit), averaged over
    the frames per station (one model SD per station).

    With ``noise_sd`` (``{"incidence": (F, K), "twist": ..., "camber": ...}``, the Monte Carlo
    SDs), the filter terms lose the click noise they carry (the draws cover it): its variance
    is ``q noise_sd^2`` (`filter_noise_share`), and each station's filter term is scaled by
    ``sqrt(max(0, sum_f (F^2 - q noise^2)) / sum_f F^2)`` over its frames (a per-frame
    difference is itself noisy, and clipping each at zero would inflate it).

    ``selection_camber``: the camber's error from picking the wrong one of two near-equal
    extremes (`selection_error`; ``gap_sd`` (F, K), `KinematicsErrors.camber_gap_sd`; zero
    without it).

    ``result`` is an `AnalysisResult` (spline path). ``base``, `systematic_base` of
    ``result`` (what needs no draws: the filtered signal's angles measured again), if
    computed before."""
    if base is None:
        base = systematic_base(result)
    out = {k: base[k] for k in ("filter_incidence", "filter_twist", "filter_camber")}
    if noise_sd is not None:
        q = base["q"]
        for k in ("incidence", "twist", "camber"):
            F2 = out[f"filter_{k}"] ** 2
            ok = np.isfinite(F2) & np.isfinite(noise_sd[k])
            num = np.sum(np.where(ok, F2 - q * np.asarray(noise_sd[k]) ** 2, 0.0), 0)
            den = np.sum(np.where(ok, F2, 0.0), 0)
            scale = np.sqrt(np.clip(num / np.where(den > 0, den, np.inf), 0.0, 1.0))
            out[f"filter_{k}"] = out[f"filter_{k}"] * scale[None]
    a = base["angles"]
    if result.wing.surface_model == "smooth":
        noise = base["noise"]
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            L2 = a["camber_local_rms"] ** 2
            if camber_loo2 is not None:
                # averaged over frames per station before the clip: each frame's difference
                # is noisy, and clipping noise at zero would inflate the estimate
                m2 = np.nanmean(
                    np.where(
                        np.isfinite(L2) & np.isfinite(camber_loo2), 2.0 * L2 - camber_loo2, np.nan
                    ),
                    0,
                )
                mm = np.broadcast_to(np.sqrt(np.clip(np.nan_to_num(m2), 0.0, None)), L2.shape)
            else:
                mm = np.sqrt(
                    np.clip(L2 - a["camber_loo_noise_gain"] * noise[:, None] ** 2, 0.0, None)
                )
            out["model_camber"] = np.nan_to_num(100.0 * mm / a["chord"])
    else:
        out["model_camber"] = np.zeros_like(result.camber)
    out["selection_camber"] = selection_error(a["camber"], a["camber_alt"], gap_sd, diff_sd, alt_sd)
    return out


def systematic_base(result) -> dict:
    """What `systematic_errors` of ``result`` needs that does not depend on the Monte Carlo
    (the heavy part, two batched analyses of the filtered points): the filter terms before
    the click noise is taken out, ``q`` (`filter_noise_share`), the filtered points' angles
    and their RMS error per frame. Computed once the analysis is done, before (or beside)
    the draws."""
    from wingdigitizer.analysis.angles import wrap_deg
    from wingdigitizer.analysis.batch import BatchAngles
    from wingdigitizer.analysis.filtering import filter_trajectories
    from wingdigitizer.analysis.wing_frame import sagittal_normals

    filt = result.filtered
    wing = result.wing
    names = list(result.point_names)
    idx = {n: i for i, n in enumerate(names)}

    def H(Y):
        return filter_trajectories(
            Y, result.fps, cutoff=filt.cutoff_hz, names=names, max_gap=0, convention=filt.convention
        ).X

    # the signal the filter removed, (1 - H) s = sum_n (1 - H)^n H s, from the filtered
    # points H s: three terms (exact where H >= 0.5 to 1/8, and they cannot blow up the
    # noise where H is small)
    term = filt.X - H(filt.X)
    removed = term.copy()
    for _ in range(2):
        term = term - H(term)
        removed += term
    again = filt.X + removed
    batch = BatchAngles(wing, names, result.vertical)
    sag2, _ = sagittal_normals(wing, again, idx, result.vertical)
    a2 = batch(again, sag2)
    out = {
        "filter_incidence": np.abs(wrap_deg(a2["incidence"] - result.incidence)),
        "filter_twist": np.abs(wrap_deg(a2["twist"] - result.twist)),
        "filter_camber": np.abs(a2["camber"] - result.camber),
        "q": filter_noise_share(filt.cutoff_hz, result.fps, filt.convention),
    }
    sag, _ = sagittal_normals(wing, filt.X, idx, result.vertical)
    out["angles"] = batch(filt.X, sag)
    if wing.surface_model == "smooth":
        inner = [idx[n] for v in wing.veins for n in v] + [idx[n] for n in wing.surface]
        err = filt.error_mm[:, inner] if inner else np.zeros((result.n_frames, 0))
        with np.errstate(invalid="ignore"), warnings.catch_warnings():
            warnings.simplefilter("ignore", RuntimeWarning)
            # the normal component of the points' RMS 3D error
            out["noise"] = np.nan_to_num(np.sqrt(np.nanmean(err**2, 1)) / np.sqrt(3.0))
    return out


def selection_error(camber, camber_alt, gap_sd, diff_sd=None, alt_sd=None) -> np.ndarray:
    """The camber's error from picking the wrong extreme, per frame and station (F, K), pp.

    A section's camber is its signed extreme ``c1``; where a second lobe ``c2``
    (`wingdigitizer.analysis.angles.camber_runner_up`) stands within the noise of it, the
    truth's extreme may be that one, and the camber is then off by ``c1 - c2``, which a
    Monte Carlo read at the data's extreme (the first-order spread) does not see. With
    ``gap_sd`` the draws' SD of ``|c1| - |c2|`` (both read where the data's are), the chance
    that the truth's order is the other is ``P = Phi(-(|c1| - |c2|) / gap_sd)`` and the term
    ``sqrt(P) |c1 - c2|`` (zero where there is no second lobe or no ``gap_sd``). The data's
    ``c1 - c2`` carries their noise, which the draws cover already: with ``diff_sd`` the
    draws' SD of ``c1 - c2``, the term is ``sqrt(P max(0, (c1 - c2)^2 - diff_sd^2))`` (where
    both lobes are noise, on a flat section, it vanishes). With ``alt_sd``, the draws' SD of
    ``c2``, a second lobe less than 2 SD from zero is taken for noise (a noisy profile's own
    local maximum, typically where the field is extrapolated near the trailing edge) and
    gets no term: the truth's extreme can be there only if the lobe is real."""
    from scipy.special import ndtr

    c1, c2 = np.asarray(camber, float), np.asarray(camber_alt, float)
    if gap_sd is None:
        return np.zeros_like(c1)
    g = np.asarray(gap_sd, float)
    with np.errstate(invalid="ignore", divide="ignore"):
        z = (np.abs(c1) - np.abs(c2)) / g
        p = np.where(g > 0, ndtr(-z), (z < 0).astype(float))
        d2 = (c1 - c2) ** 2
        if diff_sd is not None:
            d2 = np.clip(d2 - np.nan_to_num(np.asarray(diff_sd, float)) ** 2, 0.0, None)
        out = np.sqrt(p * d2)
        if alt_sd is not None:
            out = np.where(np.abs(c2) >= 2.0 * np.asarray(alt_sd, float), out, 0.0)
    return np.where(np.isfinite(out), out, 0.0)


def with_systematic(errors: KinematicsErrors, result, base=None) -> KinematicsErrors:
    """``errors`` (the Monte Carlo's) with the `systematic_errors` of ``result`` added in
    quadrature; `KinematicsErrors.components` keeps each part. ``base``: `systematic_base`
    of ``result``, if computed before."""
    import dataclasses

    sy = systematic_errors(
        result,
        errors.camber_loo2,
        {"incidence": errors.incidence_sd, "twist": errors.twist_sd, "camber": errors.camber_sd},
        errors.camber_gap_sd,
        errors.camber_diff_sd,
        errors.camber_alt_sd,
        base=base,
    )
    comp = {
        "noise_incidence": errors.incidence_sd,
        "noise_twist": errors.twist_sd,
        "noise_camber": errors.camber_sd,
        **sy,
        "model_incidence": np.zeros_like(errors.incidence_sd),
        "model_twist": np.zeros_like(errors.twist_sd),
        "selection_incidence": np.zeros_like(errors.incidence_sd),
        "selection_twist": np.zeros_like(errors.twist_sd),
    }
    total = {
        k: np.sqrt(
            comp[f"noise_{k}"] ** 2
            + np.nan_to_num(comp[f"filter_{k}"]) ** 2
            + comp[f"model_{k}"] ** 2
            + comp[f"selection_{k}"] ** 2
        )
        for k in ("incidence", "twist", "camber")
    }
    return dataclasses.replace(
        errors,
        incidence_sd=total["incidence"],
        twist_sd=total["twist"],
        camber_sd=total["camber"],
        components=comp,
    )


def _circular_sd(mean_sin: np.ndarray, mean_cos: np.ndarray, n: int) -> np.ndarray:
    R = np.clip(np.hypot(mean_sin, mean_cos), 1e-300, 1.0)
    return np.degrees(np.sqrt(-2.0 * np.log(R) * n / max(n - 1, 1)))


def monte_carlo_kinematics(
    rig: CameraRig,
    X: np.ndarray,
    visible: np.ndarray,
    names,
    wing,
    *,
    fps: float,
    sigma_px: float,
    cutoff,
    n_draws: int = 100,
    max_gap: int = 3,
    seed: int = 0,
    workers: int | None = None,
    template=None,
    template_options=None,
    template_start=None,
    convention: str = "matlab",
    progress: Callable[[float, str], None] | None = None,
    cancel: Callable[[], bool] | None = None,
) -> KinematicsErrors:
    """Standard deviations of incidence, twist and camber by Monte Carlo (seed 3.2.3).

    Every draw reprojects the data's points into the cameras that saw them, adds noise of
    ``sigma_px`` (e.g. `data_noise_px` of the data's RPEs), triangulates again and runs the
    analysis (filter at the data's cut-offs, surface, angles) on it; draws run in
    processes (`monte_carlo`) and are seeded by ``(seed, draw)``. A draw reads its camber
    at the chordwise place of the data's own extreme (smooth field, interpolating surface
    and template alike) (`BatchAngles.camber_at`), the first-order spread of a maximum: a draw's points
    carry the data's noise once more, and re-searching the extreme in each draw over-reads
    the spread wherever the noise gain is high (issue 23, docs/analysis.md).

    Parameters
    ----------
    rig : CameraRig
    X : ndarray (F, N, 3), mm
        The reconstructed (unfiltered) points of the data set.
    visible : ndarray (n_cameras, F, N), bool
        Which cameras saw each point in each frame.
    names : sequence of str (N,)
    wing : WingDefinition
    fps : float
    cutoff : float, ndarray or "auto"
        The filter cut-off of every draw: pass the data's (``result.filtered.cutoff_hz``) so
        each draw is filtered as the data were (and quickly).
    template, template_options : optional
        Fit this deformable template in every draw (`TemplateWingDraw`) instead of the
        spline surfaces; ``template_start`` (F, n_ctrl, 3), the data's fitted control points
        (``result.template_fit.ctrl``), warm-starts each frame. About 10-15 ms per frame
        and draw (docs/analysis.md).
    """
    kd = kinematics_draws(
        rig,
        X,
        visible,
        names,
        wing,
        fps=fps,
        sigma_px=sigma_px,
        cutoff=cutoff,
        n_draws=n_draws,
        max_gap=max_gap,
        seed=seed,
        template=template,
        template_options=template_options,
        template_start=template_start,
        convention=convention,
    )
    return kd.run_all(workers=workers, progress=progress, cancel=cancel)


@dataclass(frozen=True)
class KinematicsDraws:
    """Everything the draws of `monte_carlo_kinematics` need, and nothing of the analysis
    besides (`kinematics_draws`): the draw's analysis (`WingDraw`, reading its camber where
    the data's extremes are), the rig, the data's points and visibility, the noise, the seed.
    A few MB for 1,000 frames (the points), picklable: a cluster ships it to the workers
    that run the draws (`run`), and `errors` adds up their outputs in draw order."""

    draw: WingDraw
    rig: CameraRig
    X: np.ndarray
    visible: np.ndarray
    sigma_px: float
    n_draws: int
    seed: int

    def run(self, start: int, count: int) -> list[dict]:
        """The outputs of draws ``start`` .. ``start + count - 1`` (`monte_carlo_draws`)."""
        return monte_carlo_draws(
            self.draw, self.rig, self.X, self.visible, self.sigma_px, start, count, seed=self.seed
        )

    def run_all(
        self,
        *,
        workers: int | None = None,
        progress: Callable[[float, str], None] | None = None,
        cancel: Callable[[], bool] | None = None,
    ) -> KinematicsErrors:
        """All the draws in ``workers`` processes (`monte_carlo`), as `KinematicsErrors`:
        the same, to the last bit, as `run` in any pieces given to `errors` in draw order."""
        mc = monte_carlo(
            self.draw,
            self.rig,
            self.X,
            self.visible,
            self.sigma_px,
            self.n_draws,
            seed=self.seed,
            workers=workers,
            progress=progress,
            cancel=cancel,
        )
        return kinematics_errors(mc)

    def chunks(self, size: int = 1) -> list[tuple[int, int]]:
        """``(start, count)`` pieces of ``size`` draws covering the run, in draw order."""
        size = max(1, int(size))
        return [(a, min(size, self.n_draws - a)) for a in range(0, self.n_draws, size)]

    def errors(self, outputs) -> KinematicsErrors:
        """The `KinematicsErrors` of all the draws' outputs, which come in draw order
        (`monte_carlo_result`: the same to the last bit as `monte_carlo_kinematics`)."""
        return kinematics_errors(
            monte_carlo_result(outputs, sigma_px=self.sigma_px, seed=self.seed)
        )


def kinematics_draws(
    rig: CameraRig,
    X: np.ndarray,
    visible: np.ndarray,
    names,
    wing,
    *,
    fps: float,
    sigma_px: float,
    cutoff,
    n_draws: int = 100,
    max_gap: int = 3,
    seed: int = 0,
    template=None,
    template_options=None,
    template_start=None,
    convention: str = "matlab",
) -> KinematicsDraws:
    """The draws of `monte_carlo_kinematics` (same arguments), ready to run: the draw's
    analysis built and told where the data's camber extremes are (one analysis of the data
    by the draws' own path)."""
    X = np.asarray(X, float)
    if X.ndim != 3 or X.shape[-1] != 3:
        raise InputError(f"points must have shape (frames, points, 3), got {X.shape}")
    F, N, _ = X.shape
    vis = np.asarray(visible, bool)
    if vis.shape != (rig.n_cameras, F, N):
        raise InputError(f"visibility must have shape ({rig.n_cameras}, {F}, {N}), got {vis.shape}")
    if int(n_draws) < 2:
        raise InputError(f"a Monte Carlo error needs at least 2 draws, got {n_draws}")
    if not np.isfinite(sigma_px) or sigma_px <= 0:
        raise InputError(f"the noise must be a positive number of px, got {sigma_px}")
    fn: WingDraw
    if template is None:
        fn = WingDraw(names, wing, fps=fps, cutoff=cutoff, max_gap=max_gap, convention=convention)
    else:
        fn = TemplateWingDraw(
            names,
            wing,
            template,
            fps=fps,
            cutoff=cutoff,
            max_gap=max_gap,
            options=template_options,
            start=template_start,
            convention=convention,
        )
    # every draw reads its camber where the data's section is most cambered: the
    # first-order spread of a maximum (envelope theorem). Re-searching the extreme in
    # each draw, around points that are already noisy, over-reads the spread where the
    # camber noise gain is high (docs/analysis.md, "What the SDs cover"). The same for the
    # smooth field, the interpolating surface and the template.
    own = fn.angles(fn.filtered(X))
    fn.camber_at = own["camber_xi_index"]
    fn.camber_alt_at = own["camber_alt_xi_index"]
    return KinematicsDraws(fn, rig, X, vis, float(sigma_px), int(n_draws), int(seed))


def kinematics_errors(mc: MonteCarloResult) -> KinematicsErrors:
    """`KinematicsErrors` from the moments of the draws of a `WingDraw` (circular SDs of
    the angles, the camber's SD, the terms `with_systematic` uses)."""
    m, n = mc.mean, mc.n_draws
    return KinematicsErrors(
        n_draws=n,
        sigma_px=float(mc.sigma_px),
        incidence_sd=_circular_sd(m["inc_sin"], m["inc_cos"], n),
        twist_sd=_circular_sd(m["tw_sin"], m["tw_cos"], n),
        camber_sd=mc.sd["camber"],
        seed=int(mc.seed),
        camber_loo2=m.get("camber_loo2"),
        camber_gap_sd=mc.sd.get("camber_gap"),
        camber_diff_sd=mc.sd.get("camber_diff"),
        camber_alt_sd=mc.sd.get("camber_alt"),
    )


# ================================================= analytic (linearised) propagation
def _filter_operator(n: int, b: np.ndarray, a: np.ndarray) -> np.ndarray:
    """The matrix (n, n) of `filtfilt_runs`' forwards-backwards filter on a run of n samples
    (scipy's filtfilt with its default odd padding is linear: filter the identity)."""
    from scipy import signal

    return signal.filtfilt(b, a, np.eye(n), axis=0)


def filtered_covariance(
    cov: np.ndarray,
    raw: np.ndarray,
    cutoff: np.ndarray,
    fps: float,
    *,
    max_gap: int = 3,
    min_run: int | None = None,
    convention: str = "matlab",
) -> np.ndarray:
    """Covariances (F, P, 3, 3) of filtered points from those of the raw points (F, P, 3, 3).

    Exactly as `filter_trajectories` filters (per point and axis cut-offs ``cutoff`` (P, 3),
    each run on its own, runs shorter than ``min_run`` left raw), for errors independent from
    frame to frame: ``cov_f[t]_ab = sum_s W_a[t, s] W_b[t, s] cov[s]_ab`` with ``W`` the
    filter's matrix on the run. A sample filled across a short gap is given the covariance
    of the worse of its neighbours (the cubic interpolation's own weights are not carried).
    Runs longer than 1,500 frames are done in overlapping windows (exact to the impulse
    response's truncation, 1e-9).
    """
    from wingdigitizer.analysis.filtering import (
        _PADLEN,
        _impulse_response,
        butterworth_coefficients,
        runs,
    )

    cov = np.asarray(cov, float)
    F, P = cov.shape[:2]
    min_run = _PADLEN + 1 if min_run is None else max(int(min_run), _PADLEN + 1)
    out = np.full(cov.shape, np.nan)
    ops: dict[tuple[float, int], np.ndarray] = {}
    for j in range(P):
        ok = np.asarray(np.isfinite(raw[:, j]).all(-1) & np.isfinite(cov[:, j]).all((-1, -2)))
        c = np.where(ok[:, None, None], cov[:, j], np.nan)
        # short gaps: the worse neighbour's covariance
        r = runs(ok)
        for (_, stop), (start, _) in zip(r[:-1], r[1:], strict=True):
            if 0 < start - stop <= max_gap:
                worst = max((stop - 1, start), key=lambda i: np.trace(c[i]))
                c[stop:start] = c[worst]
        fin = np.asarray(np.isfinite(c).all((-1, -2)))
        cj = [float(x) for x in cutoff[j]]
        for s0, e0 in runs(fin):
            n = e0 - s0
            block = c[s0:e0]  # (n, 3, 3)
            if n < min_run or not np.isfinite(cutoff[j]).any():
                out[s0:e0, j] = block
                continue
            coefs = [
                None if not np.isfinite(fc) else butterworth_coefficients(fc, fps, convention)
                for fc in cj
            ]
            if n <= _MAX_OPERATOR:
                out[s0:e0, j] = _run_covariance(block, coefs, cj, ops)
                continue
            # A long run in overlapping windows: an output sample depends on the inputs (and
            # the run's ends) within the impulse response's reach only, so a window's samples
            # farther than that from its cut ends are exact.
            reach = max(len(_impulse_response(*bc)) for bc in coefs if bc is not None)
            margin = reach + _PADLEN
            size = max(_MAX_OPERATOR, 4 * margin)
            res = np.empty_like(block)
            a0 = 0
            while True:
                a1 = min(n, a0 + size)
                rc = _run_covariance(block[a0:a1], coefs, cj, ops)
                lo = 0 if a0 == 0 else margin
                hi = a1 - a0 if a1 == n else a1 - a0 - margin
                res[a0 + lo : a0 + hi] = rc[lo:hi]
                if a1 == n:
                    break
                a0 = a0 + hi - margin
            out[s0:e0, j] = res
    return out


_MAX_OPERATOR = 1500  # longest run whose filter matrix is built whole (18 MB)


def _run_covariance(block: np.ndarray, coefs, cutoffs, ops: dict) -> np.ndarray:
    """``sum_s W_a[t, s] W_b[t, s] block[s]_ab`` on one run (n, 3, 3); ``coefs`` per axis
    ``(b, a)`` or None (unfiltered)."""
    n = len(block)
    W: list[np.ndarray | None] = []
    for fc, bc in zip(cutoffs, coefs, strict=True):
        if bc is None:
            W.append(None)
            continue
        key = (fc, n)
        if key not in ops:
            if len(ops) > 6:
                ops.clear()
            ops[key] = _filter_operator(n, *bc)
        W.append(ops[key])
    res = np.empty_like(block)
    Ws = [np.eye(n) if w is None else w for w in W]
    for ax in range(3):
        for bx in range(ax, 3):
            wa, wb = Ws[ax], Ws[bx]
            res[:, ax, bx] = res[:, bx, ax] = (wa * wb) @ block[:, ax, bx]
    return res


_JAC: dict = {}


def _jac_init(draw, Xf, base, h, cov) -> None:
    _JAC.update(draw=draw, Xf=Xf, base=base, h=h, cov=cov)


def _jac_run(points) -> dict:
    """Variance contributions (F, K) of the angles from the points ``points``: their
    Jacobians by forward differences, times their filtered covariances."""
    from wingdigitizer.analysis.angles import wrap_deg

    draw, Xf, base, h, C = _JAC["draw"], _JAC["Xf"], _JAC["base"], _JAC["h"], _JAC["cov"]
    F, P, _ = Xf.shape
    K = base["incidence"].shape[1]
    n = 3 * len(points)
    Xs = np.repeat(Xf[None], n, 0)  # (n, F, P, 3)
    for i, p in enumerate(points):
        for a in range(3):
            Xs[3 * i + a, :, p, a] += h
    o = draw.angles(Xs.reshape(-1, P, 3))
    out = {}
    for k in ("incidence", "twist", "camber"):
        d = o[k].reshape(len(points), 3, F, K) - base[k][None, None]
        J = (d if k == "camber" else wrap_deg(d)) / h  # (points, axis, F, K)
        out[k] = np.einsum("pafk,fpab,pbfk->fk", J, C[:, points], J, optimize=True)
    return out


def analytic_kinematics_sd(
    rig: CameraRig,
    X: np.ndarray,
    visible: np.ndarray,
    names,
    wing,
    *,
    fps: float,
    sigma_px: float,
    cutoff,
    max_gap: int = 3,
    step_mm: float = 1e-4,
    workers: int | None = 1,
    convention: str = "matlab",
    cancel: Callable[[], bool] | None = None,
) -> dict:
    """Standard deviations of incidence, twist and camber by linearisation (no draws).

    The covariance of every reconstructed point that `CameraRig.reconstruct` gives for image
    noise ``sigma_px`` (at the point's own reprojections, in the cameras that saw it) is
    carried through the filter exactly (`filtered_covariance`) and then through the surface
    and angles by their Jacobian with respect to each filtered point, by forward differences
    of ``step_mm`` over the batched surfaces (`wingdigitizer.analysis.batch`; one pass per
    point coordinate, all frames at once). Points are independent of each other, so the
    variance of an angle is ``sum_p J_p cov_p J_p^T``. The 3 x points passes split over
    ``workers`` processes (default 1: this process).

    Returns ``{"incidence_sd", "twist_sd", "camber_sd"}`` (F, K) (deg, deg, pp) and
    ``"filtered_cov"`` (F, P, 3, 3) mm^2 of the wing's points (`WingDraw.pnames`).
    """
    from wingdigitizer.analysis.filtering import filter_trajectories

    X = np.asarray(X, float)
    F = X.shape[0]
    draw = WingDraw(names, wing, fps=fps, cutoff=cutoff, max_gap=max_gap, convention=convention)
    cols = draw.cols
    Xr = X[:, cols]
    P = Xr.shape[1]
    vis = np.asarray(visible, bool)[:, :, cols]
    uv = reprojections(rig, Xr.reshape(-1, 3), vis.reshape(rig.n_cameras, -1))
    ok = np.isfinite(uv).all(-1).sum(0) >= 2
    cov_raw = np.full((F * P, 3, 3), np.nan)
    if ok.any():
        cov_raw[ok] = rig.reconstruct(uv[:, ok], sigma=float(sigma_px)).covariance
    cov_raw = cov_raw.reshape(F, P, 3, 3)
    filt = filter_trajectories(
        Xr, draw.fps, cutoff=cutoff, names=draw.pnames, max_gap=max_gap, convention=convention
    )
    cut = filt.cutoff_hz
    cov_f = filtered_covariance(cov_raw, Xr, cut, draw.fps, max_gap=max_gap, convention=convention)
    Xf = filt.X
    base = draw.angles(Xf)
    K = base["incidence"].shape[1]
    var = {k: np.zeros((F, K)) for k in ("incidence", "twist", "camber")}
    h = float(step_mm)
    # Each point's three coordinates perturbed in all frames, stacked as extra frames into one
    # batched call (about 1,500 frames or one point a call, which keeps the arrays in cache);
    # a call returns the point's variance contributions. Calls go to ``workers`` processes.
    per_chunk = max(1, 1500 // max(3 * F, 1))
    chunks = [list(range(c0, min(P, c0 + per_chunk))) for c0 in range(0, P, per_chunk)]
    if workers is None:
        workers = 1
    workers = max(1, min(int(workers), len(chunks)))
    C = np.nan_to_num(cov_f)  # an unreconstructed point does not move anything

    def add(res) -> None:
        for k in var:
            var[k] += res[k]

    if workers == 1:
        _jac_init(draw, Xf, base, h, C)
        try:
            for ch in chunks:
                check_cancel(cancel)
                add(_jac_run(ch))
        finally:
            _JAC.clear()
    else:
        import concurrent.futures as cf

        from wingdigitizer.parallel import pool_context

        with cf.ProcessPoolExecutor(
            workers,
            mp_context=pool_context(),
            initializer=_jac_init,
            initargs=(draw, Xf, base, h, C),
        ) as pool:
            futures = [pool.submit(_jac_run, ch) for ch in chunks]
            try:
                for fut in cf.as_completed(futures):
                    add(fut.result())
                    check_cancel(cancel)
            except BaseException:
                for f in futures:
                    f.cancel()
                raise
    out = {
        f"{k}_sd": np.where(np.isfinite(base[k]), np.sqrt(np.clip(v, 0, None)), np.nan)
        for k, v in var.items()
    }
    out["filtered_cov"] = cov_f
    return out
