"""`run_gui`: start the application, open a project or the demo, or render a screenshot.

``wingdigitizer gui [PROJECT] [--screenshot PNG]`` and ``wingdigitizer demo
[--screenshot PNG]`` call `run_gui`. With ``screenshot`` the window is laid
out, drawn once into the PNG and the function returns without entering the
event loop for user input; this works on the ``offscreen`` Qt platform (no
display, no OpenGL), so documentation and CI can show the real window.
"""

from __future__ import annotations

import os
import sys
import time
from pathlib import Path

import cv2
from PySide6 import QtCore, QtWidgets

from wingdigitizer.errors import Cancelled, InputError
from wingdigitizer.gui import style
from wingdigitizer.synthetic.demo import demo_project_path  # Qt-free: the model layer's

_CONFIGURED = False


def configure_pyqtgraph() -> None:
    """pyqtgraph options, set once: row-major images (OpenCV arrays display as they are)."""
    global _CONFIGURED
    if _CONFIGURED:
        return
    import pyqtgraph as pg

    pg.setConfigOptions(
        imageAxisOrder="row-major", antialias=False, foreground="#c8ced6", background="#15181d"
    )
    _CONFIGURED = True


_previous_handler = None


def _qt_messages(mode, context, message):
    # The offscreen platform cannot honour window size hints and says so for every window;
    # that is noise, not a problem. Everything else goes where it went before.
    if "propagateSizeHints" in message:
        return
    if _previous_handler is not None:
        _previous_handler(mode, context, message)
    else:
        sys.stderr.write(message + "\n")


def make_app(argv: list[str] | None = None) -> QtWidgets.QApplication:
    """The QApplication (created once), styled."""
    global _previous_handler
    app = QtWidgets.QApplication.instance()
    if app is None:
        if os.environ.get("QT_QPA_PLATFORM") == "offscreen":
            _previous_handler = QtCore.qInstallMessageHandler(_qt_messages)
        app = QtWidgets.QApplication(argv if argv is not None else [sys.argv[0]])
        app.setApplicationName("wingdigitizer")
        app.setOrganizationName("wingdigitizer")
        style.apply(app)
        # The window's OpenCV calls (sampling, levels and colour conversion of a few hundred
        # thousand screen pixels per view) are too small to gain from OpenCV's thread pool,
        # whose threads spin after every parallel call: ~25 % of a core here, taken from the
        # read-ahead decoders during playback. Decoding itself is one thread per camera.
        cv2.setNumThreads(1)
    configure_pyqtgraph()
    return app


_GC = None


def collect_garbage_on_gui_thread(interval_s: float = 1.0) -> None:
    """Run Python's cycle collector only on the GUI thread, from a timer (once per app).

    Left alone, the collector runs on whichever thread crosses its threshold: on a worker
    (a tracking run, the demo build, Monte Carlo) it would destroy garbage Qt objects
    there, which can crash or deadlock Qt. pyqtgraph's `GarbageCollector` disables the
    automatic collection and collects on a QTimer instead.
    """
    global _GC
    if _GC is None:
        from pyqtgraph.util.garbage_collector import GarbageCollector

        _GC = GarbageCollector(interval=interval_s)


def build_demo_with_progress(
    parent: QtWidgets.QWidget | None, demo_dir=None, n_frames: int | None = None
) -> Path | None:
    """Build the demo on a worker thread behind a progress dialog with Cancel."""
    from wingdigitizer.gui import messages
    from wingdigitizer.gui.jobs import Job

    dlg = QtWidgets.QProgressDialog(
        "Preparing the demo data (first time only)…", "Cancel", 0, 1000, parent
    )
    dlg.setWindowTitle("wingdigitizer demo")
    dlg.setMinimumDuration(300)
    dlg.setAutoClose(False)
    dlg.setAutoReset(False)
    job = Job("Building the demo", demo_project_path, demo_dir, n_frames=n_frames)
    loop = QtCore.QEventLoop()
    job.progress.connect(lambda f, m: (dlg.setValue(int(1000 * f)), dlg.setLabelText(m)))
    job.done.connect(loop.quit)
    dlg.canceled.connect(job.cancel)
    job.start()
    if not job.is_finished:
        loop.exec()
    dlg.close()
    dlg.deleteLater()
    if job.was_cancelled:
        return None
    if job.error is not None:
        messages.error(parent, "Cannot build the demo", str(job.error))
        return None
    return job.result


