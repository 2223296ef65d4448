"""Hostile and plausible files (issue 19): tracebacks gone, plausible input accepted.

The old code raised MemoryError (a frame number of 1e9 in a wand table, ``info
/dev/zero``), LinAlgError (a DLT column of zeros), SystemError (cv2 on a random-byte
YAML) and UnicodeDecodeError (non-UTF-8 wing and template JSON); it refused a UTF-8 BOM
and a trailing header comma, let a second ``x`` column win, and misread decimal commas.
A hypothesis fuzz of the option parsers keeps every numeric option to one error line.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import numpy as np
import pytest
from hostile_helpers import one_error_line
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wingdigitizer.cli import main
from wingdigitizer.errors import InputError
from wingdigitizer.io.calibration import dumps, load_calibration
from wingdigitizer.io.dlt import load_dlt_coefficients, save_dlt_coefficients
from wingdigitizer.io.dltdv import read_xypts
from wingdigitizer.synthetic import locust_rig

BOM = "\ufeff"


def test_a_bom_in_json_and_dlt_csv_is_accepted(tmp_path):
    rig = locust_rig()
    k = tmp_path / "k.json"
    k.write_text(BOM + dumps(rig), encoding="utf-8")
    assert load_calibration(k).names == rig.names
    d = tmp_path / "d.csv"
    save_dlt_coefficients(rig, d)
    plain = load_dlt_coefficients(d)
    d.write_text(BOM + d.read_text(), encoding="utf-8")
    np.testing.assert_array_equal(load_dlt_coefficients(d), plain)
    from wingdigitizer._resources import resource_path
    from wingdigitizer.analysis.wingdef import load_wing_definition

    wing = resource_path("wings", "locust_hindwing.json")
    w = tmp_path / "w.json"
    w.write_text(BOM + wing.read_text(encoding="utf-8"), encoding="utf-8")
    assert load_wing_definition(w).name == load_wing_definition(wing).name


def test_decimal_commas_are_read_right_or_refused(tmp_path):
    rig = locust_rig()
    d = tmp_path / "d.csv"
    save_dlt_coefficients(rig, d)
    plain = load_dlt_coefficients(d)
    # a spreadsheet in a comma-decimal locale: semicolons between, commas inside numbers
    semi = "\n".join(";".join(repr(float(x)).replace(".", ",") for x in row) for row in plain)
    d.write_text(semi + "\n")
    np.testing.assert_allclose(load_dlt_coefficients(d), plain, rtol=1e-15)
    # an xypts file the same way
    x = tmp_path / "x_xypts.csv"
    x.write_text("pt1_cam1_X;pt1_cam1_Y\n10,5;20,25\n")
    np.testing.assert_allclose(read_xypts(x).xy[0, 0, 0], [9.5, 19.25])  # DLTdv8: 1-based
    # decimal commas in a comma-separated table cannot be read: refused, never misread
    from wingdigitizer.calibration.wand_input import read_point_tracks

    t = tmp_path / "t.csv"
    t.write_text("camera,frame,point,x,y\nc1,0,a,10,5,20,25\n")
    with pytest.raises(InputError, match="decimal commas"):
        read_point_tracks(t)


def test_a_duplicated_column_is_refused(tmp_path):
    from wingdigitizer.calibration.points_table import read_points_table
    from wingdigitizer.calibration.wand_input import read_point_tracks
    from wingdigitizer.cli.match_outline import read_clicks

    t = tmp_path / "t.csv"
    t.write_text("camera,frame,point,x,y,x\nc1,0,a,10,20,99\n")
    with pytest.raises(InputError, match="'x' appears twice"):
        read_point_tracks(t)
    with pytest.raises(InputError, match="'x' appears twice"):
        read_clicks(t, ["c1"], 5)
    g = tmp_path / "g.csv"
    g.write_text("camera,instant,row,col,x,y,y\nc1,i1,0,0,1,1,7\n")
    with pytest.raises(InputError, match="'y' appears twice"):
        read_points_table(g, [(100, 100)], pitch=1.0)


def test_a_trailing_comma_in_an_xypts_header_is_accepted(tmp_path):
    from wingdigitizer.calibration.wand_input import read_point_tracks

    x = tmp_path / "x_xypts.csv"
    x.write_text("pt1_cam1_X,pt1_cam1_Y,pt2_cam1_X,pt2_cam1_Y,\n1,2,3,4,\n5,6,7,8,\n")
    assert read_xypts(x).xy.shape == (1, 2, 2, 2)
    assert read_point_tracks(x).xy.shape == (1, 2, 2, 2)


def test_tracebacks_of_the_hostile_run_are_one_line(tmp_path, capsys):
    (tmp_path / "w.json").write_bytes(b'{"name": "\xff\xfe wing"}')
    rand = tmp_path / "r.yml"
    rand.write_bytes(np.random.default_rng(3).bytes(400))
    d = tmp_path / "d.csv"
    save_dlt_coefficients(locust_rig(), d)
    L = load_dlt_coefficients(d)
    L[:, 1] = 0
    np.savetxt(d, L, delimiter=",")
    big = tmp_path / "wand.csv"
    big.write_text("camera,frame,point,x,y\nc1,0,a,1,1\nc1,1000000000,b,2,2\n")
    sizes = sum((["--image-size", s] for s in ["1024x1024", "1280x512"] * 2), [])
    cases = [
        (["info", "/dev/zero"], "not a regular file"),
        (["import-dlt", str(d), "-o", str(tmp_path / "k.json"), *sizes], "camera 2"),
        (
            [
                "import-calibration",
                str(rand),
                "--image-size",
                "100x100",
                "-o",
                str(tmp_path / "k.json"),
            ],
            "not a text file",
        ),
        (
            [
                "fit-template",
                str(tmp_path / "none.wdproj"),
                "--template",
                str(tmp_path / "w.json"),
                "-o",
                str(tmp_path / "f.npz"),
            ],
            "not a text file",
        ),
        (
            [
                "calibrate",
                "--wand",
                str(big),
                "--wand-length",
                "100",
                "--image-size",
                "100x100",
                "-o",
                str(tmp_path / "k.json"),
            ],
            "GiB",
        ),
    ]
    if not Path("/dev/zero").exists():
        cases = cases[1:]
    for args, words in cases:
        assert main(args) == 2, args
        line = one_error_line(capsys)
        assert words in line, line
    from wingdigitizer.analysis.wingdef import load_wing_definition

    with pytest.raises(InputError, match="not a text file"):
        load_wing_definition(tmp_path / "w.json")


# --------------------------------------------------------- fuzz of the options
NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True),
    st.integers(-(10**12), 10**12),
    st.sampled_from(["nan", "-inf", "1e300", "-1", "0", "1e-300"]),
)

FUZZED = {
    "track": ["--search", "--rpe", "--template", "--max-failures"],
    "match-outline": ["--snap-radius", "--min-crossing"],
    "calibrate": [
        "--pitch",
        "--dot-diameter",
        "--loss-scale",
        "--reject-sigma",
        "--wand-length",
        "--holdout",
    ],
    "analyze": ["--max-gap", "--monte-carlo", "--cutoff"],
    "fit-template": ["--stations", "--point-sigma"],
}


@pytest.fixture(scope="module")
def fuzz_dir(tmp_path_factory):
    from hostile_helpers import tiny_project

    d = tmp_path_factory.mktemp("fuzzopts")
    tiny_project(d)
    (d / "c.csv").write_text("camera,frame,point,x,y\nc1,0,o1,30,30\n")
    (d / "pts.csv").write_text("camera,instant,row,col,x,y\nc1,i1,0,0,1,1\n")
    return d


def _line(command: str, d: Path) -> list[str]:
    return {
        "track": [
            "track",
            str(d / "P.wdproj"),
            "--predictive",
            "-q",
            "-o",
            str(d / "T.wdproj"),
            "--force",
        ],
        "match-outline": [
            "match-outline",
            str(d / "P.wdproj"),
            "--clicks",
            str(d / "c.csv"),
            "-o",
            str(d / "m.csv"),
        ],
        "calibrate": [
            "calibrate",
            "--points",
            str(d / "pts.csv"),
            "--image-size",
            "100x100",
            "-o",
            str(d / "k.json"),
        ],
        "analyze": [
            "analyze",
            str(d / "P.wdproj"),
            "--wing",
            "locust_hindwing",
            "-q",
            "-o",
            str(d / "r.h5"),
        ],
        "fit-template": [
            "fit-template",
            str(d / "P.wdproj"),
            "--template",
            "locust_hindwing",
            "-q",
            "-o",
            str(d / "f.npz"),
        ],
    }[command]


@settings(
    max_examples=40,
    deadline=None,
    derandomize=True,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(command=st.sampled_from(sorted(FUZZED)), data=st.data())
def test_fuzzed_numeric_options_give_a_result_or_one_error_line(fuzz_dir, capsys, command, data):
    option = data.draw(st.sampled_from(FUZZED[command]))
    value = data.draw(NUMBERS)
    args = [*_line(command, fuzz_dir), f"{option}={value}"]
    if command == "calibrate" and option != "--pitch":
        args += ["--pitch", "1"]
    if option == "--wand-length":
        args = [a for a in args if a not in ("--points",)]
        args[1:1] = ["--wand"]
    try:
        code = main(args)
    except SystemExit as e:  # argparse: a value that is not a number of the option's type
        code = e.code
        capsys.readouterr()
        assert code == 2
        return
    err = capsys.readouterr().err
    assert "Traceback" not in err, err
    if code != 0:
        assert code == 2, (args, err)
        errors = [ln for ln in err.splitlines() if ln.startswith("error: ")]
        assert len(errors) == 1, err


def test_json_loaders_refuse_huge_files_before_reading(tmp_path):
    p = tmp_path / "k.json"
    with open(p, "wb") as f:
        f.truncate(65 * 2**20)  # sparse: no disk used
    with pytest.raises(InputError, match="too large"):
        load_calibration(p)
    os.unlink(p)
    p.write_text(json.dumps({"format": "wingdigitizer-calibration"}))
    with pytest.raises(InputError):
        load_calibration(p)


# ------------------------------------------------- fault 2: re-importing one's own export
def test_reimporting_the_own_dltdv_export_keeps_flags_and_provenance(tmp_path):
    """The old import replaced every observation: the review queue went from 242 to 0."""
    from wingdigitizer.digitize.observations import Provenance, Review
    from wingdigitizer.digitize.session import Session
    from wingdigitizer.io.dltdv import export_dltdv, import_xypts

    rig = locust_rig()
    rng = np.random.default_rng(5)
    s = Session.from_rig(rig, 20, points=["a", "b", "c"])
    n = 4 * 20 * 3
    c, f, p = np.unravel_index(np.arange(n), (4, 20, 3))
    xy = rng.uniform(50, 500, (n, 2))
    prov = rng.choice([int(Provenance.MANUAL), int(Provenance.TRACKED)], n)
    rev = np.where(
        prov == int(Provenance.TRACKED),
        rng.choice([int(Review.FLAGGED), int(Review.UNREVIEWED)], n),
        rng.choice([int(Review.ACCEPTED), int(Review.UNREVIEWED)], n),
    )
    s.set_many(p, c, f, xy, provenance=prov, review=rev)
    before_prov, before_rev = np.array(s.provenance), np.array(s.review)
    flagged = int((before_rev == int(Review.FLAGGED)).sum())
    assert flagged > 20
    files = export_dltdv(s, str(tmp_path / "t_"), reconstruct=False)
    assert import_xypts(s, files["xypts"]) == 0  # nothing moved: nothing set
    np.testing.assert_array_equal(s.provenance, before_prov)
    np.testing.assert_array_equal(s.review, before_rev)
    # one position moved in the file: only that observation becomes "imported"
    text = Path(files["xypts"]).read_text().splitlines()
    cells = text[3].split(",")
    cells[0] = repr(float(cells[0]) + 2.5)
    text[3] = ",".join(cells)
    Path(files["xypts"]).write_text("\n".join(text) + "\n")
    assert import_xypts(s, files["xypts"]) == 1
    changed = np.argwhere(np.array(s.provenance) != before_prov)
    assert changed.tolist() == [[0, 2, 0]]
    assert s.provenance[0, 2, 0] == int(Provenance.IMPORTED)
    assert int((np.array(s.review) == int(Review.FLAGGED)).sum()) >= flagged - 1


def test_the_headless_demo_describes_the_lenses_of_the_demo_calibration(tmp_path):
    """Fault 11: it printed distorted lenses where the demo's calibration.json has none."""
    from wingdigitizer.headless_demo import lens_description, run_headless_demo
    from wingdigitizer.synthetic.demo import build_demo

    paths = build_demo(tmp_path / "demo", n_frames=2, workers=1, project=False)
    shipped = lens_description(load_calibration(paths.calibration))
    assert run_headless_demo(n_points=10, n_frames=4, n_outliers=2).lenses == shipped


