"""The digitizing workbench: a session, where the user is, and what a key or click does.

`Workbench` is the Qt-free model that the GUI's action handlers call, and that a test
or script can drive the same way: it holds the `Session` (the document), a
`Navigation` (browsing state: frame, point, camera), the user's digitizing settings
(auto-advance, big step) and a drag in progress. Each method is one user action
(``place`` a click, ``step`` frames, ``delete_observation``, ``accept_observation``,
``undo``...), and every change to the data is one `Session` method call. `view` returns
the frame's view model (`frame_view`).

What it does not do: draw, open dialogs, read frames or write files. It reports what a
window might show through two events: ``status(text, ms)`` (a message for the status
bar) and ``reveal(camera, x, y)`` (pan that camera's view to a position).
"""

from __future__ import annotations

import numpy as np

from wingdigitizer.digitize.frame_view import Drag, EpipolarCache, FrameView, frame_view
from wingdigitizer.digitize.navigation import Navigation
from wingdigitizer.digitize.signals import Signal

#: Auto-advance modes after a click places a point (DLTdv8 habit): key -> menu text.
AUTO_ADVANCE = {"off": "Off", "camera": "Next camera", "frame": "Next frame", "point": "Next point"}


class Workbench:
    """Session + navigation + digitizing settings, with one method per user action.

    Parameters
    ----------
    session : Session, optional
    nav : Navigation, optional
        A new one by default.

    Examples
    --------
    >>> from wingdigitizer.digitize import Session
    >>> wb = Workbench(Session(2, 10))
    >>> wb.session.add_point("tip")
    0
    >>> wb.nav.reset(10, 2, 1)
    >>> wb.auto_advance = "camera"
    >>> wb.place(0, 12.0, 30.0)
    >>> wb.nav.camera, wb.session.observation(0, 0, 0).xy
    (1, (12.0, 30.0))
    """

    def __init__(self, session=None, nav: Navigation | None = None) -> None:
        self.session = session
        self.nav = nav if nav is not None else Navigation()
        self.auto_advance = "off"
        self.big_step = 10
        self.play_direction = 1
        self.epipolar_all = False
        self.drag: Drag | None = None
        self.epipolar = EpipolarCache()
        self.status = Signal("status")
        self.reveal = Signal("reveal")

    # ------------------------------------------------------------ state
    @property
    def has_session(self) -> bool:
        return self.session is not None

    @property
    def has_points(self) -> bool:
        return self.session is not None and self.session.n_points > 0

    @property
    def has_rig(self) -> bool:
        return self.session is not None and self.session.rig is not None

    @property
    def read_only(self) -> bool:
        """The session was opened read-only (another process has the project)."""
        return self.session is not None and bool(getattr(self.session, "read_only", False))

    @property
    def can_edit(self) -> bool:
        return self.session is not None and not self.read_only

    def _refuse_edit(self) -> bool:
        """True (and says so) where edits are off: no session, or a read-only project."""
        if self.session is None:
            return True
        if self.read_only:
            self.status.emit(
                "This project is open read-only: edits are off "
                "(File > Save as makes an editable copy)",
                6000,
            )
            return True
        return False

    def set_session(self, session) -> None:
        """Work on ``session`` (or None); the caller resets `nav` to its sizes."""
        self.session = session
        self.drag = None
        self.epipolar.clear()

    def view(self, *, curves: bool = True) -> FrameView:
        """The view model of the current frame and selection (a drag applied)."""
        return frame_view(
            self.session,
            self.nav.frame,
            self.nav.point,
            drag=self.drag,
            curves=curves,
            epipolar_all=self.epipolar_all,
            epipolar=self.epipolar,
        )

    # ------------------------------------------------------------ browsing
    def step(self, delta: int) -> None:
        self.nav.step(delta)
        self.play_direction = 1 if delta >= 0 else -1

    def first_frame(self) -> None:
        self.nav.set_frame(0)

    def last_frame(self) -> None:
        self.nav.set_frame(self.nav.n_frames - 1)

    def select_point(self, point: int) -> None:
        if self.session is None or self.session.n_points == 0:
            return
        self.nav.set_point(min(max(0, point), self.session.n_points - 1))

    def jump_to(self, frame: int, point: int, camera: int) -> None:
        """Go to an observation: frame, point and camera, and reveal it in that view."""
        self.nav.set_frame(frame)
        self.select_point(point)
        self.nav.set_camera(camera)
        obs = self.session.observation(point, camera, frame)
        if obs.xy is not None:
            self.reveal.emit(camera, *obs.xy)

    # ------------------------------------------------------------ editing
    def place(self, camera: int, x: float, y: float) -> None:
        """A click in ``camera`` at (x, y) px: place the selected point there, then advance."""
        s, p = self.session, self.nav.point
        if self._refuse_edit():
            return
        self.nav.set_camera(camera)
        if p < 0:
            self.status.emit("Add a point first (Points > Add…)", 5000)
            return
        s.place(p, camera, self.nav.frame, (x, y))
        self._advance_after_place(camera)

    def _advance_after_place(self, camera: int) -> None:
        mode = self.auto_advance
        s, p, f = self.session, self.nav.point, self.nav.frame
        if mode == "frame":
            self.nav.step(1)
        elif mode == "point":
            if p + 1 < s.n_points:
                self.nav.set_point(p + 1)
        elif mode == "camera":
            have = np.isfinite(s.xy[:, f, p, 0])
            for k in range(1, s.n_cameras):
                c = (camera + k) % s.n_cameras
                if not have[c]:
                    self.nav.set_camera(c)
                    guide = s.predicted_xy(p, c, f)
                    if guide is not None:
                        self.reveal.emit(c, float(guide[0]), float(guide[1]))
                    break

    def delete_observation(self, camera: int | None = None) -> None:
        """Remove the selected point in ``camera`` (default: the active camera)."""
        if camera is not None:
            self.nav.set_camera(camera)
        s, p = self.session, self.nav.point
        if p < 0 or self._refuse_edit():
            return
        s.delete(p, self.nav.camera, self.nav.frame)

    def accept_observation(self) -> None:
        """Mark the selected point in the active camera as checked (if it is placed)."""
        s, p, c, f = self.session, self.nav.point, self.nav.camera, self.nav.frame
        if p < 0 or self._refuse_edit():
            return
        if s.observation(p, c, f).xy is not None:
            s.accept(p, c, f)

    def drag_to(self, camera: int, x: float, y: float) -> None:
        """The selected point's marker is being dragged (the session is not changed yet)."""
        self.drag = (camera, x, y)

    def finish_drag(self, camera: int, x: float, y: float) -> None:
        """The drag ended at (x, y): one move (one undo step), or a place if it was absent."""
        self.drag = None
        s, p, f = self.session, self.nav.point, self.nav.frame
        if p < 0 or self._refuse_edit():
            return
        self.nav.set_camera(camera)
        if s.observation(p, camera, f).xy is not None:
            s.move(p, camera, f, (x, y))
            s.end_drag()
        else:
            s.place(p, camera, f, (x, y))

    def undo(self) -> str | None:
        if self._refuse_edit():
            return None
        label = self.session.undo()
        if label:
            self.status.emit(f"Undid: {label}", 4000)
        return label

    def redo(self) -> str | None:
        if self._refuse_edit():
            return None
        label = self.session.redo()
        if label:
            self.status.emit(f"Redid: {label}", 4000)
        return label
