"""The batch runner: 8 recordings on 2 Dask workers vs one after another (issue 25).

Run from the repository root::

    python tests/benchmarks/bench_batch.py            # 8 recordings, a few minutes
    python tests/benchmarks/bench_batch.py --quick    # 4 recordings, fewer frames

Builds the demo's digitized project (150 frames x 68 points; ``--quick``: 80 frames) and
copies it 8 times, with a spec running ``analyze`` and ``monte-carlo`` (5 draws, no analytic
SDs) on each. Times, in the same run:

1. one after another: every recording's steps called in this process, in order, with the
   same step functions and settings the workers run (`wingdigitizer.batch.steps.run_step`);
2. `run_batch` on an embedded LocalCluster of 2 worker processes (its start included).

Figures: wall time of each, the speed-up (goal >= 1.8x), CPU time of this process for the
peer, the peak resident memory of each worker (from the summary's ``worker_peak_mb``), and
the load average before and after (the machine is shared: a load above 2 takes cores from
the workers).
"""

from __future__ import annotations

import argparse
import csv
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from wingdigitizer.batch.runner import run_batch  # noqa: E402
from wingdigitizer.batch.spec import load_spec  # noqa: E402
from wingdigitizer.batch.steps import run_step, start_state, task_steps  # noqa: E402

SPEC = """
[defaults]
wing = "locust_hindwing"
steps = ["analyze", "monte-carlo"]
monte_carlo = 5
analyze = { analytic = false }
"""


def _uptime() -> str:
    return subprocess.run(["uptime"], capture_output=True, text=True).stdout.strip()


def build(root: Path, n_frames: int, n: int) -> Path:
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
    text = SPEC
    for i in range(n):
        shutil.copy(project, root / f"trial{i + 1:02d}.wdproj")
        text += f'\n[[recording]]\nproject = "trial{i + 1:02d}.wdproj"\n'
    (root / "spec.toml").write_text(text)
    return root / "spec.toml"


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--quick", action="store_true")
    args = ap.parse_args()
    n, frames = (4, 80) if args.quick else (8, 150)
    with tempfile.TemporaryDirectory() as d:
        root = Path(d)
        spec_path = build(root, frames, n)
        spec = load_spec(spec_path)
        print(f"{n} recordings of {frames} frames x 68 points, steps analyze + monte-carlo "
              f"(5 draws)")  # fmt: skip
        print(f"load before: {_uptime()}")
        out1 = root / "sequential"
        t, c = time.perf_counter(), time.process_time()
        seq = []
        for rec in spec.recordings:
            state = start_state(rec, str(out1))
            for step in task_steps(rec):
                state = run_step(step, rec, state)
            assert state["error"] is None, state["error"]
            seq.append(f"{state['metrics']['cpu_seconds']} s CPU / {state['seconds']:.2f} s")
        t_seq, c_seq = time.perf_counter() - t, time.process_time() - c
        print(f"one after another (this process): {t_seq:.1f} s wall, {c_seq:.1f} s CPU "
              f"({', '.join(seq)})")
        t = time.perf_counter()
        outcome = run_batch(spec, root / "dask", workers=2, dashboard=False)
        t_dask = time.perf_counter() - t
        assert outcome.exit_code == 0, [r["error"] for r in outcome.rows]
        with open(outcome.files["summary"], newline="") as f:
            rows = list(csv.DictReader(f))
        peaks = sorted(float(r["worker_peak_mb"]) for r in rows)
        per_worker: dict[str, float] = {}
        for r in rows:
            per_worker[r["worker"]] = per_worker.get(r["worker"], 0.0) + float(r["cpu_seconds"])
        cpu_all = sum(per_worker.values())
        print(f"run_batch on a LocalCluster of 2 workers (start included): {t_dask:.1f} s wall; "
              f"the workers' CPU {cpu_all:.1f} s ({', '.join(f'{v:.1f}' for v in per_worker.values())}"
              f" s per worker)")  # fmt: skip
        print(f"speed-up: {t_seq / t_dask:.2f}x wall (goal >= 1.8x); on two idle cores the "
              f"busiest worker's CPU bounds it: {c_seq / max(per_worker.values()):.2f}x")
        print("per recording on the workers: " + ", ".join(
            f"{r['name']} {r['cpu_seconds']} s CPU / {r['seconds']} s" for r in rows))
        print(f"peak resident memory per worker: {peaks[-1]:.0f} MB at most "
              f"(recordings ended at {', '.join(f'{p:.0f}' for p in peaks)} MB)")  # fmt: skip
        print(f"load after: {_uptime()}")


if __name__ == "__main__":
    main()
