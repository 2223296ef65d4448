"""One writer per project: a lock file beside the project saying who has it open.

Opening a project for writing takes ``<project>.lock`` (beside the real file,
symlinks followed, so two links to one project share one lock). The file holds
JSON ``{"host", "pid", "user", "time", "software"}`` of the holder, which is
what a second opener is told.

How the lock is held:

- Where the OS supports it (POSIX ``flock``; Windows ``msvcrt.locking``) the
  lock file is kept open with an OS lock on it. The OS drops that lock when the
  process ends in any way (a crash, SIGKILL, a power cut), so a stale lock
  file of a crashed process is simply taken over.
- Where it does not (some network file systems), the lock file is created
  exclusively (``O_EXCL``) and is stale when its holder is a process on this
  host that no longer exists; a lock of another host is never broken
  automatically (`break_lock` removes it on the user's word).

A `ProjectLock` is released by `ProjectLock.release` (removes the file), at
interpreter exit, or by the OS when the process dies. Locks are per process:
opening the same project twice in one process shares the lock (reference
counted), which is what two windows of one script need not do but may.

What this module deliberately does not do: wait for a lock (a second opener
is told at once), or lock anything but project files.
"""

from __future__ import annotations

import atexit
import contextlib
import errno
import getpass
import json
import os
import socket
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

from wingdigitizer.errors import InputError
from wingdigitizer.io.atomic import fitting_name, real_target

__all__ = [
    "LockHolder",
    "LockUnavailable",
    "ProjectLock",
    "ProjectLocked",
    "break_lock",
    "holder_of",
    "lock_path",
    "try_exclusive_lock",
    "with_alternative",
]

LOCK_SUFFIX = ".lock"
_WIN_LOCK_OFFSET = 1 << 16
#: Never follow a symlink put where the lock file goes (it would write the link's target).
_NOFOLLOW = getattr(os, "O_NOFOLLOW", 0)


@dataclass(frozen=True)
class LockHolder:
    """Who holds a project lock (as written in the lock file)."""

    host: str
    pid: int
    user: str = ""
    time: str = ""

    def describe(self) -> str:
        who = f"process {self.pid} on {self.host}"
        if self.user:
            who += f" (user {self.user})"
        if self.time:
            who += f", since {self.time}"
        return who


class ProjectLocked(InputError):
    """The project is open for writing in another process; ``holder`` says which."""

    def __init__(self, path: Path, holder: LockHolder | None, hint: str | None = None) -> None:
        self.holder = holder
        self.project = path
        who = holder.describe() if holder is not None else "another process"
        self.who = who
        hint = "Close it there, or open it read-only" if hint is None else hint
        super().__init__(f"this project is already open for writing by {who}. {hint}", path=path)

    def with_hint(self, hint: str) -> ProjectLocked:
        """The same refusal, ending in ``hint`` (what the caller can do instead)."""
        return ProjectLocked(self.project, self.holder, hint)


class LockUnavailable(InputError):
    """The lock file cannot be made (a read-only folder, a symlink in its place): the project
    can only be opened read-only. ``problem`` is the reason, without the advice."""

    def __init__(
        self, problem: str, *, path: object, hint: str = "open the project read-only"
    ) -> None:
        self.problem, self.project = problem, path
        super().__init__(f"{problem}; {hint}", path=path)

    def with_hint(self, hint: str) -> LockUnavailable:
        """The same refusal, ending in ``hint`` (what the caller can do instead)."""
        return LockUnavailable(self.problem, path=self.project, hint=hint)


def with_alternative(exc: ProjectLocked | LockUnavailable, alternative: str) -> InputError:
    """The refusal ``exc``, ending in what a command can do instead (only options it has).

    ``alternative`` is a clause such as "track into another project with -o OTHER.wdproj".
    """
    if isinstance(exc, ProjectLocked):
        return exc.with_hint(f"Close it there, or {alternative}")
    return exc.with_hint(alternative)


