"""Help > Keyboard and mouse (F1): the table `actions.shortcuts_html` makes of the actions."""

from __future__ import annotations

from PySide6 import QtCore, QtWidgets

from wingdigitizer.gui.actions import ActionTable, shortcuts_html


class HelpDialog(QtWidgets.QDialog):
    """A non-modal window with the key table; kept open beside the views while working."""

    def __init__(self, table: ActionTable, parent: QtWidgets.QWidget | None = None) -> None:
        super().__init__(parent)
        self.setWindowTitle("Keyboard and mouse")
        self.setWindowFlag(QtCore.Qt.WindowType.WindowContextHelpButtonHint, False)
        lay = QtWidgets.QVBoxLayout(self)
        self.browser = QtWidgets.QTextBrowser()
        self.browser.setOpenLinks(False)
        lay.addWidget(self.browser)
        box = QtWidgets.QDialogButtonBox(QtWidgets.QDialogButtonBox.StandardButton.Close)
        box.rejected.connect(self.close)
        lay.addWidget(box)
        self.resize(640, 720)
        self.set_table(table)

    def set_table(self, table: ActionTable) -> None:
        """Fill in the table (again: feature modules add actions after the window is built)."""
        self.browser.setHtml(shortcuts_html(table))


def show_help(window) -> HelpDialog:
    """Show (or raise) the window's help dialog, up to date with its action table."""
    dlg = getattr(window, "_help_dialog", None)
    if dlg is None:
        dlg = window._help_dialog = HelpDialog(window.binder.table, window)
    else:
        dlg.set_table(window.binder.table)
    if dlg.isVisible():
        dlg.raise_()  # already open behind the main window
    else:
        dlg.show()
    return dlg
