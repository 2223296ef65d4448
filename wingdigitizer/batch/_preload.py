"""Imported once by the fork server the embedded cluster's workers are forked from.

`wingdigitizer.batch.runner.start_fork_server` starts a ``multiprocessing`` fork server
with this module preloaded: what a worker needs before its first recording (Dask's worker,
numpy, scipy, h5py and the analysis: 1.5-2 s of CPU) is imported there once, while the
batch hashes its inputs and starts its scheduler, and every worker forked from it starts
with it in memory instead of importing it on its own. A module that fails to import here is
imported again (and fails with its own message) in the step that needs it: nothing raises.

In the fork server, it also ends the server at once when the batch's process has gone
(`_exit_now`): the interpreter's teardown of everything imported here took 0.3-0.8 s of CPU
after the batch ended, and whoever reads the batch's output through a pipe waited for it.
"""

from __future__ import annotations

import atexit
import contextlib
import importlib
import os
import sys

#: Dask's worker side, then everything the batch's steps import.
MODULES = (
    "distributed.nanny",
    "distributed.worker",
    "wingdigitizer.batch.steps",
    "wingdigitizer.analysis.export",
    "wingdigitizer.analysis.wingdef",
    "wingdigitizer.analysis.template",
    "wingdigitizer.io.dltdv",
    "wingdigitizer.io.project",
    "wingdigitizer.tracking.run",
)

loaded = []
for _name in MODULES:
    with contextlib.suppress(Exception):
        importlib.import_module(_name)
        loaded.append(_name)


def _in_fork_server() -> bool:
    """Whether this module is being imported by `multiprocessing.forkserver.main` (the fork
    server's preload), not by a worker or any other process."""
    f = sys._getframe()
    while f is not None:
        if (
            f.f_code.co_name == "main"
            and f.f_globals.get("__name__") == "multiprocessing.forkserver"
        ):
            return True
        f = f.f_back
    return False


def _exit_now() -> None:
    """The fork server's last exit handler to run (registered after the imports' own, run
    first): leave without the interpreter's teardown of the modules above. The server has
    nothing to write; its children, the workers, end on their own (``os._exit``)."""
    for stream in (sys.stdout, sys.stderr):
        with contextlib.suppress(Exception):
            stream.flush()
    os._exit(0)


if _in_fork_server():
    atexit.register(_exit_now)
