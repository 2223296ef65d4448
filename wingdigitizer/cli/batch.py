"""`wingdigitizer batch SPEC.toml -o OUT`: the command line over `wingdigitizer.batch`.

    wingdigitizer batch SPEC.toml -o OUT [--workers N | --scheduler ADDRESS]
        [--memory-limit SIZE] [--resume] [--only NAME,...] [-q]

Exit codes: 0 every recording done, 2 a bad spec or option (one ``error:`` line for each
problem, before any work), 3 some recordings failed, 130 cancelled (Ctrl+C; finished
recordings are kept and ``--resume`` runs the rest).
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

__all__ = ["add_parser", "run"]


def add_parser(subparsers) -> argparse.ArgumentParser:
    """Register the ``batch`` subcommand (``func=run``)."""
    p = subparsers.add_parser(
        "batch",
        help="run track / analyze / Monte Carlo / exports over many projects on Dask",
        description="Run the steps a TOML spec lists (track, analyze, monte-carlo, meshes, "
        "export-points) for every recording in it, in parallel on an embedded Dask "
        "LocalCluster or an existing Dask cluster. Projects are only read; each recording's "
        "outputs go to OUT/NAME/, with OUT/summary.csv, OUT/kinematics_all.csv and "
        "OUT/manifest.json beside them (docs/batch.md).",
    )
    p.add_argument("spec", metavar="SPEC.toml", help="the batch spec (docs/batch.md)")
    p.add_argument(
        "-o", "--output", required=True, metavar="OUT", help="output folder (created if missing)"
    )
    where = p.add_mutually_exclusive_group()
    where.add_argument(
        "--workers",
        type=int,
        metavar="N",
        help="worker processes of the embedded cluster (default: the cores)",
    )
    where.add_argument(
        "--scheduler",
        metavar="ADDRESS",
        help="use this Dask scheduler instead, e.g. tcp://host:8786 (its "
        "workers must see the files under the same paths)",
    )
    p.add_argument(
        "--memory-limit",
        default="auto",
        metavar="SIZE",
        help="memory limit per worker of the embedded cluster, e.g. 4GB (default "
        "auto: the machine's memory shared out between the workers)",
    )
    p.add_argument(
        "--resume",
        action="store_true",
        help="skip recordings done before with unchanged inputs and settings",
    )
    p.add_argument("--only", metavar="NAME,...", help="run only these recordings")
    p.add_argument("-q", "--quiet", action="store_true", help="no progress bar")
    p.set_defaults(func=run)
    return p


def run(args: argparse.Namespace) -> int:
    from wingdigitizer.batch.progress import TerminalProgress
    from wingdigitizer.batch.runner import run_batch
    from wingdigitizer.batch.spec import SpecError, load_spec
    from wingdigitizer.errors import InputError

    if args.workers is not None and args.workers < 1:
        raise InputError(f"--workers must be at least 1, got {args.workers}")
    if args.memory_limit != "auto":
        from dask.utils import parse_bytes

        try:
            if parse_bytes(args.memory_limit) <= 0:
                raise ValueError
        except (ValueError, TypeError):
            raise InputError(
                f"--memory-limit {args.memory_limit!r}: give a size such as 4GB or 3.5GiB, or auto"
            ) from None
    if not args.scheduler:
        # The embedded cluster's fork server first: its imports (1.3-1.8 s of CPU, what the
        # workers will need) go on while the spec and its projects' headers are read.
        from wingdigitizer.batch._fork import start_fork_server

        start_fork_server()
    try:
        spec = load_spec(args.spec)
    except SpecError as e:
        for line in e.problems:
            print(f"error: {line}", file=sys.stderr)
        print(f"{len(e.problems)} problem(s) in {args.spec}; nothing was run", file=sys.stderr)
        return 2
    only = [n.strip() for n in args.only.split(",") if n.strip()] if args.only else None
    spec.select(only)  # unknown names: one error line now
    ui = TerminalProgress(quiet=args.quiet)
    stop = threading.Event()

    def interrupted(*_):
        if stop.is_set():  # a second Ctrl+C: stop waiting
            raise KeyboardInterrupt
        stop.set()
        ui.log("stopping: cancelling the recordings not finished (Ctrl+C again to quit now)")

    old = signal.signal(signal.SIGINT, interrupted)
    try:
        outcome = run_batch(
            spec,
            args.output,
            workers=args.workers,
            scheduler=args.scheduler,
            memory_limit=args.memory_limit,
            resume=args.resume,
            only=only,
            progress=ui.progress,
            cancel=stop.is_set,
            log=ui.log,
        )
    finally:
        signal.signal(signal.SIGINT, old)
        ui.end()
    for line in outcome_lines(outcome):
        print(line)
    return outcome.exit_code


def outcome_lines(outcome) -> list[str]:
    """What the command prints at the end: the recordings this run was asked for (what the
    exit code follows), then, with --only, how many it left out and how their rows in
    summary.csv stand (kept from their last run)."""
    from wingdigitizer.batch.runner import NOT_SELECTED

    ran = [r for r in outcome.rows if r["resumed"] != NOT_SELECTED]
    left = [r for r in outcome.rows if r["resumed"] == NOT_SELECTED]
    done = sum(r["status"] == "done" for r in ran)
    failed = sum(r["status"] == "failed" for r in ran)
    resumed = sum(r["status"] == "done" and r["resumed"] == "yes" for r in ran)
    lines = [
        f"{done} of {len(ran)} recordings done"
        + (f" ({resumed} unchanged, kept)" if resumed else "")
        + (f", {failed} failed" if failed else "")
        + (", cancelled" if outcome.cancelled else "")
    ]
    if left:
        counts: dict[str, int] = {}
        for r in left:
            counts[r["status"]] = counts.get(r["status"], 0) + 1
        lines.append(
            f"  {len(left)} not selected by --only (not run now; their rows in summary.csv are "
            "from their last run: " + ", ".join(f"{k} {s}" for s, k in counts.items()) + ")"
        )
    for r in ran:
        if r["status"] == "failed":
            lines.append(f"  failed {r['name']}: {r['error']}")
    lines.append(
        f"  wrote {outcome.files['summary']}, {outcome.files['kinematics_all']}, "
        f"{outcome.files['manifest']}"
    )
    return lines
