"""results.h5: size and write time per 1,000 frames with meshes, new writer vs old (issue 25).

Run from the repository root::

    python tests/benchmarks/bench_results_h5.py [--frames 1000]

Analyses 1,000 frames x 40 points (the analysis benchmark's synthetic wing, automatic
cut-off), then writes results.h5 with the writer as it is (format 2: spline meshes stored as
rows + camber coefficients and rebuilt on demand, no per-frame dataset writes, large arrays
compressed) and, the peer in the same run, with the writer as it was (format 1: every
100 x 100 mesh rebuilt and written as float32 vertices, three small writes per frame),
best of 3 each. Also times rebuilding all meshes from the new file (`read_meshes`) and checks
they equal the analysis's own meshes.

Goal (issue 25): <= 100 MB and <= 2 s per 1,000 frames with meshes.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
import time
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))
sys.path.insert(0, str(Path(__file__).resolve().parent))

from bench_analysis import forty_points  # noqa: E402

from wingdigitizer.analysis.export import (  # noqa: E402
    FORMAT_NAME,
    ResultsFile,
    _replacing,
    _software_version,
    _strings,
    check_cancel,
    kinematics_csv_text,
    read_meshes,
    report_progress,
    write_results_h5,
)
from wingdigitizer.analysis.pipeline import analyze_points  # noqa: E402
from wingdigitizer.synthetic.wing import WingScene  # noqa: E402

FORMAT_VERSION_1 = 1


def write_results_h5_v1(result, path, *, progress=None, cancel=None) -> Path:
    """The writer before issue 25 (format 1), verbatim but for its name: the peer."""
    import h5py

    path = Path(path)
    F = result.n_frames
    ns, nc = result.n_span, result.n_chord
    with _replacing(path, ".h5", "results", "results file") as tmp, h5py.File(tmp, "w") as h:
        h.attrs["format"] = FORMAT_NAME
        h.attrs["format_version"] = FORMAT_VERSION_1
        h.attrs["software"] = "wingdigitizer"
        h.attrs["software_version"] = _software_version()
        h.attrs["created"] = datetime.now(UTC).isoformat(timespec="seconds")
        h.attrs["source"] = result.source or ""
        h.attrs["calibration_sha256"] = result.calibration_sha256 or ""
        h.attrs["wing"] = json.dumps(result.wing.to_dict())
        h.attrs["parameters"] = json.dumps(result.parameters)
        h.attrs["warnings"] = json.dumps(result.warnings)
        h.attrs["method"] = result.method
        if result.template_fit is not None:
            tf = result.template_fit
            tg = h.create_group("template")
            tg.attrs["name"] = tf.template.name or ""
            tg.attrs["path"] = tf.template.path or ""
            tg["fitted"] = tf.fitted
            tg["area_deviation"] = tf.area_deviation
            tg["feature_rms_mm"] = tf.feature_rms_mm
            tg["outline_rms_mm"] = tf.outline_rms_mm
            tg["ctrl_mm"] = tf.ctrl
        fr = result.filtered
        p = h.create_group("points")
        _strings(p, "names", result.point_names)
        p["raw"] = result.raw
        p["filtered"] = fr.X
        p["error_mm"] = fr.error_mm
        p["interpolated"] = fr.interpolated
        p["unfiltered"] = fr.unfiltered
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
        if result.errors is not None:
            e = result.errors
            k["incidence_sd_deg"] = e.incidence_sd
            k["twist_sd_deg"] = e.twist_sd
            k["camber_sd_pct"] = e.camber_sd
            k.attrs["monte_carlo_draws"] = e.n_draws
            k.attrs["monte_carlo_sigma_px"] = e.sigma_px
            k.attrs["monte_carlo_method"] = str(
                result.parameters.get("monte_carlo_method", "spline")
            )
            if getattr(e, "analytic", None) is not None:
                k["incidence_sd_analytic_deg"] = e.analytic["incidence_sd"]
                k["twist_sd_analytic_deg"] = e.analytic["twist_sd"]
                k["camber_sd_analytic_pct"] = e.analytic["camber_sd"]
        k["skipped_frames"] = np.array(sorted(result.skipped), dtype=int)
        _strings(k, "skipped_reasons", [result.skipped[f] for f in sorted(result.skipped)])
        m = h.create_group("mesh")
        m.attrs["n_span"], m.attrs["n_chord"] = ns, nc
        v = m.create_dataset(
            "vertices", (F, ns, nc, 3), dtype=np.float32, chunks=(1, ns, nc, 3), fillvalue=np.nan
        )
        st = m.create_dataset("stations", (F, ns), dtype=np.float32, fillvalue=np.nan)
        mi = m.create_dataset("incidence_deg", (F, ns), dtype=np.float32, fillvalue=np.nan)
        for i in range(F):
            if i % 50 == 0:
                check_cancel(cancel)
                report_progress(progress, i / max(F, 1), f"meshes: frame {i} of {F}")
            if result.surfaces[i] is None:
                continue
            v[i] = result.mesh(i).astype(np.float32)
            st[i] = result.mesh_stations(i)
            mi[i] = result.mesh_incidence(i)
    report_progress(progress, 1.0, f"wrote {path.name}")
    return path


class PerFrameSurfaces:
    """A result's lazily fitted surfaces seen as a plain sequence: `write_results_h5` then
    fits each frame's surface and computes its mesh rows frame by frame (the writer of
    round 4, before the rows of all frames at once)."""

    def __init__(self, lazy) -> None:
        self.lazy = lazy

    def __len__(self) -> int:
        return len(self.lazy)

    def __getitem__(self, i):
        return self.lazy[i]

    def __iter__(self):
        return iter(self.lazy)


def fresh(result, per_frame: bool = False):
    """``result`` with none of its surfaces fitted yet (as the analysis returns it)."""
    import dataclasses

    from wingdigitizer.analysis.pipeline import LazySurfaces

    s = result.surfaces
    lazy = LazySurfaces(s.wing, s.idx, s.X, s.sag, s.valid)
    return dataclasses.replace(result, surfaces=PerFrameSurfaces(lazy) if per_frame else lazy)


ROUND4 = "round 4 (format 2, rows frame by frame)"


def csv_per_value(result) -> str:
    """kinematics.csv as written before round 5 (one `_fmt` call per value): the peer."""
    import csv
    import io

    from wingdigitizer.analysis.export import CSV_COLUMNS, ERROR_COLUMNS, _fmt

    out = io.StringIO()
    w = csv.writer(out, lineterminator="\n")
    e = result.errors
    w.writerow(CSV_COLUMNS + (ERROR_COLUMNS if e is not None else ()))
    for i, f in enumerate(result.frames):
        t, th = result.time_s[i], result.timing.t_hat[i]
        for k, s in enumerate(result.stations):
            row = [int(f), f"{t:.6f}", _fmt(th, 4), result.wing.name, f"{s:g}"]
            row += [_fmt(a[i, k], 3) for a in (result.incidence, result.twist)]
            row += [_fmt(a[i, k], 3) for a in (result.camber, result.chord)]
            row.append(result.source or "")
            if e is not None:
                row += [_fmt(a[i, k], 3) for a in (e.incidence_sd, e.twist_sd, e.camber_sd)]
            w.writerow(row)
    return out.getvalue()


def _uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def main() -> None:
    import h5py

    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    n = ap.parse_args().frames
    print(f"load before: {_uptime()}")
    scene = WingScene(n_frames=n)
    names, w, wing = forty_points(scene)
    f = scene.frames
    X = scene.wing_surface(f[:, None], w[None, :, 0], w[None, :, 1])
    X = X + np.random.default_rng(0).normal(0, 0.05, X.shape)
    r = analyze_points(
        names, X, wing, fps=scene.fps, error_mm=np.full(X.shape[:2], 0.09), cutoff="auto"
    )
    per = 1000 / n
    out = {}
    with tempfile.TemporaryDirectory() as d:
        for label, fn, per_frame in (
            ("new (format 2)", write_results_h5, False),
            (ROUND4, write_results_h5, True),
            ("old (format 1)", write_results_h5_v1, True),
        ):
            times, cpus = [], []
            for k in range(3):
                p = Path(d) / f"{k}-{label[:3]}.h5"
                rk = fresh(r, per_frame)  # no surface fitted yet, as after the analysis
                t, c = time.perf_counter(), time.process_time()
                fn(rk, p)
                times.append(time.perf_counter() - t)
                cpus.append(time.process_time() - c)
                size = p.stat().st_size / 1e6
                if k < 2:
                    p.unlink()
            out[label] = (min(times), min(cpus), size, p)
            if label == ROUND4:
                rows_file = p
            print(
                f"{label}: {min(times) * per:.2f} s wall, {min(cpus) * per:.2f} s CPU "
                f"(best of 3), {size * per:.1f} MB per 1,000 frames"
            )
        rf = ResultsFile(out["new (format 2)"][3])
        t = time.perf_counter()
        worst = 0.0
        for i in range(n):
            m = rf.mesh(i)
            if m is not None:
                worst = max(worst, float(np.nanmax(np.abs(m - r.mesh(i)))))
        t_each = time.perf_counter() - t
        with h5py.File(out["new (format 2)"][3], "r") as h:
            t = time.perf_counter()
            meshes = read_meshes(h)
            t_read = time.perf_counter() - t
        with h5py.File(out["old (format 1)"][3], "r") as h:
            t = time.perf_counter()
            old_meshes = h["mesh/vertices"][()]
            t_old = time.perf_counter() - t
        print(
            f"{n} meshes rebuilt one by one from the new file (ResultsFile.mesh) and compared "
            f"with the analysis's own: {t_each:.2f} s (both built), largest difference "
            f"{worst:.1e} mm"
        )
        print(
            f"all {n} meshes from the new file at once (read_meshes): {t_read:.2f} s, largest difference "
            f"from the analysis's meshes {worst:.1e} mm; from the old file (read): "
            f"{t_old:.2f} s, float32 ({float(np.nanmax(np.abs(old_meshes - meshes))):.1e} mm)"
        )
        # the rows against the round-4 writer's, frame by frame
        with h5py.File(out["new (format 2)"][3], "r") as h, h5py.File(rows_file, "r") as h4:
            diff = max(
                float(np.nanmax(np.abs(h["mesh"][k][()] - h4["mesh"][k][()]))) for k in h4["mesh"]
            )
        print(
            f"mesh rows against the round-4 writer's (frame by frame): largest difference {diff:.1e}"
        )
        # kinematics.csv: column by column against one value at a time (the same bytes)
        cs, co = [], []
        for _ in range(3):
            c = time.process_time()
            text = kinematics_csv_text(r)
            cs.append(time.process_time() - c)
            c = time.process_time()
            text_old = csv_per_value(r)
            co.append(time.process_time() - c)
        print(
            f"kinematics.csv text: {min(cs) * per:.3f} s CPU per 1,000 frames, one value at a "
            f"time (the writer before) {min(co) * per:.3f} s; the same bytes: {text == text_old}"
        )
    new, old, r4 = out["new (format 2)"], out["old (format 1)"], out[ROUND4]
    print(
        json.dumps(
            {
                "frames": n,
                "new_s": round(new[0], 3),
                "new_mb": round(new[2], 2),
                "new_cpu_s": round(new[1], 3),
                "round4_s": round(r4[0], 3),
                "round4_cpu_s": round(r4[1], 3),
                "old_s": round(old[0], 3),
                "old_cpu_s": round(old[1], 3),
                "old_mb": round(old[2], 2),
                "speedup": round(old[0] / new[0], 1),
                "smaller": round(old[2] / new[2], 1),
            }
        )
    )
    ok = new[1] * per <= 2.0 and new[2] * per <= 100
    print(
        f"GOAL (<= 100 MB and <= 2 s per 1,000 frames with meshes; time as CPU s, since the "
        f"wall time of a shared machine measures its load): {'met' if ok else 'NOT met'} "
        f"({new[2] * per:.1f} MB, {new[1] * per:.2f} s CPU, {new[0] * per:.2f} s wall)"
    )
    print(f"load after: {_uptime()}")


if __name__ == "__main__":
    main()
