"""The Qt desktop GUI: a thin view over the headless model.

This is the only subpackage that imports PySide6 or pyqtgraph, and it does so
lazily: importing `wingdigitizer.gui` or `wingdigitizer.cli.gui` does not load
Qt, so the command-line tool starts fast and works on machines without a
display. Everything the GUI does to the data goes through the same model
methods a script would call (`wingdigitizer.digitize.Session`,
`wingdigitizer.io.project`, `wingdigitizer.media`).

Modules
-------
app             `run_gui`: QApplication set-up, the demo, ``--screenshot``
cli             `add_parsers`: the ``gui`` and ``demo`` subcommands (no Qt import)
main_window     `MainWindow`: layout and wiring; `add_action` / `add_dock` for feature modules
actions         every action declared once (`ActionSpec`, `ActionTable`; no Qt); key tables
menus           `ActionBinder`: QActions, menus, toolbar, enabled states from the table
playback        `Playback`: play timer, read-ahead, stalls
project_controller  `ProjectController`: open/save/close, autosave, DLTdv8, sources
preferences     `Preferences` read/written in one place, and their dialog
view_grid       `ViewGrid`: the camera views, frames, levels; renders a `FrameView`
frame_panels    `FramePanels`: points table, 3D info, outlier queue and their throttles
window_parts    welcome page, frame bar, status bar; view_state: what the project keeps
point_dialogs   the Points menu's dialogs
icons           icons from resources/icons (importlib.resources through _resources)
camera_view     `CameraView`: one camera's image, zoom/pan, overlays, mouse digitizing
image_item      `FrameImageItem`: the frame sampled at screen resolution, levels applied
overlays        `ViewOverlay` (everything drawn over a frame, one item) and the ring
coords          the one place that knows pyqtgraph's pixel convention
navigation      re-exports the headless `digitize.navigation.Navigation`
bridge          `ModelBridge`: model signals -> Qt signals on the GUI thread
frames          `open_frames`: sources -> `FrameCache` + offsets, problems (no Qt)
new_project     the New-project dialog and the checks it makes
points_panel    points table and point x frame coverage map
outliers_panel  the RPE outlier queue
info_panel      the selected point in 3D, and the 3D view (or its fallback)
display_panel   black/white levels, gamma and histogram of the active view
jobs            long jobs on a worker thread, with progress and cancel
messages        message boxes and file dialogs behind a hook tests intercept
style           dark palette (no style sheets: they slow painting down)
"""