def render_screenshot(
    window: QtWidgets.QWidget, path: str | os.PathLike, settle_s: float = 0.3
) -> Path:
    """Lay out and draw ``window`` into a PNG file (works offscreen)."""
    app = QtWidgets.QApplication.instance()
    end = time.monotonic() + settle_s
    while time.monotonic() < end:  # let timers (deferred refreshes, read-ahead) run
        app.processEvents(QtCore.QEventLoop.ProcessEventsFlag.AllEvents, 50)
        time.sleep(0.01)
    from wingdigitizer.io.atomic import replacing

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    # Through the atomic writer: a failed grab leaves the old file, and an existing file of
    # another kind (a project) is never replaced by an image.
    # The temporary name ends like the target, so Qt picks the format the name asks for.
    with replacing(path, suffix=path.suffix or ".png", kind="png", what="screenshot") as tmp:
        if not window.grab().save(str(tmp)):
            raise InputError("could not write the screenshot", path=path)
    return path


def run_gui(
    project_path: str | os.PathLike | None = None,
    *,
    demo: bool = False,
    screenshot: str | os.PathLike | None = None,
    demo_dir: str | os.PathLike | None = None,
) -> int:
    """Run the GUI; returns the process exit code.

    Parameters
    ----------
    project_path : path-like, optional
        A ``.wdproj`` to open.
    demo : bool
        Build the demo once into its cache (`wingdigitizer.synthetic.demo.default_demo_dir`
        or ``demo_dir``) and open its project.
    screenshot : path-like, optional
        Render the loaded window to this PNG and exit (no interaction).
    demo_dir : path-like, optional
        Where the demo data is built and cached.
    """
    from wingdigitizer.gui import messages
    from wingdigitizer.gui.main_window import MainWindow

    app = make_app()
    if not screenshot:  # an interactive session: workers run beside the GUI thread
        collect_garbage_on_gui_thread()
    from wingdigitizer.gui import preferences
    from wingdigitizer.gui.icons import app_icon

    app.setWindowIcon(app_icon())
    # A damaged settings store must not stop the window: bad values fall back to defaults.
    prefs, bad_prefs = preferences.load_checked()
    win = MainWindow(cache_bytes=prefs.cache_bytes, autosave_interval_s=None if screenshot else 3.0)
    preferences.apply(win, prefs)
    if bad_prefs:
        win.statusBar().showMessage(
            f"Invalid preferences reset to defaults: {', '.join(bad_prefs)}", 15000
        )
    if screenshot:
        # Nothing may wait for a click: record messages instead, print them.
        log_ctx = messages.intercept(answers={"question": False})
        log = log_ctx.__enter__()
    else:
        log_ctx = log = None
    code = 0
    try:
        win.show()
        if demo:
            if screenshot:
                try:
                    project_path = demo_project_path(demo_dir)
                except (InputError, Cancelled, OSError) as exc:
                    print(f"error: cannot build the demo: {exc}", file=sys.stderr)
                    return 2
            else:
                project_path = build_demo_with_progress(win, demo_dir)
        # A screenshot only looks: a project open elsewhere (or on a read-only mount) is
        # shown read-only instead of refused.
        if project_path is not None and not win.open_project(
            project_path, read_only=None if screenshot else False
        ):
            code = 2
        if screenshot:
            out = render_screenshot(win, screenshot)
            for req in log or []:
                print(f"{req.level}: {req.title}: {req.text}", file=sys.stderr)
            print(f"wrote {out}")
            win.close()
            return code
        return int(app.exec())
    finally:
        if screenshot:
            # Close while the intercept is still in place: whatever the window asks on the
            # way out ("Save changes?") is answered, never shown as a modal box that waits.
            win.close()
            win.deleteLater()
            app.processEvents()
        if log_ctx is not None:
            log_ctx.__exit__(None, None, None)
