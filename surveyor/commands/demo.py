"""``surveyor demo``: the headless end-to-end run on the virtual building
(:func:`surveyor.workflows.demo.run`)."""

from __future__ import annotations

import argparse
from pathlib import Path

from surveyor.commands.outputs import terminal_progress
from surveyor.errors import UserInputError


def handler(args: argparse.Namespace) -> int:
    # Imported here so that `surveyor --help` stays fast.
    from surveyor.workflows.demo import check_seed, run

    check_seed(args.seed)
    if args.out.exists() and not args.out.is_dir():
        raise UserInputError(f"--out {args.out}: is a file, not a folder")
    result = run(args.out, seed=args.seed, progress=terminal_progress("percent"), quick=args.quick,
                 features=args.features)
    print(result.table)
    print(f"\nwrote {', '.join(str(p) for p in result.files.values())} in {result.seconds:.0f} s")
    return 0


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="survey the virtual building, localize queries with every method, print the table",
        description="Headless end to end on the virtual building: virtual survey (labels from the virtual "
        "rangefinder and phone), off-grid queries, every localization method, CDF plots and a JSON summary.",
    )
    parser.add_argument("--out", type=Path, default=Path("demo-out"),
                        help="output folder (default ./demo-out)")
    parser.add_argument("--seed", type=int, default=0,
                        help="seed of the building, survey noise and queries (0 … 4294967295)")
    parser.add_argument("--quick", action="store_true", help="12 points and 6 queries instead of 24 and 12")
    parser.add_argument("--features", default="sift", choices=("orb", "sift"), help="pose features")
    parser.set_defaults(func=handler)
