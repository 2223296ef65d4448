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
output could be written at all, and (given the output's ``kind``) refuses to
replace a file of another kind: a project is replaced only by a project
save, a calibration only by a calibration, a results file only by a results
file, a CSV only by text, a PNG only by a PNG (`check_replaceable`; the
command's ``--force`` allows it, `allow_replacing`). `replacing` applies the
same rule to every writer that says what it writes.

File names longer than the file system allows once a suffix is added (a
255-byte project name plus ``.lock`` or the temporary name) are shortened with
a hash of the full name (`fitting_name`), the same way every time.

What this module deliberately does not do: lock files against other writers
(that is `wingdigitizer.io.lock`) or keep backups of the old content.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import secrets
import threading
import time
from collections.abc import Iterator
from pathlib import Path

from wingdigitizer.errors import InputError

__all__ = [
    "KINDS",
    "allow_replacing",
    "check_replaceable",
    "check_writable",
    "file_kind",
    "fitting_name",
    "real_target",
    "remove_stale_temps",
    "replacing",
    "write_bytes_atomic",
    "write_text_atomic",
]

#: Longest file name (bytes) on the usual file systems (ext4, APFS, NTFS: 255).
NAME_MAX = 255

#: What an output is, and which existing files it may replace (their `file_kind`).
KINDS: dict[str, frozenset[str]] = {
    "project": frozenset({"project"}),
    "results": frozenset({"results"}),
    "calibration": frozenset({"calibration"}),
    "text": frozenset({"text"}),
    "json": frozenset({"json"}),
    "png": frozenset({"png", "image"}),  # a screenshot: PNG, or what its name asks for
    "npz": frozenset({"npz", "zip"}),
    "mesh": frozenset({"text", "mesh"}),
}

#: How `check_replaceable` names a file kind in its message.
_KIND_WORDS = {
    "project": "a wingdigitizer project",
    "results": "a wingdigitizer results file",
    "hdf5": "an HDF5 file",
    "calibration": "a wingdigitizer calibration file",
    "json": "a JSON file",
    "text": "a text file",
    "png": "a PNG image",
    "image": "an image",
    "npz": "a NumPy .npz archive",
    "zip": "a zip archive",
    "mesh": "a mesh file",
    "binary": "a binary file",
}

_forced: set[Path] = set()
_forced_lock = threading.Lock()


def fitting_name(name: str, extra: int) -> str:
    """``name``, shortened (with a hash of the whole) so that ``extra`` more bytes still fit.

    The same ``name`` always gives the same result, so a lock file's name can be found again.
    """
    raw = name.encode("utf-8", "surrogateescape")
    if len(raw) + extra <= NAME_MAX:
        return name
    digest = hashlib.sha256(raw).hexdigest()[:16]
    keep = max(0, NAME_MAX - extra - len(digest) - 1)
    head = raw[:keep].decode("utf-8", "ignore")  # never half a character
    return f"{head}~{digest}"


def file_kind(path: str | os.PathLike) -> str | None:
    """What an existing file is: ``"project"``, ``"results"``, ``"hdf5"``, ``"calibration"``,
    ``"json"``, ``"png"``, ``"image"`` (JPEG, BMP, GIF, TIFF, WebP), ``"npz"``, ``"zip"``,
    ``"mesh"``, ``"text"`` or ``"binary"``.

    None if there is no such file or it is empty (nothing to lose). Reads at most the first
    64 KiB (and an HDF5 file's root attributes).
    """
    p = Path(path)
    try:
        if not p.is_file() or p.stat().st_size == 0:
            return None
        with open(p, "rb") as f:
            head = f.read(65536)
    except OSError:
        return "binary"
    if head.startswith(b"\x89HDF\r\n\x1a\n") or _is_hdf5(p):
        return _hdf5_kind(p)
    if head.startswith(b"\x89PNG\r\n\x1a\n"):
        return "png"
    if (
        head[:3] == b"\xff\xd8\xff"
        or head[:2] == b"BM"
        or head[:4] in (b"GIF8", b"II*\x00", b"MM\x00*")
        or (head[:4] == b"RIFF" and head[8:12] == b"WEBP")
    ):
        return "image"
    if head.startswith(b"PK\x03\x04"):
        return "npz" if p.suffix.lower() == ".npz" else "zip"
    if head.startswith(b"# vtk DataFile") or head.startswith(b"ply\n"):
        return "mesh"
    if b"\0" in head:
        return "binary"
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError as e:
        if e.start < len(head) - 4:  # not just a character cut at the 64 KiB boundary
            return "binary"
        text = head[: e.start].decode("utf-8")
    stripped = text.lstrip("\ufeff \t\r\n")
    if stripped[:1] in ("{", "["):
        return "calibration" if '"wingdigitizer-calibration"' in text else "json"
    return "text"


def _is_hdf5(p: Path) -> bool:
    try:
        import h5py

        return bool(h5py.is_hdf5(p))
    except Exception:  # h5py missing or the file unreadable: judged by its bytes
        return False


def _hdf5_kind(p: Path) -> str:
    try:
        import h5py

        with h5py.File(p, "r") as h:
            fmt = h.attrs.get("format")
            if fmt is None and "meta" in h:
                fmt = h["meta"].attrs.get("format")
    except Exception:  # a damaged HDF5 file is still not ours to replace
        return "hdf5"
    if isinstance(fmt, bytes):
        fmt = fmt.decode("utf-8", "replace")
    return {"wingdigitizer-project": "project", "wingdigitizer-analysis": "results"}.get(
        str(fmt), "hdf5"
    )


def allow_replacing(path: str | os.PathLike) -> None:
    """Let writes to ``path`` replace whatever file is there (a command's ``--force``)."""
    with _forced_lock:
        _forced.add(real_target(path))


def check_replaceable(
    path: str | os.PathLike,
    kind: str,
    *,
    what: str = "output file",
    force: bool = False,
    option: str | None = None,
) -> None:
    """Raise `InputError` if ``path`` is an existing file that a ``kind`` output must not replace.

    ``kind`` is a key of `KINDS`. With ``force`` the file may be replaced (and later writes
    to it are allowed too, `allow_replacing`).
    """
    if kind not in KINDS:
        raise ValueError(f"unknown output kind {kind!r}")
    if force:
        allow_replacing(path)
        return
    target = real_target(path)
    with _forced_lock:
        if target in _forced:
            return
    found = file_kind(target)
    if found is None or found in KINDS[kind]:
        return
    flag = f"{option}: " if option else ""
    raise InputError(
        f"{flag}refusing to replace this file with the {what}: it is "
        f"{_KIND_WORDS.get(found, found)}. Choose another file name, or give "
        "--force to replace it",
        path=path,
    )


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


def _refuse_special(target: Path, path) -> None:
    """A device, a pipe or a socket is never replaced by a file (``-o /dev/null`` as root
    would otherwise replace the device node)."""
    import stat

    try:
        mode = os.stat(target).st_mode
    except OSError:
        return
    if not (stat.S_ISREG(mode) or stat.S_ISDIR(mode)):
        raise InputError(
            "is not a regular file (a device, a pipe or a socket): refusing to "
            "replace it with a file",
            path=path,
        )


def _temp_prefix(target: Path) -> str:
    # "." + name + "." + pid (<= 10) + "." + 8 hex + ".tmp" + a suffix (<= 16): 40 bytes
    return f".{fitting_name(target.name, 40)}."


def _temp_name(target: Path, suffix: str) -> Path:
    return target.with_name(
        f"{_temp_prefix(target)}{os.getpid()}.{secrets.token_hex(4)}.tmp{suffix}"
    )


@contextlib.contextmanager
def replacing(
    path: str | os.PathLike, *, suffix: str = "", kind: str | None = None, what: str = "output file"
) -> Iterator[Path]:
    """Write a file atomically: yields a temporary path to write; replaces ``path`` on success.

    Parameters
    ----------
    path : path-like
        The file to (re)place. A symlink is followed: its target is replaced, the link kept.
    suffix : str
        Appended to the temporary name, for writers that insist on an extension
        (``np.savez`` adds ``.npz`` unless the name ends in it).
    kind : str, optional
        What is written (a key of `KINDS`): an existing file of another kind is not
        replaced (`check_replaceable`; ``what`` names the output in the message).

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
    _refuse_special(target, path)
    if kind is not None:
        check_replaceable(path, kind, what=what)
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


def write_text_atomic(
    path: str | os.PathLike,
    text: str,
    *,
    newline: str | None = "",
    kind: str | None = None,
    what: str = "output file",
) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically (`replacing`); returns ``path``.

    ``newline=""`` writes the text's line ends as they are (no translation).
    """
    with (
        replacing(path, kind=kind, what=what) as tmp,
        open(tmp, "w", encoding="utf-8", newline=newline) as f,
    ):
        f.write(text)
    return Path(path)


def write_bytes_atomic(
    path: str | os.PathLike, data: bytes, *, kind: str | None = None, what: str = "output file"
) -> Path:
    """Write ``data`` to ``path`` atomically (`replacing`); returns ``path``."""
    with replacing(path, kind=kind, what=what) as tmp, open(tmp, "wb") as f:
        f.write(data)
    return Path(path)


def check_writable(
    path: str | os.PathLike,
    *,
    what: str = "output file",
    kind: str | None = None,
    force: bool = False,
    option: str | None = None,
) -> Path:
    """Raise `InputError` now if ``path`` could not be written later; returns ``path``.

    With ``kind``, also refuses an existing file of another kind (`check_replaceable`;
    ``force`` allows it). Creates and removes a probe file in the target's folder, which is the only test
    that is true for every user (root ignores permission bits) and every file system
    (read-only mounts). Nothing is left behind; an existing file is not touched.
    """
    target = real_target(path)
    folder = target.parent
    if target.is_dir():
        raise InputError(f"the {what} is a folder, not a file", path=path)
    _refuse_special(target, path)
    if not folder.exists():
        raise InputError(f"cannot write the {what}: the folder {folder} does not exist", path=path)
    if not folder.is_dir():
        raise InputError(f"cannot write the {what}: {folder} is not a folder", path=path)
    if kind is not None:
        check_replaceable(path, kind, what=what, force=force, option=option)
    probe = _temp_name(target, ".probe")
    try:
        fd = os.open(probe, os.O_CREAT | os.O_EXCL | os.O_WRONLY, 0o600)
    except OSError as e:
        raise InputError(f"cannot write the {what} in {folder}: {e.strerror}", path=path) from None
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
    prefix = _temp_prefix(target)
    now = time.time()
    try:
        candidates = [
            p
            for p in target.parent.iterdir()
            if p.name.startswith(prefix) and ".tmp" in p.name[len(prefix) :]
        ]
    except OSError:
        return
    for p in candidates:
        try:
            pid = int(p.name[len(prefix) :].split(".", 1)[0])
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
