"""The Qt desktop GUI: a thin view over the headless model.

This is the only subpackage that imports PySide6 or pyqtgraph, and it does so
lazily: importing `wingdigitizer.gui` or `wingdigitizer.gui.cli` does not load
Qt, so the command-line tool starts fast and works on machines without a
display. Everything the GUI does to the data goes through the same model
methods a script would call (`wingdigitizer.digitize.Session`,
`wingdigitizer.io.project`, `wingdigitizer.media`).

Modules
-------
app          `run_gui`: QApplication set-up, the window, ``--screenshot``
cli          `add_parsers`: the ``gui`` and ``demo`` subcommands
main_window  `MainWindow`: docks, menus, toolbar, status bar; wires views to the model
camera_view  `CameraView`: one camera's image, zoom/pan, overlays, mouse digitizing
frames       `FrameProvider`: per-camera frame caches, offsets, read-ahead hints
panels       points table + coverage, outlier queue, point info + 3D view, display levels
jobs         long jobs in a worker thread with progress and cancel
messages     message boxes and file dialogs behind a hook tests can intercept
coords       the one place that knows pyqtgraph's pixel convention
"""
