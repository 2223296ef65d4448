"""The steps of one recording, as they run on a Dask worker.

Each step is the library function its command calls: ``track`` is
`wingdigitizer.tracking.run.track_project` (``wingdigitizer track``), ``analyze`` is
`wingdigitizer.analysis.export.analyze_to_files` (``wingdigitizer analyze``); with
``monte-carlo`` (``analyze --monte-carlo N``) it runs as the parts that function is made of,
each a task (`analysis_task`, `draws_input`, `draws_task` per draw on any worker,
`rows_task` beside them, `finish_task`: `split_analysis`), ``meshes`` is `wingdigitizer.analysis.export.write_meshes`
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
    "analysis_task",
    "draw_pieces",
    "draws_input",
    "draws_task",
    "finish_task",
    "split_analysis",
    "task_count",
    "one_line_reason",
    "rows_task",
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
        "tasks": [],  # where and when each task ran (`_task_record`)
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
    return _run(state, step, step, lambda st, out: _STEPS[step](rec, st, out))


def _copy(state: dict) -> dict:
    return dict(
        state,
        metrics=dict(state["metrics"]),
        done_steps=list(state["done_steps"]),
        tasks=list(state.get("tasks", [])),
    )


def _worker_name() -> str:
    return f"{os.uname().nodename}:{os.getpid()}"


def _task_record(task: str, t0: float, c0: float, w0: float) -> dict:
    """A task's record (`state["tasks"]`): where and when it ran, its wall and CPU time."""
    return {
        "task": task,
        "worker": _worker_name(),
        "start": round(w0, 3),
        "end": round(time.time(), 3),
        "seconds": round(time.perf_counter() - t0, 3),
        "cpu": round(time.process_time() - c0, 3),
    }


def _run(state: dict, step: str, task: str, work, complete: bool = True) -> dict:
    """``work(state, out)`` as a task of ``step``: timed, its error kept as the state's."""
    state = _copy(state)
    if state["error"] is not None:
        return state
    tune_malloc()
    t0, c0, w0 = time.perf_counter(), time.process_time(), time.time()
    try:
        out = Path(state["out"])
        if not state["done_steps"] and task in (step, "analysis"):
            _fresh_folder(out)
        work(state, out)
        if complete:
            state["done_steps"].append(step)
    except Exception as exc:  # a recording's failure is a row of the summary, not the end
        state["error"] = one_line_reason(exc)
        state["failed_step"] = step
    rec = _task_record(task, t0, c0, w0)
    _account(state, rec)
    state["metrics"]["worker_peak_mb"] = round(_peak_mb(), 1)
    state["metrics"]["worker"] = rec["worker"]
    return state


def _account(state: dict, rec: dict) -> None:
    state["tasks"].append(rec)
    state["seconds"] += rec["seconds"]
    state["metrics"]["cpu_seconds"] = round(
        state["metrics"].get("cpu_seconds", 0.0) + rec["cpu"], 2
    )


# ------------------------------------------------ a Monte Carlo analyze step, split up
#: The most tasks a recording's Monte Carlo draws are split into (each a few draws).
MAX_DRAW_TASKS = 20


def split_analysis(rec: Recording) -> bool:
    """Whether ``rec``'s analyze step runs as tasks of its own (it has Monte Carlo draws):
    `analysis_task` -> `draws_input` -> `draws_task` per piece (`draw_pieces`, on any
    worker), and `rows_task` beside them -> `finish_task` (on any worker)."""
    return "analyze" in rec.steps and "monte-carlo" in rec.steps and rec.monte_carlo >= 2


