"""`wingdigitizer batch`: the spec's checks, a 4-recording season on a LocalCluster of 2
workers (3 good copies of the demo's digitized project, 1 damaged file), --resume, and the
same spec through a `dask scheduler` with two `dask worker` processes on 127.0.0.1."""

from __future__ import annotations

import csv
import json
import logging
import os
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import h5py
import numpy as np
import pytest

from wingdigitizer.cli import main
from wingdigitizer.errors import InputError

REPO = Path(__file__).resolve().parents[1]
N_FRAMES = 20  # enough to filter (runs >= 13 frames) and fit; the batch is what is tested

SPEC = """
[defaults]
wing = "locust_hindwing"
steps = ["analyze", "export-points"]
analyze = { cutoff = 80 }

[[recording]]
project = "day1/trial01.wdproj"
steps = ["analyze", "monte-carlo", "meshes"]
monte_carlo = 2
mesh_format = "ply"
analyze = { cutoff = 80, analytic = false }

[[recording]]
project = "day1/trial02.wdproj"
name = "second"

[[recording]]
project = "day2/trial03.wdproj"

[[recording]]
project = "day2/damaged.wdproj"
"""


@pytest.fixture(scope="module")
def season(tmp_path_factory):
    from wingdigitizer.io.calibration import save_calibration
    from wingdigitizer.synthetic.demo import _paths, demo_scene, write_truth
    from wingdigitizer.synthetic.demo_digitized import write_digitized_demo_project
    from wingdigitizer.synthetic.rigs import locust_rig

    root = tmp_path_factory.mktemp("season")
    demo = root / "demo"
    demo.mkdir()
    scene, rig = demo_scene(n_frames=N_FRAMES), locust_rig()
    save_calibration(rig, demo / "calibration.json")
    write_truth(demo / "truth.npz", scene, rig)
    project = write_digitized_demo_project(_paths(demo, scene, rig, True))
    for folder, name in (("day1", "trial01"), ("day1", "trial02"), ("day2", "trial03")):
        (root / folder).mkdir(exist_ok=True)
        shutil.copy(project, root / folder / f"{name}.wdproj")
    data = project.read_bytes()
    (root / "day2" / "damaged.wdproj").write_bytes(data[: len(data) // 3])  # cut short
    (root / "spec.toml").write_text(SPEC)
    return root


def _rows(path: Path) -> list[dict]:
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def _datasets(path: Path) -> dict:
    out = {}
    with h5py.File(path, "r") as h:
        h.visititems(
            lambda k, v: out.__setitem__(k, v[()]) if isinstance(v, h5py.Dataset) else None
        )
    return out


def _same_results(a: Path, b: Path) -> None:
    da, db = _datasets(a), _datasets(b)
    assert sorted(da) == sorted(db)
    for k in da:
        x, y = da[k], db[k]
        if x.dtype.kind in "fc":
            np.testing.assert_array_equal(x, y, err_msg=k)  # NaN == NaN here
        else:
            assert np.array_equal(x, y), k


def _snapshot(folder: Path) -> dict:
    return {p: p.stat().st_mtime_ns for p in folder.rglob("*") if p.is_file()}


def test_spec_problems_are_one_line_each_before_any_work(tmp_path, capsys):
    (tmp_path / "a.wdproj").write_bytes(b"")
    spec = tmp_path / "bad.toml"
    spec.write_text("""
[defaults]
wing = "locust_hindwing"
steps = ["track", "analyze"]
colour = "red"
track = { reference = "100:150", guide = "tip" }

[[recording]]
project = "missing.wdproj"

[[recording]]
project = "a.wdproj"
track = { reference = "1-5", guide = "tip", speed = 3 }

[[recording]]
project = "a.wdproj"
name = "a2"
steps = ["analyse"]
""")
    out = tmp_path / "out"
    assert main(["batch", str(spec), "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    problems = [line for line in err if line.startswith("error: ")]
    text = "\n".join(problems)
    assert "[defaults]: unknown key 'colour'" in text
    assert "recording 1 (missing): project not found" in text
    assert "recording 2 (a): track: reference '1-5'" in text
    assert "recording 2 (a): track: unknown key 'speed'" in text
    assert "recording 3 (a2): unknown step(s) 'analyse'" in text
    assert len(problems) == 5 and err[-1].endswith("nothing was run")
    assert not out.exists()  # nothing started
    assert main(["batch", str(spec), "-o", str(out), "--memory-limit", "lots"]) == 2
    assert "--memory-limit 'lots'" in capsys.readouterr().err
    # a range outside the project's frames, checked against its header
    from wingdigitizer.batch.spec import SpecError, parse_spec

    with pytest.raises(SpecError) as e:
        parse_spec({"recording": [{"project": "x.wdproj", "steps": ["analyze"]}]}, tmp_path)
    assert e.value.problems == [
        f"recording 1 (x): project not found: {tmp_path / 'x.wdproj'}",
        'recording 1 (x): analyze needs wing = "NAME or PATH" (as analyze --wing)',
    ]


def test_a_track_table_without_the_step_still_reports_its_own_problems(tmp_path):
    """The table's problems come with "no track step", not only once the step is added."""
    from wingdigitizer.batch.spec import SpecError, parse_spec

    (tmp_path / "a.wdproj").write_bytes(b"")
    with pytest.raises(SpecError) as e:
        parse_spec(
            {
                "defaults": {"wing": "locust_hindwing"},
                "recording": [
                    {"project": "a.wdproj", "track": {"reference": "1-5", "guide": "tip"}},
                    {"name": "b", "steps": ["analyse"]},  # no project: the rest is checked
                ],
            },
            tmp_path,
        )
    assert e.value.problems == [
        'recording 1 (a): a track table but no track step (add "track" to steps)',
        "recording 1 (a): track: reference '1-5': use \"A:B\" (frames A to B-1, 0-based)",
        'recording 2: needs project = "PATH.wdproj" (relative to the spec\'s folder)',
        "recording 2 (b): unknown step(s) 'analyse' (did you mean 'analyze'?); steps are "
        "track, analyze, monte-carlo, meshes, export-points",
    ]


def test_a_wing_naming_points_the_project_lacks_is_a_spec_problem(season, tmp_path):
    """A track+analyze recording would track, then fail at analyze: caught from the header."""
    from wingdigitizer.analysis.wingdef import load_wing_definition
    from wingdigitizer.batch.spec import SpecError, load_spec, parse_spec

    load_spec(season / "spec.toml")  # the demo's projects have the wing's points
    wing = load_wing_definition("locust_hindwing")
    project = tmp_path / "few.wdproj"
    shutil.copy(season / "day1" / "trial01.wdproj", project)
    with h5py.File(project, "r+") as h:
        names = [str(n) for n in h["points"]["names"].asstr()[()]]
        gone = [n for n in names if n in wing.all_points][:7]
        renamed = [f"other{i}" if n in gone else n for i, n in enumerate(names)]
        del h["points"]["names"]
        h["points"].create_dataset("names", data=renamed, dtype=h5py.string_dtype())
    rec = {"project": "few.wdproj", "steps": ["track", "analyze"]}
    rec["track"] = {"reference": "0:5", "guide": "tip"}
    with pytest.raises(SpecError) as e:
        parse_spec({"defaults": {"wing": "locust_hindwing"}, "recording": [rec]}, tmp_path)
    [line] = e.value.problems
    assert line.startswith(
        f"recording 1 (few): wing {wing.name!r} ({wing.source}) names 7 of its "
        f"{len(wing.all_points)} point(s) that the project {project} does not have "
        f"(it has {len(names)}): "
    ), line
    assert line.endswith(", ".join(map(repr, gone[:5])) + " ..."), line
    # without an analysis the wing's points do not matter
    parse_spec({"recording": [dict(rec, steps=["track"])]}, tmp_path)


def test_only_counts_and_exits_by_the_recordings_it_was_asked_for(season, tmp_path, capsys):
    """``--only second`` after a run where ``damaged`` failed: the summary keeps every row
    (the season's table), marks the left-out ones ``not selected``, and the printed line and
    the exit code follow ``second`` alone. (--resume, ``second`` unchanged: no cluster.)"""
    from wingdigitizer.batch.runner import _finish, _write_manifest, recording_inputs
    from wingdigitizer.batch.spec import load_spec

    spec = load_spec(season / "spec.toml")
    out = tmp_path / "out"
    (out / "second").mkdir(parents=True)
    (out / "second" / "results.h5").write_bytes(b"")  # what --resume looks for
    manifest: dict = {}
    _write_manifest(out, manifest, spec)
    for rec in spec.recordings:
        if rec.name in ("second", "damaged"):
            state = {"seconds": 1.0}
            if rec.name == "damaged":
                state.update(error="analyze: the file is damaged", failed_step="analyze")
            inputs = recording_inputs(rec)
            _finish(rec, inputs, rec.settings(), state, None, out, spec, manifest, {})
    code = main(
        ["batch", str(season / "spec.toml"), "-o", str(out), "--only", "second"]
        + ["--resume", "-q"]
    )
    text = capsys.readouterr().out
    assert code == 0, text
    lines = text.splitlines()
    assert lines[0] == "1 of 1 recordings done (1 unchanged, kept)", text
    assert lines[1] == (
        "  3 not selected by --only (not run now; their rows in summary.csv are from their "
        "last run: 2 not run, 1 failed)"
    ), text
    assert "failed damaged" not in text
    by = {r["name"]: r for r in _rows(out / "summary.csv")}
    assert [by[n]["resumed"] for n in ("trial01", "second", "trial03", "damaged")] == [
        "not selected",
        "yes",
        "not selected",
        "not selected",
    ]
    assert by["damaged"]["status"] == "failed" and by["trial01"]["status"] == "not run"


def _bar_follows_the_lines(err: str, n: int) -> None:
    """What a terminal (or a transcript of one) shows: each bar drawn after a recording's
    line counts it, and the batch's last line comes below the full bar."""
    parts = [x for x in re.split(r"\r\033\[K|\n", err) if x]
    bars = [i for i, x in enumerate(parts) if x.startswith("batch [")]
    assert bars, err
    ended = 0
    for i, x in enumerate(parts):
        if x.startswith(("done ", "FAILED ")):
            ended += 1
            after = next((parts[j] for j in bars if j > i), None)
            assert after is None or f" {ended}/{n} recordings" in after, (x, after)
    assert ended == n, err
    [last] = [i for i, x in enumerate(parts) if re.match(r"\d+ recording\(s\) in ", x)]
    assert " 100% " in parts[bars[-1]] and bars[-1] < last, parts[-4:]


def test_the_terminal_bar_ends_above_the_last_line():
    import io

    from wingdigitizer.batch.progress import TerminalProgress

    class Tty(io.StringIO):
        def isatty(self):
            return True

    ui = TerminalProgress(Tty())
    ui.progress(0.5, "1/2 recordings; a: done")
    ui.log("done a (1.0 s)")
    ui.progress(1.0, "2/2 recordings; b: done")
    ui.log("done b (1.0 s)")
    ui.log("2 recording(s) in 2.0 s")
    ui.end()
    _bar_follows_the_lines(ui.stream.getvalue(), 2)
    assert ui.stream.getvalue().endswith("done\ndone b (1.0 s)\n2 recording(s) in 2.0 s\n")


def test_longest_recordings_go_out_first(season):
    """The workers get the recordings with the most frames first (read from each header by
    the spec), equal ones in the spec's order, an unreadable one last: a long recording
    handed out last would end alone while the other workers idle."""
    from dataclasses import replace

    from wingdigitizer.batch.runner import hand_out_order
    from wingdigitizer.batch.spec import load_spec

    recs = load_spec(season / "spec.toml").recordings
    assert [r.n_frames for r in recs] == [N_FRAMES, N_FRAMES, N_FRAMES, None]  # damaged: None
    assert hand_out_order(recs) == [0, 1, 2, 3]
    mixed = [replace(recs[0], n_frames=n) for n in (150, None, 1000, 150, 2000)]
    assert hand_out_order(mixed) == [4, 2, 0, 3, 1]


@pytest.mark.slow
def test_season_on_a_local_cluster_then_resume(season, tmp_path, capsys, monkeypatch):
    out = tmp_path / "out"
    before = {p: p.read_bytes() for p in season.rglob("*.wdproj")}
    monkeypatch.setattr(sys.stderr, "isatty", lambda: True)  # the terminal's bar
    from distributed import Client

    asked: list = []  # the scheduler's full worker info, asked for by the batch
    info = Client.scheduler_info
    monkeypatch.setattr(
        Client, "scheduler_info", lambda c, *a, **k: asked.append(1) or info(c, *a, **k)
    )
    code = main(["batch", str(season / "spec.toml"), "-o", str(out), "--workers", "2"])
    text = capsys.readouterr()
    assert code == 3, text  # one failed
    # the memory limit's line and the dashboard's address only: the hand-out asks for the
    # workers' threads (`nthreads`, at most once a second) and tasks, not at every look
    # (it asked for the whole worker info 200-350 times a batch of 8)
    assert len(asked) <= 2, len(asked)
    assert "3 of 4 recordings done, 1 failed" in text.out
    _bar_follows_the_lines(text.err, 4)
    rows = _rows(out / "summary.csv")
    assert list(rows[0])[:8] == [
        "name",
        "project",
        "status",
        "error",
        "frames",
        "points",
        "seconds",
        "incidence_sd_deg_worst",
    ]
    by = {r["name"]: r for r in rows}
    assert [r["name"] for r in rows] == ["trial01", "second", "trial03", "damaged"]
    for name in ("trial01", "second", "trial03"):
        assert by[name]["status"] == "done" and by[name]["error"] == ""
        assert by[name]["frames"] == str(N_FRAMES) and int(by[name]["points"]) > 30
    assert float(by["trial01"]["incidence_sd_deg_worst"]) > 0  # the Monte Carlo draws ran
    assert by["second"]["incidence_sd_deg_worst"] == ""
    bad = by["damaged"]
    assert bad["status"] == "failed" and bad["failed_step"] == "analyze"
    assert "damaged.wdproj" in bad["error"] and "\n" not in bad["error"]
    # The projects were only read: same bytes, no lock files beside them.
    assert {p: p.read_bytes() for p in season.rglob("*.wdproj")} == before
    assert not list(season.rglob("*.lock"))

    # Each result equals a single `analyze` of it (same options).
    single = tmp_path / "single"
    single.mkdir()
    assert (
        main(
            [
                "analyze",
                str(season / "day1/trial01.wdproj"),
                "--wing",
                "locust_hindwing",
                "--cutoff",
                "80",
                "--monte-carlo",
                "2",
                "--no-analytic",
                "-o",
                str(single / "t1.h5"),
                "--csv",
                str(single / "t1.csv"),
                "--mesh-dir",
                str(single / "m"),
                "--mesh-format",
                "ply",
                "-q",
            ]
        )
        == 0
    )
    assert (
        main(
            [
                "analyze",
                str(season / "day1/trial02.wdproj"),
                "--wing",
                "locust_hindwing",
                "--cutoff",
                "80",
                "-o",
                str(single / "t2.h5"),
                "--csv",
                str(single / "t2.csv"),
                "-q",
            ]
        )
        == 0
    )
    capsys.readouterr()
    _same_results(out / "trial01" / "results.h5", single / "t1.h5")
    _same_results(out / "second" / "results.h5", single / "t2.h5")
    assert (out / "trial01/kinematics.csv").read_text() == (single / "t1.csv").read_text()
    assert (out / "second/kinematics.csv").read_text() == (single / "t2.csv").read_text()
    # meshes: from results.h5 in the batch, from the analysis in the command; the same files
    ours = sorted((out / "trial01/meshes").glob("*.ply"))
    theirs = sorted((single / "m").glob("*.ply"))
    assert [p.name for p in ours] == [p.name for p in theirs] and len(ours) == N_FRAMES
    import meshio

    for k in (0, N_FRAMES // 2):
        a, b = meshio.read(ours[k]), meshio.read(theirs[k])
        np.testing.assert_allclose(a.points, b.points, atol=1e-5)  # float32 in PLY
    assert (out / "second/points/second_xypts.csv").is_file()
    assert not (out / "trial01/points").exists()  # not one of its steps

    # kinematics_all.csv: every done recording's rows behind a leading `recording` column
    allrows = _rows(out / "kinematics_all.csv")
    header = (out / "kinematics_all.csv").read_text().splitlines()[0].split(",")
    assert header[:3] == ["recording", "frame", "time_s"] and "incidence_sd_deg" in header
    per = {n: _rows(out / n / "kinematics.csv") for n in ("trial01", "second", "trial03")}
    assert [r["recording"] for r in allrows] == [n for n in per for _ in per[n]]
    assert allrows[len(per["trial01"])]["incidence_deg"] == per["second"][0]["incidence_deg"]
    assert allrows[len(per["trial01"])]["incidence_sd_deg"] == ""

    manifest = json.loads((out / "manifest.json").read_text())
    entry = manifest["recordings"]["trial01"]
    assert entry["status"] == "done" and len(entry["inputs"]["project"]["sha256"]) == 64
    assert len(entry["inputs"]["wing"]["sha256"]) == 64
    assert len(entry["inputs"]["calibration"]["sha256"]) == 64
    assert entry["settings"]["monte_carlo"] == 2
    assert manifest["recordings"]["damaged"]["status"] == "failed"

    # --resume recomputes nothing that was done (the failed one is tried again).
    snap = _snapshot(out / "trial01") | _snapshot(out / "second") | _snapshot(out / "trial03")
    code = main(
        ["batch", str(season / "spec.toml"), "-o", str(out), "--workers", "2", "--resume", "-q"]
    )
    text = capsys.readouterr()
    assert code == 3 and "(3 unchanged, kept)" in text.out
    assert (
        _snapshot(out / "trial01") | _snapshot(out / "second") | _snapshot(out / "trial03")
    ) == snap
    rows2 = {r["name"]: r for r in _rows(out / "summary.csv")}
    assert rows2["trial01"]["resumed"] == "yes" and rows2["damaged"]["status"] == "failed"
    assert rows2["trial01"]["seconds"] == by["trial01"]["seconds"]
    # A changed input (the wing's settings here: a different cut-off) runs again.
    spec2 = season / "spec2.toml"
    spec2.write_text(SPEC.replace('name = "second"', 'name = "second"\nanalyze = { cutoff = 60 }'))
    code = main(
        [
            "batch",
            str(spec2),
            "-o",
            str(out),
            "--workers",
            "2",
            "--resume",
            "--only",
            "second,trial03",
            "-q",
        ]
    )
    text = capsys.readouterr().out
    assert code == 0 and "2 of 2 recordings done (1 unchanged, kept)" in text  # trial03
    assert "2 not selected by --only" in text and "1 done, 1 failed" in text  # trial01, damaged
    assert _snapshot(out / "trial03") == {p: t for p, t in snap.items() if "trial03" in str(p)}
    assert (out / "second/results.h5").stat().st_mtime_ns != snap[out / "second/results.h5"]


def test_a_recordings_draws_as_tasks_in_any_order_equal_one_analyze(season, tmp_path):
    """The analyze step with draws as the batch splits it (analysis, one task per draw on
    any worker, results.h5's mesh rows on another, finish), the draws ending in any order:
    the files of a single `analyze --monte-carlo 5`, bit for bit, with the rows from their own
    task or from the finish; a failed analysis fails the finish with its reason."""
    import pickle

    from wingdigitizer.analysis.export import analyze_to_files
    from wingdigitizer.analysis.wingdef import load_wing_definition
    from wingdigitizer.batch.spec import load_spec
    from wingdigitizer.batch.steps import (
        analysis_task,
        draw_pieces,
        draws_input,
        draws_task,
        finish_task,
        rows_task,
        split_analysis,
        start_state,
        task_count,
    )

    spec = season / "draws.toml"
    spec.write_text(
        '[defaults]\nwing = "locust_hindwing"\nsteps = ["analyze", "monte-carlo"]\n'
        "monte_carlo = 5\nanalyze = { cutoff = 80, analytic = false }\n\n"
        '[[recording]]\nproject = "day1/trial01.wdproj"\n\n'
        '[[recording]]\nproject = "day2/damaged.wdproj"\n'
    )
    rec, bad = load_spec(spec).recordings
    assert split_analysis(rec) and draw_pieces(rec) == [(k, 1) for k in range(5)]
    assert task_count(rec) == 1 + 3 + 5
    part = analysis_task(rec, start_state(rec, str(tmp_path / "out")))
    kd = draws_input(part)
    # the draws as other workers get them (pickled), ending in another order
    draws = [draws_task(pickle.loads(pickle.dumps(kd)), a, n) for a, n in draw_pieces(rec)]
    # the mesh rows on yet another worker (the analysis pickled), back to the finish pickled
    rows = pickle.loads(pickle.dumps(rows_task(pickle.loads(pickle.dumps(part)))))
    assert rows["rows"] is not None and rows["rows"]["mesh_done"].any()
    state = finish_task(rec, part, *[draws[k] for k in (3, 0, 4, 2, 1)], rows=rows)
    assert state["error"] is None and state["done_steps"] == ["analyze"], state["error"]
    # Dask sends each result's type to the client, which unpickles it: a type of the
    # analysis' (the draws' `KinematicsDraws`) made the batch's process import scipy
    assert {type(r).__module__ for r in (part, kd, *draws, rows, state)} == {"builtins"}
    assert [t["task"] for t in state["tasks"]] == [
        "analysis",
        *(f"draws {k}-{k}" for k in range(5)),
        "mesh rows",
        "finish",
    ]
    assert state["metrics"]["monte_carlo_draws"] == 5
    # and without the rows' task (the finish computes them, as `analyze` does)
    alone = finish_task(rec, part, *draws)
    assert alone["error"] is None and "mesh rows" not in [t["task"] for t in alone["tasks"]]
    (tmp_path / "out/trial01/results.h5").rename(tmp_path / "no_rows_task.h5")
    state = finish_task(rec, part, *draws, rows=rows)
    single = analyze_to_files(
        season / "day1/trial01.wdproj",
        load_wing_definition("locust_hindwing"),
        tmp_path / "single.h5",
        csv_path=tmp_path / "single.csv",
        cutoff=80,
        analytic_errors=False,
        monte_carlo=5,
        monte_carlo_workers=1,  # (a pool's chunks give the same: tests/test_montecarlo.py)
    )
    assert single.result.errors.n_draws == 5
    _same_results(tmp_path / "out/trial01/results.h5", tmp_path / "single.h5")
    _same_results(tmp_path / "no_rows_task.h5", tmp_path / "single.h5")
    assert (tmp_path / "out/trial01/kinematics.csv").read_text() == (
        tmp_path / "single.csv"
    ).read_text()

    part = analysis_task(bad, start_state(bad, str(tmp_path / "out")))
    assert part["prepared"] is None and draws_input(part) == {"draws": None}
    assert rows_task(part) == {"rows": None, "task": None}
    failed = finish_task(
        bad,
        part,
        *[draws_task(draws_input(part), a, n) for a, n in draw_pieces(bad)],
        rows=rows_task(part),
    )
    assert failed["failed_step"] == "analyze" and "damaged.wdproj" in failed["error"]


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_the_same_spec_through_a_dask_scheduler_and_two_workers(season, tmp_path, capsys):
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(REPO), os.environ.get("PYTHONPATH", "")]),
    }
    port = _free_port()
    address = f"tcp://127.0.0.1:{port}"
    procs = []
    logs = [open(tmp_path / f"{n}.log", "wb") for n in ("scheduler", "worker1", "worker2")]

    def start(args, log):
        procs.append(
            subprocess.Popen(
                [sys.executable, "-m", "dask", *args],
                env=env,
                stdout=log,
                stderr=subprocess.STDOUT,
                cwd=tmp_path,
                start_new_session=True,
            )
        )

    try:
        start(["scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"], logs[0])
        for log in logs[1:]:
            start(
                [
                    "worker",
                    address,
                    "--nthreads",
                    "1",
                    "--nworkers",
                    "1",
                    "--no-dashboard",
                    "--memory-limit",
                    "2GB",
                    "--death-timeout",
                    "60",
                ],
                log,
            )
        from distributed import Client

        deadline = time.monotonic() + 60
        with Client(address, timeout="30s", set_as_default=False) as c:
            while len(c.scheduler_info()["workers"]) < 2:
                assert time.monotonic() < deadline, "the dask workers did not start in 60 s"
                assert all(p.poll() is None for p in procs), "a dask process exited"
                time.sleep(0.2)
        out = tmp_path / "out"
        code = main(
            [
                "batch",
                str(season / "spec.toml"),
                "-o",
                str(out),
                "--scheduler",
                address,
                "--only",
                "second,trial03,damaged",
            ]
        )
        text = capsys.readouterr()
        assert code == 3, text
        assert f"Dask scheduler {address} (2 workers now)" in text.err
        by = {r["name"]: r for r in _rows(out / "summary.csv")}
        assert by["second"]["status"] == by["trial03"]["status"] == "done"
        assert by["damaged"]["status"] == "failed" and by["trial01"]["status"] == "not run"
        _same_results(out / "second/results.h5", out / "trial03/results.h5")  # same project
    finally:
        for p in procs:
            if p.poll() is None:
                os.killpg(p.pid, signal.SIGTERM)
        for p in procs:
            try:
                p.wait(timeout=15)
            except subprocess.TimeoutExpired:
                os.killpg(p.pid, signal.SIGKILL)
                p.wait(timeout=5)
        for log in logs:
            log.close()


@pytest.mark.slow
def test_track_step_equals_the_track_command(tmp_path, capsys):
    """The track step on the demo's rendered frames (12 of them; a few points clicked on
    frames 0-9): the batch's tracked.wdproj holds what `wingdigitizer track` saves."""
    from wingdigitizer.io.project import load_project
    from wingdigitizer.synthetic.demo import build_demo

    paths = build_demo(tmp_path / "demo", n_frames=12, workers=1)
    project = paths.project
    before = project.read_bytes()
    spec = tmp_path / "track.toml"
    spec.write_text(f"""
[defaults]
steps = ["track", "export-points"]
track = {{ predictive = true, points = ["m03", "m08"] }}

[[recording]]
project = {json.dumps(str(project))}
name = "demo"
""")
    out = tmp_path / "out"
    assert main(["batch", str(spec), "-o", str(out), "--workers", "1", "-q"]) == 0
    assert (
        main(
            [
                "track",
                str(project),
                "--predictive",
                "--points",
                "m03,m08",
                "-o",
                str(tmp_path / "cli.wdproj"),
                "-q",
            ]
        )
        == 0
    )
    capsys.readouterr()
    assert project.read_bytes() == before  # read in place, never written
    a = load_project(out / "demo" / "tracked.wdproj", read_only=True)
    b = load_project(tmp_path / "cli.wdproj", read_only=True)
    np.testing.assert_array_equal(np.asarray(a.xy), np.asarray(b.xy))
    assert np.array_equal(np.asarray(a.provenance), np.asarray(b.provenance))
    assert np.array_equal(np.asarray(a.review), np.asarray(b.review))
    row = _rows(out / "summary.csv")[0]
    assert row["status"] == "done" and int(row["tracked_placed"]) > 0
    from wingdigitizer.digitize.observations import Provenance

    assert (np.asarray(a.provenance) == Provenance.TRACKED).sum() == int(row["tracked_placed"])
    assert row["review_queue"] != ""
    # the tracked project's sources point at the same frames from its new folder
    assert [os.path.normpath(s) for s in a.sources] == [os.path.normpath(s) for s in b.sources]
    assert (out / "demo" / "points" / "demo_xypts.csv").is_file()


@pytest.mark.slow
def _logging_disabled() -> int:
    import logging

    return logging.root.manager.disable


def test_cancel_keeps_finished_recordings_and_a_consistent_manifest(season, tmp_path, monkeypatch):
    import wingdigitizer.batch.runner as runner
    from wingdigitizer.batch.runner import run_batch
    from wingdigitizer.batch.spec import load_spec

    # On the cancel, the workers are silenced, then stopped at once (not after Dask's 4 s
    # wait for a busy one): a close cut short (the window quitting under it) printed a
    # worker's heartbeat traceback.
    at_stop: list = []
    clients: list = []
    stop = runner._stop_workers

    def _stop_workers(cluster, *a):
        at_stop.append(sorted(clients[0].run(_logging_disabled).values()))
        stop(cluster, *a)
        at_stop.append(sorted(w.status.name for w in cluster.workers.values()))

    monkeypatch.setattr(runner, "_stop_workers", _stop_workers)

    # The last recording (in the order the one worker runs them) has draws to make: still to
    # run when the first is done and the cancel is seen (polled every 0.1 s). Its 10 draws
    # (100 here and on trial01 before) are run once more by --resume.
    slow = season / "slow.toml"
    slow.write_text(
        SPEC.replace(
            'project = "day2/trial03.wdproj"',
            'project = "day2/trial03.wdproj"\nsteps = ["analyze", "monte-carlo"]\nmonte_carlo = 10',
        )
    )
    spec = load_spec(slow)
    lines: list[str] = []
    out = tmp_path / "out"
    chosen = ["trial01", "second", "trial03"]
    # one worker: cancel as soon as a recording is done
    outcome = run_batch(
        spec,
        out,
        workers=1,
        dashboard=False,
        only=chosen,
        log=lines.append,
        cancel=lambda: any(x.startswith("done ") for x in lines),
        on_client=clients.append,
    )
    assert outcome.cancelled and outcome.exit_code == 130, lines
    assert at_stop == [[logging.CRITICAL], ["closed"]]  # the one worker's logging off; gone
    status = {r["name"]: r["status"] for r in outcome.rows}
    done = {n for n in chosen if status[n] == "done"}
    assert done and len(done) < 3, status
    assert all(status[n] == "cancelled" for n in chosen if n not in done), status
    assert status["damaged"] == "not run"
    # the manifest and the gathered table hold exactly the finished recordings
    manifest = json.loads((out / "manifest.json").read_text())["recordings"]
    assert set(manifest) == done and all(manifest[n]["status"] == "done" for n in done)
    assert all((out / n / "results.h5").is_file() for n in done)
    assert {r["recording"] for r in _rows(out / "kinematics_all.csv")} == done
    # --resume then runs only what is left
    again = run_batch(spec, out, workers=1, dashboard=False, only=chosen, resume=True)
    assert again.exit_code == 0
    rows = {r["name"]: r for r in again.rows}
    assert {n for n in chosen if rows[n]["resumed"] == "yes"} == done
    assert all(rows[n]["status"] == "done" for n in chosen)


_FAULTS = """
import resource, sys
import numpy as np
from wingdigitizer.batch.steps import tune_malloc


def faults():
    r0 = resource.getrusage(resource.RUSAGE_SELF).ru_minflt
    for _ in range(200):
        a = np.ones(2**17)  # 1 MiB, freed at once: the analysis's temporaries
        del a
    return resource.getrusage(resource.RUSAGE_SELF).ru_minflt - r0


before = faults()
print(tune_malloc(), before, faults())
"""


@pytest.mark.skipif(sys.platform != "linux", reason="glibc's mallopt")
def test_workers_allocate_from_the_heap_despite_the_nannys_trim_threshold():
    """Dask's Nanny starts workers with MALLOC_TRIM_THRESHOLD_=65536, which maps every array
    above 128 KiB afresh (each page faults in again; the analysis ran 1.6x slower in a
    worker). `tune_malloc` (called by every step) restores heap reuse in the process."""
    env = {**os.environ, "MALLOC_TRIM_THRESHOLD_": "65536"}
    env["PYTHONPATH"] = os.pathsep.join([str(Path(__file__).resolve().parents[1])])
    out = subprocess.run(
        [sys.executable, "-c", _FAULTS], env=env, capture_output=True, text=True, check=True
    ).stdout.split()
    tuned, before, after = out[0], int(out[1]), int(out[2])
    assert tuned == "True"
    # Measured: 51,400 page faults for the 200 arrays under the Nanny's setting, 224 after
    # (501 / 212 without the variable). 256 faults an array when mapped afresh.
    assert before > 20_000, before
    assert after < 2_000, after


@pytest.mark.skipif(sys.platform != "linux", reason="the fork server (forkserver start method)")
def test_workers_are_forked_with_the_steps_imports_done_and_ctrl_c_ignored():
    """The embedded cluster's workers come from the fork server (its children, not fresh
    interpreters): scipy and the analysis are loaded before any step (2 s of CPU a worker
    otherwise), numpy is single-threaded as in Dask's workers, and Ctrl+C is ignored (the
    batch decides what it stops). Read from outside, in /proc."""
    from multiprocessing import forkserver

    from wingdigitizer.batch import runner

    assert runner.start_fork_server()
    client, cluster, _ = runner.start_client(workers=2, dashboard=False)
    try:
        pids = list(client.run(os.getpid).values())
        parents = set(client.run(os.getppid).values())
        omp = set(client.run(os.getenv, "OMP_NUM_THREADS").values())
        sessions = sorted(client.run(os.getsid, 0).values())
        for pid in pids:
            maps = Path(f"/proc/{pid}/maps").read_text()
            assert "scipy/signal" in maps and "h5py" in maps, pid  # extension modules loaded
            status = Path(f"/proc/{pid}/status").read_text()
            ignored = int(
                next(x for x in status.splitlines() if x.startswith("SigIgn")).split()[1], 16
            )
            assert ignored & (1 << (signal.SIGINT - 1)), pid
    finally:
        runner._close(client, cluster)
    assert len(pids) == 2 and parents == {forkserver._forkserver._forkserver_pid}
    assert omp == {"1"}
    # each worker leads a session of its own (`batch._session`), not this process's
    assert sessions == sorted(pids) and os.getsid(0) not in sessions


def test_workers_stay_in_the_batchs_session_when_asked(monkeypatch):
    """``WINGDIGITIZER_BATCH_SAME_SESSION=1`` keeps the embedded cluster's workers in the
    batch's session (as before: Linux then shares one session's CPU between them)."""
    from wingdigitizer.batch import runner
    from wingdigitizer.batch._session import SAME_SESSION_ENV

    monkeypatch.setenv(SAME_SESSION_ENV, "1")
    assert runner.start_fork_server()
    client, cluster, _ = runner.start_client(workers=1, dashboard=False)
    try:
        sessions = set(client.run(os.getsid, 0).values())
    finally:
        runner._close(client, cluster)
    assert sessions == {os.getsid(0)}


def test_an_unreachable_scheduler_fails_before_anything_is_written(tmp_path, monkeypatch, capsys):
    from wingdigitizer.batch import runner

    def unreachable(**kw):
        raise InputError(f"--scheduler {kw['scheduler']}: cannot reach the Dask scheduler (x)")

    monkeypatch.setattr(runner, "start_client", unreachable)  # Dask's 30 s connect timeout
    (tmp_path / "a.wdproj").write_bytes(b"")
    spec = tmp_path / "s.toml"
    spec.write_text(
        '[defaults]\nwing = "locust_hindwing"\nsteps = ["analyze"]\n\n'
        '[[recording]]\nproject = "a.wdproj"\n'
    )
    out = tmp_path / "OUT"
    code = main(["batch", str(spec), "-o", str(out), "--scheduler", "tcp://unreachable:8786"])
    assert code == 2
    assert "error: --scheduler tcp://unreachable:8786: cannot reach" in capsys.readouterr().err
    assert not out.exists()  # no folder, no manifest.json


def test_kinematics_all_copies_plain_files_as_the_csv_module_would(tmp_path):
    """The line-by-line copy of plain kinematics.csv files gives what reading and writing
    every row with the csv module gives, beside files it cannot copy (other columns, a quoted
    field, a short row) and a failed recording's file (left out)."""
    from wingdigitizer.batch import runner

    cols = ["frame", "time_s", "incidence_deg", "source"]
    sd = ["incidence_sd_deg", "twist_sd_deg"]
    files = {
        "a": [cols + sd, ["0", "0.0", "1.5", "fit", "0.1", "0.2"], ["1", "0.001", "", "", "", ""]],
        "b": [cols, ["0", "0.0", "-3.25e-05", "fit"]],  # no SD columns: not copied
        "c": [cols + sd, ["0", "0.0", "2", "fit, moved", "0.1", "0.3"], ["1", "0.1"]],
        "d": [cols + sd, ["0", "0.0", "9", "fit", "1", "1"]],
        "e": [cols + sd, ["7", "0.007", "4", "fit", "0.5", "0.25"]],
    }
    rows = []
    for name, table in files.items():
        (tmp_path / name).mkdir()
        with open(tmp_path / name / "kinematics.csv", "w", newline="", encoding="utf-8") as f:
            csv.writer(f, lineterminator="\n").writerows(table)
        rows.append({"name": name, "status": "failed" if name == "d" else "done"})
    text = runner._kinematics_all(tmp_path, rows)
    # the same through the csv module, row by row
    union = cols + sd
    want = [["recording", *union]]
    for name, table in files.items():
        if name != "d":
            pos = {c: i for i, c in enumerate(table[0])}
            want += [
                [name, *(r[pos[c]] if c in pos and pos[c] < len(r) else "" for c in union)]
                for r in table[1:]
            ]
    assert list(csv.reader(text.splitlines())) == want
    assert text == runner._csv_text([dict(zip(want[0], r, strict=True)) for r in want[1:]], want[0])
    # a and e went through the copy, b and c through the csv module
    assert runner._plain_lines((tmp_path / "a" / "kinematics.csv").read_text(), union)
    assert runner._plain_lines((tmp_path / "c" / "kinematics.csv").read_text(), union) is None


def test_the_manifest_is_json_dumps_with_each_entry_encoded_once():
    """manifest.json is written again as each recording ends: its text is json.dumps' (to
    the character) with each entry's text kept between the writes, not encoded again."""
    from wingdigitizer.batch.runner import manifest_text

    def entry(i: int) -> dict:
        return {
            "name": f"r{i}",
            "status": "done" if i % 2 else "failed",
            "error": None if i % 2 else 'bad "file"\nline',
            "tasks": [{"cpu": 0.1 * i, "task": "draws 0-0"}, {}],
            "summary": {"z": [], "é": [1, 2.5, {"b": None}], "a": True},
        }

    recs: dict = {}
    data = {"spec": '/a\n "recordings": {}', "recordings": recs, "format": "m", "v": 1}
    texts: dict = {}

    def same() -> None:
        assert manifest_text(data, texts) == json.dumps(data, indent=1, sort_keys=True) + "\n"

    same()  # no recordings
    for i in (3, 1, 2):
        recs[f"r{i}"] = entry(i)
        same()
    recs["trial ü"] = entry(4)
    same()
    recs["r1"] = entry(5)  # a recording run again: a new entry, encoded afresh
    same()
    del recs["r2"]
    same()
    assert sorted(texts) == sorted(recs) and all(texts[k][0] is recs[k] for k in recs)
    # an entry's text, once made, is what the next writes use
    texts["r3"] = (recs["r3"], '"kept"')
    assert '\n  "r3": "kept",\n' in manifest_text(data, texts)


_KILLED_BATCH = """
import os, sys, time
if __name__ == "__main__":
    from wingdigitizer.batch import runner
    runner.start_fork_server()
    client, cluster, _ = runner.start_client(workers=2, dashboard=False)
    print(" ".join(str(p) for p in client.run(os.getpid).values()), flush=True)
    time.sleep(120)
"""


@pytest.mark.slow
def test_workers_in_sessions_of_their_own_end_with_a_killed_batch(tmp_path):
    """A worker out of the batch's session gets no hang-up from its terminal; it leaves all
    the same when the batch's process is killed outright (its Nanny gone)."""
    script = tmp_path / "batch.py"
    script.write_text(_KILLED_BATCH)
    root = Path(__file__).resolve().parents[1]
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]),
    }
    proc = subprocess.Popen(
        [sys.executable, str(script)], stdout=subprocess.PIPE, text=True, env=env
    )
    try:
        pids = [int(p) for p in proc.stdout.readline().split()]
        assert len(pids) == 2 and all(os.getsid(p) == p for p in pids)
    finally:
        proc.kill()
        proc.wait()
        proc.stdout.close()
    deadline = time.monotonic() + 20
    alive = pids
    while alive and time.monotonic() < deadline:
        time.sleep(0.2)
        alive = [p for p in alive if Path(f"/proc/{p}").exists() and "Z" not in _state(p)]
    assert not alive, alive


def _state(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return "Z"
