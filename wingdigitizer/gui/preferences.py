"""The user's preferences: read and written in one place (`QSettings`), and their dialog.

`Preferences` is a plain value (frame-cache memory, big step, first frame number); `load` and `store` are the
only code that touches the settings store, `edit` is the dialog. The window applies a
`Preferences` with ``MainWindow.apply_preferences``.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

from PySide6 import QtCore, QtWidgets

from wingdigitizer.gui import frame_numbers
from wingdigitizer.gui.view_state import clean_preference

ORGANIZATION = APPLICATION = "wingdigitizer"


@dataclass(frozen=True)
class Preferences:
    cache_mb: int = 1024  #: frame-cache memory bound, MB (all cameras together)
    big_step: int = 10  #: frames per big step (Shift+F / Shift+B)
    #: the number the GUI shows for frame 0: 1 as DLTdv8 users count, or 0 as files do
    first_frame: int = 1

    @property
    def cache_bytes(self) -> int:
        return int(self.cache_mb) << 20


def _settings() -> QtCore.QSettings:
    return QtCore.QSettings(ORGANIZATION, APPLICATION)


def load() -> Preferences:
    """The stored preferences (defaults for what is missing or unreadable)."""
    return load_checked()[0]


def load_checked() -> tuple[Preferences, list[str]]:
    """The stored preferences, and the names of stored values that were invalid.

    A non-numeric or out-of-range value (a damaged settings store) falls back to the
    default, and its name is listed, so that the window can say so.
    """
    s, d = _settings(), Preferences()
    bad: list[str] = []

    def value(key, default, lo, hi):
        v, ok = clean_preference(s.value(key), default, lo, hi)
        if not ok:
            bad.append(key)
        return v

    prefs = Preferences(
        cache_mb=value("cache_mb", d.cache_mb, 64, 1 << 20),
        big_step=value("big_step", d.big_step, 2, 10000),
        first_frame=value("first_frame", d.first_frame, 0, 1),
    )
    return prefs, bad


def store(prefs: Preferences) -> None:
    s = _settings()
    s.setValue("cache_mb", int(prefs.cache_mb))
    s.setValue("big_step", int(prefs.big_step))
    s.setValue("first_frame", int(prefs.first_frame))


def edit(parent: QtWidgets.QWidget, prefs: Preferences) -> Preferences | None:
    """The Preferences dialog; the new preferences, or None if cancelled."""
    dlg = QtWidgets.QDialog(parent)
    dlg.setWindowTitle("Preferences")
    form = QtWidgets.QFormLayout(dlg)
    mem = QtWidgets.QSpinBox()
    mem.setRange(64, 1 << 20)
    mem.setSuffix(" MB")
    mem.setValue(prefs.cache_mb)
    big = QtWidgets.QSpinBox()
    big.setRange(2, 10000)
    big.setValue(prefs.big_step)
    form.addRow("Frame cache memory", mem)
    form.addRow("Big step (Shift+F / Shift+B)", big)
    first = QtWidgets.QComboBox()
    first.addItem("1 (as DLTdv8 counts)", 1)
    first.addItem("0 (as files, scripts and the CLI count)", 0)
    first.setCurrentIndex(0 if prefs.first_frame == 1 else 1)
    first.setToolTip("How the window numbers frames; files and the API always count from 0")
    form.addRow("First frame is number", first)
    box = QtWidgets.QDialogButtonBox(
        QtWidgets.QDialogButtonBox.StandardButton.Ok
        | QtWidgets.QDialogButtonBox.StandardButton.Cancel
    )
    box.accepted.connect(dlg.accept)
    box.rejected.connect(dlg.reject)
    form.addRow(box)
    try:
        if dlg.exec() == QtWidgets.QDialog.DialogCode.Accepted:
            return replace(
                prefs,
                cache_mb=mem.value(),
                big_step=big.value(),
                first_frame=int(first.currentData()),
            )
        return None
    finally:
        dlg.deleteLater()


def current(window) -> Preferences:
    """The preferences in effect in ``window``."""
    return Preferences(
        cache_mb=window.cache_bytes >> 20,
        big_step=window.big_step,
        first_frame=frame_numbers.first(),
    )


def apply(window, prefs: Preferences) -> None:
    window.set_cache_bytes(prefs.cache_bytes)
    window.big_step = prefs.big_step
    if prefs.first_frame != frame_numbers.first():
        frame_numbers.set_first(prefs.first_frame)
        window.renumber_frames()


def edit_and_apply(window) -> None:
    """Edit > Preferences: the dialog, then apply and store what was chosen."""
    p = edit(window, current(window))
    if p is not None:
        apply(window, p)
        store(p)
