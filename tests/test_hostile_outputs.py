"""Hostile outputs (issue 19, data losses): no command replaces a file of another kind.

Every command's output onto an existing project (or another foreign file) is refused with
one ``error:`` line, the file byte-identical, unless ``--force``; a project is replaced
only by a save of the same project. Writes go through `wingdigitizer.io.atomic.replacing`
(mode from the umask, a symlink's target replaced and the link kept); the lock never
follows a symlink; names of 255 bytes work; read-only commands take no lock.
"""

from __future__ import annotations

import os
import stat
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
from hostile_helpers import one_error_line, tiny_project

from wingdigitizer.cli import main
from wingdigitizer.errors import InputError
from wingdigitizer.io.atomic import check_replaceable, file_kind, replacing
from wingdigitizer.io.calibration import save_calibration
from wingdigitizer.io.dlt import save_dlt_coefficients
from wingdigitizer.io.lock import lock_path
from wingdigitizer.io.project import close_project, load_project, save_project
from wingdigitizer.synthetic import locust_rig

ROOT = Path(__file__).parents[1]
SIZES = ["1024x1024", "1280x512", "1024x1024", "1280x512"]


@pytest.fixture
def victim(tmp_path) -> Path:
    """An existing project full of work: the file every bad output would destroy."""
    return tiny_project(tmp_path, "victim.wdproj")


@pytest.fixture
def files(tmp_path):
    calib = save_calibration(locust_rig(), tmp_path / "c.json")
    dlt = tmp_path / "dlt.csv"
    save_dlt_coefficients(locust_rig(), dlt)
    toml = tmp_path / "calibration.toml"
    assert main(["export-calibration", str(calib), "-o", str(toml)]) == 0
    table = tmp_path / "pts.csv"
    table.write_text("camera,instant,row,col,x,y\nc1,i1,0,0,1,1\n")
    clicks = tmp_path / "clicks.csv"
    clicks.write_text("camera,frame,point,x,y\nc1,0,o1,30,30\n")
    other = tiny_project(tmp_path, "other.wdproj")
    xypts = tmp_path / "x_xypts.csv"
    xypts.write_text("pt1_cam1_X,pt1_cam1_Y,pt1_cam2_X,pt1_cam2_Y\n30,30,30,30\n")
    return {
        "calib": calib,
        "dlt": dlt,
        "toml": toml,
        "table": table,
        "clicks": clicks,
        "other": other,
        "xypts": xypts,
        "dir": tmp_path,
    }


def _commands(f: dict, out: Path) -> dict[str, list[str]]:
    o = str(out)
    sizes = sum((["--image-size", s] for s in SIZES), [])
    return {
        "analyze -o": ["analyze", str(f["other"]), "--wing", "locust_hindwing", "-o", o],
        "analyze --csv": [
            "analyze",
            str(f["other"]),
            "--wing",
            "locust_hindwing",
            "-o",
            str(f["dir"] / "r.h5"),
            "--csv",
            o,
        ],
        "calibrate -o": [
            "calibrate",
            "--points",
            str(f["table"]),
            "--image-size",
            "100x100",
            "--pitch",
            "1",
            "-o",
            o,
        ],
        "match-outline -o": [
            "match-outline",
            str(f["other"]),
            "--clicks",
            str(f["clicks"]),
            "-o",
            o,
        ],
        "export-dlt -o": ["export-dlt", str(f["calib"]), "-o", o],
        "import-dlt -o": ["import-dlt", str(f["dlt"]), "-o", o, *sizes],
        "import-calibration -o": ["import-calibration", str(f["toml"]), "-o", o],
        "export-calibration -o": ["export-calibration", str(f["calib"]), "-o", o],
        "fit-template -o": [
            "fit-template",
            str(f["other"]),
            "--template",
            "locust_hindwing",
            "-o",
            o,
        ],
        "demo --screenshot": ["demo", "--screenshot", o],
        "gui --screenshot": ["gui", str(f["other"]), "--screenshot", o],
        "new-project -o": ["new-project", "--camera", f"c1={f['dir'] / 'cam1'}", "-o", o],
        "track -o": ["track", str(f["other"]), "--predictive", "-q", "-o", o],
        "import-points -o": ["import-points", str(f["other"]), str(f["xypts"]), "-o", o],
        "import-dvproject -o": ["import-dvproject", str(f["dir"] / "none_dvProject.mat"), "-o", o],
        "import-easywand -o": ["import-easywand", str(f["dir"] / "none_easyWandData.mat"), "-o", o],
    }


COMMANDS = list(
    _commands(
        {
            k: Path("x")
            for k in ("other", "dir", "table", "clicks", "calib", "dlt", "toml", "xypts")
        },
        Path("o"),
    )
)


