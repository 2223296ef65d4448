"""Option helpers every command shares, so one option means one thing everywhere.

Each ``add_*`` function declares an option on a command's parser and the matching
function reads its value back (after ``parse_args``): sizes, pixel origins, length units,
the output file with ``--force``, the progress display with ``-q``, and the verbosity and
log file every command takes (``-v``, ``--log-file``). A new command uses these instead of
declaring its own, as pip's ``cli/cmdoptions.py`` does for its commands.

Values are checked after parsing (not by an ``argparse`` ``type=``), so that bad input is
one ``error:`` line from `wingdigitizer.cli.entry.main`, never argparse's usage block.

This module holds no command and does no work; it imports the model only inside functions.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Mapping, Sequence
from pathlib import Path

from wingdigitizer.errors import InputError

__all__ = [
    "FORCE_HELP",
    "ORIGINS",
    "ORIGIN_HELP",
    "Progress",
    "add_force",
    "add_image_size",
    "add_origin",
    "add_output",
    "add_quiet",
    "add_units",
    "add_verbosity",
    "check_output",
    "image_size_list",
    "image_sizes",
    "progress_from",
]

#: The two pixel origins of the DLT tools (see wingdigitizer.io.dlt).
ORIGINS = ("upper-left", "lower-left")

#: The pixel origins of DLT tools, as their own code states them (see wingdigitizer.io.dlt).
ORIGIN_HELP = (
    "the DLT's pixel origin: upper-left for DLTdv8 (default; its code calls the "
    "image origin upper left), lower-left for DLTdv 5-7, easyWand 5 and Argus"
)


def add_origin(p, *, help: str = ORIGIN_HELP, default: str | None = "upper-left") -> None:
    """``--origin upper-left|lower-left``: the pixel origin of a file of another tool."""
    p.add_argument("--origin", choices=ORIGINS, default=default, help=help)


def add_image_size(p, *, help: str, required: bool = False, several: bool = False) -> None:
    """``--image-size WxH`` (or ``NAME=WxH``), the one declaration of image sizes.

    ``several``: more than one size may follow one flag (``--image-size 1024x1024 1280x512``)
    as well as the flag repeated; only for commands whose positionals come before it. Read the
    values back with `image_sizes` or `image_size_list`.
    """
    if several:
        p.add_argument(
            "--image-size", action="extend", nargs="+", required=required, metavar="WxH", help=help
        )
    else:
        p.add_argument("--image-size", action="append", required=required, metavar="WxH", help=help)


def image_sizes(values: Sequence[str] | None):
    """The ``--image-size`` values: a list of (w, h), a dict camera name -> (w, h), or None."""
    from wingdigitizer.validate import parse_image_sizes

    return parse_image_sizes(values, "--image-size")


def image_size_list(values: Sequence[str] | None) -> list[tuple[int, int]] | None:
    """The ``--image-size`` values as a plain list (no ``NAME=WxH``), or None if none given."""
    sizes = image_sizes(values)
    if isinstance(sizes, Mapping):
        raise InputError("--image-size: this command takes WxH in order, not NAME=WxH")
    return sizes


def add_units(p, *, choices: Sequence[str], default: str | None, help: str) -> None:
    """``--units``: the length unit of a file read or written (the model is in mm)."""
    p.add_argument("--units", choices=tuple(choices), default=default, help=help)


#: The help of every command's ``--force`` (one option, declared once by `add_force`).
FORCE_HELP = (
    "write the output even where a check refuses it: it is one of the command's "
    "input files, or an existing file of another kind"
)


def add_force(p, help: str = FORCE_HELP) -> None:
    """``--force`` (see `check_output`), once: a second call on the same parser adds nothing,
    so a command and the helpers it uses may each ask for it."""
    if "--force" not in getattr(p, "_option_string_actions", {}):
        p.add_argument("--force", action="store_true", help=help)


def add_output(
    p, *, metavar: str, help: str, required: bool = True, force: bool = True, force_extra: str = ""
) -> None:
    """``-o/--output`` and (``force``) ``--force``: see `check_output`; ``force_extra`` adds
    to ``--force``'s help what else the command then does."""
    p.add_argument("-o", "--output", required=required, metavar=metavar, help=help)
    if force:
        add_force(p, FORCE_HELP + force_extra)


