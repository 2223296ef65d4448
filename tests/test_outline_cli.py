"""`wingdigitizer match-outline` on a small demo project (issue #11)."""

from __future__ import annotations

import csv

import numpy as np
import pytest

from wingdigitizer.cli import main
from wingdigitizer.cli.match_outline import MATCH_COLUMNS
from wingdigitizer.io.project import load_project, save_project


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    from wingdigitizer.synthetic.demo import build_demo, load_truth

    paths = build_demo(tmp_path_factory.mktemp("outline_cli_demo"), n_frames=2, workers=1)
    return paths, load_truth(paths.truth)


def _clicks(path, truth, frame=1, n=5):
    vis = truth["outline_visible"][:, frame].all(0)
    ow = truth["outline_wing"]
    away = (np.linalg.norm(ow - truth["tip_wing"], axis=1) > 4) & (ow[:, 0] > 4)
    idx = np.flatnonzero(vis & away)[:: max(1, int(vis.sum()) // n)][:n]
    rows = [
        ("cam1", frame, f"edge{k}", *truth["outline_uv"][0, frame, p]) for k, p in enumerate(idx)
    ]
    rows.append(("cam1", frame, "nowhere", 60.0, 60.0))  # plain background
    with open(path, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["camera", "frame", "point", "x", "y"])
        w.writerows(rows)
    return idx


def test_match_outline_writes_every_camera_and_saves(demo, tmp_path, capsys):
    paths, truth = demo
    project = save_project(load_project(paths.project), tmp_path / "p.wdproj")
    idx = _clicks(tmp_path / "clicks.csv", truth)
    out = tmp_path / "matched.csv"
    code = main(
        [
            "match-outline",
            str(project),
            "--clicks",
            str(tmp_path / "clicks.csv"),
            "-o",
            str(out),
            "--save",
        ]
    )
    assert code == 0
    assert "5 matched" in capsys.readouterr().out
    with open(out, newline="") as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0].keys()) == MATCH_COLUMNS
    assert MATCH_COLUMNS == ("camera", "frame", "point", "x", "y", "flag", "crossing_deg")
    assert len(rows) == 4 * (len(idx) + 1)  # every camera, the clicked one included
    far = [r for r in rows if r["point"] == "nowhere"]
    assert all("no edge within" in r["flag"] for r in far)
    assert all(r["x"] == "" for r in far if r["camera"] != "cam1")  # nothing placed elsewhere
    good = [
        r
        for r in rows
        if r["point"] != "nowhere" and r["camera"] != "cam1" and r["x"] and not r["flag"]
    ]
    assert len(good) >= 8
    cams = {"cam2": 1, "cam3": 2, "cam4": 3}
    for r in good:  # the trusted matches are on the true outline (measured < 0.3 px)
        uv = truth["outline_uv"][cams[r["camera"]], 1]
        d = np.min(np.linalg.norm(uv - [float(r["x"]), float(r["y"])], axis=1))
        assert d < 1.5  # distance to the nearest of 240 outline samples (~3 px apart)
        assert float(r["crossing_deg"]) >= 15
    s = load_project(project)
    assert [s.points[s.point_index(f"edge{k}")].kind for k in range(len(idx))] == ["outline"] * 5
    # a flagged view is stored flagged (it goes to the review queue), a trusted one is not
    from wingdigitizer.digitize.observations import Review

    for r in rows:
        if r["point"] == "nowhere" or not r["x"] or r["camera"] == "cam1":
            continue
        rev = s.observation(r["point"], r["camera"], 1).review
        assert (rev == Review.FLAGGED) == bool(r["flag"]), r
    assert "nowhere" not in s.point_names  # a refused click creates nothing
    assert np.isfinite(s.frame_xy(1)[:, s.point_index("edge0")]).all(1).sum() >= 3


def test_bad_clicks_are_one_line_and_exit_2(demo, tmp_path, capsys):
    paths, _ = demo
    bad = tmp_path / "bad.csv"
    bad.write_text("camera,frame,point,x,y\ncam9,0,a,1,2\n")
    code = main(
        ["match-outline", str(paths.project), "--clicks", str(bad), "-o", str(tmp_path / "m.csv")]
    )
    err = capsys.readouterr().err.strip()
    assert code == 2 and "\n" not in err
    assert "bad.csv" in err and "no camera named 'cam9'" in err
    bad.write_text("camera,frame,x,y\ncam1,0,1,2\n")
    assert (
        main(
            [
                "match-outline",
                str(paths.project),
                "--clicks",
                str(bad),
                "-o",
                str(tmp_path / "m.csv"),
            ]
        )
        == 2
    )
    assert "missing point" in capsys.readouterr().err


