"""Hostile values (issue 19): absurd options and loaded values are one ``error:`` line.

Every numeric option is checked against physical bounds before any work (the old code
took ``--rpe nan``, ``--max-gap -1``, ``--pitch 1e-9`` silently, and raised MemoryError,
ValueError or hung on ``--template 100001``, ``--search 1e9``, ``--monte-carlo 1e9``);
calibrations must be plausible cameras (rotations that are rotations, intrinsics that fit
their image, two cameras in two places) on reading *and* on writing; a project's stored
calibration and metadata carry checksums that are verified on open.
"""

from __future__ import annotations

import json
from pathlib import Path

import h5py
import numpy as np
import pytest
from hostile_helpers import one_error_line, tiny_project

from wingdigitizer import validate as v
from wingdigitizer.cli import main
from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.io.calibration import load_calibration, rig_to_dict, save_calibration
from wingdigitizer.io.project import close_project, load_project, save_project
from wingdigitizer.synthetic import locust_rig

SIZES = sum((["--image-size", s] for s in ["1024x1024", "1280x512", "1024x1024", "1280x512"]), [])


@pytest.fixture(scope="module")
def work(tmp_path_factory):
    d = tmp_path_factory.mktemp("values")
    tiny_project(d)
    (d / "clicks.csv").write_text("camera,frame,point,x,y\nc1,0,o1,30,30\n")
    (d / "pts.csv").write_text("camera,instant,row,col,x,y\nc1,i1,0,0,1,1\n")
    return d


OPTIONS = [
    # (option named in the message, the command line with {d} the work folder)
    ("--rpe", "track {d}/P.wdproj --predictive -q --rpe nan"),
    ("--rpe", "track {d}/P.wdproj --predictive -q --rpe -1"),
    ("--search", "track {d}/P.wdproj --predictive -q --search 1e9"),
    ("--search", "track {d}/P.wdproj --predictive -q --search nan"),
    ("--template", "track {d}/P.wdproj --predictive -q --template 100001"),
    ("--template", "track {d}/P.wdproj --predictive -q --template 10"),
    ("--max-failures", "track {d}/P.wdproj --predictive -q --max-failures 0"),
    ("--max-gap", "analyze {d}/P.wdproj --wing locust_hindwing -o {d}/r.h5 --max-gap -1"),
    (
        "--monte-carlo",
        "analyze {d}/P.wdproj --wing locust_hindwing -o {d}/r.h5 --monte-carlo 1000000000",
    ),
    (
        "--min-crossing",
        "match-outline {d}/P.wdproj --clicks {d}/clicks.csv -o {d}/m.csv --min-crossing nan",
    ),
    (
        "--min-crossing",
        "match-outline {d}/P.wdproj --clicks {d}/clicks.csv -o {d}/m.csv --min-crossing -1",
    ),
    (
        "--min-crossing",
        "match-outline {d}/P.wdproj --clicks {d}/clicks.csv -o {d}/m.csv --min-crossing 1000",
    ),
    (
        "--snap-radius",
        "match-outline {d}/P.wdproj --clicks {d}/clicks.csv -o {d}/m.csv --snap-radius -1",
    ),
    (
        "--snap-radius",
        "match-outline {d}/P.wdproj --clicks {d}/clicks.csv -o {d}/m.csv --snap-radius nan",
    ),
    (
        "--snap-radius",
        "match-outline {d}/P.wdproj --clicks {d}/clicks.csv -o {d}/m.csv --snap-radius 1e9",
    ),
    (
        "--stations",
        "fit-template {d}/P.wdproj --template locust_hindwing -o {d}/f.npz --stations 1000000000",
    ),
    (
        "--point-sigma",
        "fit-template {d}/P.wdproj --template locust_hindwing -o {d}/f.npz --point-sigma -1",
    ),
    ("--pitch", "calibrate --points {d}/pts.csv --image-size 100x100 --pitch 1e-9 -o {d}/k.json"),
    ("--image-size", "calibrate --points {d}/pts.csv --image-size 1x1 --pitch 1 -o {d}/k.json"),
    (
        "--wand-length",
        "calibrate --wand {d}/pts.csv --wand-length 1e300 --image-size 100x100 -o {d}/k.json",
    ),
    (
        "--wand-length",
        "calibrate --wand {d}/pts.csv --wand-length nan --image-size 100x100 -o {d}/k.json",
    ),
    (
        "--dot-diameter",
        "calibrate --points {d}/pts.csv --image-size 100x100 --pitch 1 "
        "--dot-diameter 2 -o {d}/k.json",
    ),
    (
        "--reject-sigma",
        "calibrate --points {d}/pts.csv --image-size 100x100 --pitch 1 "
        "--reject-sigma nan -o {d}/k.json",
    ),
    (
        "--loss-scale",
        "calibrate --points {d}/pts.csv --image-size 100x100 --pitch 1 "
        "--loss-scale -1 -o {d}/k.json",
    ),
    (
        "--focal",
        "calibrate --wand {d}/pts.csv --wand-length 100 --image-size 100x100 "
        "--focal 1e300 -o {d}/k.json",
    ),
    ("--fps", "new-project --camera c1={d}/cam1 --fps 1e300 -o {d}/n.wdproj"),
    ("--noise", "demo --headless --noise nan"),
]


