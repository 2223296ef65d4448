"""The batch runner: 8 recordings on 2 Dask workers vs one after another (issue 25).

Run from the repository root::

    python tests/benchmarks/bench_batch.py                # 8 x 1,000 frames, 3 runs, ~6 min idle
    python tests/benchmarks/bench_batch.py --repeat 1     # one run of each side
    python tests/benchmarks/bench_batch.py --frames 150   # the smaller recordings of before
    python tests/benchmarks/bench_batch.py --draws 20     # the issue's example spec (20 draws)
    python tests/benchmarks/bench_batch.py --quick        # 4 recordings x 80 frames
    python tests/benchmarks/bench_batch.py --spawn        # workers started afresh (the old way)
    python tests/benchmarks/bench_batch.py --parts [--spawn]   # the cluster's fixed costs alone
    python tests/benchmarks/bench_batch.py --side-by-side      # two plain processes vs one
    python tests/benchmarks/bench_batch.py --ceiling   # also two plain processes of half each
    python tests/benchmarks/bench_batch.py --plain-exit        # both sides exit as before round 6
    WINGDIGITIZER_BATCH_SAME_SESSION=1 python tests/benchmarks/bench_batch.py  # workers in one session

Builds the demo's digitized project (1,000 frames x 68 points, the size of a season's
recording: "4 cameras x 1,000+ frames"; ``--frames`` to change it) and copies it 8 times
(``--recordings``), with a spec running ``analyze`` and ``monte-carlo`` (5 draws, no analytic
SDs) on each. Times, in the same run:

1. one after another: every recording's steps called in order in one fresh process (with
   numpy single-threaded, as Dask's Nanny starts its workers), with the same step functions
   and settings the workers run (`wingdigitizer.batch.steps.run_step`), its start and exit
   included;
2. the batch: a fresh process that starts the fork server first thing (as `wingdigitizer
   batch` does), reads the spec and calls `run_batch` on an embedded LocalCluster of 2 worker
   processes: its start (interpreter, imports, cluster) and exit included, as the peer's;
2b. the commands a user types today (the issue's Why: "a hand-typed chain of commands, one
   at a time"): the recordings' ``wingdigitizer analyze PROJECT --wing ... --monte-carlo 5
   --no-analytic -o OUT/NAME/results.h5 --csv OUT/NAME/kinematics.csv -q`` one after
   another, each its own process, start to exit, in this benchmark's environment (the
   command's Monte Carlo runs its draws in a pool of up to 2 processes of its own). Reported
   BESIDE the strict peer 1, never instead of it: both ratios in every run. In the first run
   the outputs of 1 and of 2b are checked to be the batch's (the same files, results.h5's
   datasets and attributes, kinematics.csv's text: the same frames and draws);
3. `run_batch` through a `dask scheduler` and two `dask worker` processes, each started as a
   session of its own (`pair`: Linux shares the CPU between sessions first, so on a machine
   loaded by others this is what gives two workers twice the CPU of one process; since round
   7 the LocalCluster's workers also start a session each, `wingdigitizer.batch._session`).

1 and 2 run ``--repeat`` times (3), alternately: the machine is shared (and a virtual one:
its neighbours come and go), so each run's ratio is printed, and the ratio of the best times
of each side. Figures: wall time of each, the speed-up (goal >= 1.8x), the CPU time of the
peer and of each worker, the fixed overhead (the batch's wall time less the busiest worker's
time in its tasks), where the wall time went (when the cluster was up, when each worker's
last task ended and so how long one idled at the end, the time after the last), per worker
its tasks, their time and CPU and the time it waited between them (the hand-out, the
transfers, the scheduler), the last dozen tasks one by one (worker, recording, task, start
and end: a recording with draws is an analysis, a task per draw and a finish, on any
worker), the mean CPU of each kind of task, the peak resident memory of each worker (from
the summary's ``worker_peak_mb``), and the load average before and after (a load above 2
takes cores from the workers). The tasks' records come from the manifest (``tasks``).

``--side-by-side`` runs fixed work in two plain processes at once against one alone, in CPU
time (an interpreter loop; numpy over arrays in L2, in L3, in memory; one recording's steps):
what a second busy core costs the first on this machine, with no Dask in it.
"""

from __future__ import annotations

import argparse
import csv
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

if __name__ == "__main__" and sys.argv[1:2] == ["--cluster"] and len(sys.argv) == 4:
    # The batch's process: the fork server first thing, as `wingdigitizer batch` does
    # (before the imports below: the runner's take 0.06 s of CPU)
    from wingdigitizer.batch._fork import start_fork_server

    start_fork_server()

