"""Images dropped by the first labelling check are judged again against the solved rig.

The first check compares pinhole starting poses; here it is made to drop two images on
purpose (wrapping `initialize_rig`): a good one, which must come back, and one whose
points are another instant's (the grid moved between cameras), which must stay out.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from wingdigitizer.calibration import pipeline
from wingdigitizer.calibration.initial import initialize_rig
from wingdigitizer.calibration.pipeline import calibrate_observations
from wingdigitizer.synthetic import locust_rig
from wingdigitizer.synthetic.calibration_scenes import grid_observations, random_grid_poses


def test_dropped_images_that_fit_come_back(monkeypatch):
    rng = np.random.default_rng(21)
    rig = locust_rig()
    poses = random_grid_poses(rig, 10, 10, 2.0, 12, rng=rng)
    obs = grid_observations(rig, 10, 10, 2.0, poses, sigma=0.05, rng=rng)
    uv = obs.uv.copy()
    uv[2, 5] = obs.uv[2, 6]  # camera 3 at instant 5 shows instant 6's grid: must stay out
    obs = obs.with_uv(uv)
    drops = [(1, 3), (2, 5)]

    def first_check(o, **kw):
        init = initialize_rig(o, **kw)
        u = init.observations.uv.copy()
        extra = []
        for k, i in drops:
            u[k, i] = np.nan
            extra.append((k, i, "grid pose inconsistent with the other cameras (forced)"))
        kept = [d for d in init.dropped if (d[0], d[1]) not in drops]
        return dataclasses.replace(
            init, observations=init.observations.with_uv(u), dropped=tuple(kept + extra)
        )

    monkeypatch.setattr(pipeline, "initialize_rig", first_check)
    res = calibrate_observations(obs, holdout=0)
    rep = res.report
    back = [(r["camera"], r["instant"]) for r in rep["images_readmitted"]]
    assert back == [("cam2", obs.instant_names[3])]
    assert "fit the solved rig" in rep["images_readmitted"][0]["reason"]
    skipped = [(s["camera"], s["instant"]) for s in rep["images_skipped"]]
    assert ("cam3", obs.instant_names[5]) in skipped and (
        "cam2",
        obs.instant_names[3],
    ) not in skipped
    # The re-admitted image is used: every camera sees 12 grids again except cam3's bad one.
    used = res.bundle.valid.any(-1)
    assert used[1, 3] and not used[2, 5]
    assert rep["rpe"]["all"]["rms"] < 0.1  # measured 0.069 px (0.05 px per axis: 0.071 expected)
    assert "re-admitted" in res.summary()
