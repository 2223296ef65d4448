"""The dot-grid target and the known-truth grid renderer."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.calibration.target import HOVERFLY_GRID, LOCUST_GRID, DotGrid
from wingdigitizer.errors import InputError
from wingdigitizer.geometry import Camera
from wingdigitizer.geometry.rotation import rodrigues_to_matrix
from wingdigitizer.synthetic import DEFAULT_DISTORTION
from wingdigitizer.synthetic.grid_render import (
    dot_coverage,
    grid_pose_in_view,
    grid_truth,
    render_grid,
)


class PinholeStandIn:
    """The least a camera needs to offer the renderer: a duck-typed pinhole camera."""

    def __init__(self, c, size, R, centre):
        self.principal_distance = float(c)
        self.image_size = size
        self.R = np.asarray(R, float)
        self.perspective_centre = np.asarray(centre, float)
        self.pp = np.array([(size[0] - 1) / 2, (size[1] - 1) / 2])

    def project(self, X):
        p = (np.asarray(X, float) - self.perspective_centre) @ self.R.T
        return self.pp + self.principal_distance * p[..., :2] / p[..., 2:3]

    def normalize(self, uv):
        return (np.asarray(uv, float) - self.pp) / self.principal_distance


def _camera(distortion: bool = False, size=(1024, 1024), c=3500.0) -> Camera:
    return Camera(
        "cam",
        size,
        c,
        np.zeros(3),
        np.zeros(3),
        distortion=DEFAULT_DISTORTION if distortion else np.zeros(5),
    )


def _coverage_moments(cov: np.ndarray, boxes: np.ndarray):
    """Area and centroid (px) of the coverage inside each (x0, y0, x1, y1) box."""
    out = []
    for x0, y0, x1, y1 in boxes:
        sub = cov[y0 : y1 + 1, x0 : x1 + 1].astype(float)
        yy, xx = np.mgrid[y0 : y1 + 1, x0 : x1 + 1]
        a = sub.sum()
        out.append([a, (sub * xx).sum() / a, (sub * yy).sum() / a])
    return np.array(out)


def _boxes(truth, idx):
    b = truth["boundary"][idx]
    lo = np.floor(b.min(axis=1)).astype(int) - 2
    hi = np.ceil(b.max(axis=1)).astype(int) + 2
    return np.column_stack([lo, hi])


# ----------------------------------------------------------------------------- DotGrid
def test_dotgrid_points_and_labels():
    g = DotGrid(3, 4, 2.0, 1.0)
    pts = g.points_mm()
    assert pts.shape == (12, 3) and g.n_dots == 12
    # dot (r, c) at (c * pitch, r * pitch, 0), flat index r * cols + c
    assert np.allclose(pts[g.flat_index(2, 1)], [2.0, 4.0, 0.0])
    assert np.array_equal(g.row_index(), np.repeat(np.arange(3), 4))
    assert np.array_equal(g.col_index(), np.tile(np.arange(4), 3))
    assert np.array_equal(g.labels()[5], [1, 1])
    assert np.allclose(g.centre_mm, [3.0, 2.0, 0.0])
    assert g.size_mm == (6.0, 4.0) and not g.is_square
    assert LOCUST_GRID.n_dots == 484 and HOVERFLY_GRID.n_dots == 324
    assert LOCUST_GRID.dot_radius_mm == 0.5 and HOVERFLY_GRID.pitch_mm == 1.5


@pytest.mark.parametrize(
    "args",
    [
        (1, 4, 2.0, 1.0),
        (3, 4, 2.0, 2.0),
        (3, 4, -1.0, 0.5),
        (3, 2.5, 2.0, 1.0),
        (3, 4, np.nan, 1.0),
    ],
)
def test_dotgrid_rejects_bad_values(args):
    with pytest.raises(InputError):
        DotGrid(*args)


# ----------------------------------------------------------------------------- poses
def test_pose_in_view_faces_the_camera():
    cam = _camera()
    rot, t = grid_pose_in_view(cam, LOCUST_GRID, fill=0.7)
    truth = grid_truth(cam, LOCUST_GRID, rot, t)
    c = truth["centres"]
    # grid +x along image +x, +y along image +y, centred, 70 % of the image
    assert np.allclose(c.reshape(22, 22, 2).mean(axis=(0, 1)), [511.5, 511.5], atol=1e-6)
    assert c[1, 0] > c[0, 0] and abs(c[1, 1] - c[0, 1]) < 1e-6
    assert c[22, 1] > c[0, 1] and abs(c[22, 0] - c[0, 0]) < 1e-6
    span = c[:, 0].max() - c[:, 0].min()
    assert span == pytest.approx(0.7 * 1024 * 42 / 43, rel=1e-6)
    assert truth["visible"].all()
    # fronto-parallel pinhole: a circle projects to a circle centred on its centre's image
    assert np.abs(truth["area_centroids"] - c).max() < 1e-9


@pytest.mark.parametrize("tilt", [30.0, 65.0])
def test_pose_in_view_obliquity(tilt):
    cam = _camera()
    rot, t = grid_pose_in_view(cam, LOCUST_GRID, tilt_deg=tilt, tilt_axis_deg=30, spin_deg=20)
    normal = rodrigues_to_matrix(rot)[:, 2]
    centre = rodrigues_to_matrix(rot) @ LOCUST_GRID.centre_mm + t
    los = centre - cam.perspective_centre
    ang = np.degrees(np.arccos(abs(normal @ los) / np.linalg.norm(los)))
    assert ang == pytest.approx(tilt, abs=1e-6)


# ----------------------------------------------------------------------------- coverage
@pytest.mark.parametrize("distortion", [False, True])
def test_coverage_is_the_exact_projected_area(distortion):
    """Per-dot coverage sums match the projected areas; coverage centroids the area centroids."""
    cam = _camera(distortion)
    rot, t = grid_pose_in_view(
        cam, LOCUST_GRID, tilt_deg=65, tilt_axis_deg=30, spin_deg=10, fill=0.8
    )
    truth = grid_truth(cam, LOCUST_GRID, rot, t)
    cov = dot_coverage(cam, LOCUST_GRID, rot, t, supersample=8)
    idx = np.arange(0, 484, 11)
    m = _coverage_moments(cov, _boxes(truth, idx))
    rel = np.abs(m[:, 0] / truth["areas"][idx] - 1)
    assert rel.max() < 3e-4  # measured 9e-5 (s = 8): the rim's locally straight-edge cells
    cerr = m[:, 1:] - truth["area_centroids"][idx]
    # measured 0.001 px RMS, 0.0026 max: the pixel-integration effect of an unblurred image
    assert np.sqrt((cerr**2).mean()) < 0.002 and np.abs(cerr).max() < 0.005
    assert np.abs(cov.sum() - truth["areas"].sum()) / truth["areas"].sum() < 3e-4
    assert cov.min() >= 0 and cov.max() <= 1


def test_perspective_bias_is_real_under_tilt():
    cam = _camera()
    rot, t = grid_pose_in_view(cam, LOCUST_GRID, tilt_deg=50, fill=0.8)
    r = render_grid(cam, LOCUST_GRID, rot, t, noise_sigma=0, blur_sigma=0)
    bias = np.hypot(*r.perspective_bias.T)
    # of order c r^2 / Z^2 ~ 3500 * 0.25 / 185^2 ~ 0.026 px times the tilt's factor
    assert 0.003 < bias.max() < 0.05
    assert np.isclose(r.coverage.sum(), r.areas.sum(), rtol=3e-4)


def test_stand_in_camera_renders_like_camera():
    cam = _camera()
    stand_in = PinholeStandIn(cam.principal_distance, cam.image_size, cam.R, cam.perspective_centre)
    rot, t = grid_pose_in_view(cam, HOVERFLY_GRID, tilt_deg=40, spin_deg=15, fill=0.5)
    a = render_grid(cam, HOVERFLY_GRID, rot, t, rng=3)
    b = render_grid(stand_in, HOVERFLY_GRID, rot, t, rng=3)
    assert np.array_equal(a.image, b.image)
    assert np.allclose(a.area_centroids, b.area_centroids, atol=1e-9)


# ----------------------------------------------------------------------------- image model
def test_render_options():
    cam = _camera(size=(400, 300), c=2500.0)
    rot, t = grid_pose_in_view(cam, HOVERFLY_GRID, fill=0.8)
    base = render_grid(cam, HOVERFLY_GRID, rot, t, noise_sigma=0, blur_sigma=0)
    assert base.image.shape == (300, 400) and base.image.dtype == np.uint8
    inside = base.coverage == 1.0
    outside = base.coverage == 0
    # dark dots on a bright field: 0.8 and 0.8 * 0.1 of full scale
    assert np.all(base.image[inside] == round(0.08 * 255))
    assert np.all(base.image[outside] == round(0.8 * 255))
    rev = render_grid(cam, HOVERFLY_GRID, rot, t, noise_sigma=0, blur_sigma=0, dark=False)
    assert np.all(rev.image[inside] == round(0.8 * 255)) and not rev.dark
    assert np.all(rev.image[outside] == round(0.08 * 255))
    hi = render_grid(cam, HOVERFLY_GRID, rot, t, noise_sigma=0, bit_depth=16)
    assert hi.image.dtype == np.uint16 and hi.image.max() <= 65535 and hi.image.max() > 50000
    b12 = render_grid(cam, HOVERFLY_GRID, rot, t, bit_depth=12)
    assert b12.image.dtype == np.uint16 and b12.image.max() <= 4095
    vig = render_grid(cam, HOVERFLY_GRID, rot, t, noise_sigma=0, vignetting=0.4)
    assert vig.image[0, 0] < 0.65 * 255 and vig.image[150, 200] >= 0.79 * 255
    grad = render_grid(cam, HOVERFLY_GRID, rot, t, noise_sigma=0, gradient=(0.4, 0.0))
    assert int(grad.image[150, 399]) - int(grad.image[150, 0]) > 0.3 * 0.8 * 255
    n1 = render_grid(cam, HOVERFLY_GRID, rot, t, rng=7)
    n2 = render_grid(cam, HOVERFLY_GRID, rot, t, rng=np.random.default_rng(7))
    n3 = render_grid(cam, HOVERFLY_GRID, rot, t, rng=8)
    assert np.array_equal(n1.image, n2.image) and not np.array_equal(n1.image, n3.image)
    clean, noisy = (
        render_grid(cam, HOVERFLY_GRID, rot, t, noise_sigma=s, blur_sigma=0, bit_depth=16)
        for s in (0.0, 0.01)
    )
    diff = (noisy.image[outside].astype(float) - clean.image[outside]) / 65535
    assert np.std(diff) == pytest.approx(0.01, rel=0.1)


def test_render_rejects_bad_options():
    cam = _camera(size=(200, 200))
    rot, t = grid_pose_in_view(cam, HOVERFLY_GRID)
    with pytest.raises(InputError):
        render_grid(cam, HOVERFLY_GRID, rot, t, bit_depth=9)
    with pytest.raises(InputError):
        render_grid(cam, HOVERFLY_GRID, rot, t, dark_level=1.5)
    with pytest.raises(InputError):
        render_grid(cam, HOVERFLY_GRID, [0.0, 0.0], t)
    with pytest.raises(InputError):
        dot_coverage(cam, HOVERFLY_GRID, rot, t, supersample=0)


def test_grid_behind_camera_or_outside_renders_empty():
    cam = _camera(size=(200, 200))
    rot, t = grid_pose_in_view(cam, HOVERFLY_GRID)
    r = render_grid(cam, HOVERFLY_GRID, rot, -t, noise_sigma=0)  # behind the camera
    assert not r.visible.any() and np.isnan(r.centres).all() and r.coverage.max() == 0
    r = render_grid(cam, HOVERFLY_GRID, rot, t + [500.0, 0, 0], noise_sigma=0)  # far to the side
    assert not r.visible.any() and r.coverage.max() == 0
    # half out of the image: visible flags only the dots wholly inside
    r = render_grid(cam, HOVERFLY_GRID, rot, t + [8.0, 0, 0], noise_sigma=0)
    assert 0 < r.visible.sum() < HOVERFLY_GRID.n_dots
