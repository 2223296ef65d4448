"""The batch's start and end around the cluster: the fork server's preload (issue 25)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_only_the_fork_server_leaves_without_its_teardown():
    """`_preload` registers its quick exit only when `multiprocessing.forkserver.main`
    imports it: imported anywhere else, the process's own exit handlers still run."""
    code = (
        "import atexit\n"
        "atexit.register(lambda: print('handlers ran', flush=True))\n"
        "from wingdigitizer.batch import _preload\n"
        "assert not _preload._in_fork_server()\n"
        # called from a function `main` of a module named multiprocessing.forkserver
        "g = {'__name__': 'multiprocessing.forkserver', 'f': _preload._in_fork_server}\n"
        "exec('def main():\\n    return f()', g)\n"
        "print('server' if g['main']() else 'not the server', flush=True)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT)},
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert res.stdout.split() == ["server", "handlers", "ran"]


def test_the_batch_command_starts_its_fork_server_before_the_parser(monkeypatch):
    from wingdigitizer.batch import _fork
    from wingdigitizer.cli import entry

    calls = []
    monkeypatch.setattr(_fork, "start_fork_server", lambda: calls.append(1) or True)

    def starts(*argv: str) -> bool:
        calls.clear()
        entry._start_batch_workers_early(list(argv))
        return bool(calls)

    assert starts("batch", "season.toml", "-o", "out")
    assert starts(
        "-v", "--log-file", "a.log", "batch", "season.toml", "-o", "out", "--workers", "2"
    )
    assert not starts("--log-file", "batch", "analyze", "p.wdproj")  # a log file named batch
    assert not starts("analyze", "batch.wdproj")
    assert not starts("batch", "--help")
    assert not starts("batch", "season.toml", "-o", "out", "--scheduler", "tcp://h:8786")
    assert not starts("batch", "season.toml", "-o", "out", "--scheduler=tcp://h:8786")
    assert not starts()


def test_the_batch_command_asks_for_its_fork_server_before_importing_the_runner():
    """The fork server's imports are the start's critical path: ``wingdigitizer batch``
    asks for it with nothing of the batch imported but `wingdigitizer.batch._fork` (the
    runner, the spec reader and the steps took 0.06 s of CPU before it)."""
    code = (
        "import sys\n"
        "from multiprocessing import forkserver\n"
        "seen = []\n"
        "forkserver.ensure_running = lambda: seen.append(sorted(\n"
        "    m for m in sys.modules if m.startswith(('wingdigitizer.batch', 'numpy', 'dask'))))\n"
        "from wingdigitizer.cli import entry\n"
        "entry._start_batch_workers_early(['batch', 'season.toml', '-o', 'out'])\n"
        "print(seen)\n"
    )
    res = subprocess.run(
        [sys.executable, "-c", code],
        capture_output=True,
        text=True,
        cwd=ROOT,
        env={**os.environ, "PYTHONPATH": str(ROOT), "WINGDIGITIZER_BATCH_SPAWN": ""},
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    if sys.platform.startswith("linux"):
        assert res.stdout.strip() == "[['wingdigitizer.batch', 'wingdigitizer.batch._fork']]"
