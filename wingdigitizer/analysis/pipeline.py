"""From reconstructed 3D points to wing kinematics: filter, fit surfaces, measure angles.

`analyze_points` runs the whole analysis on arrays (the tests and scripts call it with
known points); `analyze_project` takes a project file or an open `Session`, reconstructs
any out-of-date frames in memory and calls it. Neither writes anything: the project is
never changed (files are written by `wingdigitizer.analysis.export`).

Steps: (1) zero-phase Butterworth filtering with a fixed or automatic cut-off
(`wingdigitizer.analysis.filtering`); (2) per frame, the wing's surface
(`wingdigitizer.analysis.surface.fit_wing_surface`); frames without enough points are
skipped and the reason kept; (3) incidence, twist and camber at the definition's stations
(`wingdigitizer.analysis.angles`); (4) stroke reversals and ``t_hat`` from the long axis.

Meshes are not stored: `AnalysisResult.mesh` builds a frame's 100 x 100 mesh on demand
from its fitted surface (~0.3 ms), so 1,000 frames cost a few MB instead of 240 MB; the
results file stores them as float32.
"""

from __future__ import annotations

import hashlib
import os
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np

from wingdigitizer.analysis.angles import (
    CAMBER_MAX_GAIN,
    StrokeTiming,
    station_angles,
    stroke_timing,
    surface_incidence,
)
from wingdigitizer.analysis.filtering import FilterResult, filter_trajectories
from wingdigitizer.analysis.surface import WingSurface, fit_wing_surface
from wingdigitizer.analysis.wing_frame import _WORLD_Z, sagittal_normals
from wingdigitizer.analysis.wing_frame import frame_points as _frame_points
from wingdigitizer.analysis.wingdef import WingDefinition
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)

if TYPE_CHECKING:
    from wingdigitizer.analysis.montecarlo import KinematicsDraws

__all__ = [
    "AnalysisResult",
    "analyze_points",
    "analyze_project",
    "PreparedAnalysis",
    "prepare_analysis",
    "monte_carlo_errors",
    "complete_analysis",
    "finish_analysis",
    "calibration_hash",
    "calibration_in_camera_frame",
    "sagittal_normals",
]


def calibration_in_camera_frame(rig) -> bool:
    """True if the rig's world frame is camera 1's (its centre at the origin, unrotated)."""
    if rig is None or not rig.cameras:
        return False
    c = rig.cameras[0]
    return bool(
        np.allclose(c.rotation, 0.0, atol=1e-9)
        and np.allclose(c.perspective_centre, 0.0, atol=1e-9)
    )


def calibration_hash(rig) -> str | None:
    """SHA-256 of the rig's calibration JSON text (as `wingdigitizer.save_calibration` writes
    it, without the report), or None without a rig."""
    if rig is None:
        return None
    from wingdigitizer.io.calibration import dumps

    return hashlib.sha256(dumps(rig).encode("utf-8")).hexdigest()