def lock_path(project: str | os.PathLike) -> Path:
    """The lock file of a project: ``<real project path>.lock``."""
    t = real_target(project)
    return t.with_name(fitting_name(t.name, len(LOCK_SUFFIX)) + LOCK_SUFFIX)


def _refuse_link(lp: Path, real: Path) -> None:
    if lp.is_symlink():
        raise LockUnavailable(
            f"the lock file {lp.name} is a symbolic link (a lock file is never "
            "written through a link)",
            path=real,
            hint="remove the link, or open the project read-only",
        )


def _this_holder() -> LockHolder:
    try:
        user = getpass.getuser()
    except Exception:  # no user name (containers): not worth failing over
        user = ""
    return LockHolder(socket.gethostname(), os.getpid(), user, time.strftime("%Y-%m-%d %H:%M:%S%z"))


def _parse_holder(text: str) -> LockHolder | None:
    try:
        d = json.loads(text)
        return LockHolder(
            str(d["host"]), int(d["pid"]), str(d.get("user", "")), str(d.get("time", ""))
        )
    except (ValueError, TypeError, KeyError, RecursionError):
        return None


def holder_of(project: str | os.PathLike) -> LockHolder | None:
    """The holder written in a project's lock file, or None (no file, or unreadable)."""
    lp = lock_path(project)
    try:
        fd = os.open(lp, os.O_RDONLY | _NOFOLLOW)
    except OSError:
        return None
    try:
        text = _read_fd(fd)
    finally:
        os.close(fd)
    return _parse_holder(text)


def _pid_alive(pid: int) -> bool:
    if pid <= 0:
        return False
    if sys.platform == "win32":  # os.kill(pid, 0) would send CTRL_C_EVENT on Windows
        import ctypes

        h = ctypes.windll.kernel32.OpenProcess(0x1000, False, pid)  # QUERY_LIMITED_INFORMATION
        if not h:
            return False
        code = ctypes.c_ulong()
        ctypes.windll.kernel32.GetExitCodeProcess(h, ctypes.byref(code))
        ctypes.windll.kernel32.CloseHandle(h)
        return code.value == 259  # STILL_ACTIVE
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except OSError:  # exists, owned by someone else
        return True
    return True


def _os_lock(fd: int) -> bool:
    """Try an exclusive non-blocking OS lock; True got it, False held elsewhere.

    Raises OSError if the file system does not support locking.
    """
    try:
        if sys.platform == "win32":
            import msvcrt

            # Lock a byte past the holder's text (Windows locks are mandatory: the text
            # stays readable for a second opener).
            os.lseek(fd, _WIN_LOCK_OFFSET, os.SEEK_SET)
            msvcrt.locking(fd, msvcrt.LK_NBLCK, 1)
        else:
            try:
                import fcntl
            except ImportError:  # pragma: no cover - no locking primitive at all
                raise OSError(errno.ENOLCK, "no file locking on this platform") from None
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    except BlockingIOError:
        return False
    except OSError as e:
        if e.errno in (errno.EACCES, errno.EAGAIN, errno.EDEADLK):
            return False
        raise
    return True


def try_exclusive_lock(fd: int) -> bool:
    """An exclusive non-blocking OS lock on the open file ``fd`` (released when the file is
    closed or the process ends): True got it, False another process holds it. Raises
    OSError if the file system does not support locking. (The demo's and other caches'
    one-builder-at-a-time guard; projects use `ProjectLock`.)"""
    return _os_lock(fd)


class _Held:
    """The lock this process has on one project (shared by its `ProjectLock` handles)."""

    def __init__(self, project: Path, path: Path, fd: int | None, mode: str) -> None:
        self.project, self.path, self.fd, self.mode = project, path, fd, mode
        self.count = 0

    def drop(self) -> None:
        # Unlink first, while still locked, so that nobody can lock the old file after
        # we let go of it (see the samestat check in ProjectLock._take).
        with contextlib.suppress(OSError):
            self.path.unlink()
        if self.fd is not None:
            with contextlib.suppress(OSError):
                os.close(self.fd)
            self.fd = None


