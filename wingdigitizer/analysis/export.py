"""Write an `AnalysisResult`: ``results.h5``, ``kinematics.csv`` and per-frame meshes.

Every file is written atomically: to a temporary file in the same folder, flushed,
then renamed over the target (`os.replace`), so a crash or a cancel leaves either the
old file or the new one. Meshes are written with meshio (VTK legacy ``.vtk`` plus a
ParaView ``.pvd`` time series, PLY, or OBJ).

``results.h5`` layout (all lengths mm, angles deg, camber percent of the chord)::

    /                      attrs: format "wingdigitizer-analysis", format_version, software,
                           software_version, created, source (project), calibration_sha256,
                           wing (the wing definition JSON), parameters (JSON), warnings (JSON),
                           method ("spline", or "template" with --template)
    /template/             with a template: fitted, area_deviation, feature_rms_mm,
                           outline_rms_mm (F,), ctrl_mm (F, n_ctrl, 3); attrs name, path
    /points/names          (P,) str: the wing's points, then the body's
    /points/raw            (F, P, 3) reconstructed positions before filtering
    /points/filtered       (F, P, 3) after filtering (NaN in unfilled gaps)
    /points/error_mm       (F, P) RMS 3D error of the filtered positions
    /points/interpolated   (F, P) bool, filled across a short gap
    /points/unfiltered     (F, P) bool, in a run too short to filter
    /points/cutoff_hz      (P, 3) cut-off used per point and axis
    /cutoff/labels         (G,) str: what each automatic choice covers (point, point:axis, wing)
    /cutoff/chosen_hz, /cutoff/white, /cutoff/fraction_outside, /cutoff/band   (G,)
    /cutoff/grid_hz        (G, n) cut-offs tried; /cutoff/statistic (G, n)
    /cutoff/autocorrelation, /cutoff/white_autocorrelation   (G, lags) at the chosen cut-off
    /kinematics/frames, time_s, t_hat, t_hat_extrapolated, valid, stroke   (F,)
    /kinematics/stations   (K,) fractions of the root-to-tip length
    /kinematics/incidence_deg, twist_deg, camber_pct, chord_mm   (F, K)
    /kinematics/upstroke_starts, downstroke_starts   frames of the stroke reversals
    /kinematics/skipped_frames (S,), skipped_reasons (S,) str
    /kinematics/camber_gain  (F, K) the camber's noise gain (mm of camber SD per mm of point
                           error); camber_pct is NaN where it exceeds 10 (not determined)
    /kinematics/incidence_sd_deg, twist_sd_deg, camber_sd_pct   (F, K), with a Monte Carlo run
                           (attrs monte_carlo_draws, monte_carlo_sigma_px, monte_carlo_method:
                           "spline" or "template", what the draws fitted)
    /kinematics/sd_component_{noise,filter,model,selection}_{incidence,twist,camber}   (F, K) what
                           the SDs above are made of (in quadrature; attr sd_covers)
    /kinematics/incidence_sd_analytic_deg, twist_sd_analytic_deg, camber_sd_analytic_pct
                           (F, K) the same SDs by linearised propagation of the points'
                           covariance (docs/analysis.md)
    /body/frame, time_s, pitch_deg, yaw_deg, bank_deg   (F,) with the three-point body
                           (`wingdigitizer.analysis.body`); /body/axes (F, 3, 3) rows x_b, y_b,
                           z_b; /body/stroke_deg, deviation_deg, wing_pitch_deg (F,) the wing
                           in the body frame
    /mesh/vertices         (F, n_span, n_chord, 3) float32, NaN for skipped frames
    /mesh                  attrs n_span, n_chord, layout ("rows" or "vertices")
    /mesh/stations         (F, n_span) float32; /mesh/incidence_deg (F, n_span) float32
    spline surfaces (layout "rows", format 2): the meshes are rebuilt on demand
    (`read_meshes`, `rebuild_meshes`, `ResultsFile.mesh`: ~1 ms a 100 x 100 mesh) from
    /mesh/leading_edge, chord_vector, normal_vector   (F, n_span, 3) float64 mm: each mesh
                           row's leading-edge point, chord vector (LE to TE) and in-plane
                           normal (dorsal) times the chord
    /mesh/camber_coef      (F, I, J) the camber field's coefficients (zero-padded)
    /mesh/span_range       (F, 2) the stations of the first and last rows
    template fits (layout "vertices"), and every format-1 file:
    /mesh/vertices         (F, n_span, n_chord, 3) float32, NaN for skipped frames
    Large arrays are chunked along frames and gzip-compressed (lossless; any HDF5 reader).

This module writes files only; the numbers come from `wingdigitizer.analysis.pipeline`.
"""

from __future__ import annotations

import csv
import io
import json
import os
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path
from xml.sax.saxutils import quoteattr

import numpy as np

from wingdigitizer.analysis.body import BodyKinematics
from wingdigitizer.analysis.montecarlo import KinematicsErrors
from wingdigitizer.analysis.pipeline import AnalysisResult
from wingdigitizer.analysis.template_fit import TemplateFit
from wingdigitizer.errors import (
    CancelCallback,
    InputError,
    ProgressCallback,
    check_cancel,
    report_progress,
)
from wingdigitizer.io.atomic import real_target, replacing, write_text_atomic