@dataclass(frozen=True)
class AnalysisResult:
    """Everything the analysis measured for one wing (``F`` frames, ``P`` points, ``K``
    stations).

    Attributes
    ----------
    wing : WingDefinition
    point_names : tuple of str (P,)
        The wing's points, then the body's.
    fps : float
    frames : ndarray (F,) int
    time_s : ndarray (F,)
    raw : ndarray (F, P, 3), mm
    filtered : FilterResult
    stations : ndarray (K,)
    incidence, twist : ndarray (F, K), deg
    camber : ndarray (F, K), percent of the chord, dorsal +
        NaN where not determined (`camber_gain` above `CAMBER_MAX_GAIN`).
    chord : ndarray (F, K), mm
    valid : ndarray (F,) bool
        Frames measured (not skipped).
    skipped : dict of int -> str
        Why each skipped frame was skipped.
    surfaces : list of WingSurface or None (F,)
    timing : StrokeTiming
    vertical : ndarray (3,)
    warnings : list of str
    parameters : dict
        Everything the analysis was run with (JSON-ready).
    calibration_sha256 : str or None
    source : str or None
        The project file analysed.
    elapsed_s : float
    raw_error_mm : ndarray (F, P) or None
        RMS 3D error estimates before filtering (from the reconstruction).
    errors : MonteCarloResult or None
        Monte Carlo standard deviations (`wingdigitizer.analysis.montecarlo`), if run.
    camber_gain : ndarray (F, K) or None
        Noise gain of the camber (mm of camber SD per mm of point error,
        `WingSurface.camber_and_gain`); NaN where no camber field was fitted.
    body : BodyKinematics or None
        Body pitch, yaw, bank and axes per frame (`wingdigitizer.analysis.body`), when the
        wing definition's ``body`` is the three-point mapping.
    wing_angles : dict or None
        The wing's ``stroke_deg``, ``deviation_deg``, ``pitch_deg`` (F,) in the body frame
        (`wingdigitizer.analysis.body.wing_body_angles`), with a body.
    template_fit : TemplateFit or None
        The fitted template, when the analysis was run with one (``parameters["method"]``
        is then ``"template"``, else ``"spline"``).
    """

    wing: WingDefinition
    point_names: tuple[str, ...]
    fps: float
    frames: np.ndarray
    time_s: np.ndarray
    raw: np.ndarray
    filtered: FilterResult
    stations: np.ndarray
    incidence: np.ndarray
    twist: np.ndarray
    camber: np.ndarray
    chord: np.ndarray
    valid: np.ndarray
    skipped: dict
    surfaces: list | LazySurfaces
    timing: StrokeTiming
    vertical: np.ndarray
    warnings: list = field(default_factory=list)
    parameters: dict = field(default_factory=dict)
    calibration_sha256: str | None = None
    source: str | None = None
    elapsed_s: float = 0.0
    raw_error_mm: np.ndarray | None = None
    errors: object | None = None
    template_fit: object | None = None
    camber_gain: np.ndarray | None = None
    body: object | None = None
    wing_angles: dict | None = None

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    @property
    def method(self) -> str:
        """``"template"`` or ``"spline"``: where surfaces and angles come from."""
        return str(self.parameters.get("method", "spline"))

    @property
    def n_span(self) -> int:
        return int(self.parameters.get("n_span", 100))

    @property
    def n_chord(self) -> int:
        return int(self.parameters.get("n_chord", 100))

    @property
    def t_hat(self) -> np.ndarray:
        return self.timing.t_hat

    def mesh(self, i: int) -> np.ndarray | None:
        """The mesh (n_span, n_chord, 3) mm of frame index ``i``, or None if it was skipped."""
        s = self.surfaces[i]
        return None if s is None else s.mesh(self.n_span, self.n_chord)

    def mesh_stations(self, i: int) -> np.ndarray | None:
        """Stations (n_span,) of the rows of `mesh` ``(i)``."""
        s = self.surfaces[i]
        return None if s is None else s.mesh_stations(self.n_span)

    def mesh_incidence(self, i: int) -> np.ndarray | None:
        """Incidence (n_span,) deg of each mesh row of frame index ``i`` (for colouring)."""
        s = self.surfaces[i]
        if s is None:
            return None
        sec = s.sections(s.mesh_stations(self.n_span))
        inc = surface_incidence(s, sec["d"], self.vertical, self.wing.incidence)
        bad = ~np.isfinite(inc)
        if bad.any() and not bad.all():  # the tip row (zero chord) takes its neighbour's
            k = np.arange(len(inc))
            inc[bad] = np.interp(k[bad], k[~bad], inc[~bad])
        return inc

    def cutoff_summary(self) -> str:
        """One line: the cut-offs used (range over points), and how they were chosen."""
        c = self.filtered.cutoff_hz
        c = c[np.isfinite(c)]
        if not len(c):
            return "no filtering"
        how = "fixed" if self.filtered.mode == "fixed" else f"automatic per {self.filtered.mode}"
        if np.ptp(c) < 1e-9:
            return f"{c[0]:.1f} Hz ({how})"
        return f"{c.min():.1f}-{c.max():.1f} Hz, median {np.median(c):.1f} Hz ({how})"


