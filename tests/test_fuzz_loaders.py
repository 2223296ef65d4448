"""Fuzzed files load to a valid object or raise InputError, never anything else (issue 8).

Random mutations of a valid project file (fields replaced by values of other
types and sizes, bytes overwritten), calibration JSON (fields and text), DLT
CSV and DLTdv CSV. Each loader must either return an object that works (a
calibration that projects finitely, a session that snapshots and saves) or
raise `wingdigitizer.errors.InputError`. Hypothesis runs a bounded,
derandomized number of examples (the same ones every run), and every test has
a timeout, so a hang fails too.
"""

from __future__ import annotations

import copy
import json
import tempfile
from pathlib import Path

import h5py
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.io.calibration import loads, rig_to_dict
from wingdigitizer.io.dlt import load_dlt_rig, save_dlt_coefficients
from wingdigitizer.io.dltdv import read_offsets, read_xypts, write_offsets, write_xypts
from wingdigitizer.io.project import close_project, load_project, save_project
from wingdigitizer.synthetic import locust_rig

pytestmark = pytest.mark.timeout(180)

FUZZ = settings(
    max_examples=80,
    derandomize=True,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow],
)

# Values of every JSON type, including the absurd ones the issue found.
json_scalars = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(10**30), 10**30),
    st.floats(allow_nan=False, allow_infinity=False),
    st.sampled_from([0, -1, 1e300, -1e308, 1e-320, 2.5, 100_001, 2**63]),
    st.text(max_size=8),
)
json_values = st.recursive(
    json_scalars,
    lambda c: st.lists(c, max_size=4) | st.dictionaries(st.text(max_size=5), c, max_size=3),
    max_leaves=10,
)


def _paths(obj, prefix=()):
    """Every (container, key) location in a JSON value."""
    out = []
    if isinstance(obj, dict):
        for k, v in obj.items():
            out.append(prefix + (k,))
            out += _paths(v, prefix + (k,))
    elif isinstance(obj, list):
        for i, v in enumerate(obj):
            out.append(prefix + (i,))
            out += _paths(v, prefix + (i,))
    return out


def _set(obj, path, value):
    for k in path[:-1]:
        obj = obj[k]
    obj[path[-1]] = value


JUNK = st.text(alphabet=st.sampled_from(list(',;\n"{}[]:-.eE0123456789 xNa\t')), max_size=12)
#: A few edits of a text: (operation, start, length, junk). Positions are drawn from a fixed
#: range and taken modulo the text's length, so that what is drawn never depends on the
#: text (hypothesis replays examples and needs the same draws each time).
text_edits = st.lists(
    st.tuples(
        st.sampled_from(["delete", "insert", "replace", "duplicate", "truncate"]),
        st.integers(0, 10**6),
        st.integers(0, 40),
        JUNK,
    ),
    min_size=1,
    max_size=3,
)


def mutate_text(text: str, edits) -> str:
    """Apply `text_edits` to ``text``."""
    for op, start, length, junk in edits:
        n = len(text)
        i = start % (n + 1)
        j = min(n, i + length)
        if op == "delete":
            text = text[:i] + text[j:]
        elif op == "insert":
            text = text[:i] + junk + text[i:]
        elif op == "replace":
            text = text[:i] + junk + text[j:]
        elif op == "duplicate":
            text = text[:j] + text[i:j] + text[j:]
        else:
            text = text[:i]
    return text


# ================================================================ calibration
CALIB = rig_to_dict(locust_rig(distortion=True))
CALIB_PATHS = _paths(CALIB)
# Mostly the camera parameters: that is where a wrong value does harm.
CAMERA_PATHS = [p for p in CALIB_PATHS if p[0] == "cameras" and len(p) >= 3]
calib_paths = st.one_of(
    st.sampled_from(CAMERA_PATHS), st.sampled_from(CAMERA_PATHS), st.sampled_from(CALIB_PATHS)
)
CALIB_TEXT = json.dumps(CALIB, indent=1)
X_TEST = np.array([[0.0, -30.0, 0.0], [5.0, -25.0, 3.0]])


def _check_rig(rig) -> None:
    uv = rig.project(X_TEST)
    assert uv.shape == (rig.n_cameras, 2, 2)
    for cam in rig.cameras:
        assert np.all(np.isfinite(cam.P)) and 1 <= cam.width <= 100_000


