"""The steps of one recording, as they run on a Dask worker.

Each step is the library function its command calls: ``track`` is
`wingdigitizer.tracking.run.track_project` (``wingdigitizer track``), ``analyze`` and
``monte-carlo`` are one task, `wingdigitizer.analysis.export.analyze_to_files`
(``wingdigitizer analyze [--monte-carlo N]``: the draws run beside the one analysis), ``meshes`` is `wingdigitizer.analysis.export.write_meshes`
(``analyze --mesh-dir``; here from the written ``results.h5``, `ResultsFile`), and
``export-points`` is `wingdigitizer.io.dltdv.export_dltdv` (``wingdigitizer
export-points``). Projects are opened read-only and never written; everything goes to the
recording's own output folder.

`run_step` never raises for a recording's own failure: it returns the state with a one-line
``error`` (and the later steps pass it on untouched), so that one damaged recording is a row
of the summary, not the end of the batch.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import logging
import os
import resource
import shutil
import time
from pathlib import Path

from wingdigitizer.batch.spec import Recording

__all__ = [
    "OUTPUT_NAMES",
    "one_line_reason",
    "run_step",
    "start_state",
    "task_steps",
    "tune_malloc",
]

#: What a recording's output folder holds (removed before a recording runs again).
OUTPUT_NAMES = ("results.h5", "kinematics.csv", "tracked.wdproj", "meshes", "points")


def one_line_reason(exc: BaseException) -> str:
    """An exception as one line: an `InputError`'s own words, else its type and message."""
    from wingdigitizer.errors import InputError

    text = (
        str(exc)
        if isinstance(exc, InputError | OSError)
        else (f"{type(exc).__name__}: {exc}" if str(exc) else type(exc).__name__)
    )
    if isinstance(exc, OSError) and exc.filename and str(exc.filename) not in text:
        text = f"{exc.filename}: {exc.strerror or exc}"
    text = " ".join(text.split())
    return text if len(text) <= 300 else text[:297] + "..."


def start_state(rec: Recording, out_root: str) -> dict:
    return {
        "name": rec.name,
        "project": str(rec.project),
        "out": str(Path(out_root) / rec.name),
        "error": None,
        "failed_step": None,
        "done_steps": [],
        "seconds": 0.0,
        "analysis_project": str(rec.project),
        "metrics": {},
    }


log = logging.getLogger(__name__)

#: glibc's ``mallopt`` parameters (malloc.h) and the values a worker runs with: arrays up to
#: 32 MiB come from the heap, and up to 64 MiB of free heap is kept rather than handed back.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
_MMAP_THRESHOLD = 32 * 2**20
_TRIM_THRESHOLD = 64 * 2**20
_malloc_tuned: bool | None = None


def tune_malloc() -> bool:
    """Undo, in this process, the allocator setting Dask's Nanny starts its workers with.

    The Nanny sets ``MALLOC_TRIM_THRESHOLD_=65536`` (``distributed.nanny.pre-spawn-environ``)
    so that freed memory goes back to the system at once. Setting it switches off glibc's
    dynamic mmap threshold: every array above 128 KiB is then mapped and unmapped afresh,
    and each of its pages faults in again. The analysis allocates many such temporaries, and
    ran 1.6x slower in a worker than in a plain process (1.6 -> 2.7 s CPU a 150-frame
    recording). This sets the thresholds the dynamic rule reaches on its own (32 MiB, trim at
    2x), on any cluster, without asking the user to configure their workers. glibc only
    (Linux); elsewhere, or if ``mallopt`` is missing, nothing happens. Returns whether the
    thresholds were set; runs once per process."""
    global _malloc_tuned
    if _malloc_tuned is not None:
        return _malloc_tuned
    _malloc_tuned = False
    name = ctypes.util.find_library("c") if os.uname().sysname == "Linux" else None
    try:
        libc = ctypes.CDLL(name) if name else None
        mallopt = getattr(libc, "mallopt", None)
        if mallopt is not None:
            _malloc_tuned = bool(
                mallopt(_M_MMAP_THRESHOLD, _MMAP_THRESHOLD)
                and mallopt(_M_TRIM_THRESHOLD, _TRIM_THRESHOLD)
            )
    except OSError as e:  # no C library to load: keep the allocator as it is
        log.debug("mallopt unavailable: %s", e)
    log.debug("worker allocator thresholds set: %s", _malloc_tuned)
    return _malloc_tuned


def _peak_mb() -> float:
    r = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return r / 1024.0 if os.uname().sysname != "Darwin" else r / 2**20


def run_step(step: str, rec: Recording, state: dict) -> dict:
    """Run ``step`` of ``rec`` (after the steps in ``state``); returns the new state."""
    state = dict(state, metrics=dict(state["metrics"]), done_steps=list(state["done_steps"]))
    if state["error"] is not None:
        return state
    tune_malloc()
    t0, c0 = time.perf_counter(), time.process_time()
    try:
        out = Path(state["out"])
        if not state["done_steps"]:
            _fresh_folder(out)
        _STEPS[step](rec, state, out)
        state["done_steps"].append(step)
    except Exception as exc:  # a recording's failure is a row of the summary, not the end
        state["error"] = one_line_reason(exc)
        state["failed_step"] = step
    state["seconds"] += time.perf_counter() - t0
    state["metrics"]["cpu_seconds"] = round(
        state["metrics"].get("cpu_seconds", 0.0) + time.process_time() - c0, 2
    )
    state["metrics"]["worker_peak_mb"] = round(_peak_mb(), 1)
    state["metrics"]["worker"] = f"{os.uname().nodename}:{os.getpid()}"
    return state


