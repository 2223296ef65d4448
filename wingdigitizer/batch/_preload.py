"""Imported once by the fork server the embedded cluster's workers are forked from.

`wingdigitizer.batch.runner.start_fork_server` starts a ``multiprocessing`` fork server
with this module preloaded: what a worker needs before its first recording (Dask's worker,
numpy, scipy, h5py and the analysis: 1.5-2 s of CPU) is imported there once, while the
batch hashes its inputs and starts its scheduler, and every worker forked from it starts
with it in memory instead of importing it on its own. A module that fails to import here is
imported again (and fails with its own message) in the step that needs it: nothing raises.
"""

from __future__ import annotations

import contextlib
import importlib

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