__all__ = [
    "FORMAT_NAME",
    "FORMAT_VERSION",
    "MESH_FORMATS",
    "CSV_COLUMNS",
    "write_results_h5",
    "kinematics_csv_text",
    "write_kinematics_csv",
    "write_meshes",
    "mesh_file_name",
    "BODY_CSV_COLUMNS",
    "WING_ANGLES_CSV_COLUMNS",
    "body_csv_text",
    "wing_angles_csv_text",
    "write_body_csv",
    "write_wing_angles_csv",
    "analyze_to_files",
    "check_analysis_outputs",
    "prepare_project_analysis",
    "write_analysis_files",
    "AnalysisFiles",
    "read_meshes",
    "rebuild_meshes",
    "results_mesh_rows",
    "ResultsFile",
]

FORMAT_NAME = "wingdigitizer-analysis"
FORMAT_VERSION = 2
MESH_FORMATS = {"vtk": ".vtk", "ply": ".ply", "obj": ".obj"}
CSV_COLUMNS = (
    "frame",
    "time_s",
    "t_hat",
    "wing",
    "station",
    "incidence_deg",
    "twist_deg",
    "camber_pct",
    "chord_mm",
    "source",
)
#: Added when a Monte Carlo error analysis was run.
ERROR_COLUMNS = ("incidence_sd_deg", "twist_sd_deg", "camber_sd_pct")


@contextmanager
def _replacing(path: Path, suffix: str, kind: str, what: str) -> Iterator[Path]:
    """A temporary path beside ``path``; renamed over it if the block succeeds.

    `wingdigitizer.io.atomic.replacing`: the file mode from the umask, a symlink's target
    replaced (the link kept), and an existing file of another kind (a project) refused.
    """
    path = Path(path)
    if not real_target(path).parent.is_dir():
        raise InputError("the output folder does not exist", path=path.parent)
    with replacing(path, suffix=suffix, kind=kind, what=what) as tmp:
        yield tmp


def _software_version() -> str:
    from wingdigitizer import __version__

    return __version__


def _strings(group, name: str, values) -> None:
    import h5py

    group.create_dataset(
        name, data=np.array([str(v) for v in values], dtype=object), dtype=h5py.string_dtype()
    )


def write_results_h5(
    result: AnalysisResult,
    path: str | os.PathLike,
    *,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    mesh_rows: dict[str, np.ndarray] | None = None,
) -> Path:
    """Write ``results.h5`` (layout in the module docstring); returns the path.

    ``mesh_rows``: `results_mesh_rows` ``(result)`` if already computed (e.g. by another
    task while the Monte Carlo draws ran); computed here otherwise."""
    import h5py

    path = Path(path)
    with _replacing(path, ".h5", "results", "results file") as tmp, h5py.File(tmp, "w") as h:
        h.attrs["format"] = FORMAT_NAME
        h.attrs["format_version"] = FORMAT_VERSION
        h.attrs["software"] = "wingdigitizer"
        h.attrs["software_version"] = _software_version()
        h.attrs["created"] = datetime.now(UTC).isoformat(timespec="seconds")
        h.attrs["source"] = result.source or ""
        h.attrs["calibration_sha256"] = result.calibration_sha256 or ""
        h.attrs["wing"] = json.dumps(result.wing.to_dict())
        h.attrs["parameters"] = json.dumps(result.parameters)
        h.attrs["warnings"] = json.dumps(result.warnings)
        h.attrs["method"] = result.method
        tf = result.template_fit
        if isinstance(tf, TemplateFit):
            tg = h.create_group("template")
            tg.attrs["name"] = tf.template.name or ""
            tg.attrs["path"] = tf.template.path or ""
            tg["fitted"] = tf.fitted
            tg["area_deviation"] = tf.area_deviation
            tg["feature_rms_mm"] = tf.feature_rms_mm
            tg["outline_rms_mm"] = tf.outline_rms_mm
            _put(tg, "ctrl_mm", tf.ctrl)
        fr = result.filtered
        p = h.create_group("points")
        _strings(p, "names", result.point_names)
        _put(p, "raw", result.raw)
        _put(p, "filtered", fr.X)
        _put(p, "error_mm", fr.error_mm)
        _put(p, "interpolated", fr.interpolated)
        _put(p, "unfiltered", fr.unfiltered)
        p["cutoff_hz"] = fr.cutoff_hz
        c = h.create_group("cutoff")
        c.attrs["mode"] = fr.mode
        labels = list(fr.choices)
        _strings(c, "labels", labels)
        if labels:
            ch = [fr.choices[k] for k in labels]
            c["chosen_hz"] = [x.cutoff_hz for x in ch]
            c["white"] = [x.white for x in ch]
            c["fraction_outside"] = [x.fraction_outside for x in ch]
            c["band"] = [x.band for x in ch]
            c["grid_hz"] = np.stack([x.grid_hz for x in ch])
            c["statistic"] = np.stack([x.statistic for x in ch])
            lags = max(len(x.autocorrelation) for x in ch)
            pad = [
                np.pad(
                    x.autocorrelation, (0, lags - len(x.autocorrelation)), constant_values=np.nan
                )
                for x in ch
            ]
            padw = [
                np.pad(
                    x.white_autocorrelation,
                    (0, lags - len(x.white_autocorrelation)),
                    constant_values=np.nan,
                )
                for x in ch
            ]
            c["autocorrelation"] = np.stack(pad)
            c["white_autocorrelation"] = np.stack(padw)
        k = h.create_group("kinematics")
        k["frames"] = result.frames
        k["time_s"] = result.time_s
        k["t_hat"] = result.timing.t_hat
        k["t_hat_extrapolated"] = result.timing.t_hat_extrapolated
        k["valid"] = result.valid
        k["stroke"] = result.timing.stroke
        k["stations"] = result.stations
        k["incidence_deg"] = result.incidence
        k["twist_deg"] = result.twist
        k["camber_pct"] = result.camber
        k["chord_mm"] = result.chord
        if result.camber_gain is not None:
            k["camber_gain"] = result.camber_gain
        k["upstroke_starts"] = result.timing.upstroke_starts
        k["downstroke_starts"] = result.timing.downstroke_starts
        e = result.errors
        if isinstance(e, KinematicsErrors):
            k["incidence_sd_deg"] = e.incidence_sd
            k["twist_sd_deg"] = e.twist_sd
            k["camber_sd_pct"] = e.camber_sd
            k.attrs["monte_carlo_draws"] = e.n_draws
            k.attrs["monte_carlo_sigma_px"] = e.sigma_px
            k.attrs["monte_carlo_method"] = str(
                result.parameters.get("monte_carlo_method", "spline")
            )
            if e.components:  # what the SDs cover (issue 23)
                k.attrs["sd_covers"] = str(result.parameters.get("sd_covers", ""))
                for name, arr in e.components.items():
                    k[f"sd_component_{name}"] = arr
            if e.analytic is not None:
                k["incidence_sd_analytic_deg"] = e.analytic["incidence_sd"]
                k["twist_sd_analytic_deg"] = e.analytic["twist_sd"]
                k["camber_sd_analytic_pct"] = e.analytic["camber_sd"]
        k["skipped_frames"] = np.array(sorted(result.skipped), dtype=int)
        _strings(k, "skipped_reasons", [result.skipped[f] for f in sorted(result.skipped)])
        body = result.body
        if isinstance(body, BodyKinematics):
            b = h.create_group("body")
            b["frame"], b["time_s"] = result.frames, result.time_s
            b["pitch_deg"], b["yaw_deg"] = body.pitch_deg, body.yaw_deg
            b["bank_deg"], b["axes"] = body.bank_deg, body.axes
            wing_angles = result.wing_angles or {}  # computed with the body, always there
            for key, name in (
                ("stroke_deg", "stroke_deg"),
                ("deviation_deg", "deviation_deg"),
                ("pitch_deg", "wing_pitch_deg"),
            ):
                b[name] = wing_angles[key]
        _write_mesh_group(h, result, progress, cancel, mesh_rows)
    report_progress(progress, 1.0, f"wrote {path.name}")
    return path


