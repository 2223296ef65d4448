"""A Dask worker preload of the embedded cluster: each worker in a session of its own.

Linux (with ``CONFIG_SCHED_AUTOGROUP``, on by default in most distributions) shares the CPU
between *sessions* before processes: every process started from one terminal shares that
terminal's part. A LocalCluster's workers are children of the batch's process, in its
session, so on a machine that other sessions also use the two workers shared one part
between them (and with the batch's scheduler), where two commands started in two terminals,
or the ``dask worker`` processes of a cluster, get one part each: at load 5, 8 recordings x
300 frames took 15.9-17.2 s in the batch's session and 13.6-14.6 s in sessions of their own
(alternately). On an idle machine it changes nothing.

A worker in a session of its own no longer gets the terminal's signals (Ctrl+C, which the
workers ignore anyway; a hang-up) but still ends with the batch: Dask's worker process
leaves when its Nanny, in the batch's process, has gone (within 2 s of a ``kill -9`` of the
batch). ``WINGDIGITIZER_BATCH_SAME_SESSION=1`` keeps the workers in the batch's session.
"""

from __future__ import annotations

import os

#: Set (to anything but "" or "0") to keep the embedded cluster's workers in the batch's session.
SAME_SESSION_ENV = "WINGDIGITIZER_BATCH_SAME_SESSION"


def wanted() -> bool:
    """Whether the embedded cluster's workers get sessions of their own (Linux only)."""
    return hasattr(os, "setsid") and os.environ.get(SAME_SESSION_ENV, "") in ("", "0")


def dask_setup(worker) -> None:
    """Dask's preload hook, in the worker's process as it starts: a new session (and with it
    a scheduling group of its own)."""
    try:
        os.setsid()
    except OSError:  # already a session's or a process group's leader: nothing to do
        pass
