"""Run a batch spec on Dask: every recording one task graph of its steps, in order.

`run_batch` fans the recordings of a `BatchSpec` out over a Dask cluster: an embedded
`distributed.LocalCluster` (one worker process per core by default, one thread each, a
memory limit per worker so that one large recording cannot take the machine) or an existing
scheduler (``scheduler="tcp://host:8786"``: a plain ``dask scheduler`` with ``dask worker``
processes, or dask-jobqueue on an HPC queue; the workers must see the same files under the
same paths). Each recording is a chain of tasks, one per step (`wingdigitizer.batch.steps`),
each the library function the step's command calls, except that an analyze step with Monte
Carlo draws is an analysis, a task per draw on any worker, and a finish on the analysis'
worker (the same numbers, to the last bit); projects are only read, outputs go to
``OUT/NAME/``.

Around the cluster:

- **failure isolation**: a step's error (a damaged file, a missing video, a worker that
  died) ends its recording with a one-line reason; the others go on;
- **the manifest** ``OUT/manifest.json`` holds, per recording, the sha256 of its inputs
  (project, the calibration inside it, wing and template files), its settings and what it
  gave. It is rewritten (atomically) as each recording ends, and a recording about to run
  again loses its entry first, so that however the batch stops the manifest only vouches
  for outputs that are there. ``resume=True`` skips recordings whose inputs and settings
  are unchanged and whose last run was done;
- **gathered results**: ``OUT/summary.csv`` (one row per recording, `SUMMARY_COLUMNS`) and
  ``OUT/kinematics_all.csv`` (every done recording's kinematics.csv rows behind a leading
  ``recording`` column);
- **progress** over recordings and steps (``progress(fraction, message)``), ``log(line)``
  for each recording's end, and ``cancel()`` polled a few times a second (Ctrl+C in the
  command): pending work is cancelled, finished recordings are kept.
"""

from __future__ import annotations

import csv
import io
import json
import logging
import os
import queue
import signal
import threading
import time
import uuid
from dataclasses import dataclass, field
from datetime import UTC, datetime
from pathlib import Path

from wingdigitizer.batch._fork import FORK_SERVER_ENV, start_fork_server
from wingdigitizer.batch.spec import BatchSpec, Recording, file_sha256
from wingdigitizer.batch.steps import start_state, task_steps
from wingdigitizer.errors import InputError

__all__ = [
    "SUMMARY_COLUMNS",
    "MANIFEST",
    "BatchOutcome",
    "run_batch",
    "recording_inputs",
    "hand_out_order",
    "start_fork_server",
    "FORK_SERVER_ENV",
]

MANIFEST = "manifest.json"
MANIFEST_FORMAT = "wingdigitizer-batch-manifest"
SUMMARY_COLUMNS = (
    "name",
    "project",
    "status",
    "error",
    "frames",
    "points",
    "seconds",
    "incidence_sd_deg_worst",
    "twist_sd_deg_worst",
    "camber_sd_pct_worst",
    "frames_measured",
    "frames_skipped",
    "wingbeat_hz",
    "incidence_min_deg",
    "incidence_max_deg",
    "cutoff",
    "tracked_placed",
    "tracked_flagged",
    "review_queue",
    "warnings",
    "steps",
    "failed_step",
    "resumed",
    "cpu_seconds",
    "worker_peak_mb",
    "worker",
    "output",
)
#: ``resumed`` of a recording that ``only`` (--only) left out of the run: its row is its
#: last run's (or ``not run``), and the exit code does not count it.
NOT_SELECTED = "not selected"
#: Exit codes of the batch command.
EXIT_OK, EXIT_FAILED, EXIT_CANCELLED = 0, 3, 130


@dataclass
class BatchOutcome:
    """What `run_batch` did: one row per recording of the spec (`SUMMARY_COLUMNS`)."""

    out: Path
    rows: list[dict]
    exit_code: int
    cancelled: bool = False
    dashboard: str | None = None
    cluster: str = ""
    files: dict = field(default_factory=dict)

    def count(self, status: str) -> int:
        return sum(r["status"] == status for r in self.rows)


# ------------------------------------------------------------------------- manifest
def _calibration_sha(project: Path) -> str | None:
    """sha256 of the calibration stored in the project (None if it has none or is unreadable)."""
    import hashlib

    try:
        import h5py

        with h5py.File(project, "r") as h:
            text = h["calibration"].attrs.get("json") if "calibration" in h else None
    except Exception:  # a damaged file fails in its run, with the reader's message
        return None
    if text is None:
        return None
    if isinstance(text, bytes):
        text = text.decode("utf-8", "replace")
    return hashlib.sha256(str(text).encode("utf-8")).hexdigest()


def recording_inputs(rec: Recording) -> dict:
    """``{kind: {"path", "sha256"}}`` of a recording's input files (and its calibration)."""
    out = {}
    for kind, p in rec.input_files().items():
        try:
            sha = file_sha256(p)
        except OSError:
            sha = None
        out[kind] = {"path": str(p), "sha256": sha}
    out["calibration"] = {
        "path": f"{rec.project} (stored in the project)",
        "sha256": _calibration_sha(rec.project),
    }
    return out


def _read_manifest(out: Path) -> dict:
    p = out / MANIFEST
    if not p.is_file():
        return {}
    try:
        data = json.loads(p.read_text(encoding="utf-8"))
    except (OSError, ValueError) as e:
        raise InputError(
            f"cannot read the batch manifest ({e}); remove it to start afresh", path=p
        ) from None
    if not isinstance(data, dict) or data.get("format") != MANIFEST_FORMAT:
        raise InputError("not a wingdigitizer batch manifest", path=p)
    recs = data.get("recordings", {})
    return recs if isinstance(recs, dict) else {}


