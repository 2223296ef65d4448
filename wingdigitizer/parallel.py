"""Process pools that are safe to start from the command line, a script or the GUI."""

from __future__ import annotations

import logging
import multiprocessing as mp
import threading

log = logging.getLogger(__name__)


def pool_context():
    """`fork` when this process has no other threads (fast, safe), else `spawn`.

    Forking a process that runs other threads (the GUI's, a frame cache's read-ahead) can
    copy a lock held by one of them into the child, where nothing will release it.
    """
    methods = mp.get_all_start_methods()
    if "fork" in methods and threading.active_count() == 1:
        return mp.get_context("fork")
    log.debug("process pool: spawn (%d threads run here)", threading.active_count())
    return mp.get_context("spawn")
