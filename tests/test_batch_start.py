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