@FUZZ
@given(st.lists(st.tuples(calib_paths, json_values), min_size=1, max_size=3))
def test_fuzzed_calibration_fields(edits):
    d = copy.deepcopy(CALIB)
    for path, value in edits:
        try:
            _set(d, path, value)
        except (KeyError, IndexError, TypeError):
            continue  # an earlier edit removed the container
    try:
        text = json.dumps(d)
    except (ValueError, OverflowError):
        return
    try:
        rig = loads(text, source="fuzz.json")
    except InputError:
        return
    _check_rig(rig)


@FUZZ
@given(text_edits)
def test_fuzzed_calibration_text(edits):
    text = mutate_text(CALIB_TEXT, edits)
    try:
        rig = loads(text, source="fuzz.json")
    except InputError:
        return
    _check_rig(rig)


# ======================================================================= DLT
@pytest.fixture(scope="module")
def dlt_text(tmp_path_factory) -> str:
    p = tmp_path_factory.mktemp("dlt") / "dlt.csv"
    save_dlt_coefficients(locust_rig(), p)
    return p.read_text()


SIZES = [c.image_size for c in locust_rig().cameras]


@FUZZ
@given(edits=text_edits, n=st.integers(1, 5))
def test_fuzzed_dlt_csv(tmp_path, dlt_text, edits, n):
    p = tmp_path / "dlt.csv"
    p.write_text(mutate_text(dlt_text, edits))
    try:
        imp = load_dlt_rig(p, (SIZES * 2)[:n])
    except InputError:
        return
    _check_rig(imp.rig)
    assert np.all(np.isfinite(imp.model_error_px))


# ===================================================================== DLTdv
@pytest.fixture(scope="module")
def dltdv_texts(tmp_path_factory) -> tuple[str, str]:
    d = tmp_path_factory.mktemp("dltdv")
    rng = np.random.default_rng(8)
    xy = rng.uniform(0, 1000, (2, 6, 3, 2))
    xy[0, 2, 1] = np.nan
    write_xypts(d / "t_xypts.csv", xy)
    write_offsets(d / "t_offsets.csv", [0, 2], 6)
    return (d / "t_xypts.csv").read_text(), (d / "t_offsets.csv").read_text()


@FUZZ
@given(
    xy_edits=text_edits, off_edits=text_edits, origin=st.sampled_from(["upper-left", "lower-left"])
)
def test_fuzzed_dltdv_csv(tmp_path, dltdv_texts, xy_edits, off_edits, origin):
    xy_text, off_text = dltdv_texts
    p = tmp_path / "t_xypts.csv"
    p.write_text(mutate_text(xy_text, xy_edits))
    try:
        pts = read_xypts(p, origin=origin, image_heights=[512, 1024])
    except InputError:
        pass
    else:
        assert pts.xy.ndim == 4 and pts.xy.shape[-1] == 2 and len(pts.labels) == pts.xy.shape[2]
        seen = np.isfinite(pts.xy).all(-1)
        assert np.all(np.abs(pts.xy[seen]) <= 1e7)
        if pts.xy.shape[0] == 2:  # it also imports into a session of as many cameras
            s = Session(2, max(1, pts.xy.shape[1]))
            from wingdigitizer.io.dltdv import import_xypts

            try:
                import_xypts(s, p, image_heights=[512, 1024], origin="lower-left", offsets=False)
            except InputError:
                pass
    q = tmp_path / "t_offsets.csv"
    q.write_text(mutate_text(off_text, off_edits))
    try:
        off = read_offsets(q)
    except InputError:
        return
    assert off.dtype == np.int64 and np.all(np.abs(off) <= 10**9)


# ==================================================================== project
class _Blob(tuple):
    """(file bytes, places): a short repr for hypothesis's reports."""

    def __repr__(self) -> str:
        return f"<project file of {len(self[0])} bytes, {len(self[1])} fields>"


