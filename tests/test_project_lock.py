"""One writer per project (issue 8, item 1): two real processes, the lock file, stale locks.

A child process opens a project for writing and keeps editing and saving it;
this (the test's) process is the second opener. It must be refused with the
child's host and pid, may open read-only, must not be able to write over the
child's file, and after the child ends every one of the child's edits must be
in the file. A SIGKILLed holder leaves a stale lock that the next opener takes
over.
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import textwrap
from pathlib import Path

import pytest

from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.io import lock as lock_mod
from wingdigitizer.io.autosave import Autosaver
from wingdigitizer.io.lock import ProjectLock, ProjectLocked, holder_of, lock_path
from wingdigitizer.io.project import close_project, load_project, save_project

ROOT = Path(__file__).parents[1]

HOLDER = textwrap.dedent(
    """
    import sys
    from wingdigitizer.io.project import load_project, save_project

    s = load_project(sys.argv[1])           # takes the lock
    print("open", flush=True)
    for line in sys.stdin:                  # one edit per line from the test, saved at once
        cmd = line.split()
        if cmd[0] == "edit":
            k = int(cmd[1])
            s.place("a", k % 2, k, (float(k), k + 0.5))
            save_project(s, s.path)
            print("saved", k, flush=True)
        elif cmd[0] == "quit":
            break
    """
)


def _new_project(path: Path, n_frames: int = 40) -> None:
    s = Session(2, n_frames, points=["a"])
    save_project(s, path)
    close_project(s)


def _start_holder(path: Path) -> subprocess.Popen:
    proc = subprocess.Popen(
        [sys.executable, "-c", HOLDER, str(path)],
        stdin=subprocess.PIPE,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        cwd=ROOT,
    )
    line = proc.stdout.readline()
    assert line.strip() == "open", proc.stderr.read()
    return proc


def _edit(proc: subprocess.Popen, k: int) -> None:
    proc.stdin.write(f"edit {k}\n")
    proc.stdin.flush()
    assert proc.stdout.readline().split() == ["saved", str(k)]


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX processes")
def test_second_process_is_refused_or_read_only_and_no_edit_is_lost(tmp_path):
    p = tmp_path / "shared.wdproj"
    _new_project(p)
    proc = _start_holder(p)
    try:
        _edit(proc, 0)
        # The second opener is told who holds the project.
        with pytest.raises(ProjectLocked) as info:
            load_project(p)
        msg = str(info.value)
        assert f"process {proc.pid} on {socket.gethostname()}" in msg and "read-only" in msg
        assert info.value.holder.pid == proc.pid
        # Read-only: it sees the holder's saved edit, and cannot write over the file.
        ro = load_project(p, read_only=True)
        assert ro.read_only and ro.observation("a", 0, 0).xy == (0.0, 0.5)
        ro.place("a", 1, 30, (9.0, 9.0))  # edits in memory are the reader's business ...
        with pytest.raises(InputError, match="read-only"):
            save_project(ro, p)  # ... but never reach the holder's file
        with pytest.raises(InputError, match="read-only"):
            Autosaver(ro, p, 0.01)
        # Nor can any other session or snapshot of this process.
        other = Session(2, 40, points=["a"])
        with pytest.raises(ProjectLocked):
            save_project(other, p)
        with pytest.raises(ProjectLocked):
            save_project(other.snapshot(), p)
        for k in range(1, 6):  # the holder keeps working meanwhile
            _edit(proc, k)
        # A copy under another name is allowed (and is then the reader's own project).
        save_project(ro, tmp_path / "copy.wdproj")
        assert not ro.read_only and ro.path == str(tmp_path / "copy.wdproj")
        save_project(ro, ro.path)
        close_project(ro)
        proc.stdin.write("quit\n")
        proc.stdin.flush()
        assert proc.wait(30) == 0, proc.stderr.read()
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stdout.close()
        proc.stderr.close()
        proc.stdin.close()
    # The holder is gone: the lock was released (file removed), and every edit is there.
    assert not lock_path(p).exists()
    s = load_project(p)
    assert [s.observation("a", k % 2, k).xy for k in range(6)] == [
        (float(k), k + 0.5) for k in range(6)
    ]
    assert s.observation("a", 1, 30).xy is None  # the reader's in-memory edit never landed
    close_project(s)


@pytest.mark.skipif(not hasattr(signal, "SIGKILL"), reason="needs POSIX SIGKILL")
def test_a_killed_holders_stale_lock_is_taken_over(tmp_path):
    p = tmp_path / "crash.wdproj"
    _new_project(p)
    proc = _start_holder(p)
    _edit(proc, 3)
    os.kill(proc.pid, signal.SIGKILL)
    proc.wait()
    for f in (proc.stdout, proc.stderr, proc.stdin):
        f.close()
    assert lock_path(p).exists() and holder_of(p).pid == proc.pid  # left behind by the crash
    s = load_project(p)  # not refused: the OS dropped the dead process's lock
    assert s.observation("a", 1, 3).xy == (3.0, 3.5)
    assert holder_of(p).pid == os.getpid()
    close_project(s)
    assert not lock_path(p).exists()


def test_symlinks_to_one_project_share_one_lock(tmp_path):
    p = tmp_path / "real.wdproj"
    _new_project(p)
    link = tmp_path / "link.wdproj"
    link.symlink_to(p)
    s = load_project(link)
    assert lock_path(link) == lock_path(p) and lock_path(p).exists()
    close_project(s)
    assert not lock_path(p).exists()


def test_lock_file_content_and_release(tmp_path):
    p = tmp_path / "a.wdproj"
    _new_project(p)
    lk = ProjectLock.acquire(p)
    info = json.loads(lock_path(p).read_text())
    assert info["pid"] == os.getpid() and info["host"] == socket.gethostname() and info["time"]
    lk2 = ProjectLock.acquire(p)  # this process again: shared
    lk.release()
    lk.release()  # idempotent: does not drop lk2's share
    assert lock_path(p).exists()
    lk2.release()
    assert not lock_path(p).exists()


def test_exclusive_file_fallback_detects_stale_and_live_holders(tmp_path, monkeypatch):
    """Where the file system has no OS locks: O_EXCL lock file, stale if its pid is dead."""

    def no_locks(fd):
        raise OSError(38, "Function not implemented")

    monkeypatch.setattr(lock_mod, "_os_lock", no_locks)
    p = tmp_path / "nfs.wdproj"
    _new_project(p)
    # A dead process's lock (a pid that cannot exist on Linux: above pid_max).
    dead = {"host": socket.gethostname(), "pid": 2**22 + 12345, "time": "then"}
    lock_path(p).write_text(json.dumps(dead))
    lk = ProjectLock.acquire(p)
    assert lk.mode == "exclusive-file" and holder_of(p).pid == os.getpid()
    lk.release()
    assert not lock_path(p).exists()
    # A live process's lock (the parent of this test process) is respected.
    live = {"host": socket.gethostname(), "pid": os.getppid(), "time": "now"}
    lock_path(p).write_text(json.dumps(live))
    with pytest.raises(ProjectLocked, match=f"process {os.getppid()}"):
        ProjectLock.acquire(p)
    # So is another host's (which this host cannot check).
    lock_path(p).write_text(json.dumps({"host": "elsewhere", "pid": 1}))
    with pytest.raises(ProjectLocked, match="on elsewhere"):
        load_project(p)
    assert load_project(p, read_only=True).read_only


def test_save_as_moves_the_lock_to_the_new_file(tmp_path):
    a, b = tmp_path / "a.wdproj", tmp_path / "b.wdproj"
    s = Session(1, 2, points=["x"])
    save_project(s, a)
    assert lock_path(a).exists()
    save_project(s, b)
    assert lock_path(b).exists() and not lock_path(a).exists()
    close_project(s)
    assert not lock_path(b).exists()


@pytest.mark.skipif(not hasattr(os, "fork"), reason="needs fork")
def test_a_forked_child_does_not_hold_its_parents_lock(tmp_path):
    p = tmp_path / "f.wdproj"
    _new_project(p)
    s = load_project(p)
    pid = os.fork()
    if pid == 0:  # the child: it must not think it holds the project, nor free it
        code = 0 if not lock_mod.held_here(p) else 1
        try:
            load_project(p)
            code = 2  # it was not refused
        except ProjectLocked:
            pass
        os._exit(code)
    _, status = os.waitpid(pid, 0)
    assert os.waitstatus_to_exitcode(status) == 0
    assert lock_path(p).exists() and holder_of(p).pid == os.getpid()
    close_project(s)
