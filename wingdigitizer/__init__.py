"""wingdigitizer: multi-camera high-speed digitizing and 3D insect-wing kinematics.

The public, Qt-free API. The GUI lives in `wingdigitizer.gui`, the only
subpackage that imports PySide6 or pyqtgraph.

The names below numpy's (the cameras, the calibration files) are imported when first used,
so that ``import wingdigitizer.batch`` or ``wingdigitizer.errors`` does not import numpy:
`wingdigitizer batch` starts its workers' fork server before anything heavy (issue 25).
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from wingdigitizer.errors import Cancelled, InputError

if TYPE_CHECKING:
    from wingdigitizer.geometry import Camera, CameraRig, Reconstruction
    from wingdigitizer.io.calibration import load_calibration, save_calibration

__version__ = "0.1.0"

__all__ = [
    "Camera",
    "CameraRig",
    "Cancelled",
    "InputError",
    "Reconstruction",
    "__version__",
    "load_calibration",
    "save_calibration",
]

_LAZY = {
    "Camera": "wingdigitizer.geometry",
    "CameraRig": "wingdigitizer.geometry",
    "Reconstruction": "wingdigitizer.geometry",
    "load_calibration": "wingdigitizer.io.calibration",
    "save_calibration": "wingdigitizer.io.calibration",
}


def __getattr__(name: str):
    module = _LAZY.get(name)
    if module is None:
        raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
    import importlib

    value = getattr(importlib.import_module(module), name)
    globals()[name] = value
    return value


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(_LAZY))