def _write_manifest(out: Path, entries: dict, spec: BatchSpec, texts: dict | None = None) -> None:
    """Write OUT/manifest.json (atomically). ``texts``, kept by the caller between the writes
    of one batch, holds each entry's JSON text (`manifest_text`)."""
    from wingdigitizer import __version__
    from wingdigitizer.io.atomic import write_text_atomic

    data = {
        "format": MANIFEST_FORMAT,
        "format_version": 1,
        "software_version": __version__,
        "spec": None if spec.path is None else str(Path(spec.path).absolute()),
        "written": datetime.now(UTC).isoformat(timespec="seconds"),
        "recordings": entries,
    }
    write_text_atomic(out / MANIFEST, manifest_text(data, texts))


def manifest_text(data: dict, texts: dict | None = None) -> str:
    """``json.dumps(data, indent=1, sort_keys=True) + "\\n"``, to the character, with each
    recording's entry (``data["recordings"][name]``) encoded once: the manifest is written
    again as each recording ends, and encoding every entry at every write cost a season of
    N recordings N^2/2 entry encodings (0.14 ms each with 5 draws: 6.5 s of the batch's
    main thread at 300 recordings, 70 s at 1,000). ``texts`` maps a name to ``(entry,
    text)``; an entry's text is reused while the entry is the same object (entries are
    replaced, never changed in place) and dropped once the entry has gone."""
    entries = data["recordings"]
    if texts is None:
        texts = {}
    if not entries:
        return json.dumps(data, indent=1, sort_keys=True) + "\n"
    parts = []
    for name in sorted(entries):
        entry = entries[name]
        cached = texts.get(name)
        if cached is None or cached[0] is not entry:
            # at depth 2 of the file: every line but the first two spaces further in
            # (a JSON string holds no line break: the lines are the encoder's)
            text = json.dumps(entry, indent=1, sort_keys=True).replace("\n", "\n  ")
            cached = texts[name] = (entry, text)
        parts.append(f"  {json.dumps(name)}: {cached[1]}")
    for name in [n for n in texts if n not in entries]:
        del texts[name]
    head = json.dumps(dict(data, recordings={}), indent=1, sort_keys=True)
    # (`"recordings": {}` at the start of a line of the head is that key's: a string value
    # holds no line break)
    return (
        head.replace('\n "recordings": {}', '\n "recordings": {\n' + ",\n".join(parts) + "\n }", 1)
        + "\n"
    )


def _unchanged(entry: dict | None, inputs: dict, settings: dict, out: Path) -> bool:
    if not entry or entry.get("status") != "done":
        return False
    if entry.get("inputs") != inputs or entry.get("settings") != settings:
        return False
    if any(v["sha256"] is None for v in inputs.values() if v["path"]):
        return False
    folder = out / entry.get("name", "")
    need = ["results.h5"] if "analyze" in settings.get("steps", []) else []
    return folder.is_dir() and all((folder / n).exists() for n in need)


# -------------------------------------------------------------------------- cluster
log = logging.getLogger(__name__)


def _bokeh_available() -> bool:
    try:
        import bokeh  # noqa: F401
    except ImportError:
        return False
    return True


