"""A cancel ends promptly and quietly (issue 25, round 7): after a batch's cancel the
cluster's close is bounded by `runner.CANCEL_CLOSE_S` (it was 10 s for the client and 10 s
more for the cluster), the manifest holding only what finished, and Dask's logs say nothing
of the workers the cancel stops; the window's close waits for its jobs ``wait_s`` in all,
not ``wait_s`` for each."""

from __future__ import annotations

import json
import logging
import threading

import pytest


@pytest.mark.slow
def test_a_cancelled_batch_closes_its_cluster_within_the_cancel_bound(tmp_path, monkeypatch):
    import wingdigitizer.batch.runner as runner
    from wingdigitizer.batch.spec import parse_spec

    (tmp_path / "a.wdproj").write_bytes(b"")  # never read: the cancel comes first
    spec = parse_spec(
        {"defaults": {"wing": "locust_hindwing"}, "recording": [{"project": "a.wdproj"}]},
        tmp_path,
    )
    closes: list = []
    close = runner._close

    def _close(client, cluster, *args, **kw):
        closes.append((args, kw))
        return close(client, cluster, *args, **kw)

    monkeypatch.setattr(runner, "_close", _close)
    # While the cancel stops the workers, the scheduler (in this process) does not log their
    # deaths as errors (a Ctrl+C printed "distributed.scheduler - ERROR - Task analyze-... marked
    # as failed because 1 workers died"); its logging is back afterwards.
    at_stop: list = []
    stop = runner._stop_workers
    sched = logging.getLogger("distributed.scheduler")
    level = sched.level

    def _stop_workers(cluster, *a):
        at_stop.append(sched.isEnabledFor(logging.ERROR))
        return stop(cluster, *a)

    monkeypatch.setattr(runner, "_stop_workers", _stop_workers)
    out = tmp_path / "out"
    outcome = runner.run_batch(spec, out, workers=1, dashboard=False, cancel=lambda: True)
    assert outcome.cancelled and outcome.exit_code == 130
    assert closes == [((runner.CANCEL_CLOSE_S,), {})]  # once, with the cancel's bound
    assert runner.CANCEL_CLOSE_S <= 2.0
    assert at_stop == [False] and sched.level == level
    # consistent: nothing vouched for, the row says cancelled
    assert json.loads((out / "manifest.json").read_text())["recordings"] == {}
    assert [r["status"] for r in outcome.rows] == ["cancelled"]


def test_the_windows_close_waits_for_its_jobs_in_all_not_each(qapp, monkeypatch):
    from wingdigitizer.gui.jobs import Job, JobPanel, JobRunner

    release = threading.Event()

    def stuck(*, progress, cancel):  # ignores its cancel until released
        release.wait(30)

    runner = JobRunner(JobPanel())
    jobs = [runner.run(Job(f"job {i}", stuck)) for i in range(3)]
    waits: list[float] = []
    for job in jobs:
        wait = job.wait

        def recorded(timeout=None, _wait=wait):
            waits.append(timeout)
            return _wait(timeout)

        monkeypatch.setattr(job, "wait", recorded)
    try:
        runner.cancel_all(wait_s=0.3)
        assert all(j.is_cancel_requested for j in jobs)
        assert len(waits) == 3 and sum(waits) <= 0.3 + 1e-6, waits  # was 0.3 for each
    finally:
        release.set()
        for job in jobs:
            job._finished.wait(30)