from wingdigitizer.batch.runner import run_batch  # noqa: E402
from wingdigitizer.batch.spec import load_spec  # noqa: E402
from wingdigitizer.batch.steps import run_step, start_state, task_steps  # noqa: E402

SPEC = """
[defaults]
wing = "locust_hindwing"
steps = ["analyze", "monte-carlo"]
monte_carlo = {draws}
analyze = { analytic = false }
"""


def _uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def build(root: Path, n_frames: int, n: int, draws: int = 5) -> Path:
    from wingdigitizer.io.calibration import save_calibration
    from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth
    from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project
    from wingdigitizer.synthetic.rigs import locust_rig

    demo = root / "demo"
    demo.mkdir()
    scene, rig = demo_scene(n_frames=n_frames), locust_rig()
    save_calibration(rig, demo / "calibration.json")
    write_truth(demo / "truth.npz", scene, rig)
    project = write_digitized_demo_project(_paths(demo, scene, rig, True))
    text = SPEC.replace("{draws}", str(draws))
    for i in range(n):
        shutil.copy(project, root / f"trial{i + 1:02d}.wdproj")
        text += f'\n[[recording]]\nproject = "trial{i + 1:02d}.wdproj"\n'
    (root / "spec.toml").write_text(text)
    return root / "spec.toml"


def sequential(spec_path: str, out: str) -> None:
    """The peer: every recording's steps, one after another, in this process."""
    c = time.process_time()
    seq = []
    for rec in load_spec(spec_path).recordings:
        state = start_state(rec, out)
        for step in task_steps(rec):
            state = run_step(step, rec, state)
        assert state["error"] is None, state["error"]
        seq.append(f"{state['metrics']['cpu_seconds']} s CPU / {state['seconds']:.2f} s")
    print(", ".join(seq))
    print(time.process_time() - c)


def _worker_imports() -> tuple[float, float]:
    """On a worker: CPU of importing what the steps need, and the process's CPU so far."""
    import resource

    c = time.process_time()
    import wingdigitizer.analysis.export  # noqa: F401
    import wingdigitizer.analysis.wingdef  # noqa: F401
    import wingdigitizer.batch.steps  # noqa: F401

    ru = resource.getrusage(resource.RUSAGE_SELF)
    return time.process_time() - c, ru.ru_utime + ru.ru_stime