def start_client(
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    memory_limit: str | int | None = "auto",
    dashboard: bool = True,
):
    """A ``distributed.Client`` and the `LocalCluster` it runs on (None for ``scheduler``),
    and a one-line description."""
    import dask
    from distributed import Client, LocalCluster

    def quiet_client():
        # The client's own periodic look at the scheduler (every 2 s by Dask's default)
        # feeds only its repr; the runner asks when it needs to know.
        return dask.config.set({"distributed.client.scheduler-info-interval": "10s"})

    if scheduler:
        try:
            with quiet_client():
                client = Client(scheduler, timeout="30s", set_as_default=False)
        except (OSError, TimeoutError) as e:
            raise InputError(
                f"--scheduler {scheduler}: cannot reach the Dask scheduler ({e})"
            ) from None
        n = len(client.scheduler_info().get("workers", {}))
        return client, None, f"Dask scheduler {scheduler} ({n} workers now)"
    n = int(workers or os.cpu_count() or 1)
    if n < 1:
        raise InputError(f"--workers must be at least 1, got {workers}")
    # A worker killed (over its memory limit) fails its recording at once, not three times.
    # The worker processes start with Ctrl+C ignored (an ignored signal stays ignored in a
    # child): the terminal sends it to the whole process group, and the batch, not each
    # worker, decides what a Ctrl+C stops.
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        forked = start_fork_server()
        if forked:
            # Dask sets the fork server's preload list only if it has not (our server
            # is running: its list stays) and imports its own list first; skip that.
            import distributed.utils as dask_utils

            dask_utils._forkserver_preload_set = True
        from wingdigitizer.batch import _session

        preload = dask.config.get("distributed.worker.preload", None) or []
        preload = [preload] if isinstance(preload, str) else list(preload)
        # The workers' statistical profiler feeds only the dashboard: off without one.
        dash = bool(dashboard and _bokeh_available())
        # worker-saturation 1.5: a worker holds at most two of the queued ("root-ish")
        # tasks, the Monte Carlo draws, beside the one it runs: as a draw ends the
        # scheduler hands out the next by priority, and a worker given a finish (the
        # lowest priority) still takes a draw first.
        with dask.config.set(
            {
                "distributed.scheduler.allowed-failures": 0,
                "distributed.scheduler.worker-saturation": 1.5,
                "distributed.worker.profile.enabled": dash,
                # Dask's housekeeping in each worker (its event loop's 20 ms tick, the
                # 0.5 s system monitor, the 0.1 s memory check) took 8-10% of a worker's
                # CPU beside a recording's steps (0.15-0.2 s CPU of 2 s); at these rates
                # it takes 2% (the memory limit is still checked twice a second).
                "distributed.admin.tick.interval": "200ms",
                # The system monitors (psutil's CPU, memory, disk and network counters) of
                # the scheduler, the nannies and the workers feed the dashboard and the
                # heartbeats' metrics, not the memory limit (the nannies' own check above).
                # Every 10 s, with the client's look and the cluster's sync of its name to
                # the scheduler (every 1 s): the batch's process 14-17 -> 11-12 ms of CPU a
                # second with the workers idle.
                "distributed.admin.system-monitor.interval": "10s",
                "distributed.worker.memory.monitor-interval": "500ms",
                **({"distributed.worker.multiprocessing-method": "forkserver"} if forked else {}),
                # each worker in a session of its own, as two commands in two terminals
                # would be (`wingdigitizer.batch._session`: Linux shares the CPU between
                # sessions first)
                **(
                    {"distributed.worker.preload": [*preload, "wingdigitizer.batch._session"]}
                    if _session.wanted()
                    else {}
                ),
            }
        ):
            cluster = LocalCluster(
                n_workers=n,
                threads_per_worker=1,
                processes=True,
                memory_limit=memory_limit or "auto",
                # a free port (Dask's HTTP server runs either way;
                # its dashboard pages need bokeh)
                dashboard_address=":0",
                silence_logs=logging.ERROR,
                scheduler_sync_interval=10,
            )
    finally:
        if main:
            signal.signal(signal.SIGINT, old)
    with quiet_client():
        client = Client(cluster, set_as_default=False)
    lim = next(iter(client.scheduler_info()["workers"].values()), {}).get("memory_limit")
    lim_text = f", memory limit {lim / 2**30:.1f} GiB each" if lim else ""
    return client, cluster, f"LocalCluster: {n} worker processes x 1 thread{lim_text}"


# --------------------------------------------------------------------------- rows
def _row(
    rec: Recording,
    status: str,
    state: dict | None = None,
    error: str | None = None,
    resumed: bool = False,
    out: Path | None = None,
) -> dict:
    row = dict.fromkeys(SUMMARY_COLUMNS, "")
    row.update(
        name=rec.name,
        project=str(rec.project),
        status=status,
        steps=" ".join(rec.steps),
        resumed="yes" if resumed else "no",
    )
    if out is not None:
        row["output"] = str(out / rec.name)
    if state is not None:
        for k, v in state.get("metrics", {}).items():
            if k in row:
                row[k] = "" if v is None else v
        row["seconds"] = round(float(state.get("seconds", 0.0)), 2)
        row["failed_step"] = state.get("failed_step") or ""
        if state.get("error"):
            row["error"] = state["error"]
    if error:
        row["error"] = error
    return row


def _csv_text(rows: list[dict], columns) -> str:
    buf = io.StringIO()
    w = csv.DictWriter(buf, fieldnames=list(columns), lineterminator="\n", extrasaction="ignore")
    w.writeheader()
    for r in rows:
        w.writerow(r)
    return buf.getvalue()


def _kinematics_all(out: Path, rows: list[dict]) -> str:
    """Every done recording's kinematics.csv behind a leading ``recording`` column (the
    union of their columns, in the order the files give them: `CSV_COLUMNS`, then the
    Monte Carlo's SD columns, empty for a recording without them).

    A file whose columns are the union's and whose lines are plain (no quotes, no carriage
    returns, a field for every column) is copied line by line behind its name: what the csv
    module's reader and writer would give, without parsing 1,000 rows a recording (0.7 s at
    the end of a batch of 8 x 1,000 frames, while both workers sat idle); any other file
    goes through the csv module."""
    tables = []
    for r in rows:
        f = out / r["name"] / "kinematics.csv"
        if r["status"] == "done" and f.is_file():
            tables.append((r["name"], f.read_text(encoding="utf-8")))
    # Read from the files, not from `analysis.export`: importing the analysis here (scipy)
    # took 1.1 s of CPU at the end of every batch.
    heads = [next(csv.reader(io.StringIO(text)), []) for _, text in tables]
    cols = list(dict.fromkeys(c for h in heads for c in h))
    if not cols:
        from wingdigitizer.analysis.export import CSV_COLUMNS

        cols = list(CSV_COLUMNS)
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator="\n")
    w.writerow(["recording", *cols])
    for (name, text), head in zip(tables, heads, strict=True):
        if not head:
            continue
        lines = _plain_lines(text, cols) if head == cols else None
        if lines is not None:
            # (names are letters, digits and ". _ + -": never quoted)
            buf.writelines(f"{name},{line}\n" for line in lines)
            continue
        t = list(csv.reader(io.StringIO(text)))
        pos = {c: i for i, c in enumerate(t[0])}
        for line in t[1:]:
            w.writerow(
                [name, *(line[pos[c]] if c in pos and pos[c] < len(line) else "" for c in cols)]
            )
    return buf.getvalue()


