"""A season of recordings in one command (`wingdigitizer batch`), on Dask (no Qt).

- `wingdigitizer.batch.spec`: the TOML spec (`load_spec`), checked before any work;
- `wingdigitizer.batch.runner`: `run_batch`, a task graph per recording on an embedded
  `LocalCluster` or an existing Dask scheduler; manifest, resume, summary.csv and
  kinematics_all.csv;
- `wingdigitizer.batch.steps`: each step, the library function its command calls;
- `wingdigitizer.cli.batch`: the ``wingdigitizer batch`` command line.

docs/batch.md describes the spec, the outputs and running on a cluster.
"""

from __future__ import annotations

__all__ = ["load_spec", "run_batch", "BatchSpec", "Recording", "SpecError", "BatchOutcome"]


def __getattr__(name: str):
    if name in ("load_spec", "BatchSpec", "Recording", "SpecError"):
        from wingdigitizer.batch import spec

        return getattr(spec, name)
    if name in ("run_batch", "BatchOutcome"):
        from wingdigitizer.batch import runner

        return getattr(runner, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
