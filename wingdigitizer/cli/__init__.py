"""The command line: ``wingdigitizer <command>`` (and ``python -m wingdigitizer``).

One module per command (``demo.py``, ``calibrate.py``, ``track.py``, ``analyze.py``, ...),
each with ``add_parser(subparsers)`` (or ``add_parsers``) and a ``run``-like function that
calls the library; the options several commands share are declared once in `options`.
`entry.main` (exported here as `main`) runs a command and returns its exit code;
`entry.console_main` is the console script (`main`, then a quick exit: `entry.exit_now`). This is the only package that imports argparse.
"""

from wingdigitizer.cli.display import has_display, use_offscreen_if_headless
from wingdigitizer.cli.entry import COMMAND_MODULES, build_parser, console_main, main
from wingdigitizer.cli.options import FORCE_HELP, add_force, check_output

__all__ = [
    "COMMAND_MODULES",
    "FORCE_HELP",
    "add_force",
    "build_parser",
    "console_main",
    "check_output",
    "has_display",
    "main",
    "use_offscreen_if_headless",
]
