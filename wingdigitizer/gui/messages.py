"""Message boxes and file dialogs, behind one hook that tests (and scripts) can intercept.

Every question the GUI asks the user and every error it reports goes through
`notify`, `ask` or one of the ``choose_*`` functions here, never through
`QMessageBox` / `QFileDialog` directly. By default they open the usual modal
Qt dialogs. `intercept` replaces them for a block of code with a handler that
records each request and answers it without showing anything, so tests never
hang on a modal dialog:

>>> with intercept(answers={"question": True}) as log:  # doctest: +SKIP
...     window.open_project(bad_path)
>>> log[0].level, log[0].text                        # doctest: +SKIP
('error', '...: not an HDF5 file')

This module deliberately holds no GUI state beyond the current handler.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Any, Literal

Level = Literal[
    "info", "warning", "error", "question", "text", "open", "save", "directory", "source"
]


@dataclass(frozen=True)
class Request:
    """One message or dialog the GUI wants to show.

    Attributes
    ----------
    level : {"info", "warning", "error", "question", "text", "open", "save", "directory"}
    title, text : str
    details : str
        Longer text (a traceback, a list of files) shown behind "Show details".
    options : dict
        Dialog-specific: ``filter`` and ``start`` for file dialogs, ``default`` for questions
        and text input.
    """

    level: Level
    title: str
    text: str
    details: str = ""
    options: dict = field(default_factory=dict)


Handler = Callable[[Any, Request], Any]

_lock = threading.Lock()
_handler: Handler | None = None  # None: the Qt dialogs below


def _qt_handler(parent: Any, req: Request) -> Any:
    from PySide6 import QtWidgets

    if "show" in req.options:  # `ask_custom`
        return req.options["show"](parent, req)

    if req.level in ("open", "save", "directory"):
        start = str(req.options.get("start", ""))
        filt = req.options.get("filter", "")
        if req.level == "open":
            path, _ = QtWidgets.QFileDialog.getOpenFileName(parent, req.title, start, filt)
        elif req.level == "save":
            path, _ = QtWidgets.QFileDialog.getSaveFileName(parent, req.title, start, filt)
        else:
            path = QtWidgets.QFileDialog.getExistingDirectory(parent, req.title, start)
        return path or None
    if req.level == "text":
        text, ok = QtWidgets.QInputDialog.getText(
            parent, req.title, req.text, text=str(req.options.get("default", ""))
        )
        return text if ok else None
    icon = {
        "info": QtWidgets.QMessageBox.Icon.Information,
        "warning": QtWidgets.QMessageBox.Icon.Warning,
        "error": QtWidgets.QMessageBox.Icon.Critical,
        "question": QtWidgets.QMessageBox.Icon.Question,
    }[req.level]
    box = QtWidgets.QMessageBox(icon, req.title, req.text, parent=parent)
    if req.details:
        box.setDetailedText(req.details)
    if req.level == "question":
        yes, no = QtWidgets.QMessageBox.StandardButton.Yes, QtWidgets.QMessageBox.StandardButton.No
        box.setStandardButtons(yes | no)
        box.setDefaultButton(yes if req.options.get("default", True) else no)
        return box.exec() == yes
    box.exec()
    return None


def _dispatch(parent: Any, req: Request) -> Any:
    with _lock:
        handler = _handler
    return (handler or _qt_handler)(parent, req)


def notify(
    parent: Any,
    level: Literal["info", "warning", "error"],
    title: str,
    text: str,
    details: str = "",
) -> None:
    """Show a message (modal by default; recorded under `intercept`)."""
    _dispatch(parent, Request(level, title, text, details))


def error(parent: Any, title: str, text: str, details: str = "") -> None:
    """Report a failure the user can act on; ``text`` should say what and where."""
    notify(parent, "error", title, text, details)


def ask(parent: Any, title: str, text: str, *, default: bool = True) -> bool:
    """Ask a yes/no question; returns True for yes."""
    return bool(_dispatch(parent, Request("question", title, text, options={"default": default})))


def ask_text(parent: Any, title: str, label: str, *, default: str = "") -> str | None:
    """Ask for one line of text; None if cancelled."""
    return _dispatch(parent, Request("text", title, label, options={"default": default}))


def choose_open_file(parent: Any, title: str, *, filter: str = "", start: str = "") -> str | None:
    """Ask for an existing file; None if cancelled."""
    return _dispatch(parent, Request("open", title, "", options={"filter": filter, "start": start}))


def choose_save_file(parent: Any, title: str, *, filter: str = "", start: str = "") -> str | None:
    """Ask for a file name to write; None if cancelled."""
    return _dispatch(parent, Request("save", title, "", options={"filter": filter, "start": start}))


def choose_directory(parent: Any, title: str, *, start: str = "") -> str | None:
    """Ask for a folder; None if cancelled."""
    return _dispatch(parent, Request("directory", title, "", options={"start": start}))


def ask_custom(
    parent: Any, level: str, title: str, show: Callable[[Any, Request], Any], **options: Any
) -> Any:
    """A dialog of another module (``show(parent, request)`` opens it), interceptable as
    ``level`` like the others (e.g. ``"source"``: `source_dialog.choose_source`)."""
    return _dispatch(parent, Request(level, title, "", options={**options, "show": show}))  # type: ignore[arg-type]


def set_handler(handler: Handler | None) -> Handler | None:
    """Route all requests to ``handler(parent, request)`` (None: Qt dialogs); returns the old one."""
    global _handler
    with _lock:
        old, _handler = _handler, handler
    return old


@contextmanager
def intercept(answers: dict[str, Any] | None = None) -> Iterator[list[Request]]:
    """Record requests instead of showing dialogs, inside a ``with`` block.

    Parameters
    ----------
    answers : dict, optional
        Reply per level: ``{"question": False, "open": "/tmp/x.csv"}``. A value
        may be a callable ``f(request)``. Questions default to their ``default``
        option, text input and file dialogs to None (cancelled).

    Yields
    ------
    list of Request
        Filled in as the GUI makes requests.
    """
    answers = dict(answers or {})
    log: list[Request] = []

    def handler(parent: Any, req: Request) -> Any:
        log.append(req)
        if req.level in answers:
            a = answers[req.level]
            return a(req) if callable(a) else a
        if req.level == "question":
            return req.options.get("default", True)
        return None

    old = set_handler(handler)
    try:
        yield log
    finally:
        set_handler(old)
