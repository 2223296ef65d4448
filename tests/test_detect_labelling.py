"""Labelling the detected dots of grid images with their (row, col), and the grid symmetries."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from wingdigitizer.calibration.detect import detect_dots
from wingdigitizer.calibration.labelling import (
    GridLabels,
    LabellingFailure,
    apply_symmetry,
    compose_symmetries,
    find_grid,
    inverse_symmetry,
    label_grid,
    symmetry_permutation,
    valid_symmetries,
)
from wingdigitizer.calibration.target import HOVERFLY_GRID, LOCUST_GRID, DotGrid
from wingdigitizer.errors import InputError
from wingdigitizer.geometry import Camera
from wingdigitizer.synthetic import DEFAULT_DISTORTION
from wingdigitizer.synthetic.grid_render import grid_pose_in_view, grid_truth, render_grid

CAM = Camera("cam", (1024, 1024), 3500.0, np.zeros(3), np.zeros(3), distortion=DEFAULT_DISTORTION)
WIDE = Camera("wide", (1280, 512), 3000.0, np.zeros(3), np.zeros(3))


def _render(cam, grid, fill=0.7, **pose):
    w, h = cam.image_size
    for _ in range(40):  # shrink until the whole grid is in the image
        rot, t = grid_pose_in_view(cam, grid, fill=fill, **pose)
        b = grid_truth(cam, grid, rot, t, n_boundary=32)["boundary"]
        if b.min() > 6 and b[..., 0].max() < w - 6 and b[..., 1].max() < h - 6:
            return render_grid(cam, grid, rot, t)
        fill *= 0.95
    raise AssertionError("no pose found")


def _symmetry_of(labels: GridLabels, truth_px: np.ndarray) -> int:
    """The symmetry k with image_points == truth relabelled by k (asserts that one exists)."""
    g = labels.grid
    for k in valid_symmetries(g.rows, g.cols):
        perm = symmetry_permutation(k, g.rows, g.cols)
        if np.abs(labels.image_points[perm] - truth_px).max() < 0.2:
            return k
    raise AssertionError("the labels match the truth under no symmetry")


def _check_canonical(lab: GridLabels) -> None:
    g = lab.grid
    p = lab.image_points.reshape(g.rows, g.cols, 2)
    corners = [p[0, 0], p[0, -1], p[-1, 0], p[-1, -1]]
    assert p[0, 0].sum() == min(c.sum() for c in corners)  # (0, 0): smallest u + v
    if g.is_square:
        drow, dcol = p[1, 0] - p[0, 0], p[0, 1] - p[0, 0]
        assert drow[1] / np.hypot(*drow) > dcol[1] / np.hypot(*dcol)  # rows go "down"


POSES = [
    dict(tilt_deg=0.0),
    dict(tilt_deg=30.0, tilt_axis_deg=70.0, spin_deg=-20.0),
    dict(tilt_deg=65.0, tilt_axis_deg=45.0),  # tilted about the diagonal: diagonal NN is shortest
    dict(tilt_deg=65.0, tilt_axis_deg=0.0, spin_deg=30.0),
    dict(tilt_deg=60.0, tilt_axis_deg=90.0, spin_deg=170.0),
    dict(tilt_deg=55.0, tilt_axis_deg=20.0, spin_deg=120.0),
    dict(tilt_deg=50.0, tilt_axis_deg=135.0, spin_deg=250.0),
]


@pytest.mark.parametrize("pose", POSES)
def test_labels_all_484_dots(pose):
    r = _render(CAM, LOCUST_GRID, **pose)
    lab = find_grid(r.image, LOCUST_GRID)
    assert lab, lab.reason
    assert isinstance(lab, GridLabels) and lab.ok and lab.reason == ""
    assert lab.image_points.shape == (484, 2) and lab.detection_index.shape == (484,)
    assert len(np.unique(lab.detection_index)) == 484
    _symmetry_of(lab, r.area_centroids)
    _check_canonical(lab)
    # labels and image points agree, and the homography maps the plane onto the image
    d = lab.detections
    assert np.array_equal(d.centres[lab.detection_index], lab.image_points)
    rc = lab.labels[lab.detection_index]
    assert np.array_equal(rc, LOCUST_GRID.labels())
    q = np.column_stack([LOCUST_GRID.points_mm()[:, :2], np.ones(484)]) @ lab.homography.T
    assert np.sqrt(np.mean(np.sum((q[:, :2] / q[:, 2:] - lab.image_points) ** 2, 1))) == (
        pytest.approx(lab.rms)
    )
    assert lab.rms < 1.0  # lens distortion (~7 px at the corners) is not in a homography
    assert "484" in lab.message and lab.sigma().shape == (484,)


def test_canonical_labelling_of_a_plain_view():
    r = _render(CAM, LOCUST_GRID, tilt_deg=20.0, tilt_axis_deg=0.0, spin_deg=5.0)
    lab = find_grid(r.image, LOCUST_GRID)
    assert lab and lab.symmetry == 0
    assert _symmetry_of(lab, r.area_centroids) == 0  # grid (0, 0) top-left, rows down


@pytest.mark.parametrize(
    "pose", [dict(tilt_deg=0.0), dict(tilt_deg=60.0, tilt_axis_deg=30.0, spin_deg=100.0)]
)
def test_hoverfly_grid_in_a_wide_image(pose):
    r = _render(WIDE, HOVERFLY_GRID, fill=0.8, **pose)
    lab = find_grid(r.image, HOVERFLY_GRID)
    assert lab, lab.reason
    _symmetry_of(lab, r.area_centroids)
    _check_canonical(lab)


@pytest.mark.parametrize("spin", [0.0, 90.0, 180.0, 250.0])
def test_non_square_grid(spin):
    grid = DotGrid(7, 12, 2.0, 1.0)
    r = _render(WIDE, grid, fill=0.6, tilt_deg=40.0, tilt_axis_deg=60.0, spin_deg=spin)
    lab = find_grid(r.image, grid)
    assert lab, lab.reason
    assert _symmetry_of(lab, r.area_centroids) in (0, 2, 5, 7)
    _check_canonical(lab)


def test_incomplete_grid_fails_with_a_reason():
    rot, t = grid_pose_in_view(CAM, LOCUST_GRID, fill=0.8)
    r = render_grid(CAM, LOCUST_GRID, rot, t + [10.0, 0.0, 0.0])  # partly out of the image
    res = find_grid(r.image, LOCUST_GRID)
    assert not res and isinstance(res, LabellingFailure) and not res.ok
    assert res.reason.startswith("found ") and "of 484 dots" in res.reason
    assert res.n_expected == 484 and res.n_found < 484 and str(res) == res.reason


def test_missing_dots_fail_with_the_count():
    r = _render(CAM, LOCUST_GRID, tilt_deg=40.0, tilt_axis_deg=10.0)
    det = detect_dots(r.image, expected=LOCUST_GRID)
    assert label_grid(det, LOCUST_GRID)
    res = label_grid(det.subset(np.arange(len(det)) >= 14), LOCUST_GRID)
    assert not res and res.reason == "found 470 of 484 dots"
    # enough detections in number, but a hole inside the grid (14 dots replaced by strays)
    rng = np.random.default_rng(3)
    pts = det.centres.copy()
    hole = np.argsort(np.hypot(*(pts - pts.mean(0)).T))[20:34]
    pts[hole] = rng.uniform(0, 5, (14, 2))  # moved to the image corner
    res = label_grid(pts, LOCUST_GRID)
    assert not res and "of 484 dots" in res.reason, res.reason
    assert res.n_found < 484


def test_stray_detections_are_ignored():
    r = _render(CAM, LOCUST_GRID, tilt_deg=50.0, tilt_axis_deg=100.0, spin_deg=15.0)
    det = detect_dots(r.image, expected=LOCUST_GRID)
    rng = np.random.default_rng(5)
    strays = np.vstack(
        [
            rng.uniform(0, 1024, (30, 2)),  # anywhere, including between dots
            det.centres[:3] + [0.0, 4.0],
        ]
    )  # and right next to dots
    pts = np.vstack([det.centres, strays])
    lab = label_grid(pts, LOCUST_GRID)
    assert lab, lab.reason
    assert np.all(lab.detection_index < len(det.centres))
    assert lab.n_extra == 33 and "33 other detections ignored" in lab.message
    assert np.all(lab.labels[len(det.centres) :] == -1)


def test_label_grid_input_checks():
    with pytest.raises(InputError):
        label_grid(np.zeros((10, 3)), LOCUST_GRID)
    res = label_grid(np.random.default_rng(0).uniform(0, 1000, (600, 2)), LOCUST_GRID)
    assert not res and "of 484 dots" in res.reason


# ----------------------------------------------------------------------------- symmetries
def test_symmetry_group_properties():
    n = 5
    labels = DotGrid(n, n, 1.0, 0.5).labels()
    images = [apply_symmetry(labels, k, n, n) for k in range(8)]
    assert np.array_equal(images[0], labels)  # identity
    as_sets = {tuple(map(tuple, im)) for im in images}
    assert len(as_sets) == 8  # eight distinct relabellings
    for im in images:  # each a bijection of the grid's labels
        assert {tuple(x) for x in im} == {tuple(x) for x in labels}
    for a, b in itertools.product(range(8), repeat=2):
        ab = apply_symmetry(apply_symmetry(labels, b, n, n), a, n, n)
        assert np.array_equal(ab, images[compose_symmetries(a, b)])  # closure
    for k in range(8):
        assert np.array_equal(apply_symmetry(images[k], inverse_symmetry(k), n, n), labels)
        assert compose_symmetries(k, 0) == compose_symmetries(0, k) == k
    for a, b, c in itertools.product(range(8), repeat=3):
        assert compose_symmetries(a, compose_symmetries(b, c)) == compose_symmetries(
            compose_symmetries(a, b), c
        )
    # rotations: k = 1 applied 4 times is the identity; k = 1 twice is the half turn
    assert compose_symmetries(1, 1) == 2 and compose_symmetries(2, 2) == 0
    assert all(compose_symmetries(k, k) == 0 for k in (2, 4, 5, 6, 7))  # involutions
    # a quarter turn on a square grid: (r, c) -> (c, R - r)
    assert np.array_equal(apply_symmetry([[0, 0], [1, 3]], 1, n, n), [[0, 4], [3, 3]])
    # unlabelled entries stay unlabelled
    assert np.array_equal(apply_symmetry([[-1, -1], [0, 1]], 6, n, n), [[-1, -1], [3, 4]])


def test_non_square_grid_has_four_symmetries():
    rows, cols = 3, 5
    assert valid_symmetries(rows, cols) == (0, 2, 5, 7)
    assert valid_symmetries(4, 4) == tuple(range(8))
    labels = DotGrid(rows, cols, 1.0, 0.5).labels()
    imgs = {k: apply_symmetry(labels, k, rows, cols) for k in (0, 2, 5, 7)}
    for k, im in imgs.items():
        assert im[:, 0].max() == rows - 1 and im[:, 1].max() == cols - 1
        assert len({tuple(x) for x in im}) == rows * cols
        for j in (0, 2, 5, 7):  # the four form a group (Klein four-group)
            assert compose_symmetries(j, k) in (0, 2, 5, 7)
    for k in (1, 3, 4, 6):
        with pytest.raises(InputError):
            apply_symmetry(labels, k, rows, cols)
    with pytest.raises(InputError):
        apply_symmetry(labels, 8, rows, cols)


def test_symmetry_permutation_and_relabelled_results():
    perm = symmetry_permutation(5, 3, 4)  # mirror columns
    assert np.array_equal(perm[:4], [3, 2, 1, 0])
    r = _render(CAM, LOCUST_GRID, tilt_deg=35.0, tilt_axis_deg=50.0, spin_deg=10.0)
    lab = find_grid(r.image, LOCUST_GRID)
    assert lab
    pts_mm = LOCUST_GRID.points_mm()[:, :2]
    for k in range(8):
        other = lab.with_symmetry(k)
        assert other.symmetry == k
        # the same detections, relabelled consistently
        assert np.array_equal(other.image_points[symmetry_permutation(k, 22, 22)], lab.image_points)
        assert np.array_equal(other.detections.centres[other.detection_index], other.image_points)
        assert np.array_equal(other.labels[other.detection_index], LOCUST_GRID.labels())
        # the homography still maps each grid position onto its (relabelled) dot
        q = np.column_stack([pts_mm, np.ones(484)]) @ other.homography.T
        err = np.sqrt(np.mean(np.sum((q[:, :2] / q[:, 2:] - other.image_points) ** 2, 1)))
        assert err == pytest.approx(lab.rms, abs=1e-6)
        back = other.with_symmetry(inverse_symmetry(k))
        assert back.symmetry == 0 and np.array_equal(back.image_points, lab.image_points)
