"""Tracking scores are kept as compact arrays per session (`apply_report`, `session_scores`)."""

from __future__ import annotations

import numpy as np

from wingdigitizer.digitize.session import Session
from wingdigitizer.tracking.common import _SCORES, TrackReport, apply_report, session_scores


def _report(cams, frames, points, xy, score) -> TrackReport:
    n = len(cams)
    return TrackReport(
        cameras=np.array(cams),
        frames=np.array(frames),
        points=np.array(points),
        xy=np.array(xy, float),
        score=np.array(score, float),
        rpe=np.full(n, np.nan),
        flagged_mask=np.zeros(n, bool),
        label="Track",
    )


def test_scores_follow_the_observations_and_later_runs_replace_earlier_ones():
    s = Session(2, 10, camera_names=["a", "b"], points=["p", "q"])
    apply_report(
        s, _report([0, 1, 0], [3, 3, 4], [0, 0, 1], [[10, 20], [30, 40], [50, 60]], [0.9, 0.8, 0.7])
    )
    assert session_scores(s) == {
        (0, 3, 0): np.float32(0.9),
        (1, 3, 0): np.float32(0.8),
        (0, 4, 1): np.float32(0.7),
    }
    # a second run over (0, 3, 0) replaces its score; the others stay
    apply_report(s, _report([0, 1], [3, 9], [0, 1], [[11, 21], [1, 2]], [0.5, 0.95]))
    sc = session_scores(s)
    assert sc[(0, 3, 0)] == np.float32(0.5) and sc[(1, 9, 1)] == np.float32(0.95)
    assert len(sc) == 4 and len(_SCORES[s].key) == 4
    # an observation moved by hand is no longer the tracker's: its score goes
    s.set_many([0], [1], [3], np.array([[31.0, 41.0]]), provenance="manual")  # point, cam, frame
    assert (1, 3, 0) not in session_scores(s) and len(session_scores(s)) == 3
    # 28 bytes an observation (int64 key, two float64, a float32), not a dict entry each
    assert _SCORES[s].nbytes == 4 * 28
    # large indices survive the packed key (26 bits of frame, 24 of point)
    from wingdigitizer.tracking.common import _ScoreStore

    st = _ScoreStore()
    st.add([63, 1], [2**26 - 1, 5], [2**24 - 1, 0], [1.0, 2.0], [3.0, 4.0], [0.5, 0.25])
    c, f, p = st.cfp()
    assert sorted(zip(c.tolist(), f.tolist(), p.tolist(), strict=True)) == [
        (1, 5, 0),
        (63, 2**26 - 1, 2**24 - 1),
    ]