_registry: dict[Path, _Held] = {}
_registry_lock = threading.RLock()


class ProjectLock:
    """A handle on the exclusive lock of one project file, for this process.

    Get one with `ProjectLock.acquire`; `release` it when done (idempotent; also at exit,
    and by the OS if the process dies). Several handles in one process share one lock.

    Attributes
    ----------
    project : Path
        The real project path (symlinks followed).
    path : Path
        The lock file.
    mode : {"os", "exclusive-file"}
        How it is held (see the module docstring).
    """

    def __init__(self, held: _Held) -> None:
        self._held: _Held | None = held
        self.project, self.path, self.mode = held.project, held.path, held.mode
        held.count += 1

    # ------------------------------------------------------------ acquire
    @classmethod
    def acquire(cls, project: str | os.PathLike) -> ProjectLock:
        """Lock ``project`` for this process (or share the lock this process already has).

        Raises
        ------
        ProjectLocked
            If another process holds it; the message names that process.
        InputError
            If the lock file cannot be created (a read-only folder): open read-only.
        """
        real = real_target(project)
        with _registry_lock:
            held = _registry.get(real)
            if held is None:
                held = cls._take(real)
                _registry[real] = held
            return cls(held)

    @staticmethod
    def _take(real: Path) -> _Held:
        lp = lock_path(real)
        for _ in range(5):  # another process may remove or replace the file meanwhile
            _refuse_link(lp, real)
            existed = lp.exists()
            try:
                fd = os.open(lp, os.O_RDWR | os.O_CREAT | _NOFOLLOW, 0o666)
            except OSError as e:
                _refuse_link(lp, real)
                raise LockUnavailable(
                    f"cannot create the lock file {lp.name} ({e.strerror})", path=real
                ) from None
            try:
                got = _os_lock(fd)
            except OSError:  # no OS locking on this file system: exclusive-file protocol
                os.close(fd)
                if not existed:
                    with contextlib.suppress(OSError):
                        lp.unlink()  # the empty file just created is nobody's lock
                return ProjectLock._take_exclusive(real, lp)
            if not got:
                text = _read_fd(fd)
                os.close(fd)
                raise ProjectLocked(real, _parse_holder(text))
            # The file we locked must still be the one at the path: a releasing holder
            # unlinks it, and a lock on an unlinked file protects nothing.
            try:
                same = os.path.samestat(os.fstat(fd), os.stat(lp))
            except FileNotFoundError:
                same = False
            if not same:
                os.close(fd)
                continue
            _write_fd(fd, _this_holder())
            return _Held(real, lp, fd, "os")
        raise InputError(
            "the lock file keeps changing; is another wingdigitizer opening "
            "this project right now?",
            path=real,
        )

    @staticmethod
    def _take_exclusive(real: Path, lp: Path) -> _Held:
        for _ in range(3):
            _refuse_link(lp, real)
            try:
                fd = os.open(lp, os.O_RDWR | os.O_CREAT | os.O_EXCL | _NOFOLLOW, 0o666)
            except FileExistsError:
                holder = holder_of(real)
                dead = (
                    holder is not None
                    and holder.host == socket.gethostname()
                    and holder.pid != os.getpid()
                    and not _pid_alive(holder.pid)
                )
                try:  # a holder that crashed between creating and writing the file
                    unwritten = holder is None and time.time() - lp.stat().st_mtime > 10
                except FileNotFoundError:
                    continue
                if dead or unwritten:
                    with contextlib.suppress(FileNotFoundError):
                        lp.unlink()  # stale: its process is gone
                    continue
                raise ProjectLocked(real, holder) from None
            except OSError as e:
                raise LockUnavailable(
                    f"cannot create the lock file {lp.name} ({e.strerror})", path=real
                ) from None
            _write_fd(fd, _this_holder())
            os.close(fd)
            return _Held(real, lp, None, "exclusive-file")
        raise ProjectLocked(real, holder_of(real))

    # ------------------------------------------------------------ release
    @property
    def held(self) -> bool:
        return self._held is not None

    def release(self) -> None:
        """Let go of this handle; the process's last handle removes the lock file and OS lock."""
        with _registry_lock:
            held, self._held = self._held, None
            if held is None:
                return
            held.count -= 1
            if held.count > 0:
                return
            if _registry.get(held.project) is held:
                del _registry[held.project]
            held.drop()

    def __enter__(self) -> ProjectLock:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    def __repr__(self) -> str:
        return f"ProjectLock({str(self.project)!r}, mode={self.mode!r}, held={self.held})"


