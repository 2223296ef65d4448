"""Run small dense linear algebra on one BLAS thread.

The bundle adjustment factors a ~200 x 200 matrix and multiplies tall, thin
Jacobian blocks. Multi-threaded OpenBLAS gains nothing at that size, and on
a loaded 2-core machine its spinning threads made one 200 x 200 Cholesky
take 130 ms instead of 0.7 ms (measured here). `single_threaded_blas` sets
the OpenBLAS libraries that numpy and scipy loaded to one thread for the
duration of a block and restores them afterwards, as threadpoolctl does (which
is not a dependency); where the libraries cannot be found (not Linux, another
BLAS) it does nothing.
"""

from __future__ import annotations

import ctypes
import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from pathlib import Path

_LOCK = threading.Lock()
_DEPTH = 0
#: (get_num_threads, set_num_threads) pairs: ctypes functions () -> int and (int) -> None.
_Handle = tuple[Callable[[], int], Callable[[int], None]]
_HANDLES: list[_Handle] | None = None


def _openblas_handles() -> list[_Handle]:
    """(get_num_threads, set_num_threads) of every OpenBLAS loaded in this process."""
    global _HANDLES
    if _HANDLES is not None:
        return _HANDLES
    handles: list[_Handle] = []
    try:
        maps = Path("/proc/self/maps").read_text()
    except OSError:
        maps = ""
    paths = sorted(
        {
            ln.split()[-1]
            for ln in maps.splitlines()
            if "openblas" in ln.lower() and ".so" in ln and "/" in ln
        }
    )
    for p in paths:
        try:
            lib = ctypes.CDLL(p)
        except OSError:
            continue
        for pre in ("", "scipy_"):
            for suf in ("", "64_", "_64"):
                get = getattr(lib, f"{pre}openblas_get_num_threads{suf}", None)
                set_ = getattr(lib, f"{pre}openblas_set_num_threads{suf}", None)
                if get is not None and set_ is not None:
                    get.restype = ctypes.c_int
                    set_.argtypes = [ctypes.c_int]
                    handles.append((get, set_))
    _HANDLES = handles
    return handles


@contextmanager
def single_threaded_blas() -> Iterator[None]:
    """Context manager: OpenBLAS on one thread inside (re-entrant; process-wide)."""
    global _DEPTH
    with _LOCK:
        handles = _openblas_handles() if _DEPTH == 0 else []
        old = [get() for get, _ in handles]
        for _, set_ in handles:
            set_(1)
        _DEPTH += 1
    try:
        yield
    finally:
        with _LOCK:
            _DEPTH -= 1
            for (_, set_), n in zip(handles, old, strict=True):
                set_(int(n))
