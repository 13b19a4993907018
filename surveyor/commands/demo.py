"""``surveyor demo``: the headless end-to-end run on the virtual building."""

from __future__ import annotations

import argparse
import sys

from surveyor.progress import Progress


def _terminal_progress():
    last = [-1]

    def show(fraction: float, message: str) -> None:
        percent = int(100 * fraction)
        if percent != last[0]:
            last[0] = percent
            end = "\n" if percent >= 100 else ""
            print(f"\r[{percent:3d} %] {message[:60]:<60}", end=end, file=sys.stderr, flush=True)

    return show


def handler(args: argparse.Namespace) -> int:
    # Imported here so that `surveyor --help` stays fast.
    from surveyor.survey.demo import run

    result = run(
        args.out,
        seed=args.seed,
        progress=Progress(_terminal_progress()),
        quick=args.quick,
        features=args.features,
    )
    print(result.table)
    print(f"\nwrote {', '.join(str(p) for p in result.files.values())} in {result.seconds:.0f} s")
    return 0


def register(subparsers) -> None:
    parser = subparsers.add_parser(
        "demo",
        help="survey the virtual building, localize queries with every method, print the table",
        description="Headless end to end on the virtual building: virtual survey (labels from the virtual "
        "rangefinder and phone), off-grid queries, every localization method, CDF plots and a JSON summary.",
    )
    parser.add_argument("--out", default="demo-out", help="output folder (default ./demo-out)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the building, survey noise and queries")
    parser.add_argument("--quick", action="store_true", help="12 points and 6 queries instead of 24 and 12")
    parser.add_argument("--features", default="sift", choices=("orb", "sift"), help="pose features")
    parser.set_defaults(func=handler)