@pytest.mark.parametrize(
    "option, line", OPTIONS, ids=[f"{o}:{i}" for i, (o, _) in enumerate(OPTIONS)]
)
def test_absurd_options_areone_error_line(work, capsys, option, line):
    args = line.format(d=work).split()
    assert main(args) == 2
    err = one_error_line(capsys)
    assert option in err, err


def test_camera_distance_bounds(work, tmp_path, capsys):
    from wingdigitizer.io.dltdv import write_xypts

    xy = np.random.default_rng(1).uniform(100, 900, (2, 20, 3, 2))
    pts = write_xypts(tmp_path / "s_xypts.csv", xy)
    for value in ("1,2,1e300", "1,1,100", "1,3,100", "1,2,-5"):
        assert (
            main(
                [
                    "calibrate",
                    "--self",
                    str(pts),
                    "--camera-distance",
                    value,
                    "--image-size",
                    "1024x1024",
                    "-o",
                    str(tmp_path / "k.json"),
                ]
            )
            == 2
        )
        assert "--camera-distance" in one_error_line(capsys)
    assert not (tmp_path / "k.json").exists()


def _calib_dict() -> dict:
    return rig_to_dict(locust_rig())


@pytest.mark.parametrize(
    "field, value, match",
    [
        ("principal_distance", 1e-9, "principal distance"),
        ("principal_distance", 9.9e6, "principal distance"),
        ("principal_distance", True, "principal_distance"),
        ("principal_point", [1e6, 512], "principal.point"),
        ("aspect_ratio", 1e-3, "aspect_ratio"),
        ("skew", 1e3, "skew"),
        ("distortion", {"k1": 1e5}, "distortion"),
        ("distortion", {"p1": 5.0}, "tangential"),
    ],
)
def test_absurd_intrinsics_are_refused_on_load(tmp_path, field, value, match):
    d = _calib_dict()
    d["cameras"][1][field] = value
    if field == "distortion":
        d["cameras"][1]["lens_model"] = "brown"
    p = tmp_path / "k.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match=match) as info:
        load_calibration(p)
    assert str(p) in str(info.value)


def test_two_cameras_in_one_place_are_refused(tmp_path):
    d = _calib_dict()
    d["cameras"][2] = dict(d["cameras"][0], name="copy")
    p = tmp_path / "k.json"
    p.write_text(json.dumps(d))
    with pytest.raises(InputError, match="same place"):
        load_calibration(p)


def test_the_tool_never_writes_a_calibration_its_loader_refuses(tmp_path):
    rig = locust_rig()
    bad = rig.__class__([rig.cameras[0].replace(principal_distance=1e-9), *rig.cameras[1:]])
    with pytest.raises(InputError, match="cannot be read back"):
        save_calibration(bad, tmp_path / "k.json")
    assert not (tmp_path / "k.json").exists()


ROTATIONS = {
    "2I": np.eye(3) * 2,
    "reflection": np.diag([1.0, 1.0, -1.0]),
    "zeros": np.zeros((3, 3)),
    "shear": np.array([[1.0, 0.3, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]]),
}