# ------------------------------------------------- fuzz of the text loaders
TEXT_SAMPLES = {
    "points": ("pts.csv", "camera,instant,row,col,x,y\nc1,i1,0,0,10.5,20.25\nc2,i1,0,1,11,21\n"),
    "wand": ("wand.csv", "camera,frame,point,x,y\nc1,0,a,10,20\nc2,0,a,11,21\nc1,1,b,5,6\n"),
    "xypts": ("t_xypts.csv", "pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y\n1,2,3,4\nNaN,NaN,5,6\n"),
    "clicks": ("clicks.csv", "camera,frame,point,x,y\nc1,0,o1,30,30\nc2,1,o2,31.5,29\n"),
    "toml": (
        "calibration.toml",
        '[cam_0]\nname = "A"\nsize = [ 1280, 1024,]\nmatrix = [ [ '
        "1500.0, 0.0, 640.0,], [ 0.0, 1500.0, 512.0,], [ 0.0, 0.0, 1.0,],]\ndistortions "
        "= [ -0.1, 0.0, 0.0, 0.0, 0.0,]\nrotation = [ 0.1, -0.2, 0.05,]\ntranslation = "
        "[ 0.05, -0.02, 0.9,]\n",
    ),
    "opencv": (
        "cam.yml",
        "%YAML:1.0\n---\nimage_width: 1280\nimage_height: 1024\n"
        "camera_matrix: !!opencv-matrix\n   rows: 3\n   cols: 3\n   dt: d\n   data: "
        "[ 1500., 0., 640., 0., 1500., 512., 0., 0., 1. ]\n",
    ),
    "dlt": ("dlt.csv", None),
}


