"""Menus, toolbar and shortcuts built from the `ActionTable` (the Qt side of `actions`).

`ActionBinder` turns every `ActionSpec` into one `QAction` (keys, tip, icon, checkable),
puts it in its menu (separators between sections) and the toolbar, and keeps the enabled
states and state-dependent texts up to date with `update` (it replaces a hand-kept list).
A feature module adds an action later with `add` (the window's ``add_action``).
"""

from __future__ import annotations

from collections.abc import Callable

from PySide6 import QtCore, QtGui, QtWidgets

from wingdigitizer.gui.actions import ActionSpec, ActionTable
from wingdigitizer.gui.icons import icon


class ActionBinder:
    """The QActions of ``table`` on ``window``; ``actions[name]`` is the QAction."""

    def __init__(self, window: QtWidgets.QMainWindow, table: ActionTable, workbench) -> None:
        self.window = window
        self.table = table
        self.workbench = workbench
        self.actions: dict[str, QtGui.QAction] = {}
        self.menus: dict[str, QtWidgets.QMenu] = {}
        self._last_section: dict[str, str] = {}
        self.toolbar: QtWidgets.QToolBar | None = None
        self._toolbar_section = None

    # ------------------------------------------------------------ build
    def _qaction(self, spec: ActionSpec) -> QtGui.QAction:
        a = QtGui.QAction(spec.text, self.window)
        if spec.shortcuts:
            a.setShortcuts([QtGui.QKeySequence(s) for s in spec.shortcuts])
            a.setShortcutContext(QtCore.Qt.ShortcutContext.WindowShortcut)
        if spec.tip:
            a.setStatusTip(spec.tip)
            keys = ", ".join(QtGui.QKeySequence(s).toString() for s in spec.shortcuts)
            a.setToolTip(f"{spec.tip} ({keys})" if keys else spec.tip)
        if spec.icon:
            a.setIcon(icon(spec.icon))
        if spec.toolbar:
            a.setIconText(spec.toolbar)
        a.setCheckable(spec.checkable)
        if spec.checkable:
            a.setChecked(spec.checked)
        a.triggered.connect(self._runner(spec))
        self.window.addAction(a)  # shortcuts work wherever the focus is in the window
        self.actions[spec.name] = a
        return a

    def _runner(self, spec: ActionSpec) -> Callable[[], None]:
        def run(*_):
            spec.run(self.workbench, self.window)

        return run

    def menu(self, title: str) -> QtWidgets.QMenu:
        """The menu ``title``, created (before Help) if it does not exist yet."""
        m = self.menus.get(title)
        if m is None:
            mb = self.window.menuBar()
            help_menu = self.menus.get("&Help")
            if help_menu is not None and title != "&Help":
                m = QtWidgets.QMenu(title, mb)
                mb.insertMenu(help_menu.menuAction(), m)
            else:
                m = mb.addMenu(title)
            self.menus[title] = m
        return m

    def _place(self, spec: ActionSpec, a: QtGui.QAction) -> None:
        if spec.menu:
            m = self.menu(spec.menu)
            last = self._last_section.get(spec.menu)
            if last is not None and last != spec.section:
                m.addSeparator()
            self._last_section[spec.menu] = spec.section
            m.addAction(a)
        if spec.toolbar and self.toolbar is not None:
            if self._toolbar_section not in (None, spec.toolbar_section):
                self.toolbar.addSeparator()
            self._toolbar_section = spec.toolbar_section
            self.toolbar.addAction(a)

    def build(self, toolbar: QtWidgets.QToolBar) -> None:
        """Create every action of the table, the menus and the toolbar."""
        self.toolbar = toolbar
        for title in self.table.menu_names():
            self.menu(title)
        for spec in self.table:
            self._place(spec, self._qaction(spec))

    def add(self, spec: ActionSpec) -> QtGui.QAction:
        """Register ``spec`` and build it now (a feature module's action); an action the
        table already holds (`actions.default_actions` declares the features' too) is
        returned as built."""
        built = self.table.specs.get(spec.name)
        if (
            spec.name in self.actions
            and built is not None
            and (built.text, built.menu, built.shortcuts) == (spec.text, spec.menu, spec.shortcuts)
        ):
            return self.actions[spec.name]
        self.table.register(spec)
        a = self._qaction(spec)
        self._place(spec, a)
        self.update()
        return a

    # ------------------------------------------------------------ state
    def update(self) -> None:
        """Enabled states and state-dependent texts, from the workbench."""
        wb = self.workbench
        for spec in self.table:
            a = self.actions.get(spec.name)
            if a is None:
                continue
            if spec.enabled is not None:
                a.setEnabled(bool(spec.enabled(wb)))
            if spec.text_when is not None:
                a.setText(spec.text_when(wb))