@pytest.fixture(scope="module")
def project_bytes(tmp_path_factory) -> tuple[bytes, list[tuple[str, str | None]]]:
    d = tmp_path_factory.mktemp("proj")
    s = Session.from_rig(locust_rig(), 4, points=["a", "b", "c"])
    rng = np.random.default_rng(5)
    for _ in range(12):
        s.place(
            int(rng.integers(3)),
            int(rng.integers(4)),
            int(rng.integers(4)),
            tuple(rng.uniform(0, 500, 2)),
        )
    s.place(0, 0, 0, (10.0, 10.0))
    s.accept(0, 0, 0)
    s.reconstruct_all()
    s.update_view_state(gui={"current_frame": 1, "views": []})
    p = d / "p.wdproj"
    save_project(s, p)
    close_project(s)
    places: list[tuple[str, str | None]] = []
    with h5py.File(p, "r") as h:

        def visit(name, obj):
            places.append((name, None))  # the object itself (datasets: replace the data)
            places.extend((name, a) for a in obj.attrs)

        places.extend(("/", a) for a in h.attrs)
        h.visititems(visit)
    return _Blob((p.read_bytes(), places))


h5_values = st.one_of(
    json_scalars.filter(lambda v: v is not None and not (isinstance(v, int) and abs(v) > 2**62)),
    st.builds(
        lambda n, v: np.full(n, v), st.integers(0, 5), st.sampled_from([0, -1, 200, 1e300, np.nan])
    ),
    st.builds(
        lambda a: np.array(a, dtype=object).astype(str), st.lists(st.text(max_size=4), max_size=4)
    ),
    st.sampled_from(["[1]", "{}", "[" * 5000, '{"gui": [1]}', "abc"]),
)


def _check_session(s: Session, folder: Path) -> None:
    assert s.xy.shape == (s.n_cameras, s.n_frames, s.n_points, 2)
    s.snapshot()
    s.outliers(compute=False)
    out = save_project(s, folder / "again.wdproj")
    close_project(s)
    t = load_project(out)
    close_project(t)
    assert t.n_observations() == s.n_observations()


def _fresh() -> tempfile.TemporaryDirectory:
    """A folder per example: hypothesis replays examples, and each must start alike."""
    return tempfile.TemporaryDirectory(prefix="wd-fuzz-")


field_edits = st.lists(
    st.tuples(st.integers(0, 10**6), h5_values, st.booleans()), min_size=1, max_size=2
)


@settings(FUZZ, max_examples=60)
@given(edits=field_edits)
def test_fuzzed_project_fields(project_bytes, edits):
    with _fresh() as d:
        _project_fields(Path(d), project_bytes, edits)


def _project_fields(tmp_path, project_bytes, edits):
    blob, places = project_bytes
    p = tmp_path / "f.wdproj"
    p.write_bytes(blob)
    with h5py.File(p, "r+") as h:
        for k, value, remove_group in edits:
            name, attr = places[k % len(places)]
            try:
                if attr is None:
                    if name in h and isinstance(h[name], h5py.Dataset):
                        del h[name]
                        h.create_dataset(name, data=value)
                    elif name in h and remove_group:
                        del h[name]  # a missing group
                else:
                    obj = h[name] if name in h else None
                    if obj is not None:
                        obj.attrs[attr] = value
            except (TypeError, ValueError, KeyError, OSError):
                continue  # a value h5py cannot store: not a file anyone could meet
    try:
        s = load_project(p)
    except InputError:
        return
    _check_session(s, tmp_path)


byte_edits = st.lists(
    st.tuples(st.integers(0, 2**31), st.binary(min_size=1, max_size=16)), min_size=1, max_size=4
)


@settings(FUZZ, max_examples=40)
@given(edits=byte_edits, cut=st.one_of(st.none(), st.integers(0, 2**31)))
def test_fuzzed_project_bytes(project_bytes, edits, cut):
    with _fresh() as d:
        _project_bytes(Path(d), project_bytes, edits, cut)


def _project_bytes(tmp_path, project_bytes, edits, cut):
    blob, _ = project_bytes
    b = bytearray(blob)
    for pos, chunk in edits:
        i = pos % len(b)
        b[i : i + len(chunk)] = chunk
    if cut is not None:
        b = b[: cut % (len(b) + 1)]
    p = tmp_path / "b.wdproj"
    p.write_bytes(bytes(b))
    try:
        s = load_project(p)
    except InputError:
        return
    _check_session(s, tmp_path)