def _fresh_folder(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    for name in OUTPUT_NAMES:
        p = out / name
        if p.is_dir() and not p.is_symlink():
            shutil.rmtree(p)
        elif p.exists() or p.is_symlink():
            p.unlink()


def _track(rec: Recording, state: dict, out: Path) -> None:
    from wingdigitizer.tracking import TrackOptions
    from wingdigitizer.tracking.run import track_project

    t = rec.track
    opts = TrackOptions(
        search_px=float(t.get("search", 8.0)),
        template_px=int(t.get("template", 11)),
        method=t.get("method", "ssd"),
        rpe_threshold_px=t.get("rpe"),
        overwrite=bool(t.get("overwrite")),
        workers=1,
    )  # one core per Dask worker
    points = t.get("points")
    if isinstance(points, list):
        points = ",".join(points)
    run = track_project(
        rec.project,
        output=out / "tracked.wdproj",
        read_only=True,
        reference=t.get("reference"),
        guide=t.get("guide"),
        predictive=bool(t.get("predictive")),
        points=points,
        frames=t.get("frames"),
        backward=bool(t.get("backward")),
        max_failures=int(t.get("max_failures", 3)),
        options=opts,
    )
    state["analysis_project"] = str(run.saved)
    rep = run.report
    state["metrics"].update(
        tracked_placed=int(rep.placed),
        tracked_flagged=int(rep.flagged),
        review_queue=int(run.review_queue),
    )
    if run.warnings:
        state["metrics"]["warnings"] = state["metrics"].get("warnings", 0) + len(run.warnings)


def _analyze(rec: Recording, state: dict, out: Path) -> None:
    import numpy as np

    from wingdigitizer.analysis.export import analyze_to_files
    from wingdigitizer.analysis.wingdef import load_wing_definition

    wing = load_wing_definition(rec.wing)
    template = None
    if rec.template is not None:
        from wingdigitizer.analysis.template import load_template

        template = load_template(rec.template)
    a = rec.analyze
    mc = rec.monte_carlo if "monte-carlo" in rec.steps else 0
    done = analyze_to_files(
        state["analysis_project"],
        wing,
        out / "results.h5",
        csv_path=out / "kinematics.csv",
        template=template,
        cutoff=a.get("cutoff", "auto"),
        cutoff_mode=a.get("cutoff_mode", "wing"),
        max_gap=int(a.get("max_gap", 3)),
        monte_carlo=mc,
        analytic_errors=bool(a.get("analytic", True)),
        monte_carlo_workers=1,
    )
    r = done.result
    m = state["metrics"]
    m.update(
        frames=int(r.n_frames),
        points=len(r.point_names),
        frames_measured=int(r.valid.sum()),
        frames_skipped=len(r.skipped),
        cutoff=r.cutoff_summary(),
    )
    t = r.timing
    m["wingbeat_hz"] = (
        round(float(r.fps / t.period_frames), 3)
        if np.isfinite(t.period_frames) and t.period_frames > 0
        else None
    )
    ok = r.valid
    if ok.any():
        inc = r.incidence[ok]
        m["incidence_min_deg"] = round(float(np.nanmin(inc)), 3)
        m["incidence_max_deg"] = round(float(np.nanmax(inc)), 3)
    if r.errors is not None:
        ws = r.errors.worst_sd()
        m.update(
            incidence_sd_deg_worst=round(float(ws["incidence_sd"]), 4),
            twist_sd_deg_worst=round(float(ws["twist_sd"]), 4),
            camber_sd_pct_worst=round(float(ws["camber_sd"]), 4),
            monte_carlo_draws=int(r.errors.n_draws),
        )
    m["warnings"] = m.get("warnings", 0) + len(r.warnings)


def _meshes(rec: Recording, state: dict, out: Path) -> None:
    from wingdigitizer.analysis.export import ResultsFile, write_meshes

    files = write_meshes(ResultsFile(out / "results.h5"), out / "meshes", rec.mesh_format)
    state["metrics"]["mesh_files"] = len(files)


def _export_points(rec: Recording, state: dict, out: Path) -> None:
    from wingdigitizer.io.dltdv import export_dltdv
    from wingdigitizer.io.project import opened_project

    (out / "points").mkdir(exist_ok=True)
    with opened_project(state["analysis_project"], read_only=True) as session:
        files = export_dltdv(session, str(out / "points" / f"{rec.name}_"), origin=rec.origin)
    state["metrics"]["point_files"] = len(files)


_STEPS = {"track": _track, "analyze": _analyze, "meshes": _meshes, "export-points": _export_points}


def task_steps(rec: Recording) -> list[str]:
    """The tasks of a recording, in order: its steps, with ``monte-carlo`` run inside
    ``analyze`` (as ``analyze --monte-carlo N`` does: one analysis, its draws beside it)."""
    return [s for s in rec.steps if s != "monte-carlo"]