def _plain_lines(text: str, cols: list[str]) -> list[str] | None:
    """The data lines of a CSV text whose fields the csv module would read and write back
    unchanged (no quote or carriage return anywhere, every line a field per column), or
    None."""
    if '"' in text or "\r" in text:
        return None
    lines = text.split("\n")[1:]
    if lines and lines[-1] == "":
        lines.pop()
    commas = len(cols) - 1
    if not all(line.count(",") == commas and line for line in lines):
        return None
    return lines


# --------------------------------------------------------------------------- run
def run_batch(
    spec: BatchSpec,
    out: str | os.PathLike,
    *,
    workers: int | None = None,
    scheduler: str | None = None,
    memory_limit: str | int | None = "auto",
    resume: bool = False,
    only=None,
    dashboard: bool = True,
    progress=None,
    cancel=None,
    log=None,
    on_client=None,
) -> BatchOutcome:
    """Run the recordings of ``spec`` (those named in ``only``; default all) into ``out``.

    Parameters
    ----------
    workers, memory_limit : the embedded `LocalCluster` (default: a worker per core, the
        machine's memory shared out between them, e.g. ``"4GB"`` each).
    scheduler : address of an existing Dask scheduler instead.
    resume : skip recordings done before with the same inputs and settings.
    progress : ``progress(fraction, message)`` over the steps of the recordings run.
    cancel : polled; True stops the batch (finished recordings kept).
    log : ``log(line)`` for the cluster, the dashboard and each recording's end.
    on_client : called with the ``distributed.Client`` once it is up.

    Returns
    -------
    BatchOutcome, with ``exit_code`` 0 (all done), 3 (some failed) or 130 (cancelled).
    """
    from wingdigitizer.io.atomic import write_text_atomic

    out = Path(out).absolute()
    if out.exists() and not out.is_dir():
        raise InputError("the output folder is a file", path=out)
    say = log or (lambda line: None)
    selected = spec.select(only)
    if selected and not scheduler:
        start_fork_server()  # its imports go on while the inputs are hashed
    manifest = _read_manifest(out)
    rows: dict[str, dict] = {}
    to_run: list[tuple[Recording, dict, dict]] = []
    for rec in spec.recordings:
        entry = manifest.get(rec.name)
        if rec not in selected:  # left out by --only: its last run's row, if any
            if entry:
                rows[rec.name] = dict(
                    entry.get("summary") or _row(rec, entry.get("status", "")),
                    resumed=NOT_SELECTED,
                )
            else:
                rows[rec.name] = dict(_row(rec, "not run", out=out), resumed=NOT_SELECTED)
            continue
        inputs, settings = recording_inputs(rec), rec.settings()
        if resume and _unchanged(entry, inputs, settings, out):
            rows[rec.name] = dict(entry["summary"], resumed="yes")
            say(f"unchanged {rec.name}: kept (--resume)")
            continue
        to_run.append((rec, inputs, settings))
    # The cluster first: an unreachable scheduler (or a bad --workers) fails before anything
    # is written.
    started = None
    if to_run:
        started = start_client(
            workers=workers, scheduler=scheduler, memory_limit=memory_limit, dashboard=dashboard
        )
    try:
        out.mkdir(parents=True, exist_ok=True)
        # Recordings about to run lose their entries first: the manifest never vouches for a
        # folder being rewritten.
        for rec, _, _ in to_run:
            manifest.pop(rec.name, None)
        texts: dict = {}  # each entry's JSON text, between the manifest's writes
        _write_manifest(out, manifest, spec, texts)
    except BaseException:
        if started is not None:
            _close(started[0], started[1])
        raise

    cancelled = False
    dash = None
    cluster_text = ""
    if started is not None:
        cancelled, dash, cluster_text = _run_on_dask(
            started,
            to_run,
            out,
            spec,
            manifest,
            rows,
            texts,
            scheduler=scheduler,
            memory_limit=memory_limit,
            dashboard=dashboard,
            progress=progress,
            cancel=cancel,
            say=say,
            on_client=on_client,
        )
    ordered = [rows[r.name] for r in spec.recordings]
    files = {
        "summary": write_text_atomic(out / "summary.csv", _csv_text(ordered, SUMMARY_COLUMNS)),
        "kinematics_all": write_text_atomic(
            out / "kinematics_all.csv", _kinematics_all(out, ordered)
        ),
        "manifest": out / MANIFEST,
    }
    sel = {r.name for r in selected}
    statuses = [rows[n]["status"] for n in sel]
    code = (
        EXIT_CANCELLED
        if cancelled
        else EXIT_FAILED
        if any(s != "done" for s in statuses)
        else EXIT_OK
    )
    return BatchOutcome(out, ordered, code, cancelled, dash, cluster_text, files)