@pytest.mark.parametrize("command", COMMANDS)
def test_no_output_replaces_an_existing_project(files, victim, tmp_path, capsys, command):
    """On the old code each of these destroyed the project, exit 0 (or left 0 bytes)."""
    out = victim
    if command == "export-calibration -o":  # the format follows the ending: a .toml
        out = tmp_path / "victim.toml"
        out.write_bytes(victim.read_bytes())
    before = out.read_bytes()
    args = _commands(files, out)[command]
    assert main(args) == 2
    line = one_error_line(capsys)
    assert str(out) in line and "--force" in line, line
    assert out.read_bytes() == before
    if out.suffix == ".wdproj":
        s = load_project(out)
        assert s.n_observations() == 2
        close_project(s)


def test_force_replaces_and_the_rule_is_per_kind(files, victim, tmp_path, capsys):
    assert main(["export-dlt", str(files["calib"]), "-o", str(victim), "--force"]) == 0
    assert file_kind(victim) == "text"
    capsys.readouterr()
    # A calibration replaces a calibration, a CSV a CSV: re-running a command is no error.
    for _ in range(2):
        assert main(["export-dlt", str(files["calib"]), "-o", str(tmp_path / "d.csv")]) == 0
        assert (
            main(
                [
                    "import-dlt",
                    str(files["dlt"]),
                    "-o",
                    str(tmp_path / "k.json"),
                    *sum((["--image-size", s] for s in SIZES), []),
                ]
            )
            == 0
        )
    # ... but a calibration never replaces a DLT table (nor the other way round).
    assert (
        main(
            [
                "import-dlt",
                str(files["dlt"]),
                "-o",
                str(tmp_path / "d.csv"),
                *sum((["--image-size", s] for s in SIZES), []),
            ]
        )
        == 2
    )
    assert "a text file" in one_error_line(capsys)
    assert main(["export-dlt", str(files["calib"]), "-o", str(tmp_path / "k.json")]) == 2
    assert "a wingdigitizer calibration file" in one_error_line(capsys)


def test_a_project_output_onto_another_project_needs_force(files, tmp_path, capsys):
    other, target = files["other"], tiny_project(tmp_path, "target.wdproj")
    args = ["track", str(other), "--predictive", "-q", "-o", str(target)]
    assert main(args) == 2
    assert "another wingdigitizer project" in one_error_line(capsys)
    assert main([*args, "--force"]) == 0
    # the same project in place is its own save: no --force needed
    assert main(["track", str(other), "--predictive", "-q", "-o", str(other)]) == 0


def test_library_writers_refuse_a_project(victim):
    from wingdigitizer.io.dltdv import write_xyzpts

    before = victim.read_bytes()
    with pytest.raises(InputError, match="a wingdigitizer project"):
        save_calibration(locust_rig(), victim)
    with pytest.raises(InputError, match="a wingdigitizer project"):
        save_dlt_coefficients(locust_rig(), victim)
    with pytest.raises(InputError, match="a wingdigitizer project"):
        write_xyzpts(victim, np.zeros((2, 1, 3)))
    assert victim.read_bytes() == before


def _umask() -> int:
    m = os.umask(0o022)
    os.umask(m)
    return m


@pytest.mark.skipif(os.name != "posix", reason="permission bits and symlinks")
def test_results_and_fit_files_mode_and_symlinks(tmp_path):
    """results.h5, fit.npz and meshes were mkstemp's 0600, and replaced a link by a file."""
    import h5py

    from wingdigitizer.analysis import export
    from wingdigitizer.cli.fit_template import _write_bytes_atomic

    want = 0o666 & ~_umask()
    real = tmp_path / "real"
    real.mkdir()
    for name, write in [
        ("out.h5", lambda p: _h5(export, p, h5py)),
        ("fit.npz", lambda p: _write_bytes_atomic(p, b"PK\x03\x04" + b"\0" * 20)),
        ("m.vtk", lambda p: _mesh(export, p)),
    ]:
        write(tmp_path / name)
        assert stat.S_IMODE((tmp_path / name).stat().st_mode) == want, name
        target = real / name
        link = tmp_path / f"link-{name}"
        link.symlink_to(target)
        write(link)
        write(link)  # the second time over the (now existing) target of its own kind
        assert link.is_symlink() and target.is_file(), name
        assert stat.S_IMODE(target.stat().st_mode) == want, name
    assert sorted(p.name for p in real.iterdir()) == ["fit.npz", "m.vtk", "out.h5"]


def _h5(export, p, h5py):
    with (
        export._replacing(Path(p), ".h5", "results", "results file") as tmp,
        h5py.File(tmp, "w") as h,
    ):
        h.attrs["format"] = export.FORMAT_NAME


def _mesh(export, p):
    with export._replacing(Path(p), ".vtk", "mesh", "mesh file") as tmp:
        Path(tmp).write_text("# vtk DataFile Version 4.2\n")


@pytest.mark.skipif(os.name != "posix", reason="symlinks")
def test_the_lock_never_follows_a_symlink(tmp_path):
    p = tiny_project(tmp_path)
    victim = tmp_path / "precious.txt"
    victim.write_text("precious")
    lock_path(p).symlink_to(victim)
    with pytest.raises(InputError, match="symbolic link"):
        load_project(p)
    assert victim.read_text() == "precious"
    s = load_project(p, read_only=True)  # looking needs no lock
    assert s.n_observations() == 2


