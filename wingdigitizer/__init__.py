"""wingdigitizer: multi-camera high-speed digitizing and 3D insect-wing kinematics.

The public, Qt-free API. The GUI lives in `wingdigitizer.gui`, the only
subpackage that imports PySide6 or pyqtgraph.
"""

from wingdigitizer.errors import Cancelled, InputError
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