def _run_on_dask(
    started,
    to_run,
    out,
    spec,
    manifest,
    rows,
    texts,
    *,
    scheduler,
    memory_limit,
    dashboard,
    progress,
    cancel,
    say,
    on_client,
):
    from wingdigitizer.batch.steps import (
        analysis_task,
        draw_pieces,
        draws_input,
        draws_task,
        finish_task,
        rows_task,
        run_step,
        split_analysis,
        task_count,
    )

    client, cluster, cluster_text = started  # from `start_client`
    say(cluster_text)
    services = client.scheduler_info().get("services", {})
    has_pages = scheduler or (dashboard and _bokeh_available())
    dash = client.dashboard_link if "dashboard" in services and has_pages else None
    say(
        f"Dask dashboard: {dash}"
        if dash
        else "Dask dashboard: none (the scheduler has none)"
        if scheduler
        else "Dask dashboard: none (install bokeh >= 3.1 to watch the workers in a browser)"
    )
    if on_client is not None:
        on_client(client)
    tag = uuid.uuid4().hex[:8]
    last: dict = {}  # future key -> future, of each recording's last task
    owner: dict = {}  # future key -> (recording index, step, kind)
    futs: dict = {}  # future key -> future, of every task not yet ended
    total = sum(task_count(rec) for rec, _, _ in to_run)
    # Every future, as it ends, goes into `ended_q` from its done-callback (a thread of the
    # client's): the loop below wakes as soon as a task ends (the next recording goes out
    # at once) and otherwise only to poll `cancel` (a 20 ms poll took a worker up to 20 ms
    # of waiting per recording, and CPU of the batch's process beside the workers).
    ended_q: queue.SimpleQueue = queue.SimpleQueue()
    pending: set = set()
    # What the scheduler shows, asked again only when something may have changed (the
    # hand-out asked for its workers' threads and tasks at every look: ~390 RPCs a batch of
    # 8 recordings, 0.3-0.5 ms of this process's CPU each): the tasks on each worker once
    # per change of ours (a task submitted, tasks ended; `changed`), the workers and their
    # threads at most once a second (a worker may join, or come back after dying).
    seen = {"gen": 0, "proc_gen": -1, "proc": {}, "threads_at": -1e9, "threads": {}}
    seen.update(put_at=-1e9, look_at=-1e9)

    def changed() -> None:
        seen["gen"] += 1

    def processing() -> dict:
        """``{worker: keys}`` of the tasks the scheduler has given each worker."""
        if seen["proc_gen"] != seen["gen"]:
            seen["proc"] = client.processing()
            seen["proc_gen"], seen["look_at"] = seen["gen"], time.perf_counter()
        return seen["proc"]

    def worker_threads() -> dict:
        """``{worker: threads}`` of the cluster's workers (at most a second old)."""
        now = time.perf_counter()
        if now - seen["threads_at"] > 1.0:
            seen["threads"] = {w: int(n) for w, n in client.nthreads().items()}
            seen["threads_at"] = now
        return seen["threads"]

    def put(
        i: int,
        step: str,
        kind: str,
        fn,
        *args,
        key: str,
        tail: bool = False,
        where=None,
        first: float = 0.0,
        kwargs=None,
    ):
        """Submit a task of recording ``i`` (``kind``: "step" and "finish" give its state).

        Priorities: a recording's tasks before the next recording's, except its ``tail``
        (the finish after its draws, and the steps after that: not to be split), which goes after the analyses and draws of all the recordings
        out (tails in the recordings' order): so the draws, which any worker takes, fill
        the gaps, and at the end of a batch the last recordings' finishes run side by side
        rather than the last one alone after its draws. ``first`` (< 1) puts a task before
        the recording's others on the same worker (the draws' input, then the mesh rows)."""
        f = client.submit(
            fn,
            *args,
            **(kwargs or {}),
            key=f"{key}-{to_run[i][0].name}-{tag}",
            pure=False,
            priority=-1 - rank[i]
            if tail
            else (len(to_run) + 1 if i in urgent else len(to_run) - rank[i]) + first,
            workers=where,
            allow_other_workers=where is not None,
        )
        owner[f.key] = (i, step, kind)
        futs[f.key] = f
        pending.add(f.key)
        f.add_done_callback(ended_q.put)
        changed()
        seen["put_at"] = time.perf_counter()
        return f

    def chain(i: int, steps: list[str], prev) -> None:
        """Recording ``i``'s ``steps``, each task the one before it as input, an analyze
        step with draws as its analysis, its draws and its finish (`split_analysis`)."""
        rec = to_run[i][0]
        tail = False
        for k, step in enumerate(steps):
            if step == "analyze" and split_analysis(rec):
                group = "".join(chr(ord("a") + int(c)) for c in str(i))
                f = put(i, step, "analysis", analysis_task, rec, prev, key="analyze")
                # The draws' input is a task group of its own per recording too
                # ("mcinput-<letters>"): Dask counts a group's dependencies' tasks, and one
                # "mc-input" group of every recording's inputs made the draws of the 5th
                # recording on not root-ish; they were then all placed at once on the
                # worker holding their input, and at the end of a batch one worker ran the
                # last recording's draws one after another while the other idled 2-3 s.
                kd = put(i, step, "input", draws_input, f, key=f"mcinput-{group}", first=0.2)
                # The draws' keys make them one Dask task group per recording
                # ("mcdraws-<letters>", `dask.utils.key_split`): a group of more draws than
                # twice the cluster's threads, with one dependency, is "root-ish", and
                # Dask then queues its tasks in the scheduler and hands them out as
                # workers free up, by priority, instead of placing them all at once by
                # guessed durations (which left one worker with a recording's draws
                # while the other ran a finish).
                draws = [
                    put(i, step, "draws", draws_task, kd, a, n, key=f"mcdraws-{group}-{a}")
                    for a, n in draw_pieces(rec)
                ]
                # results.h5's mesh rows (a quarter of a 1,000-frame write) beside the
                # draws, on the analysis' worker after the input (placed there by Dask: a
                # group of one, its data there), so that the finish, the recording's serial
                # end (at the end of a batch, one worker's alone), only writes them.
                rows = put(i, step, "rows", rows_task, f, key=f"mcrows-{group}", first=0.1)
                # The finish goes out when the draws and the rows are done, to a worker with
                # nothing else to run (`hand_tails`).
                tails[i] = {"analysis": f, "draws": draws, "rows": rows, "after": steps[k + 1 :]}
                return
            prev = put(i, step, "step", run_step, step, rec, prev, key=step, tail=tail)
        last[prev.key] = prev

    def hand_tails() -> None:
        """The finishes whose draws are done go to workers with nothing to run, one each,
        in the recordings' order: handed to Dask as soon as ready, a finish was placed by
        guessed durations and could wait behind another finish on one worker while the
        other idled (Dask's work stealing moved it a second or two later). The analysis it
        takes is 8 MB pickled (1 ms) for 1,000 frames; it travels if it must."""
        if not ready:
            return
        proc = processing()
        running = {k for keys in proc.values() for k in keys}
        stepping = {owner[k][0] for k in pending if owner[k][2] == "step"}

        def can_run(k) -> bool:  # a task without a worker yet whose inputs are there
            i, kind = owner[k][0], owner[k][2]
            return (
                (kind == "analysis" and i not in stepping)
                or (kind == "input" and i in analyses_done)
                or (kind == "draws" and i in inputs_done)
                or (kind == "rows" and i in analyses_done)
            )

        threads = worker_threads()
        # what each worker has: its tasks, and the finishes handed to it that the scheduler
        # does not show yet (else two went to one worker in two looks a few ms apart)
        load = {w: len(keys) for w, keys in proc.items()}
        for k, w in handed.items():
            if k in pending and w in load and k not in running:
                load[w] += 1

        def give(w: str) -> None:
            i = ready.pop(0)
            t = tails.pop(i)
            fin = put(
                i,
                "analyze",
                "finish",
                finish_task,
                to_run[i][0],
                t["analysis"],
                *t["draws"],
                kwargs={"rows": t["rows"]},
                key="finish",
                tail=True,
                where=[w],
            )
            handed[fin.key] = w
            load[w] += 1
            chain_after(i, t["after"], fin)

        # Finishes left waiting pile up for the end, where one more than the workers can
        # share leaves one worker alone with it: while recordings are still to go out or
        # draws wait for a worker, past one fewer than the threads, the oldest goes now to
        # the least busy worker (it runs there between its draws). Not once every
        # recording is out and no draw waits: a finish handed then to a busy worker stays
        # there while another worker idles (a finish that had waited 4 s ran 0.3 s after
        # the other worker went idle, and the last finish after it), so the finishes go one
        # by one to workers as they free up.
        queued = any(k not in running and can_run(k) for k in pending)
        while (waiting or queued) and load and len(ready) > max(1, sum(threads.values()) - 1):
            give(min(load, key=lambda w: load[w] / max(threads.get(w, 1), 1)))
        if not ready or queued:
            # draws are queued in the scheduler, or an analysis or a draws' input just
            # submitted or about to run (not yet on a worker): a free worker gets those
            # first; the finish goes at the next look (a task's end, or 0.1 s)
            return

        # a thread free on a worker (a `dask worker --nthreads 4` has four), then a worker
        # whose threads each run a short task (a draw, the mesh rows, a finish) with nothing
        # queued behind: the finish starts there the moment that task ends, not one look of
        # this loop later (0.03-0.2 s from a task's end to the next finish on its worker),
        # and waits at most one short task. Among those, the worker holding the
        # recording's analysis first (8 MB at 1,000 frames that need not travel).
        def short(w: str) -> bool:
            return all(
                k in owner and owner[k][2] in ("draws", "rows", "finish") for k in proc.get(w, ())
            )

        while ready:
            free = [w for w in load if load[w] < threads.get(w, 1)]
            if not free:
                free = [w for w in load if load[w] == threads.get(w, 1) and short(w)]
            if not free:
                return
            analysis = tails[ready[0]]["analysis"]
            try:
                holders = set(client.who_has([analysis]).get(analysis.key, ()))
            except Exception:  # (the scheduler went away: the loop will see it)
                holders = set()
            give(next((w for w in free if w in holders), free[0]))

    def chain_after(i: int, steps: list[str], prev) -> None:
        rec = to_run[i][0]
        for step in steps:
            prev = put(i, step, "step", run_step, step, rec, prev, key=step, tail=True)
        last[prev.key] = prev

    urgent: set = set()  # the last recordings, handed out at once, their tasks first
    tails: dict = {}  # recording -> its analysis, draws and later steps, till its finish
    handed: dict = {}  # finish key -> the worker it was handed to
    ready: list = []  # recordings whose draws are done, their finishes not yet out
    draws_left: dict = {}  # recording -> how many of its draw tasks have ended
    out_recs: set = set()  # recordings handed out and not ended
    in_tail: set = set()  # of those, the ones whose draws are done
    inputs_done: set = set()  # recordings whose draws can run (`draws_input` done)
    analyses_done: set = set()  # recordings whose analysis task has run
    # The recordings go out as workers free up, as many at a time as the cluster has
    # threads: handed out all at once, Dask placed them by guessed durations (each
    # recording is a task group of its own, so its queue does not hold them back) and a
    # worker could end with 5 of 8 recordings while the other idled (1.43x instead of 1.8x).
    # The longest (most frames) go first, so that the last to end is a short one and the
    # workers end together; equal ones in the spec's order. A recording's draws go to any
    # worker, before the next recording's tasks (the priorities): the workers end
    # together within a draw or a finish, not a recording.
    waiting = hand_out_order([rec for rec, _, _ in to_run])
    rank = {i: k for k, i in enumerate(waiting)}  # a recording's tasks before the next one's

    def slots() -> int:
        return max(1, sum(worker_threads().values()))

    def refill() -> None:
        if not waiting:
            return
        # (a recording whose draws are done, its finish all that is left, does not count:
        # the next recording's analysis and draws go first, the finishes fill in after)
        n, busy = slots(), len(out_recs - in_tail)
        # one recording more than the threads: the next recording's analysis and draws run
        # while the finishes wait (the lowest priority), so the last recording's are not
        # left to end alone
        room = n + 1 - busy
        if room <= 0 and pending and busy < 2 * n:
            # a worker with nothing to do (what is left of the recordings out waits for
            # another worker) takes the next recording;
            # it runs only where nothing of theirs is ready (the priorities)
            threads = worker_threads()
            room = int(any(len(keys) < threads.get(w, 1) for w, keys in processing().items()))
        # The last recordings (fewer than the threads) go out at once: each is a chain
        # (its analysis, then its draws, then its finish) that ends the batch, while the
        # finishes waiting are leaves that can fill in beside it. Handed out only as a
        # recording's draws ended, the last analysis ran while the other worker ran every
        # finish waiting, and then the last draws and the last finish with nothing beside
        # them (one worker idle for a finish at the end). Its analysis and draws go first
        # (`urgent`: the longest chain left), before the draws of the recordings before it;
        # its finish, as every finish, after them all.
        last = 0 < len(waiting) < n
        if last:
            room = max(room, 1)
        # at most three recordings a thread out, finishes waiting included (each holds its
        # analysis in a worker's memory)
        room = min(room, 3 * n - len(out_recs))
        for _ in range(max(room, 0 if pending else 1)):
            if waiting:
                i = waiting.pop(0)
                out_recs.add(i)
                if last:
                    urgent.add(i)
                chain(i, task_steps(to_run[i][0]), start_state(to_run[i][0], str(out)))

    def drop(i: int) -> list:
        """Forget recording ``i``'s futures (the workers free their results); the ones
        still pending are returned."""
        out_recs.discard(i)
        in_tail.discard(i)
        tails.pop(i, None)
        if i in ready:
            ready.remove(i)
        keys = [k for k in futs if owner[k][0] == i]
        left = [futs[k] for k in keys if k in pending]
        for k in keys:
            pending.discard(k)
            futs.pop(k, None)
            last.pop(k, None)
        return left

    t_start = time.perf_counter()
    cancelling, unmute = False, None
    try:
        refill()
        done_steps, ended = 0, set()
        n_rec = len(to_run)
        while pending or waiting or ready:
            if cancel is not None and cancel():
                raise KeyboardInterrupt
            if not pending:
                hand_tails()
                refill()
            try:
                batch = [ended_q.get(timeout=0.1)]  # `cancel` is polled 10 times a second
            except queue.Empty:
                # A look with nothing ended sees something new only just after a submit (the
                # scheduler places a task a moment later) or if Dask moved a task on its own
                # (work stealing): look again within 0.5 s of a submit, else once a second.
                now = time.perf_counter()
                if now - seen["put_at"] < 0.5 or now - seen["look_at"] > 1.0:
                    changed()
                    hand_tails()
                continue
            while not ended_q.empty():
                batch.append(ended_q.get())
            changed()
            for f in batch:
                if f.key not in pending:
                    continue  # cancelled above (the recording's earlier task failed)
                pending.discard(f.key)
                i, step, kind = owner[f.key]
                rec, inputs, settings = to_run[i]
                if rec.name in ended:
                    continue
                done_steps += 1
                state, error = None, None
                if f.status == "finished":
                    if kind in ("analysis", "input", "draws", "rows"):
                        # (its result stays on the workers: never fetched here)
                        if kind == "analysis":
                            analyses_done.add(i)
                        if kind == "input":
                            inputs_done.add(i)
                        if kind in ("draws", "rows"):
                            left = draws_left[i] = draws_left.get(i, 0) + 1
                            if left == len(tails[i]["draws"]) + 1:  # and the rows
                                ready.append(i)  # its finish goes out (`hand_tails`)
                                in_tail.add(i)
                                refill()
                                hand_tails()
                        _report(
                            progress, done_steps, total, len(ended), n_rec, f"{rec.name}: {step}"
                        )
                        refill()
                        continue
                    state = f.result()
                    if state.get("error") is None and f.key not in last:
                        _report(
                            progress,
                            done_steps,
                            total,
                            len(ended),
                            n_rec,
                            f"{rec.name}: {step} done",
                        )
                        continue
                elif f.status == "cancelled":
                    continue
                else:
                    error = _dask_error(f, step, memory_limit)
                _finish(rec, inputs, settings, state, error, out, spec, manifest, rows, texts)
                ended.add(rec.name)
                # the recording's later tasks would only pass its error on
                rest = drop(i)
                if rest:
                    client.cancel(rest)
                    done_steps += len(rest)
                r = rows[rec.name]
                # the bar's count first: the line's redraw of the bar below it then has it
                _report(
                    progress, done_steps, total, len(ended), n_rec, f"{rec.name}: {r['status']}"
                )
                say(
                    f"{'done' if r['status'] == 'done' else 'FAILED'} {rec.name}"
                    + (
                        f" ({r['seconds']} s)"
                        if r["status"] == "done"
                        else f" at {r['failed_step'] or step}: {r['error']}"
                    )
                )
                refill()  # a worker is free: the next recording
            hand_tails()  # a worker with nothing to run takes a finish
        say(f"{n_rec} recording(s) in {time.perf_counter() - t_start:.1f} s")
        return False, dash, cluster_text
    except KeyboardInterrupt:
        cancelling = True
        left = [futs[k] for k in futs if k in pending]
        if left:
            client.cancel(left, force=True)
        if cluster is not None:
            unmute = _mute_dask_logs()  # the scheduler's "workers died" on the stop: expected
            _quiet_workers(client)  # a window closing mid-close: no worker tracebacks
            _stop_workers(cluster)
        for rec, _, _ in to_run:
            if rec.name not in rows or rows[rec.name].get("status") not in ("done", "failed"):
                rows[rec.name] = _row(rec, "cancelled", out=out)
        say(
            "cancelled: finished recordings are kept (and in the manifest); "
            "`--resume` runs the rest"
        )
        return True, dash, cluster_text
    finally:
        _close(client, cluster, CANCEL_CLOSE_S if cancelling else 10.0)
        if unmute is not None:
            unmute()