@pytest.mark.parametrize("kind", list(ROTATIONS))
def test_non_rotations_are_never_imported_as_rotations(tmp_path, capsys, kind):
    """The old import turned these into rotations, moving camera centres up to 688 mm."""
    R = ROTATIONS[kind]
    rows = ", ".join("[" + ", ".join(repr(float(x)) for x in r) + "]" for r in R)
    text = "\n".join(
        f'[cam_{i}]\nname = "{n}"\nsize = [1280, 1024]\n'
        "matrix = [[1500.0, 0.0, 640.0], [0.0, 1500.0, 512.0], [0.0, 0.0, 1.0]]\n"
        "distortions = [0.0, 0.0, 0.0, 0.0, 0.0]\n"
        f"rotation = [{rows if i == 1 else '[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]'}]\n"
        f"translation = [{0.1 * i}, 0.0, 0.9]\n"
        for i, n in enumerate("AB")
    )
    toml = tmp_path / "calibration.toml"
    toml.write_text(text)
    assert main(["import-calibration", str(toml), "-o", str(tmp_path / "k.json")]) == 2
    line = one_error_line(capsys)
    assert "rotation" in line and ("reflection" in line or "not a rotation" in line), line
    assert not (tmp_path / "k.json").exists()
    assert v.check_rotation_matrix(np.eye(3), "R").shape == (3, 3)


def test_a_session_refuses_absurd_positions_offsets_and_sigma():
    s = Session(2, 10, points=["a"])
    with pytest.raises(InputError, match="within"):
        s.place("a", 0, 0, (5e6, 10.0))
    with pytest.raises(InputError, match="within"):
        s.frame_offsets = [0, 999_999_999]
    with pytest.raises(InputError, match="sigma"):
        s.sigma_px = 1e5
    with pytest.raises(InputError, match="frame rate"):
        s.fps = 1e300


# ------------------------------------------------------------------ checksums
@pytest.fixture
def calibrated(tmp_path) -> Path:
    s = Session.from_rig(locust_rig(), 5, points=["a"], fps=974.0)
    s.place("a", 0, 1, (100.0, 200.0))
    p = tmp_path / "c.wdproj"
    save_project(s, p)
    close_project(s)
    return p


def _edit(p: Path, fn) -> None:
    with h5py.File(p, "r+") as h:
        fn(h)


def _flip_calibration(h):
    text = h["calibration"].attrs["json"]
    i = text.index('"principal_distance": ') + len('"principal_distance": ')
    digit = text[i]
    h["calibration"].attrs["json"] = text[:i] + ("2" if digit != "2" else "3") + text[i + 1 :]


def _rename_camera(h):
    names = [n.decode() if isinstance(n, bytes) else n for n in h["meta/camera_names"][()]]
    names[1] = names[1][:-1] + chr(ord(names[1][-1]) ^ 1)
    del h["meta/camera_names"]
    h["meta"].create_dataset(
        "camera_names", data=np.array(names, dtype=object), dtype=h5py.string_dtype()
    )


@pytest.mark.parametrize(
    "edit, named",
    [
        (_flip_calibration, "calibration"),
        (lambda h: h["meta"].attrs.__setitem__("fps", 975.0), "fps"),
        (lambda h: h["meta"].attrs.__setitem__("sigma_px", 0.75), "sigma_px"),
        (_rename_camera, "camera_names"),
        (lambda h: h["sources/offsets"].__setitem__(1, 3), "offsets"),
    ],
)
def test_a_changed_calibration_or_metadata_is_named_on_open(calibrated, edit, named):
    """Bit flips in a stored calibration, fps or a camera name opened silently before."""
    _edit(calibrated, edit)
    with pytest.raises(InputError, match=named) as info:
        load_project(calibrated, read_only=True)
    assert "checksum" in str(info.value) and str(calibrated) in str(info.value)


def test_a_flipped_observation_is_a_clear_error(calibrated):
    with h5py.File(calibrated, "r+") as h:
        off = (
            h["observations/xy"].id.get_offset()
            if h["observations/xy"].chunks is None
            else h["observations/xy"].id.get_chunk_info(0).byte_offset
        )
    data = bytearray(calibrated.read_bytes())
    data[off + 3] ^= 0x10
    calibrated.write_bytes(bytes(data))
    with pytest.raises(InputError, match="damaged"):
        load_project(calibrated, read_only=True)


