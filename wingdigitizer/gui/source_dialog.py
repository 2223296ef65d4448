"""One dialog to choose a camera's source: a video file, or a folder of images.

Qt's file dialogs choose either files or folders. `SourceFileDialog` is the (non-native)
file dialog with one more button, *Use this folder*, which takes the folder selected in
the list, or else the folder shown: a recording is picked with *Open*, an image sequence
with *Use this folder*, in the same dialog. `choose_source` opens it through
`messages` (so that tests can answer it: request level ``"source"``).
"""

from __future__ import annotations

import os

from PySide6 import QtWidgets

from wingdigitizer.gui import messages

RECORDINGS = "Recordings (*.avi *.mp4 *.mov *.mkv *.cine *.cihx *.cih *.mraw *.npy);;All files (*)"


class SourceFileDialog(QtWidgets.QFileDialog):
    """A file dialog that also accepts a folder (an image sequence)."""

    def __init__(
        self, parent=None, title: str = "Camera source", start: str = "", filter: str = RECORDINGS
    ) -> None:
        super().__init__(parent, title, start, filter)
        self.setOption(QtWidgets.QFileDialog.Option.DontUseNativeDialog, True)
        self.setFileMode(QtWidgets.QFileDialog.FileMode.ExistingFile)
        self.setLabelText(QtWidgets.QFileDialog.DialogLabel.Accept, "Open video")
        self.chosen_folder: str | None = None
        self.folder_button = QtWidgets.QPushButton("Use this folder (images)")
        self.folder_button.setToolTip(
            "Use the selected folder, or the folder shown, as this camera's image sequence"
        )
        self.folder_button.clicked.connect(self.use_folder)
        box = self.findChild(QtWidgets.QDialogButtonBox)
        if box is not None:
            box.addButton(self.folder_button, QtWidgets.QDialogButtonBox.ButtonRole.ActionRole)

    def use_folder(self) -> None:
        """Accept the selected folder (or the folder shown)."""
        sel = [p for p in self.selectedFiles() if os.path.isdir(p)]
        self.chosen_folder = sel[0] if sel else self.directory().absolutePath()
        self.done(QtWidgets.QDialog.DialogCode.Accepted)

    def path(self) -> str | None:
        """The chosen video file or folder (None if cancelled)."""
        if self.result() != QtWidgets.QDialog.DialogCode.Accepted:
            return None
        if self.chosen_folder:
            return self.chosen_folder
        files = self.selectedFiles()
        return files[0] if files else None


def _ask(parent, req: messages.Request):
    dlg = SourceFileDialog(parent, req.title, str(req.options.get("start", "")))
    try:
        dlg.exec()
        return dlg.path()
    finally:
        dlg.deleteLater()


def choose_source(parent, title: str, *, start: str = "") -> str | None:
    """Ask for a video file or a folder of images in one dialog; None if cancelled."""
    return messages.ask_custom(parent, "source", title, _ask, start=start)