def test_save_never_replaces_a_feature_points_clicks(demo, tmp_path, capsys):
    """A click named like an existing feature point (a marker) is refused before any work,
    with --save: its manual clicks stay as they were (no undo on the command line)."""
    paths, truth = demo
    project = save_project(load_project(paths.project), tmp_path / "p.wdproj")
    before = load_project(project, read_only=True)
    feature = before.point_names[0]
    xy0 = before.frame_xy(1)[:, 0].copy()
    clicks = tmp_path / "clicks.csv"
    with open(clicks, "w", newline="") as f:
        w = csv.writer(f)
        w.writerow(["camera", "frame", "point", "x", "y"])
        w.writerow(["cam1", 1, feature, 300.0, 300.0])
    code = main(
        [
            "match-outline",
            str(project),
            "--clicks",
            str(clicks),
            "-o",
            str(tmp_path / "m.csv"),
            "--save",
        ]
    )
    err = capsys.readouterr().err
    assert code == 2 and f"{feature} is a feature point" in err and "clicks.csv" in err
    np.testing.assert_array_equal(load_project(project, read_only=True).frame_xy(1)[:, 0], xy0)


@pytest.mark.parametrize("flag", [[], ["--no-background"]])
def test_without_a_background_model_the_clicked_view_is_flagged(demo, tmp_path, capsys, flag):
    """A 2-frame project is too short for a background model (issue 22): the command says
    so, and every clicked view is flagged as unchecked (it may be a vein inside the wing);
    so with --no-background."""
    paths, truth = demo
    _clicks(tmp_path / "clicks.csv", truth, n=2)
    out = tmp_path / "m.csv"
    code = main(
        [
            "match-outline",
            str(paths.project),
            "--clicks",
            str(tmp_path / "clicks.csv"),
            "-o",
            str(out),
            *flag,
        ]
    )
    assert code == 0
    err = capsys.readouterr().err
    assert ("no background model for cam1, cam2, cam3, cam4" in err) == (not flag), err
    with open(out, newline="") as f:
        rows = [r for r in csv.DictReader(f) if r["camera"] == "cam1" and r["point"] != "nowhere"]
    assert rows and all(
        r["flag"].startswith("not checked against the wing's silhouette") for r in rows
    ), rows


def test_a_frames_clicks_in_one_camera_are_matched_together(demo, tmp_path, monkeypatch):
    """A frame's clicks in one camera are one outline: matched together, in the file's order
    (`OutlineMatcher.match_many`, each click continuing its neighbours; issue 22, seventh
    round), and written in the file's order whatever the grouping."""
    from wingdigitizer.tracking.outline import OutlineMatcher

    paths, truth = demo
    calls = []
    many = OutlineMatcher.match_many

    def spy(self, images, camera, xys, **kw):
        calls.append((kw.get("frame"), self.rig.index(camera), np.asarray(xys, float).copy()))
        return many(self, images, camera, xys, **kw)

    monkeypatch.setattr(OutlineMatcher, "match_many", spy)
    _clicks(tmp_path / "a.csv", truth, frame=1, n=4)
    _clicks(tmp_path / "b.csv", truth, frame=0, n=3)
    with open(tmp_path / "a.csv", newline="") as f:
        a = list(csv.reader(f))
    with open(tmp_path / "b.csv", newline="") as f:
        b = list(csv.reader(f))[1:]
    # frame 1 and frame 0 interleaved, one of frame 0's clicks in cam2
    b[0][0] = "cam2"
    b[0][3:5] = [str(v) for v in truth["outline_uv"][1, 0, 40]]
    rows = [a[0], a[1], b[0], a[2], b[1], a[3], b[2], a[4], b[3], a[5]]
    with open(tmp_path / "clicks.csv", "w", newline="") as f:
        csv.writer(f).writerows(rows)
    out = tmp_path / "matched.csv"
    assert (
        main(
            [
                "match-outline",
                str(paths.project),
                "--clicks",
                str(tmp_path / "clicks.csv"),
                "-o",
                str(out),
            ]
        )
        == 0
    )
    got = {(fr, cam): xys for fr, cam, xys in calls}
    assert len(calls) == len(got) == 3  # one call per frame and camera
    want = {}
    for r in rows[1:]:
        want.setdefault((int(r[1]), int(r[0][3]) - 1), []).append([float(r[3]), float(r[4])])
    assert set(got) == set(want)
    for key, xys in want.items():
        assert np.array_equal(got[key], np.array(xys))  # the file's order
    with open(out, newline="") as f:
        written = [(r["frame"], r["point"]) for r in csv.DictReader(f)]
    assert written[::4] == [(r[1], r[2]) for r in rows[1:]]  # 4 rows a click, the file's order
