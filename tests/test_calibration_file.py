"""The calibration JSON file: round trips and clear errors for bad files."""

from __future__ import annotations

import json

import numpy as np
import pytest

from wingdigitizer import InputError, cli, load_calibration, save_calibration
from wingdigitizer.io.calibration import FORMAT_NAME, SCHEMA_VERSION
from wingdigitizer.synthetic import hoverfly_rig, locust_rig


def test_round_trip_is_exact(tmp_path):
    rig = locust_rig(distortion=True)
    report = {"rpe_px": np.float64(0.12), "per_camera": [1, 2], "nan_value": float("nan")}
    path = save_calibration(rig, tmp_path / "calib.json", report=report)
    back = load_calibration(path)
    assert back.names == rig.names
    for a, b in zip(rig, back, strict=True):
        assert np.array_equal(a.params, b.params) and a.image_size == b.image_size
    assert back.report == {"rpe_px": 0.12, "per_camera": [1, 2], "nan_value": None}
    d = json.loads(path.read_text())
    assert d["format"] == FORMAT_NAME and d["schema_version"] == SCHEMA_VERSION
    assert d["units"] == {"object": "mm", "image": "px"}
    assert "centre of the top-left pixel" in d["pixel_convention"]


def test_file_is_documented_and_readable(tmp_path):
    path = save_calibration(hoverfly_rig(), tmp_path / "c.json")
    cam = json.loads(path.read_text())["cameras"][0]
    assert set(cam) == {
        "name",
        "image_size",
        "principal_distance",
        "principal_point",
        "rotation_rodrigues",
        "perspective_centre",
        "lens_model",
        "distortion",
        "aspect_ratio",
        "aspect_ratio_estimated",
        "skew",
        "skew_estimated",
        "time_offset_frames",
    }
    assert cam["time_offset_frames"] == 0.0
    assert cam["lens_model"] == "brown"
    assert set(cam["distortion"]) == {"k1", "k2", "k3", "p1", "p2"}


def _write(tmp_path, obj, name="bad.json"):
    p = tmp_path / name
    p.write_text(obj if isinstance(obj, str) else json.dumps(obj))
    return p


def _valid(tmp_path):
    return json.loads(save_calibration(locust_rig(), tmp_path / "ok.json").read_text())


def test_time_offsets_round_trip_and_default_to_zero(tmp_path, capsys):
    """A wand calibration's per-camera time offsets (frames) are kept in the file."""
    rig = locust_rig()
    lagged = type(rig)([c.replace(time_offset_frames=0.25 * k) for k, c in enumerate(rig)])
    back = load_calibration(save_calibration(lagged, tmp_path / "lag.json"))
    assert [c.time_offset_frames for c in back] == [0.0, 0.25, 0.5, 0.75]
    assert cli.main(["info", str(tmp_path / "lag.json")]) == 0
    out = capsys.readouterr().out.splitlines()
    assert "time offset" not in out[1] and out[4].endswith(", time offset +0.750 frames (+ late)")
    # Files written before the field existed read as 0 (not measured).
    d = json.loads((tmp_path / "lag.json").read_text())
    for cam in d["cameras"]:
        del cam["time_offset_frames"]
    assert all(c.time_offset_frames == 0.0 for c in load_calibration(_write(tmp_path, d)))
    # It stays with the camera when the camera's parameters change.
    c = back[3]
    assert c.with_params(c.params).time_offset_frames == 0.75


@pytest.mark.parametrize(
    "mutate,message",
    [
        (lambda d: d.update(format="something-else"), "not a wingdigitizer calibration file"),
        (lambda d: d.update(schema_version=99), "schema_version 99 is newer"),
        (lambda d: d.update(schema_version="1"), "invalid schema_version"),
        (lambda d: d.update(cameras=[]), "lists no cameras"),
        (
            lambda d: d["cameras"][1].update(principal_distance=None),
            "camera 2 .*principal_distance",
        ),
        (
            lambda d: d["cameras"][0].update(rotation_rodrigues=[0, 0]),
            "rotation_rodrigues must be 3",
        ),
        (
            lambda d: d["cameras"][0].pop("perspective_centre"),
            "missing the field 'perspective_centre'",
        ),
        (lambda d: d["cameras"][2]["distortion"].update(k9=1), "unknown terms"),
        (lambda d: d["cameras"][3].update(principal_distance=-3), "must be > 0"),
        (lambda d: d["cameras"][1].update(name="cam1"), "unique"),
        (
            lambda d: d["cameras"][2].update(time_offset_frames="late"),
            "camera 3 .*time_offset_frames must be 1 number",
        ),
        (lambda d: d["cameras"][2].update(time_offset_frames=1e9), "time_offset_frames"),
    ],
)
def test_bad_files_give_clear_messages(tmp_path, mutate, message):
    d = _valid(tmp_path)
    mutate(d)
    p = _write(tmp_path, d)
    with pytest.raises(InputError, match=message) as e:
        load_calibration(p)
    assert str(p) in str(e.value)


def test_non_finite_parameters_rejected(tmp_path):
    p = tmp_path / "nan.json"
    text = json.dumps(_valid(tmp_path)).replace(
        '"principal_distance": 3500.0', '"principal_distance": NaN'
    )
    p.write_text(text)
    with pytest.raises(InputError, match="non-finite") as e:
        load_calibration(p)
    assert "nan.json" in str(e.value)


@pytest.mark.parametrize(
    "content,message",
    [
        ("{not json", "not valid JSON"),
        ("[1, 2]", "not a wingdigitizer calibration file"),
        (b"\x89PNG\r\n\x1a\n\xff\xfe", "not a text file"),
    ],
)
def test_not_a_calibration_file(tmp_path, content, message):
    p = tmp_path / "x.json"
    p.write_bytes(content if isinstance(content, bytes) else content.encode())
    with pytest.raises(InputError, match=message):
        load_calibration(p)


def test_missing_file(tmp_path):
    with pytest.raises(InputError, match="not found") as e:
        load_calibration(tmp_path / "nope.json")
    assert "nope.json" in str(e.value)


def test_save_is_atomic(tmp_path):
    p = save_calibration(locust_rig(), tmp_path / "c.json")
    before = p.read_text()

    class Boom(Exception):
        pass

    class BadRig:
        report = None

        @property
        def cameras(self):
            raise Boom

    with pytest.raises(Boom):
        save_calibration(BadRig(), p)  # type: ignore[arg-type]
    assert p.read_text() == before
    assert sorted(x.name for x in tmp_path.iterdir()) == ["c.json"]
