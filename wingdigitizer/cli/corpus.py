"""`wingdigitizer corpus --list | --render NAME --out DIR ...`: the flight corpus on disk.

The rendered wingbeat sequences with truth of `wingdigitizer.synthetic.corpus`, for tracking,
outline and analysis tests. The older form ``python -m wingdigitizer.synthetic.corpus ...``
takes the same options (`main`, which that module's ``__main__`` block calls).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from wingdigitizer.cli import options
from wingdigitizer.errors import InputError

__all__ = ["add_arguments", "add_parser", "main", "run"]

DESCRIPTION = (
    "The flight corpus: rendered wingbeat sequences with truth, for tracking, "
    "outline and analysis tests."
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The command's options, on ``p``."""
    g = p.add_mutually_exclusive_group(required=True)
    g.add_argument("--list", action="store_true", help="list the sequences")
    g.add_argument(
        "--render", metavar="NAME", help="render a sequence ('all': every one, into OUT/NAME)"
    )
    p.add_argument("--out", metavar="DIR", help="output folder (with --render)")
    p.add_argument("--seed", type=int, default=0, help="draw of the sequence (default 0)")
    p.add_argument("--scale", type=float, default=1.0, help="image scale (default 1)")
    p.add_argument("--frames", type=int, help="render only the first N frames")
    p.add_argument("--workers", type=int, help="rendering processes (default 2)")
    options.add_force(p, help="render again even if found")
    options.add_quiet(p, help="no progress")


def add_parser(subparsers) -> argparse.ArgumentParser:
    c = subparsers.add_parser(
        "corpus", help="list or render the synthetic flight corpus", description=DESCRIPTION
    )
    add_arguments(c)
    c.set_defaults(func=run)
    return c


def run(args: argparse.Namespace) -> int:
    from wingdigitizer.synthetic.corpus import names, render, spec

    if args.list:
        for n in names():
            s = spec(n)
            print(
                f"{n:20s} {s.n_frames} frames, {s.reference[0]}:{s.reference[1]} "
                f"reference; {s.description}"
            )
        return 0
    if not args.out:
        raise InputError("--render needs --out DIR")
    todo = names() if args.render == "all" else [args.render]
    for n in todo:
        spec(n)  # unknown names fail before anything is written
    for n in todo:
        out = Path(args.out) / n if args.render == "all" else Path(args.out)

        def prog(frac, msg="", _n=n):
            if not args.quiet:
                print(
                    f"\r{_n}: {int(100 * frac):3d}% {msg:<40}", end="", file=sys.stderr, flush=True
                )

        seq = render(
            n,
            out,
            seed=args.seed,
            frames=args.frames,
            scale=args.scale,
            workers=args.workers,
            force=args.force,
            progress=prog,
        )
        if not args.quiet:
            print(file=sys.stderr)
        ref = seq.reference
        print(
            f"{n}: {seq.n_frames} frames x {seq.n_cameras} cameras in {seq.root} "
            f"({seq.seconds:.1f} s); truth {seq.root / 'truth.npz'}; project "
            f"{seq.project} (reference {ref[0]}:{ref[1]}, tip, body and edges in every frame); "
            f"wing definition {seq.root / 'wing.json'}"
        )
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m wingdigitizer.synthetic.corpus ARGS``: the same as ``wingdigitizer corpus
    ARGS`` (its exit codes and one-line errors too)."""
    from wingdigitizer.cli.entry import main as entry_main

    return entry_main(["corpus", *(sys.argv[1:] if argv is None else argv)])