def parts(reps: int = 2) -> None:
    """The embedded cluster's fixed costs, each alone: its start (the fork server's imports
    included the first time), the first task on each worker (importing what the steps need,
    if the worker has not), its close; CPU of the workers, of the fork server and of this
    process."""
    from wingdigitizer.batch import runner

    def cpu_of(pid: int) -> float:
        f = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
        return (int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK")

    print(f"load before: {_uptime()}")
    for rep in range(reps):
        t, c = time.perf_counter(), time.process_time()
        runner.start_fork_server()
        client, cluster, _ = runner.start_client(workers=2, dashboard=False)
        t_start = time.perf_counter() - t
        t = time.perf_counter()
        names = list(client.scheduler_info()["workers"])
        res = client.gather(
            [
                client.submit(_worker_imports, pure=False, key=f"imports-{rep}-{i}", workers=[w])
                for i, w in enumerate(names)
            ]
        )
        t_first = time.perf_counter() - t
        t = time.perf_counter()
        runner._close(client, cluster)
        t_close = time.perf_counter() - t
        from multiprocessing import forkserver

        pid = getattr(forkserver._forkserver, "_forkserver_pid", None)
        server = f"the fork server {cpu_of(pid):.2f} s CPU so far" if pid else "no fork server"
        print(
            f"{'first' if rep == 0 else 'again'}: start {t_start:.2f} s, first task on both "
            f"workers {t_first:.2f} s, close {t_close:.2f} s (wall); each worker's imports / CPU "
            f"before its first step: {', '.join(f'{a:.2f} / {b:.2f} s' for a, b in res)}; "
            f"this process {time.process_time() - c:.2f} s CPU; {server}"
        )
    print(f"load after: {_uptime()}")


def _work(kind: str) -> None:
    """Fixed work of one kind: ``py`` an interpreter loop (no memory traffic); ``l2``, ``l3``,
    ``dram`` numpy passes over arrays of 0.25 MB, 8 MB and 128 MB (4 GB of traffic each)."""
    import numpy as np

    if kind == "py":
        s = 0
        for i in range(3_000_000):
            s += i * i % 7
        return
    nbytes = {"l2": 256e3, "l3": 8e6, "dram": 128e6}[kind]
    a = np.ones(int(nbytes // 8))
    b = np.empty_like(a)
    for _ in range(int(4e9 // nbytes)):
        np.multiply(a, 1.0, out=b)
        np.add(b, 0.0, out=a)


def side_child(what: str, spec_path: str, out: str, reps: int) -> None:
    """One process of `side_by_side`: ``reps`` runs of ``what`` (a work kind, or ``recording``:
    the spec's first recording's steps); prints each run's thread CPU and wall time."""
    res = []
    for i in range(reps + 1):  # the first warms up (imports, caches)
        t, c = time.perf_counter(), time.thread_time()
        if what == "recording":
            rec = load_spec(spec_path).recordings[0]
            state = start_state(rec, f"{out}-{i}")
            for step in task_steps(rec):
                state = run_step(step, rec, state)
            assert state["error"] is None, state["error"]
        else:
            _work(what)
        if i:
            res.append(f"{time.thread_time() - c:.3f}/{time.perf_counter() - t:.3f}")
    print(" ".join(res))


def side_by_side(frames: int, reps: int = 2) -> None:
    """Two plain processes doing the same work at once against one alone (CPU time of the work
    itself, so that other sessions' load matters less): does a second busy core slow the
    first? An interpreter loop, numpy over arrays in L2, in L3 and in memory, and one
    recording's steps (analyze + 5 draws, numpy single-threaded, as on a worker)."""
    env = {
        **os.environ,
        **{k: "1" for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")},
    }
    env["PYTHONPATH"] = os.pathsep.join(
        [str(Path(__file__).resolve().parents[2]), env.get("PYTHONPATH", "")]
    )
    print(f"load before: {_uptime()}")
    with tempfile.TemporaryDirectory() as d:
        spec_path = build(Path(d), frames, 1)

        def start(what: str, tag: str):
            return subprocess.Popen(
                [sys.executable, __file__, "--side-child", what, str(spec_path), f"{d}/{tag}"]
                + [str(reps)],
                env=env,
                stdout=subprocess.PIPE,
                text=True,
                start_new_session=True,
            )

        def cpu(text: str) -> list[float]:
            return [float(x.split("/")[0]) for x in text.split()]

        for what in ("py", "l2", "l3", "dram", "recording"):
            alone = start(what, "a").communicate()[0].strip()
            pair = [start(what, f"p{i}") for i in range(2)]
            both = [p.communicate()[0].strip() for p in pair]
            a = min(cpu(alone))
            b = sum(min(cpu(x)) for x in both) / len(both)
            print(
                f"{what}: alone {alone} s (CPU/wall); side by side {' | '.join(both)} s: "
                f"CPU {100 * (b / a - 1):+.0f}% (the pair's mean of their best against the best alone)"
            )
    print(f"load after: {_uptime()}")


def _exit(code: int = 0) -> None:
    """How both sides' processes end: as the `wingdigitizer` command does
    (`wingdigitizer.cli.entry.exit_now`: outputs flushed, exit handlers run, no teardown of
    the imported modules), or with ``WINGDIGITIZER_BENCH_PLAIN_EXIT=1`` (``--plain-exit``) the
    interpreter's normal exit, as before round 6."""
    if os.environ.get("WINGDIGITIZER_BENCH_PLAIN_EXIT", "") not in ("", "0"):
        return
    from wingdigitizer.cli.entry import exit_now

    exit_now(code)


def main() -> None:
    if sys.argv[1:2] == ["--sequential"]:
        sequential(sys.argv[2], sys.argv[3])
        return _exit()
    if sys.argv[1:2] == ["--side-child"]:
        return side_child(sys.argv[2], sys.argv[3], sys.argv[4], int(sys.argv[5]))
    if sys.argv[1:2] == ["--cluster"]:
        run_cluster(sys.argv[2], sys.argv[3], len(sys.argv) > 4)
        return _exit()
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true", help="4 recordings x 80 frames")
    ap.add_argument("--frames", type=int, default=1000, help="frames a recording (1000)")
    ap.add_argument("--recordings", type=int, default=8, help="recordings (8)")
    ap.add_argument(
        "--draws",
        type=int,
        default=5,
        help="Monte Carlo draws a recording (5; the issue's example spec has 20)",
    )
    ap.add_argument("--no-pair", action="store_true", help="skip the scheduler + workers run")
    ap.add_argument(
        "--spawn",
        action="store_true",
        help="start the LocalCluster's workers afresh (WINGDIGITIZER_BATCH_SPAWN=1), not forked",
    )
    ap.add_argument(
        "--plain-exit",
        action="store_true",
        help="both sides' processes end with the interpreter's normal exit (its teardown of "
        "every imported module), not as the wingdigitizer command does",
    )
    ap.add_argument(
        "--ceiling",
        action="store_true",
        help="also, in each run, the recordings split into two plain processes at once (no "
        "Dask): what two cores give this work on this machine in the same minutes",
    )
    ap.add_argument("--parts", action="store_true", help="the cluster's fixed costs alone")
    ap.add_argument(
        "--side-by-side",
        action="store_true",
        help="two plain processes doing the same work at once against one alone",
    )
    ap.add_argument(
        "--repeat",
        type=int,
        default=3,
        help="run both sides this many times, alternately (3): the machine is shared and a "
        "single run measures its neighbours as much as the batch",
    )
    args = ap.parse_args()
    if args.spawn:
        os.environ["WINGDIGITIZER_BATCH_SPAWN"] = "1"
    if args.plain_exit:
        os.environ["WINGDIGITIZER_BENCH_PLAIN_EXIT"] = "1"
    if args.parts:
        return parts()
    if args.side_by_side:
        return side_by_side(args.frames)
    n, frames = (4, 80) if args.quick else (args.recordings, args.frames)
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        spec_path = build(root, frames, n, args.draws)
        print(
            f"{n} recordings of {frames} frames x 68 points, steps analyze + monte-carlo "
            f"({args.draws} draws); both sides' processes end "
            + ("with the normal exit (--plain-exit)" if args.plain_exit else "as the command does")
        )
        print(f"load before: {_uptime()}")
        # The peer: a fresh process with the environment Dask's Nanny gives a worker (numpy
        # single-threaded), calling the same step functions one recording after another.
        env = {
            **os.environ,
            **{k: "1" for k in ("OMP_NUM_THREADS", "MKL_NUM_THREADS", "OPENBLAS_NUM_THREADS")},
        }
        env["PYTHONPATH"] = os.pathsep.join(
            [str(Path(__file__).resolve().parents[2]), env.get("PYTHONPATH", "")]
        )
        seqs, cmds, dasks, ceils = [], [], [], []
        halves = split_spec(spec_path) if args.ceiling else None
        for rep in range(args.repeat):
            if args.repeat > 1:
                print(f"-- run {rep + 1} of {args.repeat} ({_uptime()})")
            t_seq, c_seq = run_sequential(spec_path, root / f"sequential{rep}", env)
            t_cmd, _ = run_commands(spec_path, root / f"commands{rep}")
            t_dask, busiest = run_cluster_process(spec_path, root / f"dask{rep}", env, args.spawn)
            seqs.append(t_seq)
            cmds.append(t_cmd)
            dasks.append(t_dask)
            if rep == 0:  # the same work on every side
                for side, label in (
                    ("sequential0", "one after another"),
                    ("commands0", "the commands"),
                ):
                    print(same_outputs(spec_path, root / side, root / "dask0", label))
            print(
                f"speed-up: {t_seq / t_dask:.2f}x wall against the strict peer (one process, "
                f"no start per recording; goal >= 1.8x); {t_cmd / t_dask:.2f}x against the "
                f"commands a user types one after another (each its own process, start to "
                f"exit); on two idle cores the busiest worker's CPU bounds the first: "
                f"{c_seq / busiest:.2f}x"
            )
            if halves is not None:
                t_two = run_two_plain(halves, root / f"ceiling{rep}", env)
                ceils.append(t_two)
                print(
                    f"the machine's ceiling in this run: {t_seq / t_two:.2f}x (one after another "
                    f"against two plain processes); the batch reaches {t_two / t_dask:.0%} of it"
                )
        if ceils:
            print(
                "two plain processes: "
                + ", ".join(f"{a / b:.2f}x" for a, b in zip(seqs, ceils, strict=True))
                + " of one after another; the batch: "
                + ", ".join(f"{a / b:.2f}x" for a, b in zip(seqs, dasks, strict=True))
                + " of one after another, "
                + ", ".join(f"{a / b:.2f}x" for a, b in zip(cmds, dasks, strict=True))
                + " of the commands"
            )
        if args.repeat > 1:
            ratios = sorted(a / b for a, b in zip(seqs, dasks, strict=True))
            print(
                f"over {args.repeat} runs, each side run alternately: the best times "
                f"{min(seqs):.1f} s one after another, {min(dasks):.1f} s on the cluster: "
                f"**{min(seqs) / min(dasks):.2f}x** (goal >= 1.8x); each run's "
                f"{', '.join(f'{r:.2f}' for r in ratios)}x (median "
                f"{ratios[len(ratios) // 2]:.2f}x)"
            )
            ratios = sorted(a / b for a, b in zip(cmds, dasks, strict=True))
            print(
                f"against the commands a user types one after another: the best "
                f"{min(cmds):.1f} s, {min(dasks):.1f} s on the cluster: "
                f"**{min(cmds) / min(dasks):.2f}x**; each run's "
                f"{', '.join(f'{r:.2f}' for r in ratios)}x (median "
                f"{ratios[len(ratios) // 2]:.2f}x)"
            )
        if not args.no_pair:
            t_pair = pair(load_spec(spec_path), root / "pair", env)
            print(
                f"the same through a `dask scheduler` and two `dask worker` processes, each in a "
                f"session of its own (start not included): {t_pair:.1f} s wall; speed-up "
                f"{min(seqs) / t_pair:.2f}x (goal >= 1.8x)"
            )
        print(f"load after: {_uptime()}")


def run_sequential(spec_path: Path, out: Path, env: dict) -> tuple[float, float]:
    """The peer in a fresh process: its wall time (start included) and CPU time."""
    t = time.perf_counter()
    res = subprocess.run(
        [sys.executable, __file__, "--sequential", str(spec_path), str(out)],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        start_new_session=True,
    )
    t_seq = time.perf_counter() - t
    c_seq = float(res.stdout.strip().splitlines()[-1])
    print(
        f"one after another (a fresh process, start included): {t_seq:.1f} s wall, "
        f"{c_seq:.1f} s CPU ({res.stdout.strip().splitlines()[0]})"
    )
    return t_seq, c_seq


def split_spec(spec_path: Path) -> tuple[Path, Path]:
    """The spec's recordings in two specs of half each (the first half, the rest)."""
    head, *recs = spec_path.read_text().split("\n[[recording]]\n")
    k = (len(recs) + 1) // 2
    out = []
    for name, part in (("first", recs[:k]), ("rest", recs[k:])):
        p = spec_path.with_name(f"spec-{name}.toml")
        p.write_text(head + "".join("\n[[recording]]\n" + r for r in part))
        out.append(p)
    return out[0], out[1]


def run_two_plain(halves: tuple[Path, Path], out: Path, env: dict) -> float:
    """The peer's process twice at once, each with half the recordings (each a session of
    its own, as the peer): the wall time until both have exited. No Dask: what two cores
    give this work here and now, the bound no scheduler can beat."""
    t = time.perf_counter()
    procs = [
        subprocess.Popen(
            [sys.executable, __file__, "--sequential", str(h), str(out / h.stem)],
            env=env,
            stdout=subprocess.PIPE,
            text=True,
            start_new_session=True,
        )
        for h in halves
    ]
    cpus = []
    for p in procs:
        stdout, _ = p.communicate()
        if p.returncode:
            raise SystemExit(f"the plain process failed ({p.returncode})")
        cpus.append(float(stdout.strip().splitlines()[-1]))
    t_two = time.perf_counter() - t
    print(
        f"two plain processes at once, half the recordings each (start included): {t_two:.1f} s "
        f"wall, {' + '.join(f'{c:.1f}' for c in cpus)} s CPU"
    )
    return t_two


def command_lines(spec_path: Path, out: Path) -> list[tuple[str, list[str]]]:
    """The commands a user types today for the spec's recordings, one each: ``wingdigitizer
    analyze PROJECT --wing WING --monte-carlo N [--no-analytic] -o OUT/NAME/results.h5 --csv
    OUT/NAME/kinematics.csv -q`` with the recording's analysis options, writing what the
    batch writes under ``OUT/NAME/`` (the spec here has only the steps analyze and
    monte-carlo)."""
    cmds = []
    for rec in load_spec(spec_path).recordings:
        assert set(rec.steps) <= {"analyze", "monte-carlo"}, rec.steps
        a = rec.analyze
        folder = out / rec.name
        argv = ["analyze", str(rec.project), "--wing", str(rec.wing)]
        argv += ["--cutoff", str(a.get("cutoff", "auto"))]
        argv += ["--cutoff-mode", str(a.get("cutoff_mode", "wing"))]
        argv += ["--max-gap", str(a.get("max_gap", 3))]
        if "monte-carlo" in rec.steps and rec.monte_carlo:
            argv += ["--monte-carlo", str(rec.monte_carlo)]
            if not a.get("analytic", True):
                argv.append("--no-analytic")
        argv += ["-o", str(folder / "results.h5"), "--csv", str(folder / "kinematics.csv"), "-q"]
        cmds.append((rec.name, argv))
    return cmds


def run_commands(spec_path: Path, out: Path) -> tuple[float, float]:
    """What a user does today: the recordings' ``wingdigitizer analyze`` commands one after
    another, each its own process (``python -m wingdigitizer``, as the console script),
    start to exit, in the environment this benchmark was started in (numpy as the user's
    shell gives it; ``analyze --monte-carlo`` runs its draws in a pool of up to 2 processes
    of its own). Returns the wall time of them all and their CPU time (the commands and
    their pools)."""
    import resource

    env = {**os.environ}
    env["PYTHONPATH"] = os.pathsep.join(
        [str(Path(__file__).resolve().parents[2]), env.get("PYTHONPATH", "")]
    )
    ru0 = resource.getrusage(resource.RUSAGE_CHILDREN)
    t = time.perf_counter()
    for _, argv in command_lines(spec_path, out):
        Path(argv[argv.index("-o") + 1]).parent.mkdir(parents=True, exist_ok=True)
        subprocess.run(
            [sys.executable, "-m", "wingdigitizer", *argv],
            env=env,
            capture_output=True,
            text=True,
            check=True,
            start_new_session=True,
        )
    t_cmd = time.perf_counter() - t
    ru1 = resource.getrusage(resource.RUSAGE_CHILDREN)
    c_cmd = (ru1.ru_utime - ru0.ru_utime) + (ru1.ru_stime - ru0.ru_stime)
    print(
        f"the commands a user types, one after another ({len(command_lines(spec_path, out))} x "
        f"`wingdigitizer analyze ... --monte-carlo`, each its own process, start to exit): "
        f"{t_cmd:.1f} s wall, {c_cmd:.1f} s CPU (numpy's threads as this shell gives them: "
        f"OMP_NUM_THREADS={os.environ.get('OMP_NUM_THREADS', 'unset')})"
    )
    return t_cmd, c_cmd


def same_outputs(spec_path: Path, commands_out: Path, batch_out: Path, label: str) -> str:
    """Check that one side's outputs (``label``) are the batch's: for each recording the same files,
    results.h5's datasets equal (NaN as NaN) and its attributes but the time and software
    of the write, kinematics.csv the same text. Returns a line of what was compared;
    raises on a difference."""
    import h5py
    import numpy as np

    def content(path: Path) -> tuple[dict, dict]:
        data, attrs = {}, {}
        with h5py.File(path, "r") as h:

            def visit(k, v) -> None:
                if isinstance(v, h5py.Dataset):
                    data[k] = v[()]
                attrs[k] = {a: v.attrs[a] for a in v.attrs}

            h.visititems(visit)
            attrs[""] = {
                a: h.attrs[a]
                for a in h.attrs
                if a not in ("created", "software", "software_version")
            }
        return data, attrs

    frames, rows, draws = set(), set(), set()
    names = [name for name, _ in command_lines(spec_path, commands_out)]
    for name in names:
        a, b = commands_out / name, batch_out / name
        files_a = sorted(p.name for p in a.iterdir())
        files_b = sorted(p.name for p in b.iterdir())
        assert files_a == files_b, (name, files_a, files_b)
        (da, aa), (db, ab) = content(a / "results.h5"), content(b / "results.h5")
        assert sorted(da) == sorted(db), name
        for k in da:
            x, y = da[k], db[k]
            same = (
                np.array_equal(x, y, equal_nan=True)
                if x.dtype.kind in "fc"
                else np.array_equal(x, y)
            )
            assert same, f"{name}: results.h5 {k} differs"
        assert sorted(aa) == sorted(ab), name
        for k in aa:
            assert sorted(aa[k]) == sorted(ab[k]), (name, k)
            for attr in aa[k]:
                x, y = np.asarray(aa[k][attr]), np.asarray(ab[k][attr])
                assert x.shape == y.shape and np.array_equal(
                    x, y, equal_nan=x.dtype.kind in "fc"
                ), f"{name}: results.h5 {k or '/'} attribute {attr} differs"
        csv_a = (a / "kinematics.csv").read_text()
        assert csv_a == (b / "kinematics.csv").read_text(), f"{name}: kinematics.csv differs"
        frames.add(len(da["kinematics/frames"]))
        rows.add(len(csv_a.splitlines()) - 1)
        draws.add(int(aa["kinematics"].get("monte_carlo_draws", 0)))
    return (
        f"{label}: the outputs are the batch's, {len(names)} recordings, the same files "
        f"({', '.join(files_a)}), results.h5 datasets and attributes equal (but its time and "
        f"software), kinematics.csv the same text; {'/'.join(map(str, sorted(frames)))} "
        f"frames ({'/'.join(map(str, sorted(rows)))} rows of kinematics.csv), "
        f"{'/'.join(map(str, sorted(draws)))} draws each"
    )


def run_cluster_process(spec_path: Path, out: Path, env: dict, spawn: bool) -> tuple[float, float]:
    """The batch in a fresh process, as the peer (its start included: the interpreter, the
    fork server's imports, the cluster): its wall time and the busiest worker's CPU in its
    steps. A second `run_batch` in one process would find the fork server running."""
    t = time.perf_counter()
    res = subprocess.run(
        [
            sys.executable,
            __file__,
            "--cluster",
            str(spec_path),
            str(out),
            *(["1"] if spawn else []),
        ],
        env=env,
        capture_output=True,
        text=True,
        check=True,
        start_new_session=True,
    )
    t_proc = time.perf_counter() - t
    lines = res.stdout.strip().splitlines()
    print("\n".join(lines[:-1]))
    t_dask, busiest = (float(v) for v in lines[-1].split())
    print(
        f"the batch's process, start to exit: {t_proc:.1f} s wall (run_batch itself {t_dask:.1f} s)"
    )
    return t_proc, busiest


def run_cluster(spec_path: str, out: str, spawn: bool) -> None:
    """In the batch's fresh process: `run_batch` on a LocalCluster of 2; prints where the time
    went, then its wall time and the busiest worker's CPU in its steps."""
    from wingdigitizer.batch.runner import start_fork_server

    t, c, t_epoch = time.perf_counter(), time.process_time(), time.time()
    if spawn:
        os.environ["WINGDIGITIZER_BATCH_SPAWN"] = "1"
    start_fork_server()  # first thing, as `wingdigitizer batch` does (started above)
    spec = load_spec(spec_path)
    marks: list[str] = []  # when the cluster was up and each recording ended
    outcome = run_batch(
        spec,
        out,
        workers=2,
        dashboard=False,
        log=lambda line: marks.append(f"{time.perf_counter() - t:.1f} s {line.split(':')[0]}"),
    )
    t_dask = time.perf_counter() - t
    c_main = time.process_time() - c  # the scheduler, the nannies, the client, hashing
    assert outcome.exit_code == 0, [r["error"] for r in outcome.rows]
    with open(outcome.files["summary"], newline="") as f:
        rows = list(csv.DictReader(f))
    peaks = sorted(float(r["worker_peak_mb"]) for r in rows)
    # every task's record (`steps._task_record`): where, when (epoch s), wall and CPU time
    with open(outcome.files["manifest"]) as f:
        entries = json.load(f)["recordings"]
    tasks = [dict(tk, rec=name) for name, e in entries.items() for tk in e.get("tasks", [])]
    per_worker: dict[str, dict] = {}
    for tk in tasks:
        w = per_worker.setdefault(
            tk["worker"], {"n": 0, "busy": 0.0, "cpu": 0.0, "first": 1e300, "last": 0.0}
        )
        w["n"] += 1
        w["busy"] += tk["seconds"]
        w["cpu"] += tk["cpu"]
        w["first"] = min(w["first"], tk["start"] - t_epoch)
        w["last"] = max(w["last"], tk["end"] - t_epoch)
    cpu_all = sum(w["cpu"] for w in per_worker.values())
    cpus = ", ".join(f"{w['cpu']:.1f}" for w in per_worker.values())
    busys = ", ".join(f"{w['busy']:.1f}" for w in per_worker.values())
    busiest_cpu = max(w["cpu"] for w in per_worker.values())
    busiest = max(w["busy"] for w in per_worker.values())
    print(
        f"run_batch on a LocalCluster of 2 workers (start included): {t_dask:.1f} s wall; "
        f"the workers' CPU {cpu_all:.1f} s ({cpus}"
        f" s per worker)"
    )
    print(
        f"workers {'started afresh (spawn)' if spawn else 'forked from the fork server'}"
        f"; fixed overhead: {t_dask - busiest:.2f} s (the wall time less the "
        f"busiest worker's {busiest:.1f} s in its tasks; "
        f"{len(per_worker)} workers, {busys}"
        f" s in tasks); the batch's own process: {c_main:.2f} s CPU"
    )
    print(f"timeline: {'; '.join(marks)}; returned at {t_dask:.1f} s")
    up = next((float(m.split()[0]) for m in marks if "LocalCluster" in m), float("nan"))
    ends = sorted(w["last"] for w in per_worker.values())
    print(
        f"where the wall time went: the cluster up at {up:.2f} s (the fork server's imports, "
        f"the scheduler, the workers' registration); the workers' last tasks ended at "
        f"{', '.join(f'{v:.2f}' for v in ends)} s (one idle {ends[-1] - ends[0]:.2f} s at "
        f"the end); after the last: {t_dask - ends[-1]:.2f} s (the cluster's close, "
        f"summary.csv, kinematics_all.csv)"
    )
    print(
        "per worker: "
        + "; ".join(
            f"{w['n']} tasks, {w['busy']:.1f} s in them ({w['cpu']:.1f} s CPU), first at "
            f"{w['first']:.2f} s, last ended {w['last']:.2f} s, waiting between them "
            f"{w['last'] - w['first'] - w['busy']:.2f} s (hand-out, transfers, the scheduler)"
            for w in per_worker.values()
        )
    )
    label = {w: f"W{k + 1}" for k, w in enumerate(per_worker)}
    tail = sorted(tasks, key=lambda tk: tk["start"])[-12:]
    print(
        "the end, task by task (worker recording task start-end s): "
        + "; ".join(
            f"{label[tk['worker']]} {tk['rec']} {tk['task']} "
            f"{tk['start'] - t_epoch:.2f}-{tk['end'] - t_epoch:.2f}"
            for tk in tail
        )
    )
    kinds: dict[str, list[float]] = {}
    for tk in tasks:
        kinds.setdefault(tk["task"].split()[0], []).append(tk["cpu"])
    print(
        "tasks: "
        + ", ".join(
            f"{k} x{len(v)} {sum(v) / len(v):.2f} s CPU each" for k, v in sorted(kinds.items())
        )
        + "; recordings over two workers: "
        + str(sum(len({tk["worker"] for tk in tasks if tk["rec"] == r["name"]}) > 1 for r in rows))
        + f" of {len(rows)}"
    )
    print(
        "per recording: "
        + ", ".join(f"{r['name']} {r['cpu_seconds']} s CPU / {r['seconds']} s" for r in rows)
    )
    print(
        f"peak resident memory per worker: {peaks[-1]:.0f} MB at most "
        f"(recordings ended at {', '.join(f'{p:.0f}' for p in peaks)} MB)"
    )
    print(f"{t_dask} {busiest_cpu}")


def pair(spec, out: Path, env: dict) -> float:
    """Wall time of `run_batch` through a scheduler and two single-threaded workers started as
    separate sessions: Linux's autogroup scheduling shares the CPU between sessions, not
    processes, so on a machine loaded by other sessions workers in one session share one
    session's part; here each worker gets its own, as the one process of the peer does (and
    as an idle machine gives both). The LocalCluster's workers now start a session each too
    (`wingdigitizer.batch._session`; ``WINGDIGITIZER_BATCH_SAME_SESSION=1``: not)."""
    import signal
    import socket

    with socket.socket() as sk:
        sk.bind(("127.0.0.1", 0))
        port = sk.getsockname()[1]
    address = f"tcp://127.0.0.1:{port}"
    procs = [
        subprocess.Popen(
            [
                sys.executable,
                "-m",
                "dask",
                "scheduler",
                "--host",
                "127.0.0.1",
                "--port",
                str(port),
                "--no-dashboard",
            ],
            env=env,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.DEVNULL,
            start_new_session=True,
        )
    ]
    try:
        for _ in range(2):
            procs.append(
                subprocess.Popen(
                    [
                        sys.executable,
                        "-m",
                        "dask",
                        "worker",
                        address,
                        "--nthreads",
                        "1",
                        "--nworkers",
                        "1",
                        "--no-dashboard",
                    ],
                    env=env,
                    stdout=subprocess.DEVNULL,
                    stderr=subprocess.DEVNULL,
                    start_new_session=True,
                )
            )
        from distributed import Client

        with Client(address, timeout="60s", set_as_default=False) as c:
            c.wait_for_workers(2, timeout=120)
        t = time.perf_counter()
        outcome = run_batch(spec, out, scheduler=address)
        wall = time.perf_counter() - t
        assert outcome.exit_code == 0, [r["error"] for r in outcome.rows]
        return wall
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)


if __name__ == "__main__":
    main()
