"""Grid images detected in worker processes (`detect_grid_images`): the same labels as
detecting each image in this process, progress in camera and file order, and cancel."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.calibration.detect import detect_dots
from wingdigitizer.calibration.labelling import label_grid
from wingdigitizer.calibration.pipeline import detect_grid_images, read_image
from wingdigitizer.calibration.target import HOVERFLY_GRID
from wingdigitizer.errors import Cancelled, InputError
from wingdigitizer.geometry.rig import CameraRig
from wingdigitizer.synthetic import hoverfly_rig
from wingdigitizer.synthetic.calibration_scenes import random_grid_poses, render_calibration_images


@pytest.fixture(scope="module")
def grid_dirs(tmp_path_factory):
    rng = np.random.default_rng(5)
    rig = CameraRig(list(hoverfly_rig())[:2])
    g = HOVERFLY_GRID
    poses = random_grid_poses(
        rig, g.rows, g.cols, g.pitch_mm, 3, rng=rng, dot_diameter=g.dot_diameter_mm
    )
    root = tmp_path_factory.mktemp("pool_grids")
    return render_calibration_images(rig, g, poses, root, rng=rng)


def test_pool_gives_the_in_process_labels_in_order(grid_dirs):
    messages = []
    obs, skipped, diam = detect_grid_images(
        grid_dirs, HOVERFLY_GRID, progress=lambda f, m: messages.append((f, m))
    )
    assert skipped == [] and np.isfinite(diam).all()
    for k, d in enumerate(grid_dirs):
        for i, f in enumerate(sorted(d.iterdir())):
            lab = label_grid(detect_dots(read_image(f), expected=HOVERFLY_GRID), HOVERFLY_GRID)
            np.testing.assert_array_equal(obs.uv[k, i], lab.image_points)  # bit-identical
    # One message per image, in camera then file order, with the fraction done rising.
    assert [f for f, _ in messages] == pytest.approx([j / 6 for j in range(1, 7)])
    names = [sorted(p.name for p in d.iterdir()) for d in grid_dirs]
    expected = [f"{obs.camera_names[k]} {n}:" for k in range(2) for n in names[k]]
    assert [m.split(" dots")[0].rsplit(" ", 1)[0] for _, m in messages] == expected


def test_cancel_stops_the_pool(grid_dirs):
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 2  # after two images were taken

    messages = []
    with pytest.raises(Cancelled):
        detect_grid_images(
            grid_dirs, HOVERFLY_GRID, cancel=cancel, progress=lambda f, m: messages.append(m)
        )
    assert len(messages) == 2


def test_unreadable_image_is_an_input_error_naming_it(grid_dirs, tmp_path):
    import shutil

    dirs = []
    for d in grid_dirs:
        shutil.copytree(d, tmp_path / d.name)
        dirs.append(tmp_path / d.name)
    bad = sorted(dirs[1].iterdir())[1]
    bad.write_bytes(b"not an image")
    with pytest.raises(InputError) as e:
        detect_grid_images(dirs, HOVERFLY_GRID)
    assert bad.name in str(e.value)