def _skip_reason(wing: WingDefinition, pts: dict) -> str | None:
    if not np.isfinite(pts["root"]).all():
        return f"root {wing.root!r} not reconstructed"
    if not np.isfinite(pts["tip"]).all():
        return f"tip {wing.tip!r} not reconstructed"
    for key in ("leading_edge", "trailing_edge"):
        if not np.isfinite(pts[key]).all(1).any():
            return f"no {key.replace('_', ' ')} point reconstructed (besides the tip)"
    return None


class LazySurfaces:
    """The per-frame `WingSurface` of every measured frame, fitted when first asked for
    (the angles come from the batched path, `wingdigitizer.analysis.batch`; a mesh needs the
    surface object). A sequence of WingSurface or None (skipped frames)."""

    def __init__(
        self, wing: WingDefinition, idx: dict, X: np.ndarray, sag: np.ndarray, valid: np.ndarray
    ) -> None:
        self.wing, self.idx, self.X, self.sag, self.valid = wing, idx, X, sag, valid
        self._cache: dict[int, WingSurface | None] = {}

    def __len__(self) -> int:
        return len(self.valid)

    def __getitem__(self, i: int):
        i = int(i)
        if i < 0:
            i += len(self)
        if not 0 <= i < len(self):
            raise IndexError(i)
        if i not in self._cache:
            surf = None
            if self.valid[i]:
                pts = _frame_points(self.wing, self.idx, self.X[i])
                fitted = fit_wing_surface(
                    **pts,
                    side=self.wing.side,
                    chordlines=self.wing.chordlines,
                    sagittal_normal=self.sag[i],
                    model=self.wing.surface_model,
                )
                surf = fitted if isinstance(fitted, WingSurface) else None
            self._cache[i] = surf
        return self._cache[i]

    def __iter__(self):
        return (self[i] for i in range(len(self)))


def _timing_vectors(wing: WingDefinition, idx: dict, X: np.ndarray, body_axes):
    """``(vector, forward)`` for `stroke_timing`: the timing wing's root-to-tip vectors (F, 3)
    (the definition's ``t_hat_from`` wing, else this one), and the body's forward axis (F, 3)
    or None."""
    src = wing.t_hat_from or {"root": wing.root, "tip": wing.tip}
    v = X[:, idx[src["tip"]]] - X[:, idx[src["root"]]]
    if body_axes is None:
        n = np.linalg.norm(v, axis=1, keepdims=True)
        with np.errstate(invalid="ignore", divide="ignore"):
            return v / n, None
    return v, body_axes[:, 0]