def hand_out_order(recordings) -> list[int]:
    """The order the recordings go out to the workers (indices): the most frames first (from
    each project's header; an unreadable one last), equal ones in the spec's order. A long
    recording started last would leave the other workers idle while it ends alone."""
    return sorted(range(len(recordings)), key=lambda i: -(recordings[i].n_frames or 0))


def _report(progress, done_steps, total, n_ended, n_rec, message) -> None:
    if progress is not None:
        progress(done_steps / max(total, 1), f"{n_ended}/{n_rec} recordings; {message}")


def _dask_error(f, step: str, memory_limit) -> str:
    from wingdigitizer.batch.steps import one_line_reason

    try:
        exc = f.exception(timeout=5)
    except Exception as e:  # the scheduler went away
        return f"{step}: {one_line_reason(e)}"
    name = type(exc).__name__
    if name == "KilledWorker":
        return (
            f"{step}: the worker running it died (out of memory? each worker may use "
            f"{memory_limit or 'auto'}; give --memory-limit more or --workers fewer)"
        )
    return f"{step}: {one_line_reason(exc)}"


def _finish(rec, inputs, settings, state, error, out, spec, manifest, rows, texts=None) -> None:
    failed = error is not None or state is None or state.get("error") is not None
    row = _row(rec, "failed" if failed else "done", state, error, out=out)
    rows[rec.name] = row
    manifest[rec.name] = {
        "name": rec.name,
        "project": str(rec.project),
        "inputs": inputs,
        "settings": settings,
        "status": row["status"],
        "error": row["error"] or None,
        "finished": datetime.now(UTC).isoformat(timespec="seconds"),
        "summary": row,
        # where and when each of its tasks ran (wall clock, s since the epoch; CPU s)
        "tasks": (state or {}).get("tasks", []),
    }
    _write_manifest(out, manifest, spec, texts)