def test_a_255_byte_project_name(tmp_path):
    name = "p" * (255 - len(".wdproj")) + ".wdproj"
    p = tiny_project(tmp_path, name)
    s = load_project(p)  # takes the lock: the lock's name is shortened, found again
    assert lock_path(p).exists() and len(lock_path(p).name.encode()) <= 255
    s.place("a", 0, 1, (31.0, 30.0))
    save_project(s, p)  # the temporary file's name too
    close_project(s)
    assert not lock_path(p).exists()
    assert sorted(x.name for x in tmp_path.iterdir() if x.name.startswith(".")) == []
    assert load_project(p, read_only=True).n_observations() == 3


def test_check_replaceable_kinds(tmp_path):
    t = tmp_path / "t.csv"
    t.write_text("a,b\n1,2\n")
    check_replaceable(t, "text")
    for kind in ("calibration", "results", "png", "project", "npz"):
        with pytest.raises(InputError, match="a text file"):
            check_replaceable(t, kind)
    e = tmp_path / "empty.json"
    e.write_bytes(b"")
    check_replaceable(e, "calibration")  # nothing to lose
    check_replaceable(tmp_path / "missing.h5", "results")


HOLDER = textwrap.dedent("""
    import sys, time
    from wingdigitizer.io.project import load_project
    s = load_project(sys.argv[1])
    print("open", flush=True)
    sys.stdin.readline()
""")


@pytest.fixture
def held(tmp_path):
    """A project held open for writing by another process (as a window would)."""
    p = tiny_project(tmp_path, "held.wdproj")
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(p)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        text=True,
        env=env,
    )
    assert proc.stdout.readline().strip() == "open"
    yield p
    proc.communicate("quit\n", timeout=30)


def test_track_elsewhere_reads_a_project_open_in_another_process(held, tmp_path, capsys):
    """Fault 6: refused (the window had it open) with a hint at an option track lacks."""
    out = tmp_path / "tracked.wdproj"
    assert main(["track", str(held), "--predictive", "-q", "-o", str(out)]) == 0
    s = load_project(out, read_only=True)
    assert s.n_observations() > 2
    # in place it is refused, and the message suggests what track really offers
    capsys.readouterr()
    assert main(["track", str(held), "--predictive", "-q"]) == 2
    line = one_error_line(capsys)
    assert "-o OTHER.wdproj" in line and "read-only" not in line, line


@pytest.mark.parametrize("command", ["fit-template", "match-outline", "analyze"])
def test_read_only_commands_take_no_lock(held, files, tmp_path, capsys, command):
    args = {
        "fit-template": [
            "fit-template",
            str(held),
            "--template",
            "locust_hindwing",
            "-o",
            str(tmp_path / "f.npz"),
        ],
        "match-outline": [
            "match-outline",
            str(held),
            "--clicks",
            str(files["clicks"]),
            "-o",
            str(tmp_path / "m.csv"),
        ],
        "analyze": [
            "analyze",
            str(held),
            "--wing",
            "locust_hindwing",
            "-o",
            str(tmp_path / "r.h5"),
        ],
    }[command]
    main(args)  # the tiny project has no calibration: a clear error later, not the lock
    err = capsys.readouterr().err
    assert "already open for writing" not in err and "Traceback" not in err, err


@pytest.mark.gui
@pytest.mark.slow
def test_gui_screenshot_of_a_project_open_elsewhere(held, tmp_path, capsys):
    """``gui P --screenshot`` only looks: it opened P for writing and was refused."""
    png = tmp_path / "shot.png"
    assert main(["gui", str(held), "--screenshot", str(png)]) == 0
    assert file_kind(png) == "png"
    assert "already open" not in capsys.readouterr().err


@pytest.mark.skipif(not hasattr(os, "mkfifo"), reason="named pipes")
def test_a_device_or_pipe_is_never_replaced(files, tmp_path, capsys):
    """``-o /dev/null`` as root replaced the device node with a regular file."""
    fifo = tmp_path / "pipe.csv"
    os.mkfifo(fifo)
    assert main(["export-dlt", str(files["calib"]), "-o", str(fifo)]) == 2
    assert "not a regular file" in one_error_line(capsys)
    assert stat.S_ISFIFO(fifo.stat().st_mode)
    with pytest.raises(InputError, match="not a regular file"), replacing(fifo):
        pass


@pytest.mark.skipif(os.name != "posix", reason="symlinks")
def test_a_project_that_cannot_be_locked_is_tracked_elsewhere(tmp_path, capsys):
    """A lock that cannot be made (here a symlink in its place; a read-only mount alike):
    in place is refused with the option track has; -o elsewhere only reads the project."""
    p = tiny_project(tmp_path)
    lock_path(p).symlink_to(tmp_path / "elsewhere")
    assert main(["track", str(p), "--predictive", "-q"]) == 2
    line = one_error_line(capsys)
    assert "-o OTHER.wdproj" in line and "read-only" not in line, line
    assert main(["track", str(p), "--predictive", "-q", "-o", str(tmp_path / "t.wdproj")]) == 0