def held_here(project: str | os.PathLike) -> bool:
    """True if this process holds the lock of ``project``."""
    with _registry_lock:
        return real_target(project) in _registry


def locked_elsewhere(project: str | os.PathLike) -> LockHolder | None:
    """If another live process holds the lock of ``project``: who (a `LockHolder`).

    Returns None when the project is free, its lock file is stale, or this process holds
    it. Only looks: creates, locks for longer than the probe, or removes nothing.
    """
    if held_here(project):
        return None
    lp = lock_path(project)
    if lp.is_symlink():
        return LockHolder("?", 0)  # not a lock we would follow: nobody may write over it
    try:
        fd = os.open(lp, os.O_RDWR | _NOFOLLOW)
    except FileNotFoundError:
        return None
    except OSError:
        return holder_of(project) or LockHolder("?", 0)
    try:
        text = _read_fd(fd)
        try:
            got = _os_lock(fd)
        except OSError:  # no OS locking: judge by the holder written in the file
            h = _parse_holder(text)
            if h is None:
                return LockHolder("?", 0)
            stale = h.host == socket.gethostname() and not _pid_alive(h.pid)
            return None if stale else h
        return None if got else (_parse_holder(text) or LockHolder("?", 0))
    finally:
        os.close(fd)  # also drops the probe's OS lock


def break_lock(project: str | os.PathLike) -> bool:
    """Remove a project's lock file on the user's word (e.g. a lock of a crashed other host).

    Returns True if a file was removed. An OS lock held by a live process survives this
    (the holder keeps writing to its own, now unlinked, lock file); use it only when the
    holder is known to be gone.
    """
    try:
        lock_path(project).unlink()
    except FileNotFoundError:
        return False
    return True


def _read_fd(fd: int) -> str:
    try:
        os.lseek(fd, 0, os.SEEK_SET)
        return os.read(fd, 4096).decode("utf-8", "replace")
    except OSError:
        return ""


def _write_fd(fd: int, holder: LockHolder) -> None:
    data = json.dumps(
        {
            "host": holder.host,
            "pid": holder.pid,
            "user": holder.user,
            "time": holder.time,
            "software": "wingdigitizer",
        }
    ).encode()
    os.lseek(fd, 0, os.SEEK_SET)
    os.ftruncate(fd, 0)
    os.write(fd, data)
    with contextlib.suppress(OSError):
        os.fsync(fd)


def _forget_in_child() -> None:
    # A forked child (a multiprocessing worker) does not hold its parent's projects: close
    # its copies of the lock files (the parent's OS locks stay), unlink nothing.
    for h in _registry.values():
        if h.fd is not None:
            with contextlib.suppress(OSError):
                os.close(h.fd)
    _registry.clear()


if hasattr(os, "register_at_fork"):
    os.register_at_fork(after_in_child=_forget_in_child)


@atexit.register
def _release_all() -> None:
    with _registry_lock:
        held = list(_registry.values())
        _registry.clear()
    for h in held:
        h.drop()