def _silence() -> None:
    """In a worker of the embedded cluster, as a batch is cancelled: nothing more to say."""
    logging.disable(logging.CRITICAL)


def _quiet_workers(client, wait_s: float = 2.0) -> None:
    """Silence the embedded cluster's workers before it closes: a close cut short (the
    window quitting under it, say) left them logging the scheduler's absence ("Failed to
    communicate with scheduler during heartbeat", a traceback) on the terminal. Not for
    ``--scheduler``: those workers are the lab's and go on logging."""
    import contextlib

    def run() -> None:
        with contextlib.suppress(Exception):
            client.run(_silence, on_error="ignore")

    t = threading.Thread(target=run, name="quiet-workers", daemon=True)
    t.start()
    t.join(wait_s)  # a worker too busy to answer is stopped by the close all the same


def _stop_workers(cluster, grace_s: float = 1.0) -> None:
    """Stop the embedded cluster's workers at once on a cancel: their running tasks are
    cancelled anyway, and Dask's close waited 4 s for a busy worker before killing it
    (the window, quitting, waits 10 s for its jobs)."""
    import asyncio
    import contextlib

    async def close_all() -> None:
        nannies = list(cluster.workers.values())
        await asyncio.gather(*(w.close(timeout=grace_s) for w in nannies), return_exceptions=True)

    with contextlib.suppress(Exception):
        cluster.sync(close_all, callback_timeout=3 * grace_s + 2)


def _mute_dask_logs():
    """Silence Dask's loggers in this process (the embedded cluster's scheduler and nannies)
    while a cancel stops the workers: a Ctrl+C printed "distributed.scheduler - ERROR - Task
    analyze-trial03-... marked as failed because 1 workers died while trying to run it" for
    the worker the cancel itself stopped. Returns the function that restores them."""
    names = [n for n in list(logging.root.manager.loggerDict) if n.split(".")[0] == "distributed"]
    loggers = [logging.getLogger(n) for n in ["distributed", *names]]
    levels = [lg.level for lg in loggers]
    for lg in loggers:
        lg.setLevel(logging.CRITICAL + 1)

    def restore() -> None:
        for lg, level in zip(loggers, levels, strict=True):
            lg.setLevel(level)

    return restore


#: The close's bound after a cancel, s: the workers are stopped already (`_stop_workers`), and
#: the window waits for the job (10 s was each of two waits: a cancel could take 20 s).
CANCEL_CLOSE_S = 2.0


def _close(client, cluster, timeout: float = 10.0) -> None:
    import contextlib

    with contextlib.suppress(Exception):
        client.close(timeout=timeout)
    if cluster is not None:
        with contextlib.suppress(Exception):
            cluster.close(timeout=timeout)
