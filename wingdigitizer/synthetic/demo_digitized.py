"""A fully digitized copy of the demo project, for the wing analysis to chew on.

The demo project (``demo.wdproj``) has only a few points clicked on its first frames, and
no root or outline points: too little to fit a wing surface. `write_digitized_demo_project`
writes ``demo_digitized.wdproj`` beside it: the same sources, calibration and the same
31 points first (m01..m30, tip), plus the points of
``resources/wings/locust_hindwing.json`` (root, leading- and trailing-edge points, two
veins; `wingdigitizer.synthetic.wing_points.digitized_layout`), every one "clicked" on
every frame where a camera sees it: the truth projection plus seeded Gaussian noise of
`DIGITIZED_NOISE_PX` per axis (provenance "manual"). A marker counts as seen where the demo's
truth says it is visible; the other points where they are in the image and the body does
not hide them. 3D results are computed before saving, as in the demo project.

This module writes one file; `wingdigitizer.synthetic.demo.build_demo` calls it.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from wingdigitizer.errors import InputError
from wingdigitizer.synthetic.scene_render import body_occludes
from wingdigitizer.synthetic.wing import WingScene
from wingdigitizer.synthetic.wing_points import digitized_layout

__all__ = [
    "DIGITIZED_NAME",
    "DIGITIZED_NOISE_PX",
    "digitized_project_path",
    "load_truth",
    "write_digitized_demo_project",
]

DIGITIZED_NAME = "demo_digitized.wdproj"
DIGITIZED_NOISE_PX = 0.3


def load_truth(path: str | os.PathLike) -> dict[str, np.ndarray]:
    """Read a ``truth.npz`` written by `~wingdigitizer.synthetic.demo.write_truth` into a dict
    of arrays (here, below `wingdigitizer.synthetic.demo`, which imports this module)."""
    path = Path(path)
    if not path.is_file():
        raise InputError("demo truth file not found", path=path)
    with np.load(path, allow_pickle=False) as z:
        return {k: z[k] for k in z.files}


def digitized_project_path(root) -> Path:
    """``root / demo_digitized.wdproj``."""
    return Path(root) / DIGITIZED_NAME


def write_digitized_demo_project(paths, *, truth: dict | None = None, seed: int = 0) -> Path:
    """Write ``demo_digitized.wdproj`` (see the module docstring) for the demo in ``paths``
    (a `~wingdigitizer.synthetic.demo.DemoPaths`); returns its path."""
    import json

    from wingdigitizer.digitize.points import PointDef
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.calibration import load_calibration
    from wingdigitizer.io.project import close_project, save_project

    truth = load_truth(paths.truth) if truth is None else truth
    rig = load_calibration(paths.calibration)
    params = json.loads(str(truth["scene_json"]))
    params["body"] = [tuple(map(tuple, b)) for b in params["body"]]
    params["hinge"] = tuple(params["hinge"])
    scene = WingScene(**params)
    markers = [str(n) for n in truth["marker_names"]]
    lay = digitized_layout(scene)
    extra = [n for n in lay["names"] if n not in markers and n != "tip"]
    order = markers + ["tip"] + extra
    wing_xy = dict(zip(lay["names"], lay["wing"], strict=True))
    points = [PointDef(n, "hindwing") for n in order]
    session = Session.from_rig(
        rig,
        paths.n_frames,
        fps=paths.fps,
        sources=[str(d) for d in paths.camera_dirs],
        frame_offsets=[0] * rig.n_cameras,
        points=points,
    )
    F = paths.n_frames
    frames = np.arange(F, dtype=float)
    w = np.array([wing_xy[n] for n in extra])
    X_extra = scene.wing_surface(frames[:, None], w[None, :, 0], w[None, :, 1])  # (F, E, 3)
    rng = np.random.default_rng([seed, 0xD161])
    pts, cams, frs, xy = [], [], [], []
    for c, cam in enumerate(rig.cameras):
        uv_e = cam.project(X_extra)
        vis_e = (
            cam.in_image(uv_e)
            & np.isfinite(uv_e).all(-1)
            & ~body_occludes(scene.body, cam.perspective_centre, X_extra)
        )
        blocks = [
            (truth["markers_uv"][c, :F], truth["markers_visible"][c, :F], markers),
            (truth["tip_uv"][c, :F, None], truth["tip_visible"][c, :F, None], ["tip"]),
            (uv_e, vis_e, extra),
        ]
        for uv, vis, names in blocks:
            f, j = np.nonzero(vis)
            pts += [names[k] for k in j]
            cams.append(np.full(len(f), c))
            frs.append(f)
            xy.append(uv[f, j] + rng.normal(scale=DIGITIZED_NOISE_PX, size=(len(f), 2)))
    session.set_many(
        pts,
        np.concatenate(cams),
        np.concatenate(frs),
        np.concatenate(xy),
        provenance="manual",
        label="Demo: every point digitized",
    )
    session.reconstruct_all()
    session.clear_history()
    try:
        return save_project(session, digitized_project_path(paths.root))
    finally:
        close_project(session)  # the demo is built, not opened: let go of its lock
