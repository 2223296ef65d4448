"""DLT coefficients (DLTdv8/easyWand layout): conversion and round trips."""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer import InputError
from wingdigitizer.io.dlt import (
    camera_to_dlt,
    dlt_project,
    load_dlt_coefficients,
    load_dlt_rig,
    save_dlt_coefficients,
)
from wingdigitizer.synthetic import locust_rig, random_points_in_volume, rig_volume


def test_dlt_reproduces_projection_in_dltdv_pixels(rng):
    rig = locust_rig(principal_point_offset=True)
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(200, centre=centre, radius=radius, rng=rng)
    for cam in rig:
        ours = cam.project(X)
        # DLTdv8: 1-based, top-left origin: (x + 1, y + 1).
        theirs = dlt_project(camera_to_dlt(cam), X)
        assert np.allclose(theirs, ours + 1, atol=1e-8)
        # DLTdv 5-7 / Argus: 1-based, y measured from the bottom: (x + 1, H - y).
        old = dlt_project(camera_to_dlt(cam, origin="lower-left"), X)
        assert np.allclose(old[:, 0], ours[:, 0] + 1, atol=1e-8)
        assert np.allclose(old[:, 1], cam.height - ours[:, 1], atol=1e-8)


def test_round_trip_through_csv(tmp_path, rng):
    rig = locust_rig(principal_point_offset=True)
    path = save_dlt_coefficients(rig, tmp_path / "dlt.csv")
    L = load_dlt_coefficients(path)
    assert L.shape == (11, 4)
    imp = load_dlt_rig(path, [c.image_size for c in rig])
    assert np.all(imp.model_error_px < 1e-6) and np.allclose(imp.aspect_ratio, 1)
    for a, b in zip(rig, imp.rig, strict=True):
        assert np.allclose(a.perspective_centre, b.perspective_centre, atol=1e-6)
        assert np.allclose(a.R, b.R, atol=1e-9)
        assert a.principal_distance == pytest.approx(b.principal_distance, rel=1e-9)
        assert np.allclose(a.principal_point, b.principal_point, atol=1e-6)
    centre, radius = rig_volume("locust")
    X = random_points_in_volume(100, centre=centre, radius=radius, rng=rng)
    assert np.abs(imp.rig.project(X) - rig.project(X)).max() < 1e-6


@pytest.mark.parametrize("origin", ["upper-left", "lower-left"])
def test_round_trip_either_origin_and_mixing_them_is_wrong(tmp_path, origin, rng):
    rig = locust_rig()
    path = save_dlt_coefficients(rig, tmp_path / "dlt.csv", origin=origin)
    sizes = [c.image_size for c in rig]
    same = load_dlt_rig(path, sizes, origin=origin).rig
    other_imp = load_dlt_rig(path, sizes, origin=({"upper-left", "lower-left"} - {origin}).pop())
    other = other_imp.rig
    X = random_points_in_volume(20, centre=(0, -30, 0), radius=20, rng=rng)
    assert np.abs(same.project(X) - rig.project(X)).max() < 1e-6
    # Mixing origins mirrors the world: detected (imported mirrored, cameras facing the
    # scene) and the pixels are far off.
    assert other_imp.mirrored and not load_dlt_rig(path, sizes, origin=origin).mirrored
    wrong = np.nan_to_num(other.project(X), nan=1e9)
    assert np.median(np.linalg.norm(wrong - rig.project(X), axis=-1)) > 5


def test_wrong_image_height_is_visible(tmp_path):
    rig = locust_rig()
    path = save_dlt_coefficients(rig, tmp_path / "dlt.csv", origin="lower-left")
    wrong = load_dlt_rig(path, [(c.width, c.height + 100) for c in rig], origin="lower-left")
    # A wrong height shifts every pixel by the error: the principal point moves by 100 px.
    for a, b in zip(rig, wrong.rig, strict=True):
        assert b.principal_point[1] - a.principal_point[1] == pytest.approx(100.0)
        assert np.allclose(a.perspective_centre, b.perspective_centre, atol=1e-6)


@pytest.mark.parametrize(
    "text,message",
    [
        ("1,2\n3,4\n", "expected 11 rows"),
        ("a,b\n" * 11, "must be numbers"),
        ("1\n" * 10 + "nan\n", "non-finite"),
    ],
)
def test_bad_dlt_files(tmp_path, text, message):
    p = tmp_path / "bad.csv"
    p.write_text(text)
    with pytest.raises(InputError, match=message) as e:
        load_dlt_coefficients(p)
    assert "bad.csv" in str(e.value)


def test_image_size_count_must_match(tmp_path):
    path = save_dlt_coefficients(locust_rig(), tmp_path / "dlt.csv")
    with pytest.raises(InputError, match="4 cameras .* 2 image sizes") as e:
        load_dlt_rig(path, [(10, 10), (10, 10)])
    assert "dlt.csv" in str(e.value)
