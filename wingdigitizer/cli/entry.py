"""`wingdigitizer <command>`: the top-level parser and `main`, the console script.

Each subcommand is a thin wrapper over a library function, in a module of its own in this
package (`COMMAND_MODULES`). `main` turns every failure into one line: bad input is
``error: ...`` with exit code 2, never a traceback; an unforeseen exception is
``internal error: ...`` with exit code 1 and its traceback written to a log file; Ctrl+C
exits with 130. `console_main` (the console script and ``python -m wingdigitizer``) runs
`main` and then ends the process with `exit_now`: its outputs flushed and its exit handlers
run, without the interpreter's teardown of every module it imported.
"""

from __future__ import annotations

import argparse
import atexit
import importlib
import logging
import os
import sys
import threading
import traceback
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from wingdigitizer import __version__
from wingdigitizer.cli.options import add_verbosity
from wingdigitizer.errors import Cancelled, InputError

log = logging.getLogger(__name__)

#: Modules that add subcommands: each has ``add_parser(subparsers)`` (or ``add_parsers``) and
#: sets ``func`` on its parser. A new command adds one line here.
COMMAND_MODULES: tuple[str, ...] = (
    "wingdigitizer.cli.demo",
    "wingdigitizer.cli.info",
    "wingdigitizer.cli.dlt",
    "wingdigitizer.cli.calibrate",
    "wingdigitizer.cli.dvproject",
    "wingdigitizer.cli.interchange",
    "wingdigitizer.cli.fit_template",
    "wingdigitizer.cli.analyze",
    "wingdigitizer.cli.gui",
    "wingdigitizer.cli.track",
    "wingdigitizer.cli.project",
    "wingdigitizer.cli.match_outline",
    "wingdigitizer.cli.batch",
    "wingdigitizer.cli.corpus",
)


def build_parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(
        prog="wingdigitizer",
        description="Multi-camera high-speed digitizing and 3D insect-wing kinematics.",
    )
    p.add_argument("--version", action="version", version=f"wingdigitizer {__version__}")
    add_verbosity(p, top_level=True)
    sub = p.add_subparsers(dest="command", metavar="COMMAND")

    for module in COMMAND_MODULES:
        # Explicit imports: a broken command module is an error here, never a silently
        # missing subcommand.
        mod = importlib.import_module(module)
        adder = getattr(mod, "add_parser", None) or getattr(mod, "add_parsers", None)
        adder(sub)
    for command in sub.choices.values():  # -v and --log-file after the command name too
        add_verbosity(command)
    return p


def default_log_file() -> Path:
    """Where an internal error's traceback goes without ``--log-file``: the user cache folder
    (``$WINGDIGITIZER_CACHE/logs`` if set, else ``~/.cache/wingdigitizer/logs``)."""
    root = os.environ.get("WINGDIGITIZER_CACHE")
    base = Path(root).expanduser() if root else Path.home() / ".cache" / "wingdigitizer"
    return base / "logs" / "wingdigitizer.log"


def configure_logging(verbose: int = 0, log_file=None) -> None:
    """The package's log records to stderr (warnings; ``-v`` steps; ``-vv`` debug) and, with
    ``log_file``, all of them to that file. Only the ``wingdigitizer`` logger is touched."""
    configure_logging_off()
    logger = logging.getLogger("wingdigitizer")
    console = logging.StreamHandler(sys.stderr)
    console.setLevel(
        logging.WARNING if verbose <= 0 else logging.INFO if verbose == 1 else logging.DEBUG
    )
    console.setFormatter(
        logging.Formatter(
            "%(levelname)s: %(message)s" if verbose <= 1 else "%(levelname)s %(name)s: %(message)s"
        )
    )
    handlers: list[logging.Handler] = [console]
    if log_file:
        path = Path(log_file)
        from wingdigitizer.io.atomic import check_writable

        check_writable(path, what="log file")
        f = logging.FileHandler(path, encoding="utf-8")
        f.setLevel(logging.DEBUG)
        f.setFormatter(logging.Formatter("%(asctime)s %(levelname)s %(name)s: %(message)s"))
        handlers.append(f)
    for h in handlers:
        h._wingdigitizer_cli = True  # type: ignore[attr-defined]
        logger.addHandler(h)
    logger.setLevel(min(h.level for h in handlers))


def _write_traceback(exc: BaseException, log_file) -> str:
    """Append ``exc``'s traceback to the log file; returns the file's path (or why not)."""
    path = Path(log_file) if log_file else default_log_file()
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        with open(path, "a", encoding="utf-8") as f:
            f.write(f"--- wingdigitizer {__version__}: {' '.join(sys.argv)}\n")
            f.write("".join(traceback.format_exception(exc)))
    except OSError as e:
        return f"not written: {path}: {e.strerror or e}"
    return str(path)


def _start_batch_workers_early(argv: list[str]) -> None:
    """For ``wingdigitizer batch`` on the embedded cluster: start its workers' fork server
    (`wingdigitizer.batch._fork.start_fork_server`, which imports only the standard library) before the parser is built, so that the
    server's imports (1.3-1.8 s of CPU, the start's critical path) overlap the command
    modules' (numpy among them, 0.1-0.3 s). Not for ``--help``, ``--scheduler`` or a
    command line argparse would refuse (the server is then started, if at all, by the
    command itself)."""
    words = []
    it = iter(argv)
    for a in it:
        if a == "--log-file":
            next(it, None)
        elif not a.startswith("-"):
            words.append(a)
    if not words or words[0] != "batch":
        return
    if any(a in ("-h", "--help", "--version") or a.startswith("--scheduler") for a in argv):
        return
    from wingdigitizer.batch._fork import start_fork_server

    start_fork_server()