#: Datasets at least this big (elements) are written chunked and compressed (gzip 1 with the
#: shuffle filter: lossless, and read back by any HDF5 reader without asking).
_COMPRESS_MIN = 4096


def _put(group, name: str, data, dtype=None) -> None:
    """A dataset, chunked along its first axis and compressed where it is large."""
    a = np.asarray(data) if dtype is None else np.asarray(data, dtype)
    if a.ndim == 0 or a.size < _COMPRESS_MIN or a.dtype.kind not in "fiub":
        group.create_dataset(name, data=a)
        return
    per_row = max(1, int(np.prod(a.shape[1:])) * a.itemsize)
    rows = int(max(1, min(a.shape[0], (512 * 1024) // per_row)))
    group.create_dataset(
        name,
        data=a,
        chunks=(rows, *a.shape[1:]),
        compression="gzip",
        compression_opts=1,
        shuffle=True,
    )


def _spline_mesh_rows(surf, n_span: int, vertical, incidence_def) -> dict[str, np.ndarray]:
    """One frame's mesh as rows: what `rebuild_meshes` needs to give back
    `WingSurface.mesh` (n_span, n_chord, 3) for any ``n_chord``, and the rows' incidence."""
    from wingdigitizer.analysis.angles import surface_incidence

    st = surf.mesh_stations(n_span)
    sec = surf.sections(st)
    ch = sec["chord"][:, None]
    d, m = np.nan_to_num(sec["d"]), np.nan_to_num(sec["m"])
    inc = surface_incidence(surf, sec["d"], vertical, incidence_def)
    bad = ~np.isfinite(inc)
    if bad.any() and not bad.all():  # as AnalysisResult.mesh_incidence: the tip row
        k = np.arange(len(inc))
        inc[bad] = np.interp(k[bad], k[~bad], inc[~bad])
    return {
        "stations": st,
        "leading_edge": sec["le"],
        "chord_vector": ch * d,
        "normal_vector": ch * m,
        "incidence": inc,
        "coef": np.asarray(surf.coef, float),
        "span_range": np.asarray(surf.span_range, float),
    }


def rebuild_meshes(
    leading_edge, chord_vector, normal_vector, camber_coef, span_range, n_chord: int
) -> np.ndarray:
    """Meshes (F, n_span, n_chord, 3) mm from the rows ``results.h5`` stores (format 2):
    vertex ``[j, k] = le[j] - xi_k c[j] + eta(s_j, xi_k) n[j]`` with ``xi`` evenly spaced
    from 0 (leading edge) to 1 (trailing edge), ``c`` the chord vector, ``n`` the in-plane
    normal times the chord and ``eta`` the camber field
    ``xi (1 - xi) sum_ij a_ij P_i(u) xi^j`` (Legendre ``P_i`` of the station mapped from the
    span range to -1..1), exactly as `WingSurface.mesh` computes it. NaN rows stay NaN.
    """
    from numpy.polynomial import legendre

    le = np.asarray(leading_edge, float)
    F, ns = le.shape[:2]
    coef = np.asarray(camber_coef, float)
    sr = np.asarray(span_range, float)
    xi = np.linspace(0.0, 1.0, int(n_chord))
    px = xi[:, None] ** np.arange(coef.shape[2])  # (nc, J)
    w = xi * (1.0 - xi)
    t = np.linspace(0.0, 1.0, ns)
    lo, hi = sr[:, :1], sr[:, 1:]
    s = lo + t[None, :] * (hi - lo)  # == np.linspace(lo, hi, ns) per frame
    u = 2.0 * (s - lo) / np.maximum(hi - lo, 1e-9) - 1.0
    ps = legendre.legvander(np.nan_to_num(u), coef.shape[1] - 1)  # (F, ns, I)
    eta = ((ps @ np.nan_to_num(coef)) @ px.T) * w  # (F, ns, nc)
    c = np.asarray(chord_vector, float)[:, :, None, :]
    n = np.asarray(normal_vector, float)[:, :, None, :]
    return le[:, :, None, :] - xi[None, None, :, None] * c + eta[..., None] * n


def _write_mesh_group(h, result: AnalysisResult, progress, cancel, rows_given=None) -> None:
    """``/mesh`` (format 2): rows and camber coefficients of spline surfaces (meshes rebuilt
    on demand, `rebuild_meshes`), or compressed float32 vertices of template fits."""
    F, ns, nc = result.n_frames, result.n_span, result.n_chord
    m = h.create_group("mesh")
    m.attrs["n_span"], m.attrs["n_chord"] = ns, nc
    st = np.full((F, ns), np.nan, np.float32)
    mi = np.full((F, ns), np.nan, np.float32)
    batched = (
        None
        if result.method == "template"
        else rows_given
        if rows_given is not None
        else results_mesh_rows(result)
    )
    interpolated = batched is None and any(
        getattr(s, "interp", None) is not None for s in result.surfaces if s is not None
    )
    if result.method == "template" or interpolated:  # no rows to rebuild these from
        m.attrs["layout"] = "vertices"
        v = np.full((F, ns, nc, 3), np.nan, np.float32)
        for i in range(F):
            if i % 50 == 0:
                check_cancel(cancel)
                report_progress(progress, i / max(F, 1), f"meshes: frame {i} of {F}")
            if result.surfaces[i] is None:
                continue
            v[i] = result.mesh(i)
            st[i] = result.mesh_stations(i)
            mi[i] = result.mesh_incidence(i)
        _put(m, "vertices", v)
    else:
        m.attrs["layout"] = "rows"
        rows: list[dict[str, np.ndarray] | None] = [None] * F
        shape = [1, 1]
        for i in range(F):
            if i % 100 == 0:
                check_cancel(cancel)
                report_progress(progress, i / max(F, 1), f"meshes: frame {i} of {F}")
            if batched is not None and (batched["mesh_done"][i] or not result.valid[i]):
                continue  # computed with all frames at once (or skipped)
            if result.surfaces[i] is not None:
                row = _spline_mesh_rows(
                    result.surfaces[i], ns, result.vertical, result.wing.incidence
                )
                rows[i] = row
                shape = [max(a, b) for a, b in zip(shape, row["coef"].shape, strict=True)]
        if batched is not None:
            done = batched["mesh_done"]
            if done.any():
                shape = [
                    max(a, int(b))
                    for a, b in zip(shape, batched["mesh_coef_shape"][done].max(0), strict=True)
                ]
            le = batched["mesh_leading_edge"]
            cv, nv = batched["mesh_chord_vector"], batched["mesh_normal_vector"]
            coef = np.zeros((F, *shape))
            coef[done] = batched["mesh_coef"][done][:, : shape[0], : shape[1]]
            sr = batched["mesh_span_range"]
            st[done], mi[done] = batched["mesh_stations"][done], batched["mesh_incidence"][done]
        else:
            le = np.full((F, ns, 3), np.nan)
            cv, nv = le.copy(), le.copy()
            coef = np.zeros((F, *shape))
            sr = np.full((F, 2), np.nan)
        for i, r in enumerate(rows):
            if r is None:
                continue
            le[i], cv[i], nv[i] = r["leading_edge"], r["chord_vector"], r["normal_vector"]
            a = r["coef"]
            coef[i, : a.shape[0], : a.shape[1]] = a
            sr[i], st[i], mi[i] = r["span_range"], r["stations"], r["incidence"]
        _put(m, "leading_edge", le)
        _put(m, "chord_vector", cv)
        _put(m, "normal_vector", nv)
        _put(m, "camber_coef", coef)
        _put(m, "span_range", sr)
    _put(m, "stations", st)
    _put(m, "incidence_deg", mi)


def results_mesh_rows(result: AnalysisResult) -> dict[str, np.ndarray] | None:
    """The mesh rows of every measured frame at once (`BatchAngles` with ``mesh_span``), as
    `_spline_mesh_rows` gives them frame by frame to rounding, without fitting each frame's
    `WingSurface`: for the analysis's lazily fitted spline surfaces (`LazySurfaces`) of the
    smooth surface model; None otherwise (the rows then come frame by frame). ``mesh_done``
    (F,) says which frames it gave (the others of the measured ones, whose edges the batched
    path leaves to the per-frame fit, come frame by frame)."""
    from wingdigitizer.analysis.pipeline import LazySurfaces

    surfaces = result.surfaces
    if not isinstance(surfaces, LazySurfaces) or surfaces.wing.surface_model != "smooth":
        return None
    from wingdigitizer.analysis.batch import BatchAngles

    names = [f"_{i}" for i in range(surfaces.X.shape[1])]
    for name, i in surfaces.idx.items():
        names[i] = name
    ba = BatchAngles(surfaces.wing, names, result.vertical)
    ba.mesh_span = result.n_span
    ok = np.flatnonzero(surfaces.valid)
    sag = None if surfaces.sag is None else np.asarray(surfaces.sag)[ok]
    part = ba(surfaces.X[ok], sag)
    F = len(surfaces.valid)
    out: dict[str, np.ndarray] = {}
    for key, a in part.items():
        if key.startswith("mesh_"):
            full = np.full((F, *a.shape[1:]), False if a.dtype == bool else 0, a.dtype)
            if a.dtype.kind == "f" and key != "mesh_coef":
                full[:] = np.nan
            full[ok] = a
            out[key] = full
    return out


def read_meshes(h5, frames=None) -> np.ndarray:
    """Meshes (n, n_span, n_chord, 3) mm of frame indices ``frames`` (default all) from an
    open ``results.h5`` (an ``h5py.File``) of any format version: stored vertices (format 1,
    template fits) or rebuilt from the stored rows (`rebuild_meshes`). Skipped frames are
    NaN."""
    m = h5["mesh"]
    idx = (
        np.arange(m["stations"].shape[0])
        if frames is None
        else np.atleast_1d(np.asarray(frames, int))
    )
    if "vertices" in m:
        return np.asarray(m["vertices"][np.sort(idx)][np.argsort(np.argsort(idx))], float)
    take = {
        k: m[k][()][idx]
        for k in ("leading_edge", "chord_vector", "normal_vector", "camber_coef", "span_range")
    }
    return rebuild_meshes(
        take["leading_edge"],
        take["chord_vector"],
        take["normal_vector"],
        take["camber_coef"],
        take["span_range"],
        int(m.attrs["n_chord"]),
    )


class ResultsFile:
    """A ``results.h5`` read back as far as `write_meshes` needs (``frames``, ``time_s``,
    ``valid``, ``n_span``, ``n_chord``, ``wing.name``, ``mesh(i)``, ``mesh_stations(i)``,
    ``mesh_incidence(i)``): meshes are written from the file, each rebuilt when asked for
    (the rows in memory are ~10 KB a frame), without running the analysis again (the batch
    runner's ``meshes`` step)."""

    _ROWS = ("leading_edge", "chord_vector", "normal_vector", "camber_coef", "span_range")

    def __init__(self, path: str | os.PathLike) -> None:
        import h5py

        from wingdigitizer.analysis.wingdef import wing_definition_from_dict

        self.path = Path(path)
        try:
            with h5py.File(self.path, "r") as h:
                if h.attrs.get("format") != FORMAT_NAME:
                    raise InputError("not a wingdigitizer results file", path=self.path)
                k, m = h["kinematics"], h["mesh"]
                self.frames = k["frames"][()]
                self.time_s = k["time_s"][()]
                self.valid = k["valid"][()].astype(bool)
                self.n_span, self.n_chord = int(m.attrs["n_span"]), int(m.attrs["n_chord"])
                self.wing = wing_definition_from_dict(json.loads(h.attrs["wing"]))
                self._stations = m["stations"][()].astype(float)
                self._incidence = m["incidence_deg"][()].astype(float)
                self._rows = None if "vertices" in m else {n: m[n][()] for n in self._ROWS}
        except (OSError, KeyError) as e:
            raise InputError(f"cannot read the results file ({e})", path=self.path) from None

    def mesh(self, i: int) -> np.ndarray | None:
        if not self.valid[i]:
            return None
        if self._rows is None:  # stored vertices (template fits, format 1)
            import h5py

            with h5py.File(self.path, "r") as h:
                return np.asarray(h["mesh/vertices"][i], float)
        r, one = self._rows, slice(i, i + 1)
        return rebuild_meshes(
            r["leading_edge"][one],
            r["chord_vector"][one],
            r["normal_vector"][one],
            r["camber_coef"][one],
            r["span_range"][one],
            self.n_chord,
        )[0]

    @property
    def n_frames(self) -> int:
        return len(self.frames)

    def mesh_stations(self, i: int) -> np.ndarray | None:
        return self._stations[i] if self.valid[i] else None

    def mesh_incidence(self, i: int) -> np.ndarray | None:
        return self._incidence[i] if self.valid[i] else None


def _fmt(x: float, digits: int) -> str:
    if not np.isfinite(x):
        return ""
    text = f"{x:.{digits}f}"
    return text[1:] if text[0] == "-" and float(text) == 0 else text  # no "-0.000"


def _fmt_all(a, digits: int) -> list[str]:
    """`_fmt` of every element of ``a`` (flattened), as a list of strings."""
    import math

    out = []
    for x in np.asarray(a, float).ravel().tolist():
        if not math.isfinite(x):
            out.append("")
            continue
        text = f"{x:.{digits}f}"
        out.append(text[1:] if text[0] == "-" and float(text) == 0 else text)  # no "-0.000"
    return out


def kinematics_csv_text(result: AnalysisResult) -> str:
    """The kinematics table as CSV text: one row per frame and station (`CSV_COLUMNS`;
    empty fields where a frame was skipped or ``t_hat`` is undefined)."""
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    e = result.errors if isinstance(result.errors, KinematicsErrors) else None
    w.writerow(CSV_COLUMNS + (ERROR_COLUMNS if e is not None else ()))
    F, K = result.n_frames, len(result.stations)
    # the columns formatted all at once (a Python loop over floats, not numpy scalars)
    frame = [str(int(f)) for f in result.frames.tolist()]
    time_s = [f"{t:.6f}" for t in np.asarray(result.time_s, float).tolist()]
    t_hat = _fmt_all(result.timing.t_hat, 4)
    station = [f"{s:g}" for s in np.asarray(result.stations, float).tolist()]
    cols = [
        _fmt_all(a, 3)
        for a in (result.incidence, result.twist, result.camber, result.chord)
        + ((e.incidence_sd, e.twist_sd, e.camber_sd) if e is not None else ())
    ]
    name = result.wing.name
    source = result.source or ""  # the project analysed: results of two projects differ
    rows = []
    for i in range(F):
        for k in range(K):
            j = i * K + k
            row = [frame[i], time_s[i], t_hat[i], name, station[k], *(c[j] for c in cols[:4])]
            row.append(source)
            row += [c[j] for c in cols[4:]]
            rows.append(row)
    w.writerows(rows)
    return out.getvalue()


BODY_CSV_COLUMNS = ("frame", "time_s", "pitch_deg", "yaw_deg", "bank_deg")
WING_ANGLES_CSV_COLUMNS = ("frame", "time_s", "wing", "stroke_deg", "deviation_deg", "pitch_deg")


def _no_body(result: AnalysisResult, what: str) -> InputError:
    return InputError(
        f"{what} needs body kinematics: give the wing definition's 'body' as "
        '{"antennae_base": NAME, "labrum_tip": NAME, "abdomen_tip": NAME}',
        path=result.wing.source,
    )


def body_csv_text(result: AnalysisResult) -> str:
    """Body pitch, yaw and bank per frame as CSV (`BODY_CSV_COLUMNS`)."""
    b = result.body
    if not isinstance(b, BodyKinematics):
        raise _no_body(result, "the body CSV")
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(BODY_CSV_COLUMNS)
    for i, f in enumerate(result.frames):
        w.writerow(
            [
                int(f),
                f"{result.time_s[i]:.6f}",
                _fmt(b.pitch_deg[i], 3),
                _fmt(b.yaw_deg[i], 3),
                _fmt(b.bank_deg[i], 3),
            ]
        )
    return out.getvalue()


def wing_angles_csv_text(result: AnalysisResult) -> str:
    """The wing's stroke, deviation and pitch in the body frame per frame as CSV
    (`WING_ANGLES_CSV_COLUMNS`)."""
    if result.wing_angles is None:
        raise _no_body(result, "the wing angles CSV")
    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    w.writerow(WING_ANGLES_CSV_COLUMNS)
    a = result.wing_angles
    for i, f in enumerate(result.frames):
        w.writerow(
            [
                int(f),
                f"{result.time_s[i]:.6f}",
                result.wing.name,
                _fmt(a["stroke_deg"][i], 3),
                _fmt(a["deviation_deg"][i], 3),
                _fmt(a["pitch_deg"][i], 3),
            ]
        )
    return out.getvalue()


def write_body_csv(result: AnalysisResult, path: str | os.PathLike) -> Path:
    """Write ``body.csv`` (`body_csv_text`) atomically; returns the path."""
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError("the output folder does not exist", path=path.parent)
    return write_text_atomic(path, body_csv_text(result))


def write_wing_angles_csv(result: AnalysisResult, path: str | os.PathLike) -> Path:
    """Write the wing-angles CSV (`wing_angles_csv_text`) atomically; returns the path."""
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError("the output folder does not exist", path=path.parent)
    return write_text_atomic(path, wing_angles_csv_text(result))


def write_kinematics_csv(result: AnalysisResult, path: str | os.PathLike) -> Path:
    """Write ``kinematics.csv`` atomically; returns the path."""
    path = Path(path)
    if not path.parent.is_dir():
        raise InputError("the output folder does not exist", path=path.parent)
    return write_text_atomic(
        path, kinematics_csv_text(result), kind="text", what="kinematics table"
    )


def mesh_file_name(result: AnalysisResult, frame: int, fmt: str) -> str:
    """``<wing>_<frame:06d><ext>`` (spaces in the wing name become underscores)."""
    stem = "".join(ch if ch.isalnum() or ch in "-_" else "_" for ch in result.wing.name)
    return f"{stem}_{int(frame):06d}{MESH_FORMATS[fmt]}"


def _quads(ns: int, nc: int) -> np.ndarray:
    i, j = np.meshgrid(np.arange(ns - 1), np.arange(nc - 1), indexing="ij")
    a = (i * nc + j).ravel()
    return np.stack([a, a + nc, a + nc + 1, a + 1], 1)


def write_meshes(
    result: AnalysisResult,
    directory: str | os.PathLike,
    fmt: str = "vtk",
    *,
    frames=None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> list[Path]:
    """Write one mesh file per measured frame (or per measured frame of ``frames``, frame
    numbers) into ``directory`` (created if missing).

    Quads of the ``n_span x n_chord`` grid, with point data ``incidence_deg`` (the local
    incidence of each vertex's station) and ``station`` for VTK and PLY (OBJ has no point
    data). For VTK, also ``<wing>.pvd``, a ParaView time series (timestep = time in s).
    Returns the files written (the .pvd last).
    """
    import meshio

    if fmt not in MESH_FORMATS:
        raise InputError(f"unknown mesh format {fmt!r} (one of {', '.join(MESH_FORMATS)})")
    d = Path(directory)
    if d.exists() and not d.is_dir():
        raise InputError("the mesh folder is a file", path=d)
    d.mkdir(parents=True, exist_ok=True)
    quads = _quads(result.n_span, result.n_chord)
    written: list[Path] = []
    entries = []
    idx = np.flatnonzero(result.valid)
    if frames is not None:
        idx = idx[np.isin(result.frames[idx], np.asarray(list(frames), int))]
    for n, i in enumerate(idx.tolist()):
        if n % 20 == 0:
            check_cancel(cancel)
            report_progress(progress, n / max(len(idx), 1), f"meshes: {n} of {len(idx)}")
        mesh_i = result.mesh(i)
        if mesh_i is None:  # a measured frame always has its mesh
            continue
        V = mesh_i.reshape(-1, 3)
        pd = {}
        if fmt != "obj":
            inc_i, st_i = result.mesh_incidence(i), result.mesh_stations(i)
            if inc_i is not None and st_i is not None:
                inc = np.repeat(inc_i, result.n_chord)
                st = np.repeat(st_i, result.n_chord)
                pd = {"incidence_deg": inc.astype(np.float32), "station": st.astype(np.float32)}
        mesh = meshio.Mesh(V, [("quad", quads)], point_data=pd)
        target = d / mesh_file_name(result, result.frames[i], fmt)
        with _replacing(target, MESH_FORMATS[fmt], "mesh", "mesh file") as tmp:
            if fmt == "vtk":
                meshio.write(tmp, mesh, file_format="vtk", binary=True)
            elif fmt == "ply":
                meshio.write(tmp, mesh, file_format="ply", binary=True)
            else:
                meshio.write(tmp, mesh, file_format="obj")
        written.append(target)
        entries.append((float(result.time_s[i]), target.name))
    if fmt == "vtk":
        lines = [
            '<?xml version="1.0"?>',
            '<VTKFile type="Collection" version="0.1" byte_order="LittleEndian">',
            "  <Collection>",
        ]
        lines += [
            f'    <DataSet timestep="{t:.9g}" group="" part="0" file={quoteattr(f)}/>'
            for t, f in entries
        ]
        lines += ["  </Collection>", "</VTKFile>", ""]
        stem = mesh_file_name(result, 0, "vtk").rsplit("_", 1)[0]
        written.append(
            write_text_atomic(
                d / f"{stem}.pvd", "\n".join(lines), kind="text", what="ParaView series file"
            )
        )
    report_progress(progress, 1.0, f"wrote {len(idx)} meshes")
    return written


@dataclass(frozen=True)
class AnalysisFiles:
    """What `analyze_to_files` wrote: the result and the files."""

    result: AnalysisResult
    results_h5: Path
    csv: Path | None = None
    meshes: tuple[Path, ...] = ()


def analyze_to_files(
    project,
    wing,
    output: str | os.PathLike,
    *,
    csv_path=None,
    body_csv=None,
    wing_angles_csv=None,
    mesh_dir=None,
    mesh_format: str = "vtk",
    template=None,
    cutoff: float | str = "auto",
    cutoff_mode: str = "wing",
    cutoff_convention: str = "matlab",
    max_gap: int = 3,
    monte_carlo: int = 0,
    analytic_errors: bool = True,
    monte_carlo_workers: int | None = None,
    phase=None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
) -> AnalysisFiles:
    """What ``wingdigitizer analyze`` does: analyse ``project`` (a path, opened read-only, or
    a `Session`) for ``wing`` (a `WingDefinition`) and write ``results.h5`` to ``output``,
    the kinematics table to ``csv_path``, the body angles to ``body_csv``, the wing's angles
    in the body frame to ``wing_angles_csv`` and one mesh per frame into ``mesh_dir`` (each
    optional). The project is only read. ``phase(name)``, if given, is called as the work
    moves from "analyse" to "write" to "meshes" (the command's progress bar shows it);
    ``progress`` and ``cancel`` go to every part.

    The parts, each a function the batch runner (`wingdigitizer.batch`) calls as a task of
    its own: `check_analysis_outputs`, `prepare_project_analysis` (the analysis, and with
    ``monte_carlo`` draws all that needs none of them), the draws and their errors
    (`wingdigitizer.analysis.pipeline.complete_analysis`; the batch spreads the draws over
    its workers and gives them to `finish_analysis` in draw order: the same numbers to the
    last bit), `write_analysis_files`.
    """
    from wingdigitizer.analysis.pipeline import complete_analysis

    check_analysis_outputs(
        output,
        csv_path=csv_path,
        body_csv=body_csv,
        wing_angles_csv=wing_angles_csv,
        mesh_format=mesh_format,
        monte_carlo=monte_carlo,
    )
    if phase is not None:
        phase("analyse")
    prepared = prepare_project_analysis(
        project,
        wing,
        template=template,
        cutoff=cutoff,
        cutoff_mode=cutoff_mode,
        cutoff_convention=cutoff_convention,
        max_gap=max_gap,
        monte_carlo=monte_carlo,
        analytic_errors=analytic_errors,
        monte_carlo_workers=monte_carlo_workers,
        progress=progress,
        cancel=cancel,
    )
    result = complete_analysis(
        prepared, workers=monte_carlo_workers, progress=progress, cancel=cancel
    )
    return write_analysis_files(
        result,
        output,
        csv_path=csv_path,
        body_csv=body_csv,
        wing_angles_csv=wing_angles_csv,
        mesh_dir=mesh_dir,
        mesh_format=mesh_format,
        phase=phase,
        progress=progress,
        cancel=cancel,
    )


def check_analysis_outputs(
    output,
    *,
    csv_path=None,
    body_csv=None,
    wing_angles_csv=None,
    mesh_format: str = "vtk",
    monte_carlo: int = 0,
) -> None:
    """`analyze_to_files`'s checks before any work: the draws, the output folders, the mesh
    format (one `InputError` naming the option)."""
    if monte_carlo < 0 or monte_carlo == 1:
        raise InputError(f"--monte-carlo needs at least 2 draws (or 0 for none), got {monte_carlo}")
    for opt, f in (
        ("-o", output),
        ("--csv", csv_path),
        ("--body-csv", body_csv),
        ("--wing-angles-csv", wing_angles_csv),
    ):
        if f and not Path(f).absolute().parent.is_dir():
            raise InputError(
                f"{opt}: the folder {Path(f).absolute().parent} does not exist", path=f
            )
    if mesh_format not in MESH_FORMATS:
        raise InputError(f"unknown mesh format {mesh_format!r} (one of {', '.join(MESH_FORMATS)})")


def prepare_project_analysis(
    project,
    wing,
    *,
    template=None,
    cutoff: float | str = "auto",
    cutoff_mode: str = "wing",
    cutoff_convention: str = "matlab",
    max_gap: int = 3,
    monte_carlo: int = 0,
    analytic_errors: bool = True,
    monte_carlo_workers: int | None = None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
):
    """`analyze_to_files`'s first part: `prepare_analysis` of ``project`` (a path, opened
    read-only for the while, or a `Session`) with the command's options; a
    `PreparedAnalysis`."""
    from wingdigitizer.analysis.pipeline import prepare_analysis
    from wingdigitizer.digitize.session import Session

    options = dict(
        cutoff=cutoff,
        cutoff_mode=cutoff_mode,
        cutoff_convention=cutoff_convention,
        max_gap=max_gap,
        monte_carlo=monte_carlo,
        template=template,
        analytic_errors=analytic_errors,
        monte_carlo_workers=monte_carlo_workers,
        progress=progress,
        cancel=cancel,
    )
    if isinstance(project, Session):
        return prepare_analysis(project, wing, **options)
    from wingdigitizer.io.project import opened_project

    # Read-only: no lock file beside the project, and never a write to it.
    with opened_project(project, read_only=True) as session:
        return prepare_analysis(session, wing, **options)


def write_analysis_files(
    result: AnalysisResult,
    output,
    *,
    csv_path=None,
    body_csv=None,
    wing_angles_csv=None,
    mesh_dir=None,
    mesh_format: str = "vtk",
    phase=None,
    progress: ProgressCallback | None = None,
    cancel: CancelCallback | None = None,
    mesh_rows: dict[str, np.ndarray] | None = None,
) -> AnalysisFiles:
    """`analyze_to_files`'s last part: write the files of ``result`` (an `AnalysisResult`);
    ``mesh_rows`` as `write_results_h5` takes them."""
    if phase is not None:
        phase("write")
    h5 = write_results_h5(result, output, progress=progress, cancel=cancel, mesh_rows=mesh_rows)
    csv_out = write_kinematics_csv(result, csv_path) if csv_path else None
    if body_csv:
        write_body_csv(result, body_csv)
    if wing_angles_csv:
        write_wing_angles_csv(result, wing_angles_csv)
    meshes: list[Path] = []
    if mesh_dir:
        if phase is not None:
            phase("meshes")
        meshes = write_meshes(result, mesh_dir, mesh_format, progress=progress, cancel=cancel)
    return AnalysisFiles(result, h5, csv_out, tuple(meshes))
