"""The fork server the embedded cluster's workers are forked from (`start_fork_server`).

A module of its own, importing nothing but the standard library's ``multiprocessing``, so
that ``wingdigitizer batch`` starts the server first thing (`wingdigitizer.cli.entry`),
before it imports the runner, the spec reader or the command modules (0.06-0.07 s of CPU
that were on the start's critical path: the server's imports, `_preload`, are the longest
part of a batch's start). `wingdigitizer.batch.runner` re-exports it.
"""

from __future__ import annotations

import logging
import os
import signal
import sys
import threading

__all__ = ["FORK_SERVER_ENV", "start_fork_server"]

log = logging.getLogger(__name__)

#: The environment of the fork server, and so of every worker forked from it: what Dask's
#: Nanny sets before it starts a worker (``distributed.nanny.pre-spawn-environ``: numpy
#: single-threaded, one hash seed), without its ``MALLOC_TRIM_THRESHOLD_`` (`tune_malloc`).
FORK_SERVER_ENV = {
    "OMP_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "PYTHONHASHSEED": "6640",
}
_fork_server: bool | None = None  # started in this process (None: not tried yet)


def start_fork_server() -> bool:
    """Start, once per process, the fork server the embedded cluster's workers come from.

    A worker started afresh (``spawn``, Dask's default) is a new interpreter that imports
    Dask, numpy, scipy and the analysis on its own before its first recording: 1.5-2 s of
    CPU each, paid again by every worker and every batch. The fork server (a
    ``multiprocessing`` ``forkserver``, started from a clean interpreter, not a fork of this
    process and its threads) imports them once (`wingdigitizer.batch._preload`), in the
    background while the batch hashes its inputs and starts its scheduler; the workers are
    forked from it with everything in memory. It lives as long as this process (a second
    batch starts its workers at once) and ends with it.

    Linux only (on macOS a fork after the system's numerical libraries started their threads
    is not safe; Windows has no fork); ``WINGDIGITIZER_BATCH_SPAWN=1`` starts workers afresh
    instead. Returns whether the workers will come from the server.
    """
    global _fork_server
    if _fork_server is not None:
        return _fork_server
    import multiprocessing
    from multiprocessing import forkserver

    _fork_server = False
    if os.environ.get("WINGDIGITIZER_BATCH_SPAWN", "") not in ("", "0"):
        return False
    if not sys.platform.startswith("linux"):
        return False
    if "forkserver" not in multiprocessing.get_all_start_methods():
        return False
    # the server imports wingdigitizer from where this process does (a spawned worker is
    # given this process's sys.path; the fork server is not)
    root = os.path.dirname(os.path.dirname(os.path.dirname(os.path.realpath(__file__))))
    env = dict(FORK_SERVER_ENV)
    env["PYTHONPATH"] = os.pathsep.join(p for p in (root, os.environ.get("PYTHONPATH")) if p)
    # (an earlier spawned cluster's Nanny left its MALLOC_TRIM_THRESHOLD_ in os.environ)
    saved = {k: os.environ.get(k) for k in (*env, "MALLOC_TRIM_THRESHOLD_")}
    # Started with Ctrl+C ignored, the server and the workers forked from it keep ignoring
    # it (as `start_client` does for spawned workers): the batch decides what Ctrl+C stops.
    main = threading.current_thread() is threading.main_thread()
    old = signal.signal(signal.SIGINT, signal.SIG_IGN) if main else None
    try:
        os.environ.update(env)
        os.environ.pop("MALLOC_TRIM_THRESHOLD_", None)
        ctx = multiprocessing.get_context("forkserver")
        ctx.set_forkserver_preload(["wingdigitizer.batch._preload"])
        forkserver.ensure_running()
        _fork_server = True
    except (OSError, ValueError) as e:  # no server: the workers start afresh
        log.debug("no fork server for the batch's workers: %s", e)
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v
        if main:
            signal.signal(signal.SIGINT, old)
    return _fork_server
