"""The wand calibration against the DLT easyWand makes from the same points (issue 24).

A rendered wand sequence with real-like trouble (`troubled_wand_sequence`: 0.4 px noise,
2% mis-clicks of 8-40 px, 8% of the ends hidden, one camera half a frame late). easyWand's
DLT is made the way easyWand makes it (`wingdigitizer.calibration.wand_compare`): the
modified DLT of its bundle adjustment's own wand ends against the points it kept, the
adjustment ours without the time-offset check (easyWand has none). Both are scored the
same way, on the wand's own points over every usable frame by free triangulation
(`wand_points_score`), over several sequences.
"""

from __future__ import annotations

import numpy as np
import pytest

from wingdigitizer.calibration.wand import (
    _choose_holdout,
    _track_velocity,
    calibrate_wand,
    estimate_time_offsets,
)
from wingdigitizer.calibration.wand_compare import compare_with_easywand
from wingdigitizer.io.calibration import load_calibration
from wingdigitizer.synthetic.wand_scenes import troubled_wand_sequence, wand_rig, wand_scene


def _mean_rpe(st):
    return float(np.mean(list(st["per_camera_rms_px"].values())))


def test_troubled_sequence_has_the_troubles():
    sc = troubled_wand_sequence(wand_rig(), n_frames=240, seed=1)
    seen = np.isfinite(sc.uv).all(-1)
    assert 0.05 < 1 - seen.mean() < 0.15  # hidden ends (and a few out of the image)
    d = np.linalg.norm(sc.uv - sc.uv_true, axis=-1)
    assert 0.01 < np.nanmean(d > 8.0) < 0.04  # mis-clicks (and the late camera's motion)
    step = np.nanmedian(np.linalg.norm(np.diff(sc.uv_true, axis=1), axis=-1))
    assert 1.0 < step < 10.0  # a waved wand in a video: measured 7.5 px per frame
    lag = np.nanmedian(np.linalg.norm(sc.uv[2] - sc.uv_true[2], axis=-1))
    assert lag > 2 * np.nanmedian(np.linalg.norm(sc.uv[0] - sc.uv_true[0], axis=-1))


def test_track_velocity_is_not_spread_by_a_misclicked_neighbour():
    f = np.arange(12.0)
    uv = np.stack([3.0 * f, -2.0 * f], -1)[None, :, None, :]  # (1 camera, 12 frames, 1, 2)
    uv[0, 6, 0] += 30.0  # a mis-click in frame 6
    v = _track_velocity(uv)[0, :, 0]
    # Frames 5 and 7 (the mis-click's neighbours) keep the true 3, -2 px per frame.
    assert np.allclose(v[[2, 3, 4, 5, 7, 8, 9]], [3.0, -2.0])


def test_time_offsets_found_with_the_true_cameras():
    """The estimator alone, with the true rig: cam3 half a frame late is found to 0.01 frame
    (measured 0.4983, 0.4978, 0.4990 on seeds 1-3 of 120 frames; standard error ~0.01); a
    synchronised sequence and one of independent random frames get no offset applied."""
    for seed in (1, 2):
        sc = troubled_wand_sequence(wand_rig(), n_frames=120, seed=seed)
        info = estimate_time_offsets(sc.rig, sc.uv)
        assert [a["camera"] for a in info["applied"]] == ["cam3"]
        assert abs(info["offsets_frames"]["cam3"] - 0.5) < 0.03
        sync = troubled_wand_sequence(wand_rig(), n_frames=120, seed=seed, lag_camera=None)
        assert estimate_time_offsets(sync.rig, sync.uv)["applied"] == []
    rnd = wand_scene(n_frames=150, seed=1)  # no time order: no offset (measured |d| < 2e-4)
    assert estimate_time_offsets(rnd.rig, rnd.uv)["applied"] == []