def analyze_points(
    names,
    X,
    wing: WingDefinition,
    *,
    fps: float,
    error_mm=None,
    frames=None,
    rig=None,
    cutoff: float | str = "auto",
    cutoff_mode: str = "wing",
    max_gap: int = 3,
    min_run: int | None = None,
    cutoff_convention: str = "matlab",
    n_span: int = 100,
    n_chord: int = 100,
    source: str | None = None,
    template=None,
    template_options=None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> AnalysisResult:
    """Analyse one wing from 3D point trajectories.

    Parameters
    ----------
    names : sequence of str (N,)
        Point names of the columns of ``X``.
    X : ndarray (F, N, 3), mm
        Reconstructed (unfiltered) positions, NaN where not reconstructed.
    wing : WingDefinition
    fps : float
        Frames per second.
    error_mm : ndarray (F, N), optional
        RMS 3D error estimates (propagated through the filter).
    frames : ndarray (F,), optional
        Frame numbers (default 0..F-1).
    rig : CameraRig, optional
        The calibration (for its hash and the world-frame check).
    cutoff : float or "auto"
        Filter cut-off, Hz, or "auto" (residual whiteness).
    cutoff_mode : {"wing", "point", "axis"}
        Granularity of the automatic cut-off: one for the wing (all its points and the body's
        over the sequence; the default, as the paper chose one per species), per point, or
        per point and axis.
    cutoff_convention : {"matlab", "two-pass"}
        How the cut-off becomes a filter (`wingdigitizer.analysis.filtering`).
    max_gap : int
        Longest gap (frames) filled by cubic interpolation.
    n_span, n_chord : int
        Mesh size.
    template : WingTemplate, optional
        Fit this deformable template per frame (to the filtered features and the wing's
        edge points) and take meshes and angles from it
        (`wingdigitizer.analysis.template_analysis`) instead of the spline surfaces.
    template_options : TemplateFitOptions, optional

    Returns
    -------
    AnalysisResult

    Raises
    ------
    InputError
        If the wing names points that are not in ``names``, if root or tip have no 3D
        position at all, or if no frame can be measured.
    """
    t0 = time.perf_counter()
    names = [str(n) for n in names]
    X = np.asarray(X, float)
    if X.ndim != 3 or X.shape[1] != len(names) or X.shape[2] != 3:
        raise InputError(f"points must have shape (frames, {len(names)}, 3), got {X.shape}")
    if not (fps and np.isfinite(fps) and fps > 0):
        raise InputError(
            "the frame rate is not set (the project has no fps); set it in the "
            "project before analysing",
            path=source,
        )
    wing.check_points(names, where=f"the project{f' {source}' if source else ''}")
    if n_span < 2 or n_chord < 2:
        raise InputError(f"mesh size must be at least 2 x 2, got {n_span} x {n_chord}")
    warnings: list[str] = []
    pnames = list(wing.all_points)
    if template is not None:
        from wingdigitizer.analysis.template_analysis import template_columns

        t_cols, _ = template_columns(template, names, wing)  # raises if features are missing
        pnames += [names[c] for c in t_cols if names[c] not in pnames]
    cols = [names.index(n) for n in pnames]
    raw = X[:, cols]
    F = raw.shape[0]
    frames = np.arange(F) if frames is None else np.asarray(frames, int)
    err = None if error_mm is None else np.asarray(error_mm, float)[:, cols]
    for key in ("root", "tip"):
        n = getattr(wing, key)
        if not np.isfinite(raw[:, pnames.index(n)]).all(-1).any():
            raise InputError(
                f"wing {wing.name!r}: the {key} point {n!r} has no 3D position in "
                "any frame (digitize it in at least two cameras)",
                path=source,
            )
    vertical = _WORLD_Z if wing.vertical is None else np.asarray(wing.vertical, float)
    if wing.vertical is None and calibration_in_camera_frame(rig):
        warnings.append(
            "the calibration's world frame is camera 1's own (camera 1 at the origin, "
            "unrotated), and the wing definition gives no 'vertical': world +z is then camera "
            "1's viewing direction, so 'horizontal' means camera 1's image plane. Give "
            "'vertical' (a 3-vector in the calibration's frame) in the wing file, or calibrate "
            "with a world frame (a level target defines z up)"
        )
    report_progress(progress, 0.0, "filtering")
    filt = filter_trajectories(
        raw,
        fps,
        cutoff=cutoff,
        mode=cutoff_mode,
        names=pnames,
        error_mm=err,
        max_gap=max_gap,
        min_run=min_run,
        convention=cutoff_convention,
        progress=(None if progress is None else lambda f, m: progress(0.3 * f, m)),
        cancel=cancel,
    )
    warnings += filt.warnings
    idx = {n: i for i, n in enumerate(pnames)}
    sag, sag_warn = sagittal_normals(wing, filt.X, idx, vertical)
    warnings += sag_warn
    K = len(wing.stations)
    stations = np.asarray(wing.stations, float)
    inc = np.full((F, K), np.nan)
    twist = np.full((F, K), np.nan)
    camber = np.full((F, K), np.nan)
    chord = np.full((F, K), np.nan)
    gain = np.full((F, K), np.nan)
    chord_d = np.full((F, K, 3), np.nan)
    valid = np.zeros(F, bool)
    skipped: dict[int, str] = {}
    surfaces: list[WingSurface | None] | LazySurfaces = []
    t_list: list[WingSurface | None] = [None] * F  # the template's
    t_surfaces = t_fit = None
    if template is not None:
        from wingdigitizer.analysis.template import check_template_scale
        from wingdigitizer.analysis.template_analysis import template_columns, template_surfaces
        from wingdigitizer.analysis.template_fit import fit_template_sequence

        f_cols, o_cols = template_columns(template, pnames, wing)
        check_template_scale(template, filt.X[:, f_cols], source=template.path)
        t_fit = fit_template_sequence(
            template,
            filt.X[:, f_cols],
            filt.X[:, o_cols] if o_cols else None,
            options=template_options,
            cancel=cancel,
            progress=None if progress is None else lambda f, m: progress(0.3 + 0.6 * f, m),
        )
        t_surfaces = template_surfaces(t_fit, filt.X[:, idx[wing.root]], wing, sag)
        for i in range(F):
            if i % 25 == 0:
                check_cancel(cancel)
                report_progress(progress, 0.9 + 0.05 * i / F, f"angles: frame {i} of {F}")
            surf = t_surfaces[i]
            if isinstance(surf, str):
                skipped[int(frames[i])] = surf
                continue
            a = station_angles(surf, stations, vertical, wing.incidence)
            if not np.isfinite(a["incidence"]).any():
                skipped[int(frames[i])] = "no station reached by both edges"
                continue
            inc[i], twist[i], camber[i], chord[i] = (
                a["incidence"],
                a["twist"],
                a["camber"],
                a["chord"],
            )
            gain[i] = a["camber_gain"]
            chord_d[i] = surf.sections(stations)["d"]
            t_list[i] = surf
            valid[i] = True
        surfaces = t_list
    else:
        # all frames at once (the Monte Carlo's batched path; the per-frame
        # fit_wing_surface + station_angles to rounding, tests/test_analysis_batch.py)
        from wingdigitizer.analysis.batch import BatchAngles

        check_cancel(cancel)
        report_progress(progress, 0.35, f"surfaces and angles of {F} frames")
        a = BatchAngles(wing, pnames, vertical)(filt.X, sag)
        reason = a["reason"]
        valid = np.array([r is None for r in reason], bool)
        for i in np.flatnonzero(~valid).tolist():
            skipped[int(frames[i])] = str(reason[i])
        inc, twist, camber, chord, gain = (
            a["incidence"],
            a["twist"],
            a["camber"],
            a["chord"],
            a["camber_gain"],
        )
        chord_d = a["d"]
        surfaces = LazySurfaces(wing, idx, filt.X, sag, valid)
    if not valid.any():
        first = next(iter(skipped.items()), (None, "no frames"))
        raise InputError(
            f"wing {wing.name!r}: no frame could be measured (e.g. frame {first[0]}: {first[1]})",
            path=source,
        )
    if skipped:
        reasons: dict[str, list[int]] = {}
        for f, r in skipped.items():
            reasons.setdefault(r, []).append(f)
        for r, fs in reasons.items():
            shown = ", ".join(map(str, fs[:8])) + (" ..." if len(fs) > 8 else "")
            warnings.append(f"{len(fs)} frame(s) skipped, {r}: frames {shown}")
    with np.errstate(invalid="ignore"):
        undetermined = gain > CAMBER_MAX_GAIN
    if undetermined.any():
        n_fr = int(undetermined.any(1).sum())
        st_txt = ", ".join(f"{stations[k]:g}" for k in np.flatnonzero(undetermined.any(0)))
        warnings.append(
            f"camber not determined at stations {st_txt} in {n_fr} frame(s) (left NaN): no "
            f"vein or surface point near those sections, so the camber field is extrapolated "
            f"there (noise gain up to {np.nanmax(gain):.0f}x the points' error, limit "
            f"{CAMBER_MAX_GAIN:g}); digitize a vein or markers across the chord there"
        )
    body = wing_angles = None
    if wing.body_frame:
        from wingdigitizer.analysis.body import body_kinematics, wing_body_angles

        bf = wing.body_frame
        body = body_kinematics(
            filt.X[:, idx[bf["antennae_base"]]],
            filt.X[:, idx[bf["labrum_tip"]]],
            filt.X[:, idx[bf["abdomen_tip"]]],
            vertical,
        )
        k_mid = int(np.argmin(np.abs(stations - 0.5)))
        wing_angles = wing_body_angles(
            body.axes,
            filt.X[:, idx[wing.root]],
            filt.X[:, idx[wing.tip]],
            chord_d[:, k_mid],
            wing.side,
        )
        wing_angles = {k: np.where(valid, v, np.nan) for k, v in wing_angles.items()}
        if not body.valid.any():
            warnings.append(
                "the body points are never all reconstructed in one frame: no "
                "body kinematics, and t_hat from the world's vertical"
            )
    vec, forward = _timing_vectors(
        wing, idx, filt.X, body.axes if body is not None and body.valid.any() else None
    )
    if not wing.t_hat_from:
        vec = np.where(valid[:, None], vec, np.nan)
    timing = stroke_timing(vec, vertical, forward=forward)
    if len(timing.upstroke_starts) < 2:
        where = (
            "anterior reversals (the tip's, in the body frame)"
            if forward is not None
            else "stroke reversals at the bottom of the stroke"
        )
        warnings.append(f"fewer than two {where} were found: t_hat is extrapolated or undefined")
    cut_param = (
        cutoff
        if isinstance(cutoff, str)
        else np.asarray(cutoff, float).tolist()
        if np.ndim(cutoff)
        else float(cutoff)
    )
    params = {
        "cutoff": cut_param,
        "cutoff_mode": cutoff_mode,
        "cutoff_convention": filt.convention,
        "max_gap": int(max_gap),
        "min_run": None if min_run is None else int(min_run),
        "fps": float(fps),
        "n_span": int(n_span),
        "n_chord": int(n_chord),
        "vertical": [float(v) for v in vertical],
        "vertical_source": "wing definition" if wing.vertical is not None else "world +z",
        "stations": [float(s) for s in stations],
        "wing": wing.to_dict(),
        "method": "spline" if template is None else "template",
    }
    if t_fit is not None:
        ok = t_fit.fitted
        params["template"] = {
            "name": template.name,
            "path": template.path,
            "features": list(template.feature_names),
            "max_abs_area_deviation": float(np.nanmax(np.abs(t_fit.area_deviation[ok])))
            if ok.any()
            else None,
        }
    report_progress(progress, 1.0, "analysis done")
    return AnalysisResult(
        wing=wing,
        point_names=tuple(pnames),
        fps=float(fps),
        frames=frames,
        time_s=frames / float(fps),
        raw=raw,
        filtered=filt,
        stations=stations,
        incidence=inc,
        twist=twist,
        camber=camber,
        chord=chord,
        valid=valid,
        skipped=skipped,
        surfaces=surfaces,
        timing=timing,
        vertical=vertical,
        warnings=warnings,
        parameters=params,
        calibration_sha256=calibration_hash(rig),
        source=source,
        elapsed_s=time.perf_counter() - t0,
        raw_error_mm=err,
        template_fit=t_fit,
        camber_gain=gain,
        body=body,
        wing_angles=wing_angles,
    )


def analyze_project(
    project,
    wing: WingDefinition,
    *,
    monte_carlo: int = 0,
    seed: int = 0,
    monte_carlo_workers: int | None = None,
    analytic_errors: bool = True,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    **kwargs,
) -> AnalysisResult:
    """Analyse a wing of a project (a path to a ``.wdproj`` file, or an open `Session`).

    Out-of-date 3D results are reconstructed in memory; the project (file or session) is
    not changed and not saved. Keyword arguments go to `analyze_points`. With
    ``monte_carlo = N > 0``, N Monte Carlo draws give standard deviations of the angles
    (`AnalysisResult.errors`), with image noise matching the data's RMS reprojection error,
    in ``monte_carlo_workers`` processes (default: up to 2; the GUI passes 1, since a process
    pool started from a GUI worker thread would have to spawn fresh interpreters). With a
    ``template`` the draws fit the template too. Beside the Monte Carlo SDs,
    ``analytic_errors`` adds their linearised counterparts (`analytic_kinematics_sd`, spline
    surfaces only; about 0.3 ms x frames x 3 x points of CPU).

    Three phases, each a function of its own (the batch runs them as tasks of a cluster,
    the draws spread over its workers): `prepare_analysis` (the analysis and all that needs
    no draws), the draws (`PreparedAnalysis.draws`: `monte_carlo_errors` here, in
    processes), `finish_analysis` (the errors from the draws, in draw order).
    """
    prepared = prepare_analysis(
        project,
        wing,
        monte_carlo=monte_carlo,
        seed=seed,
        monte_carlo_workers=monte_carlo_workers,
        analytic_errors=analytic_errors,
        progress=progress,
        cancel=cancel,
        **kwargs,
    )
    return complete_analysis(
        prepared, workers=monte_carlo_workers, progress=progress, cancel=cancel
    )


def complete_analysis(
    prepared: PreparedAnalysis,
    *,
    workers: int | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> AnalysisResult:
    """`analyze_project`'s last two phases in this process: the draws in ``workers``
    processes (`monte_carlo_errors`), then `finish_analysis`; without draws, the result."""
    if prepared.draws is None:
        return prepared.result
    mc_sub = None if progress is None else (lambda f, m: progress(0.5 + 0.45 * f, m))
    errors = monte_carlo_errors(prepared, workers=workers, progress=mc_sub, cancel=cancel)
    return finish_analysis(prepared, errors, progress=progress)


@dataclass
class PreparedAnalysis:
    """`analyze_project`'s first phase (`prepare_analysis`): the analysis, and with a Monte
    Carlo everything of its errors that needs no draws.

    Attributes
    ----------
    result : AnalysisResult
        The analysis (its ``errors`` still None).
    draws : KinematicsDraws or None
        The draws to make (`wingdigitizer.analysis.montecarlo.KinematicsDraws`: small and
        picklable, for the processes or workers that run them); None without a Monte Carlo.
    analytic : dict or None
        The linearised SDs (``analytic_errors``).
    systematic : dict or None
        `systematic_base` of the result (spline surfaces).
    parameters : dict
        The run's parameters besides the analysis's.
    """

    result: AnalysisResult
    draws: KinematicsDraws | None = None
    analytic: dict | None = None
    systematic: dict | None = None
    parameters: dict = field(default_factory=dict)


def prepare_analysis(
    project,
    wing: WingDefinition,
    *,
    monte_carlo: int = 0,
    seed: int = 0,
    monte_carlo_workers: int | None = None,
    analytic_errors: bool = True,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    **kwargs,
) -> PreparedAnalysis:
    """`analyze_project`'s first phase (same arguments): reconstruct, analyse, and with
    ``monte_carlo`` draws set them up (`kinematics_draws`), measure the noise, run the
    analytic errors and the heavy part of the systematic ones (`systematic_base`).
    ``monte_carlo_workers`` is for the analytic errors here."""
    from wingdigitizer.digitize.session import Session

    if isinstance(project, Session):
        session, source = project, getattr(project, "path", None)
    else:
        from wingdigitizer.io.project import load_project

        source = os.fspath(project)
        session = load_project(source, read_only=True)  # only read: no lock taken
    rig = session.calibration
    if rig is None:
        raise InputError(
            "the project has no calibration: 3D points cannot be reconstructed", path=source
        )
    wing.check_points(
        session.point_names, where=f"the project {source}" if source else "the project"
    )
    report_progress(progress, 0.0, "reconstructing 3D points")
    if isinstance(project, Session):
        results = session.results()
        if not results.up_to_date.all():
            # Never touch the user's open session: reconstruct on a detached copy.
            copy = Session.from_snapshot(session.snapshot())
            results = copy.reconstruct_all(cancel=cancel)
    else:
        results = session.reconstruct_all(cancel=cancel)
    fps = float(session.fps or 0.0)  # 0: analyze_points names the missing frame rate
    span = 0.9 if not monte_carlo else 0.3
    sub = None if progress is None else (lambda f, m: progress(0.1 + span * f, m))
    result = analyze_points(
        session.point_names,
        results.X,
        wing,
        fps=fps,
        error_mm=results.error_mm,
        rig=rig,
        source=source,
        progress=sub,
        cancel=cancel,
        **kwargs,
    )
    if not monte_carlo:
        return PreparedAnalysis(result)
    from wingdigitizer.analysis.montecarlo import (
        analytic_kinematics_sd,
        data_noise_px,
        kinematics_draws,
        systematic_base,
    )

    template = kwargs.get("template")
    start = None if template is None else getattr(result.template_fit, "ctrl", None)
    cols = [session.point_index(n) for n in wing.all_points]
    visible = session.views_in_3d()  # (C, F, N): what the 3D points come from
    vw = visible[:, :, cols] & np.isfinite(results.X[:, cols]).all(-1)[None]
    rpe = np.where(vw, results.rpe[:, :, cols], np.nan)
    try:
        sigma, rms_rpe = data_noise_px(rpe.reshape(rpe.shape[0], -1), vw.sum(0).ravel())
    except InputError as exc:
        raise InputError(str(exc), path=source) from None
    check_cancel(cancel)
    report_progress(progress, 0.4, "setting up the Monte Carlo draws")
    draws = kinematics_draws(
        rig,
        results.X,
        visible,
        session.point_names,
        wing,
        fps=fps,
        sigma_px=sigma,
        cutoff=result.filtered.cutoff_hz,
        n_draws=int(monte_carlo),
        convention=result.filtered.convention,
        max_gap=kwargs.get("max_gap", 3),
        seed=seed,
        template=template,
        template_start=start,
        template_options=kwargs.get("template_options"),
    )
    # where the data's camber is not determined (NaN), no SD either
    undetermined = ~np.isfinite(result.camber)
    analytic = None
    if template is None and analytic_errors:
        report_progress(progress, 0.45, "analytic error propagation")
        an = analytic_kinematics_sd(
            rig,
            results.X,
            visible,
            session.point_names,
            wing,
            fps=fps,
            sigma_px=sigma,
            cutoff=result.filtered.cutoff_hz,
            max_gap=kwargs.get("max_gap", 3),
            convention=result.filtered.convention,
            workers=2 if monte_carlo_workers is None else monte_carlo_workers,
            cancel=cancel,
        )
        analytic = {
            k: np.where(undetermined, np.nan, an[k]) if k == "camber_sd" else an[k]
            for k in ("incidence_sd", "twist_sd", "camber_sd")
        }
    check_cancel(cancel)
    # the filter's and the surface model's own errors (issue 23): what needs no draws
    systematic = systematic_base(result) if template is None else None
    params = {
        "monte_carlo_draws": int(monte_carlo),
        "monte_carlo_sigma_px": sigma,
        "monte_carlo_seed": int(seed),
        "data_rms_rpe_px": rms_rpe,
        # what every draw fitted: the spline surfaces, or the template (warm-started
        # from the data's fit)
        "monte_carlo_method": "spline" if template is None else "template",
        "analytic_errors": analytic is not None,
        # what the SDs cover (docs/analysis.md)
        "sd_covers": (
            "click noise (Monte Carlo, noise from the RPE with its degrees of "
            "freedom corrected) + the filter's own error + the camber field's "
            "leave-one-out error + the camber's choice between near-equal extremes"
            if template is None
            else "click noise (Monte Carlo, template fits)"
        ),
    }
    report_progress(progress, 0.5, "Monte Carlo draws")
    return PreparedAnalysis(result, draws, analytic, systematic, params)


def monte_carlo_errors(
    prepared: PreparedAnalysis,
    *,
    workers: int | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
):
    """`analyze_project`'s draws: all of ``prepared.draws`` in ``workers`` processes
    (`monte_carlo`), as `KinematicsErrors`. The same, to the last bit, as the draws run in
    any pieces anywhere and given to `KinematicsDraws.errors` in draw order."""
    kd = prepared.draws
    if kd is None:
        raise InputError("the analysis was prepared without Monte Carlo draws")
    return kd.run_all(workers=workers, progress=progress, cancel=cancel)


def finish_analysis(
    prepared: PreparedAnalysis, errors, *, progress: ProgressCallback | None = None
) -> AnalysisResult:
    """`analyze_project`'s last phase: the result with the draws' errors (`KinematicsErrors`
    of all the draws, `monte_carlo_errors` or `KinematicsDraws.errors`), the systematic
    terms added (spline surfaces) and the linearised SDs beside them."""
    import dataclasses

    from wingdigitizer.analysis.montecarlo import with_systematic

    result = prepared.result
    if prepared.systematic is not None:
        errors = with_systematic(errors, result, base=prepared.systematic)
    undetermined = ~np.isfinite(result.camber)
    errors = dataclasses.replace(
        errors,
        camber_sd=np.where(undetermined, np.nan, errors.camber_sd),
        analytic=prepared.analytic,
    )
    params = {**result.parameters, **prepared.parameters}
    report_progress(progress, 1.0, "errors done")
    return dataclasses.replace(result, errors=errors, parameters=params)
