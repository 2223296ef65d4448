"""Known-truth rigs, scenes and renderers for tests and the demo."""

from wingdigitizer.synthetic.rigs import (
    DEFAULT_DISTORTION,
    add_pixel_noise,
    hoverfly_rig,
    locust_rig,
    random_points_in_volume,
    rig_volume,
)

__all__ = [
    "DEFAULT_DISTORTION",
    "add_pixel_noise",
    "hoverfly_rig",
    "locust_rig",
    "random_points_in_volume",
    "rig_volume",
]
