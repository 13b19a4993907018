"""``surveyor report --db FILE OUT.html``: the survey report, without the GUI.

The same HTML the Coverage tab writes (:mod:`surveyor.workflows.report`): coverage of a floor
and, unless ``--no-localizability``, the leave-one-out check with the survey's stored settings,
judged against ``--target-coverage`` and ``--target-p90`` (the GUI's default targets).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from db.repository import damage_as_user_error
from surveyor.commands.outputs import check_output, open_for_run, terminal_progress
from surveyor.workflows.acceptance import DEFAULT_TARGET_GOOD, DEFAULT_TARGET_P90_M, Targets


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser("report", help="write the HTML survey report (coverage, localizability)")
    parser.add_argument("out", metavar="OUT.html", type=Path, help="report file to write")
    parser.add_argument("--db", required=True, type=Path, metavar="FILE", help="survey file")
    parser.add_argument("--floor", metavar="NAME", help="floor (FLOOR or SITE/FLOOR; default: the first)")
    parser.add_argument("--no-localizability", action="store_true", help="skip the leave-one-out check")
    parser.add_argument("--target-coverage", type=float, default=100 * DEFAULT_TARGET_GOOD, metavar="PERCENT",
                        help="acceptance: at least this %% of targets good (default %(default)g)")
    parser.add_argument("--target-p90", type=float, default=DEFAULT_TARGET_P90_M, metavar="M",
                        help="acceptance: leave-one-out 90 %% 3D error ≤ M metres (default %(default)g)")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    from surveyor.workflows.report import survey_report

    targets = Targets(args.target_coverage / 100.0, args.target_p90)
    check_output(args.out, "OUT.html", (".html", ".htm"))
    with damage_as_user_error(args.db), open_for_run(args.db) as survey:
        path = survey_report(survey, args.out, floor=args.floor, localizability=not args.no_localizability,
                             progress=terminal_progress(), targets=targets)
    print(f"wrote {path}")
    return 0