@pytest.mark.slow
def test_wand_calibration_beats_easywands_dlt_on_every_sequence(tmp_path):
    """Three sequences of 120 frames (seeds 1-3), the pinhole model (the truth's) from
    c = 1400 px (easyWand asks for the focal lengths too); `auto` over 5 seeds of 160 and
    240 frames: tests/benchmarks/bench_wand_vs_easywand.py.

    Measured (every usable frame; ours on the points it calibrated, cam3 moved back by the
    offset it found, 0.485/0.481/0.491 frames; easyWand's DLT on the points as given):
    length SD ours 0.215/0.228/0.560% against 0.963/0.735/0.870%, mean RPE
    0.487/0.455/0.462 px against 2.49/2.60/2.71 px; held out SD 0.201/0.198/0.288% against
    0.541/0.938/0.702%. The true cameras on the points as given score worse in RPE than
    easyWand's DLT (a flexible DLT absorbs part of a late camera's error): hence the time
    offsets rather than a more flexible model. ~2.3 s of CPU per seed.
    """
    for seed in (1, 2, 3):
        sc = troubled_wand_sequence(wand_rig(), n_frames=120, seed=seed)
        sizes = [c.image_size for c in sc.rig.cameras]
        ours = calibrate_wand(sc.uv, 200.0, sizes, distortion="none", focal=1400.0)
        ew = calibrate_wand(sc.uv, 200.0, sizes, distortion="none", focal=1400.0, resync=False)
        lag = ours.report["time_offsets"]["offsets_frames"]
        assert abs(lag["cam3"] - 0.5) < 0.08
        # Each camera's offset is kept in the calibration file and read back.
        back = load_calibration(ours.save(tmp_path / f"wand{seed}.json"))
        assert [c.time_offset_frames for c in back] == [lag[n] for n in back.names]
        assert back["cam3"].time_offset_frames == lag["cam3"] != 0.0
        o = compare_with_easywand(ours, ours.wand_uv, 200.0)["ours"]
        d = compare_with_easywand(ew, sc.uv, 200.0)["easywand_dlt"]
        assert o["sd_percent"] <= d["sd_percent"], seed
        assert _mean_rpe(o) <= _mean_rpe(d), seed
        assert ours.report["wand_points"]["screened"]["sd_percent"] == o["sd_percent"]
        # The held-out frames, which neither fit saw.
        seen = np.isfinite(sc.uv).all(-1)
        usable = np.flatnonzero((seen.sum(0) >= 2).all(-1))
        hold = usable[_choose_holdout(len(usable), None)]
        oh = compare_with_easywand(ours, ours.wand_uv[:, hold], 200.0)["ours"]
        dh = compare_with_easywand(ew, sc.uv[:, hold], 200.0)["easywand_dlt"]
        assert oh["sd_percent"] <= dh["sd_percent"] and _mean_rpe(oh) <= _mean_rpe(dh), seed
        # The report's counts agree: held out = scored + not scored.
        h = ours.report["holdout"]
        assert h["n_held_out"] == h["n_frames"] + h["n_frames_not_scored"] == len(hold)


def test_a_length_error_no_reprojection_shows_is_rejected_under_the_length_constraint():
    """Eight frames seen by two cameras only, one end 12 mm off along camera 1's ray (its
    images consistent, so free triangulation shows no RPE, only a wrong length): with the
    length imposed the error shows as RPE, and the end's observations are rejected (measured:
    9 rejected, 8 of them these ends; length SD 0.123%)."""
    sc = wand_scene(wand_rig(), n_frames=150, noise_px=0.3, seed=3)
    uv = sc.uv.copy()
    bad = np.arange(10, 150, 15)[:8]
    for f in bad:
        uv[2:, f] = np.nan
        X = sc.ends[f, 1]
        ray = (X - sc.rig[0].perspective_centre) / np.linalg.norm(X - sc.rig[0].perspective_centre)
        uv[1, f, 1] = sc.rig[1].project((X + 12.0 * ray)[None])[0]
    sizes = [c.image_size for c in sc.rig.cameras]
    res = calibrate_wand(uv, 200.0, sizes, distortion="none", holdout=0)
    pr = res.bundle.problem
    kept = set(zip(pr.w_cam.tolist(), pr.w_blk.tolist(), pr.w_end.tolist(), strict=True))
    usable = np.flatnonzero((np.isfinite(uv).all(-1).sum(0) >= 2).all(-1))
    assert np.isin(bad, usable).all()
    blk = np.searchsorted(usable, bad)  # the adjustment's wand blocks are the usable frames
    assert all((0, b, 1) not in kept or (1, b, 1) not in kept for b in blk)
    assert res.report["wand_length"]["sd_percent"] < 0.2
    assert res.report["time_offsets"]["applied"] == []  # random frames: no time order
