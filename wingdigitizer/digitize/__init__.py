"""The headless digitizing model (no Qt): points, observations, undo, events, live 3D.

`Session` is the entry point; see `wingdigitizer.digitize.session`. Files are
in `wingdigitizer.io.project` (the project file) and `wingdigitizer.io.dltdv`.
"""

from wingdigitizer.digitize.events import EditKind, EventGroup, PointChange
from wingdigitizer.digitize.flags import DEFAULT_RPE_THRESHOLD_PX, Outlier, outlier_queue
from wingdigitizer.digitize.meta import MetaKey
from wingdigitizer.digitize.observations import ObservationStore, Provenance, Review
from wingdigitizer.digitize.points import PointDef, parse_point_names, read_point_names
from wingdigitizer.digitize.session import (
    FrameResult,
    Observation,
    Results,
    Session,
    SessionSnapshot,
)
from wingdigitizer.digitize.signals import Signal
from wingdigitizer.digitize.undo import Command, UndoStack

__all__ = [
    "DEFAULT_RPE_THRESHOLD_PX",
    "Command",
    "EditKind",
    "EventGroup",
    "FrameResult",
    "MetaKey",
    "Observation",
    "ObservationStore",
    "Outlier",
    "PointChange",
    "PointDef",
    "Provenance",
    "Results",
    "Review",
    "Session",
    "SessionSnapshot",
    "Signal",
    "UndoStack",
    "outlier_queue",
    "parse_point_names",
    "read_point_names",
]
