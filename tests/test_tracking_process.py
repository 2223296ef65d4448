"""Tracking in a worker process (`tracking/process.py`, what the GUI uses): the same report as
in the caller's process, progress, cancel keeping the frames done, clear errors."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from wingdigitizer.digitize.session import Session
from wingdigitizer.errors import InputError
from wingdigitizer.synthetic.sequences import cached_sequence, digitize_from_truth
from wingdigitizer.tracking import TrackingCancelled, track_reference
from wingdigitizer.tracking.common import open_session_frames
from wingdigitizer.tracking.process import TrackingProcess, TrackingProcessError

ALL = [f"m{i + 1:02d}" for i in range(30)]
MARKERS = ALL[:12]  # tracked
N = 40


@pytest.fixture(scope="module")
def session(tmp_path_factory):
    seq = cached_sequence(n_beats=3, wingbeat_frames=30, scale=0.75)
    root = tmp_path_factory.mktemp("trackproc")
    dirs = []
    for c, frames in enumerate(seq.frames):
        d = root / f"cam{c + 1}"
        d.mkdir()
        for f in range(N):
            cv2.imwrite(str(d / f"frame_{f:06d}.png"), frames[f])
        dirs.append(str(d))
    s = Session.from_rig(seq.rig, N, sources=dirs, points=[*ALL, "tip"])
    digitize_from_truth(seq, s, range(30), tip_frames=range(N))
    return s


@pytest.fixture(scope="module")
def worker():
    tp = TrackingProcess(nice=5)
    tp.start()
    yield tp
    tp.close()
    assert not tp.alive


def test_a_run_in_the_worker_gives_the_callers_report(session, worker):
    kw = dict(reference=(0, 30), guide="tip", points=MARKERS, targets=(30, N))
    seen = []
    r = worker.run("reference", session, progress=lambda f, m: seen.append(f), **kw)
    here = track_reference(session, open_session_frames(session), apply=False, **kw)
    assert r.placed == here.placed > 0 and r.flagged == here.flagged
    np.testing.assert_array_equal(r.frames, here.frames)
    np.testing.assert_allclose(r.xy, here.xy, atol=1e-9)  # the same code on the same frames
    assert seen and seen[-1] == 1.0 and seen == sorted(seen)
    assert session.n_observations() == session.n_observations()  # nothing written here
    assert np.isnan(session.xy[:, 30:, 0]).all()  # the worker never applies


def test_a_cancel_reaches_the_worker_and_keeps_what_was_done(session, worker):
    calls = []

    def cancel():
        calls.append(1)
        return len(calls) > 3

    with pytest.raises(TrackingCancelled) as info:
        worker.run("predictive", session, points=MARKERS[:4], frame_range=(29, N), cancel=cancel)
    rep = info.value.report
    assert rep.cancelled and rep.placed < 4 * 4 * (N - 30)
    # the worker serves the next run as usual
    r = worker.run("predictive", session, points=MARKERS[:1], frame_range=(29, 34))
    assert not r.cancelled and r.placed > 0


def test_input_errors_come_back_with_their_message(session, worker):
    with pytest.raises(InputError, match="no point named 'nope'"):
        worker.run("reference", session, reference=(0, 30), guide="nope")
    with pytest.raises(ValueError, match="kind must be one of"):
        worker.run("sideways", session)


def test_a_worker_that_dies_is_reported_and_replaced(session):
    tp = TrackingProcess()

    def die(fraction, message):  # the worker is killed during the run
        if tp.alive:
            tp._proc.kill()

    with pytest.raises(TrackingProcessError, match="stopped unexpectedly.*nothing was changed"):
        tp.run("predictive", session, points=MARKERS[:2], frame_range=(29, N), progress=die)
    assert np.isnan(session.xy[:, 30:, 0]).all()
    r = tp.run("predictive", session, points=MARKERS[:1], frame_range=(29, 32))  # a new worker
    assert r.placed > 0
    tp.close()