def draw_pieces(rec: Recording) -> list[tuple[int, int]]:
    """``(start, count)`` of each draw task of ``rec``: one draw each, or a few when there
    are more than `MAX_DRAW_TASKS` draws."""
    n = int(rec.monte_carlo)
    size = max(1, -(-n // MAX_DRAW_TASKS))
    return [(a, min(size, n - a)) for a in range(0, n, size)]


def task_count(rec: Recording) -> int:
    """How many tasks ``rec`` runs (the batch's progress counts them)."""
    n = len(task_steps(rec))
    return n + 3 + len(draw_pieces(rec)) if split_analysis(rec) else n


def analysis_task(rec: Recording, state: dict) -> dict:
    """The analyze step's first task: the analysis and all of its errors that needs no draws
    (`wingdigitizer.analysis.export.prepare_project_analysis`, as ``analyze`` runs it).
    Returns ``{"state", "prepared"}``; the prepared analysis stays on this worker
    unless `finish_task` runs elsewhere (8 MB pickled for 1,000 frames); the draws get
    only `draws_input`."""
    prepared = None

    def work(st: dict, out: Path) -> None:
        nonlocal prepared
        from wingdigitizer.analysis.export import (
            check_analysis_outputs,
            prepare_project_analysis,
        )

        opts = _analysis_options(rec, out)
        check_analysis_outputs(
            out / "results.h5", csv_path=out / "kinematics.csv", monte_carlo=opts["monte_carlo"]
        )
        prepared = prepare_project_analysis(st["analysis_project"], opts.pop("wing"), **opts)

    state = _run(state, "analyze", "analysis", work, complete=False)
    return {"state": state, "prepared": prepared}


def draws_input(part: dict) -> dict:
    """What the draws need of an `analysis_task`'s result: ``{"draws": KinematicsDraws}``
    (the draw's analysis, the rig, the points, the noise; a few MB), ``{"draws": None}`` if
    the analysis failed.

    In a dict, as every task's result here: Dask sends the type of each result to the
    client, which unpickles it, and a `KinematicsDraws` made the batch's process import the
    Monte Carlo module and scipy (0.3-0.9 s of CPU on its event loop, the scheduler's,
    which handed out no task meanwhile)."""
    prepared = part["prepared"]
    return {"draws": None if prepared is None else prepared.draws}


def draws_task(part: dict, start: int, count: int) -> dict:
    """Draws ``start`` .. ``start + count - 1`` of a recording's Monte Carlo
    (`KinematicsDraws.run` of `draws_input`'s ``draws``), on any worker: ``{"start",
    "outputs", "error", "task"}``."""
    draws = part["draws"]
    if draws is None:  # the analysis failed: its error goes on in `finish_task`
        return {"start": start, "outputs": [], "error": None, "task": None}
    tune_malloc()
    t0, c0, w0 = time.perf_counter(), time.process_time(), time.time()
    try:
        outputs, error = draws.run(start, count), None
    except Exception as exc:
        outputs, error = [], one_line_reason(exc)
    return {
        "start": start,
        "outputs": outputs,
        "error": error,
        "task": _task_record(f"draws {start}-{start + count - 1}", t0, c0, w0),
    }


def rows_task(part: dict) -> dict:
    """The mesh rows ``results.h5`` stores for an `analysis_task`'s result
    (`wingdigitizer.analysis.export.results_mesh_rows`: every frame's at once, 0.25 s of CPU
    of a 1,000-frame write), on any worker while the draws run, so that `finish_task`, the
    serial end of a recording, only writes them: ``{"rows", "task"}``. The rows are those the
    write would compute (the same function on the same analysis, to the last bit); None
    (the analysis failed, a template fit, or any error here) leaves them to the finish, as
    ``analyze`` computes them."""
    prepared = part["prepared"]
    if prepared is None:
        return {"rows": None, "task": None}
    tune_malloc()
    t0, c0, w0 = time.perf_counter(), time.process_time(), time.time()
    try:
        from wingdigitizer.analysis.export import results_mesh_rows

        rows = results_mesh_rows(prepared.result)
    except Exception as exc:  # the finish computes them (and fails with the reason, if any)
        log.debug("mesh rows left to the finish: %s", one_line_reason(exc))
        rows = None
    return {"rows": rows, "task": _task_record("mesh rows", t0, c0, w0)}


def finish_task(rec: Recording, part: dict, *draws: dict, rows: dict | None = None) -> dict:
    """The analyze step's last task, on any worker: the errors from all the draws
    in draw order (`finish_analysis`: the same numbers, to the last bit, as ``analyze
    --monte-carlo N``), then results.h5 (with the mesh rows of `rows_task`, when given) and
    kinematics.csv (`write_analysis_files`). Returns the recording's state."""
    from wingdigitizer.analysis.export import write_analysis_files
    from wingdigitizer.analysis.pipeline import finish_analysis

    state = _copy(part["state"])
    ordered = sorted(draws, key=lambda d: d["start"])
    for d in ordered:
        if d["task"] is not None:
            _account(state, d["task"])
    if rows is not None and rows["task"] is not None:
        _account(state, rows["task"])
    mesh_rows = None if rows is None else rows["rows"]
    failed = next((d["error"] for d in ordered if d["error"]), None)
    if state["error"] is None and failed is not None:
        state.update(error=failed, failed_step="analyze")
    prepared = part["prepared"]

    def work(st: dict, out: Path) -> None:
        errors = prepared.draws.errors(o for d in ordered for o in d["outputs"])
        result = finish_analysis(prepared, errors)
        write_analysis_files(
            result, out / "results.h5", csv_path=out / "kinematics.csv", mesh_rows=mesh_rows
        )
        _analysis_metrics(result, st)

    return _run(state, "analyze", "finish", work)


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


def _analysis_options(rec: Recording, out: Path) -> dict:
    """The options of ``wingdigitizer analyze`` for a recording's analyze step."""
    from wingdigitizer.analysis.wingdef import load_wing_definition

    template = None
    if rec.template is not None:
        from wingdigitizer.analysis.template import load_template

        template = load_template(rec.template)
    a = rec.analyze
    return dict(
        wing=load_wing_definition(rec.wing),
        template=template,
        cutoff=a.get("cutoff", "auto"),
        cutoff_mode=a.get("cutoff_mode", "wing"),
        max_gap=int(a.get("max_gap", 3)),
        monte_carlo=rec.monte_carlo if "monte-carlo" in rec.steps else 0,
        analytic_errors=bool(a.get("analytic", True)),
        monte_carlo_workers=1,
    )


def _analyze(rec: Recording, state: dict, out: Path) -> None:
    from wingdigitizer.analysis.export import analyze_to_files

    opts = _analysis_options(rec, out)
    done = analyze_to_files(
        state["analysis_project"],
        opts.pop("wing"),
        out / "results.h5",
        csv_path=out / "kinematics.csv",
        **opts,
    )
    _analysis_metrics(done.result, state)


def _analysis_metrics(r, state: dict) -> None:
    import numpy as np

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
    """The steps of a recording that are tasks (or, ``analyze`` with draws, task graphs:
    `split_analysis`), in order: its steps, ``monte-carlo`` part of ``analyze`` (as
    ``analyze --monte-carlo N``)."""
    return [s for s in rec.steps if s != "monte-carlo"]