def test_a_project_without_checksums_still_opens(calibrated):
    def strip(h):
        del h["meta"].attrs["checksums"]
        del h["calibration"].attrs["sha256"]
        h["meta"].attrs["fps"] = 500.0

    _edit(calibrated, strip)
    s = load_project(calibrated, read_only=True)
    assert s.fps == 500.0 and s.n_observations() == 1


def test_an_integer_created_attribute_is_accepted(calibrated):
    def stamp(h):
        del h["meta"].attrs["checksums"]
        h["meta"].attrs["created"] = np.int64(1766000000)

    _edit(calibrated, stamp)
    s = load_project(calibrated, read_only=True)
    assert s.created.startswith("2025-12-17")


def test_the_project_refuses_to_save_what_it_cannot_open(tmp_path):
    s = Session(2, 5, points=["a"])
    object.__setattr__(s, "_sigma", 1e5)  # past the setter, as a script's bug might
    with pytest.raises(InputError, match="could not be opened again"):
        save_project(s, tmp_path / "x.wdproj")
    assert not (tmp_path / "x.wdproj").exists()


# ------------------------------------------------------------------ templates
def test_a_template_a_million_times_too_small_is_refused():
    from wingdigitizer.analysis.template import check_template_scale, load_template

    t = load_template("locust_hindwing")
    F = np.array([t.features[n] for n in t.feature_names])
    X = np.concatenate([F, np.zeros((len(F), 1))], 1)[None].repeat(3, 0)
    assert abs(check_template_scale(t, X) - 1) < 1e-12
    with pytest.raises(InputError, match="times larger"):
        check_template_scale(t, X * 1e-6)
    with pytest.raises(InputError, match="times smaller"):
        check_template_scale(t, X * 1000)  # the template in m, the points in mm


# ------------------------------------------- item 6: rejection never removes a camera
def test_one_outlier_and_one_noisy_camera_still_calibrate(tmp_path):
    """The old rejection dropped every image of the noisier camera and failed with
    "parameters ['cam4.c', ...] do not affect any observation"; the 40 px detection is
    rejected and the rest calibrate."""
    from wingdigitizer.calibration.pipeline import calibrate_points
    from wingdigitizer.calibration.points_table import write_points_table
    from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses

    rng = np.random.default_rng(0)
    rig = locust_rig()
    poses = random_grid_poses(rig, 8, 10, 2.0, 10, rng=rng)
    obs = grid_observations(rig, 8, 10, 2.0, poses, sigma=0.05, rng=rng)
    uv = obs.uv.copy()
    uv[3] += rng.normal(0, 1.5, uv[3].shape)  # a blurred camera: 30 x the others' noise
    uv[2, 3, 17] += [40.0, 0.0]  # one detection moved by 40 px
    table = write_points_table(tmp_path / "pts.csv", obs.with_uv(uv))
    r = calibrate_points(table, [c.image_size for c in rig], pitch=2.0)
    rejected = r.report["outliers"]["rejected"]
    assert [x[:4] for x in rejected] == [["cam3", "004", 1, 7]]
    assert r.report["rpe"]["per_camera"]["cam4"]["n"] == 640
    # principal distances: measured within 1.5% (0.5% without the noisy camera; the tool
    # itself reports them poorly determined, +-0.6%, on this near-parallel grid set)
    for got, true in zip(r.rig.cameras, rig.cameras, strict=True):
        assert abs(got.principal_distance / true.principal_distance - 1) < 0.03


@pytest.mark.parametrize(
    "edit, match",
    [
        (lambda h: h["sources/offsets"].__setitem__(1, 999_999_999), "frame offset"),
        (lambda h: h["meta"].attrs.__setitem__("sigma_px", 1e5), "image noise"),
    ],
)
def test_absurd_stored_offsets_and_sigma_are_refused(calibrated, edit, match):
    def both(h):
        del h["meta"].attrs["checksums"]  # as a file from another writer: the bounds decide
        edit(h)

    _edit(calibrated, both)
    with pytest.raises(InputError, match=match):
        load_project(calibrated, read_only=True)


def test_absurd_stored_positions_are_dropped_with_a_warning(calibrated):
    def far(h):
        xy = h["observations/xy"][()]
        xy[0, 1, 0] = (5e6, 10.0)
        h["observations/xy"][...] = xy

    _edit(calibrated, far)
    s = load_project(calibrated, read_only=True)
    assert s.n_observations() == 0 and "impossible positions" in s.load_warnings[0]
