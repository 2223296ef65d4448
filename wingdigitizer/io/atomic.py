"""Atomic file writes: every writer of the package goes through `replacing`.

``with replacing(path) as tmp:`` hands out a temporary file name in the
folder of the (real) target; the caller writes the whole file there (text,
h5py, numpy, ...). When the block ends without an exception the temporary
file is flushed to disk (fsync), renamed over the target with `os.replace`
and the folder is synced, so a reader, a crash or a power cut sees either the
old file or the new one, never half of one. On any exception (a full disk,
Ctrl+C) the temporary file is removed and the target is untouched.

- A symlink is followed: its target is replaced and the link is kept, so
  saving through a link updates the real file.
- An existing file keeps its permission bits; a new file gets the usual
  ``0o666 & ~umask``.
- Temporary names are ``.<name>.<pid>.<random>.tmp`` (plus ``suffix``), so
  a crashed writer's leftovers can be recognized (`remove_stale_temps`).

`check_writable` tells a command, before a long computation, whether its
output could be written at all.

What this module deliberately does not do: lock files against other writers
(that is `wingdigitizer.io.lock`) or keep backups of the old content.
"""

from __future__ import annotations

import contextlib
import os
import secrets
import time
from collections.abc import Iterator
from pathlib import Path

from wingdigitizer.errors import InputError

__all__ = ["check_writable", "real_target", "remove_stale_temps", "replacing",
           "write_bytes_atomic", "write_text_atomic"]  # fmt: skip


def real_target(path: str | os.PathLike) -> Path:
    """The absolute path a write to ``path`` must replace: symlinks followed (even dangling)."""
    return Path(os.path.realpath(os.path.abspath(os.fspath(path))))


def _fsync_file(path: Path) -> None:
    fd = os.open(path, os.O_RDWR if os.name == "nt" else os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def _fsync_dir(folder: Path) -> None:
    # Not possible on every platform (Windows cannot open a folder); the rename is then
    # as durable as the file system makes it.
    try:
        fd = os.open(folder, os.O_RDONLY)
    except OSError:
        return
    try:
        with contextlib.suppress(OSError):
            os.fsync(fd)
    finally:
        os.close(fd)


def _temp_name(target: Path, suffix: str) -> Path:
    return target.with_name(f".{target.name}.{os.getpid()}.{secrets.token_hex(4)}.tmp{suffix}")


@contextlib.contextmanager
def replacing(path: str | os.PathLike, *, suffix: str = "") -> Iterator[Path]:
    """Write a file atomically: yields a temporary path to write; replaces ``path`` on success.

    Parameters
    ----------
    path : path-like
        The file to (re)place. A symlink is followed: its target is replaced, the link kept.
    suffix : str
        Appended to the temporary name, for writers that insist on an extension
        (``np.savez`` adds ``.npz`` unless the name ends in it).

    Yields
    ------
    Path
        An empty file in the target's folder, created with the final permission bits.

    Raises
    ------
    OSError
        If the temporary file cannot be created (missing or read-only folder) or the disk
        refuses the data; the target is left as it was and no temporary file remains.

    Examples
    --------
    >>> import tempfile
    >>> d = Path(tempfile.mkdtemp())
    >>> with replacing(d / "a.txt") as tmp:
    ...     _ = tmp.write_text("hello")
    >>> (d / "a.txt").read_text(), sorted(p.name for p in d.iterdir())
    ('hello', ['a.txt'])
    """
    target = real_target(path)
    if target.is_dir():
        raise IsADirectoryError(21, "is a folder, not a file", str(target))
    try:
        mode = os.stat(target).st_mode & 0o7777
    except FileNotFoundError:
        mode = None
    tmp = _temp_name(target, suffix)
    # os.open with 0o666 applies the umask, as any new file; mkstemp would give 0o600.
    fd = os.open(tmp, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o666)
    os.close(fd)
    try:
        if mode is not None:
            with contextlib.suppress(OSError):  # e.g. a file system without permission bits
                os.chmod(tmp, mode)
        yield tmp
        _fsync_file(tmp)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
        raise
    _fsync_dir(target.parent)


def write_text_atomic(path: str | os.PathLike, text: str, *, newline: str | None = "") -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (`replacing`); returns ``path``.

    ``newline=""`` writes the text's line ends as they are (no translation).
    """
    with replacing(path) as tmp, open(tmp, "w", encoding="utf-8", newline=newline) as f:
        f.write(text)
    return Path(path)


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically (`replacing`); returns ``path``."""
    with replacing(path) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return Path(path)


def check_writable(path: str | os.PathLike, *, what: str = "output file") -> Path:
    """Raise `InputError` now if ``path`` could not be written later; returns ``path``.

    Creates and removes a probe file in the target's folder, which is the only test
    that is true for every user (root ignores permission bits) and every file system
    (read-only mounts). Nothing is left behind; an existing file is not touched.
    """
    target = real_target(path)
    folder = target.parent
    if target.is_dir():
        raise InputError(f"the {what} is a folder, not a file", path=path)
    if not folder.exists():
        raise InputError(f"cannot write the {what}: the folder {folder} does not exist",
                         path=path)  # fmt: skip
    if not folder.is_dir():
        raise InputError(f"cannot write the {what}: {folder} is not a folder", path=path)
    probe = _temp_name(target, ".probe")
    try:
        fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
    except OSError as e:
        raise InputError(f"cannot write the {what} in {folder}: {e.strerror}", path=path) \
            from None  # fmt: skip
    os.close(fd)
    with contextlib.suppress(OSError):
        os.unlink(probe)
    return Path(path)


def remove_stale_temps(path: str | os.PathLike, min_age_s: float = 30.0) -> None:
    """Best effort: delete temporary files of ``path`` left by writers that were killed.

    Only on POSIX, only files of processes that no longer exist, only files older than
    ``min_age_s``; anything unexpected is left alone.
    """
    if os.name != "posix":
        return
    target = real_target(path)
    prefix = f".{target.name}."
    now = time.time()
    try:
        candidates = [p for p in target.parent.iterdir()
                      if p.name.startswith(prefix) and ".tmp" in p.name[len(prefix):]]
    except OSError:
        return
    for p in candidates:
        try:
            pid = int(p.name[len(prefix):].split(".", 1)[0])
        except ValueError:
            continue
        if pid == os.getpid():
            continue
        try:
            os.kill(pid, 0)
            continue  # still running (or not ours to judge)
        except ProcessLookupError:
            pass
        except OSError:
            continue
        with contextlib.suppress(OSError):
            if now - p.stat().st_mtime >= min_age_s:
                p.unlink()
