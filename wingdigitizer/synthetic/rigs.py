"""Known-truth camera rigs modelled on the paper's two set-ups, and point sets.

Object frame for both: x forward, y to the insect's left, z up, mm; the
insect near the origin. These rigs are for tests and the demo; their numbers
are plausible for the hardware the paper names, not measurements of it.
"""

from __future__ import annotations

import numpy as np

from wingdigitizer.geometry.camera import Camera
from wingdigitizer.geometry.rig import CameraRig

#: Typical lens distortion for the "distorted" variants: k1, k2, k3, p1, p2.
#: At the corner of a 1024 px sensor with c = 3500 px (r ~ 0.2) k1 = -0.25
#: moves a point by ~7 px.
DEFAULT_DISTORTION = np.array([-0.25, 0.15, 0.0, 4e-4, -3e-4])


def _cam(
    name, size, c, centre, target, up=(0.0, 0.0, 1.0), pp_offset=(0.0, 0.0), distortion=None
) -> Camera:
    w, h = size
    pp = np.array([(w - 1) / 2 + pp_offset[0], (h - 1) / 2 + pp_offset[1]])
    return Camera.look_at(
        name,
        size,
        c,
        centre,
        target,
        up=up,
        principal_point=pp,
        distortion=np.zeros(5) if distortion is None else distortion,
    )


def locust_rig(
    *, distortion: bool = False, principal_point_offset: bool | None = None
) -> CameraRig:
    """The tethered-locust rig: two cameras above and behind, two below and to the right.

    cam1, cam3: 1024 x 1024 (Photron Ultima APX, 60 mm macro, c ~ 3500 px);
    cam2, cam4: 1280 x 512 (NAC Hi-DCam II, 50 mm, c ~ 3000 px). About
    0.1 mm per pixel over a ~80 mm volume centred on the right wings at
    (0, -30, 0) mm.

    Parameters
    ----------
    distortion : bool
        Give every lens `DEFAULT_DISTORTION` (scaled a little per camera) and a
        principal point a few pixels off centre.
    principal_point_offset : bool, optional
        Override whether principal points are off centre (default: same as ``distortion``).
    """
    target = np.array([0.0, -30.0, 0.0])
    off = distortion if principal_point_offset is None else principal_point_offset
    specs = [
        ("cam1", (1024, 1024), 3500.0, (-260.0, -80.0, 250.0), (4.0, -3.0), 1.0),
        ("cam2", (1280, 512), 3000.0, (-200.0, -190.0, 230.0), (-6.0, 2.0), 0.8),
        ("cam3", (1024, 1024), 3450.0, (60.0, -330.0, -190.0), (3.0, 5.0), 1.2),
        ("cam4", (1280, 512), 3050.0, (-120.0, -300.0, -210.0), (-2.0, -4.0), 0.9),
    ]
    cams = [
        _cam(
            n,
            s,
            c,
            ctr,
            target,
            pp_offset=po if off else (0, 0),
            distortion=DEFAULT_DISTORTION * f if distortion else None,
        )
        for n, s, c, ctr, po, f in specs
    ]
    return CameraRig(cams)


def hoverfly_rig(
    *, distortion: bool = False, principal_point_offset: bool | None = None
) -> CameraRig:
    """The free-flight hoverfly rig: four 1024 x 512 cameras above a 40 mm volume.

    c ~ 2500 px at 200 mm: about 0.08 mm per pixel, so that the 512 px side spans ~41 mm, the target sphere of
    40 mm diameter at the origin.
    """
    off = distortion if principal_point_offset is None else principal_point_offset
    target = np.zeros(3)
    cams = []
    for k, (az, el, c, po, f) in enumerate(
        [
            (20.0, 55.0, 2500.0, (5.0, -2.0), 1.0),
            (110.0, 50.0, 2560.0, (-3.0, 4.0), 0.9),
            (200.0, 60.0, 2470.0, (2.0, 3.0), 1.1),
            (290.0, 45.0, 2530.0, (-4.0, -1.0), 0.8),
        ]
    ):
        a, e = np.radians(az), np.radians(el)
        centre = 200.0 * np.array([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)])
        cams.append(
            _cam(
                f"cam{k + 1}",
                (1024, 512),
                c,
                centre,
                target,
                up=(0, 0, 1),
                pp_offset=po if off else (0, 0),
                distortion=DEFAULT_DISTORTION * f if distortion else None,
            )
        )
    return CameraRig(cams)


def random_points_in_volume(
    n: int, *, centre=(0.0, 0.0, 0.0), radius: float = 20.0, rng: np.random.Generator
) -> np.ndarray:
    """``n`` points (n, 3) mm uniformly distributed in a ball of ``radius`` mm."""
    d = rng.normal(size=(n, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    r = radius * rng.random(n) ** (1.0 / 3.0)
    return np.asarray(centre, float) + d * r[:, None]


def rig_volume(rig_name: str) -> tuple[np.ndarray, float]:
    """Centre (3,) mm and radius (mm) of the working volume of a named synthetic rig."""
    return {
        "locust": (np.array([0.0, -30.0, 0.0]), 40.0),
        "hoverfly": (np.zeros(3), 20.0),
    }[rig_name]


def add_pixel_noise(uv: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """uv plus isotropic Gaussian noise of ``sigma`` px per axis (NaNs stay NaN)."""
    return uv + rng.normal(scale=sigma, size=np.shape(uv))
