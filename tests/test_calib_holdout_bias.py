"""The held-out spacing's expected noise bias (issue 23): a noisy spacing reads long."""

from __future__ import annotations

import numpy as np

from wingdigitizer.calibration.validate import validate_holdout
from wingdigitizer.geometry.rotation import rodrigues_to_matrix
from wingdigitizer.synthetic.rigs import locust_rig, rig_volume


def test_holdout_spacing_bias_is_predicted_and_removed():
    rig = locust_rig()
    centre, half = rig_volume("locust")
    rows, pitch = 22, 2.0
    g = (np.arange(rows) - (rows - 1) / 2) * pitch
    P = np.stack(np.meshgrid(g, g, indexing="ij"), -1).reshape(-1, 2)
    P = np.c_[P, np.zeros(len(P))]
    rng = np.random.default_rng(23)
    uv = []
    for _ in range(30):  # 30 held-out grid poses, tilted by ~15-25 deg
        R = rodrigues_to_matrix(rng.normal(0, 0.25, 3))
        X = np.asarray(centre) + rng.uniform(-0.3, 0.3, 3) * half + P @ R.T
        uv.append(rig.project(X))
    uv = np.stack(uv, 1)  # (C, 30, N, 2)
    sigma = 0.515  # the paper's RPE-level noise
    uv = uv + rng.normal(0, sigma, uv.shape)
    v = validate_holdout(rig, uv, (rows, rows), pitch, tuple(f"h{i}" for i in range(30)))
    sem_ppm = 1e6 * v.spacing_sem / pitch
    # The image noise comes back from the RPEs (degrees of freedom corrected): measured 0.515.
    assert abs(v.noise_px / sigma - 1) < 0.03, v.noise_px
    # With the true cameras the whole scale error is the noise bias: measured +636 ppm read,
    # +676 expected (standard error of the mean spacing 151 ppm over 30 grids; the issue's
    # +761 ppm on its rig).
    assert v.scale_error_ppm > 3 * sem_ppm and v.expected_noise_bias_ppm > 3 * sem_ppm
    assert abs(v.scale_error_corrected_ppm) < 3 * sem_ppm, (
        v.scale_error_ppm,
        v.expected_noise_bias_ppm,
        sem_ppm,
    )
    d = v.to_dict()
    assert d["expected_noise_bias_ppm"] == v.expected_noise_bias_ppm