def main(argv: Sequence[str] | None = None) -> int:
    """Run ``wingdigitizer ARGS``; returns the exit code (0, 1 internal error, 2 bad input,
    130 cancelled or interrupted, 141 the reader of stdout went away, as in ``| head``).
    Never raises, but for ``--help``'s and argparse's exit."""
    _start_batch_workers_early(sys.argv[1:] if argv is None else list(argv))
    parser = build_parser()
    args = parser.parse_args(argv)
    if not getattr(args, "func", None):
        parser.print_help()
        return 0
    log_file = getattr(args, "log_file", None)
    try:
        configure_logging(getattr(args, "verbose", 0) or 0, log_file)
        log.debug("wingdigitizer %s: %s", __version__, args)
        code = int(args.func(args) or 0)
        sys.stdout.flush()  # a reader that went away (`| head`) shows here, not at exit
        return code
    except BrokenPipeError as e:
        if not _stdout_reader_gone():  # another pipe: an error like any OSError
            print(f"error: {_os_error_text(e)}", file=sys.stderr)
            return 2
        _silence_stdout()  # `wingdigitizer ... | head`: the reader had enough; no message
        return 141  # the shell's code for a writer stopped by SIGPIPE (128 + 13)
    except InputError as e:
        print(f"error: {_one_line(e)}", file=sys.stderr)
        return 2
    except OSError as e:  # a failed read or write the command did not foresee (disk full)
        print(f"error: {_os_error_text(e)}", file=sys.stderr)
        return 2
    except RecursionError:
        print("error: the input is nested too deeply to be a wingdigitizer file", file=sys.stderr)
        return 2
    except Cancelled:
        print("cancelled", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return 130
    except Exception as e:  # a fault of ours: one line here, the traceback in the log
        where = _write_traceback(e, log_file)
        print(
            f"internal error: {type(e).__name__}: {_one_line(e)} (traceback in {where})",
            file=sys.stderr,
        )
        return 1
    finally:
        configure_logging_off()


def console_main(argv: Sequence[str] | None = None) -> NoReturn:
    """The console script (``wingdigitizer ARGS``, ``python -m wingdigitizer ARGS``): `main`,
    then `exit_now` with its code (argparse's own exits, ``--help`` and usage errors, too)."""
    try:
        code = main(argv)
    except SystemExit as e:  # argparse: --help, --version, a usage error
        code = e.code if isinstance(e.code, int) else (0 if e.code is None else 2)
        if not isinstance(e.code, int | None):
            print(e.code, file=sys.stderr)
    exit_now(code)


def exit_now(code: int) -> NoReturn:
    """End the process with ``code`` once a command is done: stdout and stderr flushed, the
    log's handlers flushed and closed, the exit handlers run (`atexit`: project locks
    released, multiprocessing's children and finalizers, Dask's), then ``os._exit``, without
    the interpreter's teardown of every module still imported. That teardown is the slow part
    of an exit: 0.3-0.4 s of CPU after an analysis (scipy, h5py, numpy) or a batch (Dask's
    modules), with the command's work long done and a pipe reading its output still open.

    Falls back to a normal ``sys.exit`` where the teardown may still have work to do: a
    thread that is not a daemon still running (the interpreter would wait for it), or Qt
    imported (the window's objects and `QSettings` are written back as they are destroyed)."""
    for stream in (sys.stdout, sys.stderr):
        try:
            stream.flush()
        except BrokenPipeError:  # the reader went away (`| head`): nothing more to say
            if stream is sys.stdout:
                _silence_stdout()
                code = code or 141
        except (AttributeError, OSError, ValueError):
            pass
    others = [
        t
        for t in threading.enumerate()
        if t is not threading.main_thread() and not t.daemon and t.is_alive()
    ]
    if others or "PySide6" in sys.modules:
        sys.exit(code)
    logging.shutdown()
    atexit._run_exitfuncs()
    for stream in (sys.stdout, sys.stderr):  # what an exit handler printed
        try:
            stream.flush()
        except (AttributeError, OSError, ValueError):
            pass
    os._exit(code)


def configure_logging_off() -> None:
    """Close and remove the handlers `configure_logging` added (tests call `main` repeatedly)."""
    logger = logging.getLogger("wingdigitizer")
    for h in list(logger.handlers):
        if getattr(h, "_wingdigitizer_cli", False):
            logger.removeHandler(h)
            h.close()
    logger.setLevel(logging.NOTSET)


def _stdout_reader_gone() -> bool:
    """True if stdout is a pipe (or socket) whose reading end is closed."""
    try:
        import select

        poller = select.poll()
        poller.register(sys.stdout.fileno(), select.POLLOUT)
        return any(ev & select.POLLERR for _, ev in poller.poll(0))
    except (AttributeError, OSError, ValueError):  # no poll (Windows), stdout not a file
        return False


def _silence_stdout() -> None:
    """What is left in stdout's buffer goes nowhere: Python's own flush at exit would fail on
    the broken pipe again and print "Exception ignored ..."."""
    try:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)
    except (AttributeError, OSError, ValueError):
        pass


def _one_line(e: BaseException) -> str:
    return " ".join(str(e).split())


def _os_error_text(e: OSError) -> str:
    what = e.strerror or str(e) or type(e).__name__
    where = e.filename if e.filename is not None else None
    return _one_line(f"{where}: {what}" if where else what)


if __name__ == "__main__":
    console_main()
