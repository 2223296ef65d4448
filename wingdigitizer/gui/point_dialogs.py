"""The Points menu's dialogs: add, rename, delete (with a question) and import names.

Each is one function of the parent widget and the `Workbench`; the data changes through
one `Session` method (`add_point`, `rename_point`, `delete_point`, `import_point_names`).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from wingdigitizer.errors import InputError
from wingdigitizer.gui import messages


def add_point(parent, wb) -> None:
    s = wb.session
    if s is None:
        return
    text = messages.ask_text(
        parent, "Add point", "Name (or 'group: name'):", default=f"pt{s.n_points + 1}"
    )
    if not text:
        return
    group, _, name = text.rpartition(":")
    try:
        i = s.add_point(name.strip(), group.strip())
    except InputError as exc:
        messages.error(parent, "Cannot add the point", str(exc))
        return
    wb.select_point(i)


def rename_point(parent, wb) -> None:
    s, p = wb.session, wb.nav.point
    if s is None or p < 0:
        return
    text = messages.ask_text(parent, "Rename point", "New name:", default=s.point_names[p])
    if not text or text == s.point_names[p]:
        return
    try:
        s.rename_point(p, text.strip())
    except InputError as exc:
        messages.error(parent, "Cannot rename the point", str(exc))


def delete_point(parent, wb) -> None:
    s, p = wb.session, wb.nav.point
    if s is None or p < 0:
        return
    n = int(np.isfinite(s.xy[:, :, p, 0]).sum())
    if n and not messages.ask(
        parent,
        "Delete point",
        f"Delete '{s.point_names[p]}' and its {n} observations? (Ctrl+Z undoes it.)",
        default=False,
    ):
        return
    s.delete_point(p)


def import_point_names(parent, wb) -> str | None:
    """Returns a status-bar message, or None."""
    s = wb.session
    if s is None:
        return None
    path = messages.choose_open_file(
        parent, "Import point names", filter="Text (*.txt *.csv);;All files (*)"
    )
    if not path:
        return None
    try:
        added = s.import_point_names(path)
    except (InputError, OSError) as exc:
        messages.error(parent, "Cannot import point names", str(exc))
        return None
    return f"added {len(added)} points from {Path(path).name}"