def check_output(
    path,
    what: str = "output file",
    *,
    inputs: Sequence = (),
    force: bool = False,
    kind: str | None = None,
    option: str = "-o",
) -> None:
    """Fail now, in one line, if a command's output could not be written (before the work).

    An output that is one of the command's ``inputs`` (``-o calib.json`` for the calibration
    being exported) would replace what the command reads: refused unless ``force``. With
    ``kind``, `wingdigitizer.io.atomic.check_writable` also judges an existing file's kind
    (``force`` and ``option`` passed on).
    """
    from wingdigitizer.io.atomic import check_writable, real_target

    if path is None:
        return
    if not force:
        target = real_target(path)
        for given in inputs:
            if given is not None and Path(given).exists() and real_target(given) == target:
                raise InputError(
                    f"{option} is the input file {given} too: writing the {what} "
                    "would replace it; give another name, or --force",
                    path=path,
                )
    extra = {} if kind is None else {"kind": kind, "force": force, "option": option}
    check_writable(path, what=what, **extra)


def add_quiet(p, help: str = "no progress messages") -> None:
    """``-q/--quiet``: no progress display on stderr."""
    p.add_argument("-q", "--quiet", action="store_true", help=help)


def add_verbosity(p, *, top_level: bool = False) -> None:
    """``-v/--verbose`` (repeatable) and ``--log-file FILE``, on the main parser and each command.

    The commands' copies default to `argparse.SUPPRESS`, so that ``wingdigitizer -v calibrate``
    and ``wingdigitizer calibrate -v`` both count.
    """
    kw = {} if top_level else {"default": argparse.SUPPRESS}
    p.add_argument(
        "-v",
        "--verbose",
        action="count",
        **({"default": 0} if top_level else kw),
        help="more messages on stderr: -v the steps, -vv everything (debug)",
    )
    p.add_argument(
        "--log-file",
        metavar="LOG",
        **({"default": None} if top_level else kw),
        help="also write every message, with tracebacks of internal errors, to LOG",
    )


class Progress:
    """A progress display on stderr: one redrawn bar on a terminal, else a line per step.

    Called as ``progress(fraction, message)`` (the library's ``progress=`` callback). Off a
    terminal it prints a line when the message changes or another 10% is done, so logs stay
    short. `phase` names the stage shown before the bar; `end` finishes the bar's line.
    """

    def __init__(self, stream=None, width: int = 30) -> None:
        self.stream = sys.stderr if stream is None else stream
        self.width = width
        self.tty = hasattr(self.stream, "isatty") and self.stream.isatty()
        self._last = -1
        self._message = None
        self._phase = ""
        self._open = False

    def phase(self, name: str) -> None:
        self._phase, self._last, self._message = name, -1, None

    def __call__(self, fraction: float, message: str = "") -> None:
        pct = int(100 * fraction)
        prefix = f"{self._phase}: " if self._phase else ""
        if self.tty:
            n = int(self.width * fraction)
            self.stream.write(
                f"\r{prefix}[{'#' * n}{'.' * (self.width - n)}] {pct:3d}% {message[:50]:<50}"
            )
            self.stream.flush()
            self._open = True
        elif message != self._message or pct // 10 != self._last // 10:
            self.stream.write(f"{prefix}[{pct:3d}%] {message}\n")
            self.stream.flush()
        self._last, self._message = pct, message

    def end(self) -> None:
        if self.tty and self._open:
            self.stream.write("\n")
            self.stream.flush()
            self._open = False


def progress_from(args: argparse.Namespace) -> Progress | None:
    """The command's progress display, or None with ``-q``."""
    return None if getattr(args, "quiet", False) else Progress()


def write_unless_absurd(result, output, *, force: bool = False) -> int:
    """A calibrating command's end: print the report, then write it, or refuse (exit code 2).

    A result with `absurd_reasons` is not written unless ``force``; then the reasons go
    into the report's warnings (``report["refused_but_forced"]``) and to stderr.
    Returns the exit code.
    """
    from wingdigitizer.calibration.sanity import absurd_reasons

    reasons = absurd_reasons(result.report)
    print(result.summary())
    if reasons and not force:
        print(
            f"error: this calibration cannot be right: {'; '.join(reasons)}; nothing written "
            f"to {output} (--force writes it anyway)",
            file=sys.stderr,
        )
        return 2
    if reasons:
        result.report["refused_but_forced"] = reasons
        result.report.setdefault("warnings", []).extend(reasons)
        for r in reasons:
            print(f"warning: {r} (written because of --force)", file=sys.stderr)
    path = result.save(output)
    print(f"wrote {path}")
    return 0
