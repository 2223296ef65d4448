"""`wingdigitizer fit-template` on a small synthetic project (locust rig, synthetic wing)."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.analysis.template import example_template_path
from wingdigitizer.cli import main
from wingdigitizer.digitize.points import PointDef
from wingdigitizer.digitize.session import Session
from wingdigitizer.io.project import save_project
from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.wing import WingScene

N_FRAMES = 6


@pytest.fixture(scope="module")
def project(tmp_path_factory):
    """31 named points (the locust template's features) and 8 outline points, 0.3 px clicks."""
    scene, rig = WingScene(), locust_rig()
    rng = np.random.default_rng(2024)
    frames = np.arange(float(N_FRAMES))
    X = np.concatenate([scene.markers(frames), scene.tip(frames)[:, None]], 1)
    ow = scene.outline_wing(800)
    Xo = scene.wing_surface(frames[:, None], ow[::100, 0], ow[::100, 1])
    names = list(scene.marker_names) + ["tip"]
    points = [PointDef(n, "hindwing") for n in names] + [
        PointDef(f"edge{i}", "outline") for i in range(8)
    ]
    s = Session.from_rig(rig, N_FRAMES, points=points)
    allX = np.concatenate([X, Xo], 1)  # (F, 39, 3)
    uv = rig.project(allX) + rng.normal(0, 0.3, (rig.n_cameras, *allX.shape[:2], 2))
    c, f, p = np.meshgrid(
        np.arange(rig.n_cameras), np.arange(N_FRAMES), np.arange(len(points)), indexing="ij"
    )
    s.set_many(
        [points[i].name for i in p.ravel()],
        c.ravel(),
        f.ravel(),
        uv.reshape(-1, 2),
        provenance="manual",
    )
    path = tmp_path_factory.mktemp("proj") / "wing.wdproj"
    save_project(s, path)
    return path, scene


def test_fit_template_command(project, tmp_path, capsys):
    path, scene = project
    out = tmp_path / "fit.npz"
    rc = main(
        [
            "fit-template",
            str(path),
            "--template",
            str(example_template_path()),
            "--outline-group",
            "outline",
            "--meshes",
            "-q",
            "-o",
            str(out),
        ]
    )
    assert rc == 0
    text = capsys.readouterr().out
    assert "fitted 6 of 6 frames (31 features, 8 outline points)" in text
    d = np.load(out)
    assert d["mesh_mm"].shape == (N_FRAMES, 100, 100, 3) and d["fitted"].all()
    assert np.abs(d["area_deviation"]).max() < 1e-3  # measured 3e-5
    truth = scene.incidence(d["frames"][:, None].astype(float), d["stations_mm"][None])
    # 31 features: better than the 12-feature test; measured 0.31 deg RMS
    assert np.sqrt(np.mean((d["incidence_deg"] - truth) ** 2)) < 0.5


def test_fit_template_command_bad_input(project, tmp_path, capsys):
    path, _ = project
    out = str(tmp_path / "x.npz")
    tpl = str(example_template_path())
    # Without naming the outline points they count as features the template lacks.
    assert main(["fit-template", str(path), "--template", tpl, "-o", out]) == 2
    err = capsys.readouterr().err
    assert "locust_hindwing.json" in err and "not in the template: edge0" in err
    assert len(err.strip().splitlines()) == 1
    assert (
        main(
            [
                "fit-template",
                str(path),
                "--template",
                str(example_template_path("hoverfly_wing")),
                "--outline-group",
                "outline",
                "-o",
                out,
            ]
        )
        == 2
    )
    assert "not in the project: humeral" in capsys.readouterr().err
    assert (
        main(["fit-template", str(path), "--template", tpl, "--outline-group", "nope", "-o", out])
        == 2
    )
    assert "group 'nope'" in capsys.readouterr().err
    assert (
        main(
            [
                "fit-template",
                str(path),
                "--template",
                tpl,
                "--outline-group",
                "outline",
                "--frames",
                "9:12",
                "-o",
                out,
            ]
        )
        == 2
    )
    assert "selects no frame" in capsys.readouterr().err
    assert not (tmp_path / "x.npz").exists()