def _load(kind: str, path: Path):
    from wingdigitizer.calibration.points_table import read_points_table
    from wingdigitizer.calibration.wand_input import read_point_tracks
    from wingdigitizer.cli.match_outline import read_clicks
    from wingdigitizer.io.interchange import read_anipose_toml, read_opencv_camera

    if kind == "points":
        return read_points_table(path, [(1024, 1024)], pitch=1.0)
    if kind in ("wand", "xypts"):
        return read_point_tracks(path)
    if kind == "clicks":
        return read_clicks(path, ["c1", "c2"], 10)
    if kind == "toml":
        return read_anipose_toml(path)
    if kind == "opencv":
        return read_opencv_camera(path)
    return load_dlt_coefficients(path)


edits = st.lists(
    st.tuples(
        st.integers(0, 10**6),
        st.sampled_from(
            [
                "",
                ",",
                ";",
                "\n",
                "\t",
                "\ufeff",
                "nan",
                "1e308",
                "-",
                "1,5",
                '"',
                "x",
                "\xff",
                "0",
                "99999999999",
                "[",
                "]",
                "=",
                "#",
            ]
        ),
    ),
    min_size=1,
    max_size=5,
)


@settings(
    max_examples=60,
    deadline=None,
    derandomize=True,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture],
)
@given(kind=st.sampled_from(sorted(TEXT_SAMPLES)), cuts=edits)
def test_fuzzed_text_files_load_or_raise_input_error(tmp_path_factory, kind, cuts):
    import tempfile

    with tempfile.TemporaryDirectory(prefix="wd-fuzz-") as d:
        name, text = TEXT_SAMPLES[kind]
        path = Path(d) / name
        if text is None:
            save_dlt_coefficients(locust_rig(), path)
            text = path.read_text()
        for pos, piece in cuts:
            i = pos % (len(text) + 1)
            text = text[:i] + piece + text[i + 1 :]
        path.write_bytes(text.encode("utf-8", "surrogatepass"))
        try:
            _load(kind, path)
        except InputError:
            pass
