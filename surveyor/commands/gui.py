"""``surveyor gui [--db FILE] [--demo] [--screenshot DIR]``: the workstation (also plain ``surveyor``)."""

from __future__ import annotations

import argparse
from pathlib import Path


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "gui",
        help="open the survey workstation (the default command)",
        description="Open the Surveyor workstation. --demo runs it on the virtual building with "
        "virtual devices, so a whole survey can be walked through without hardware.",
    )
    parser.add_argument("--db", type=Path, metavar="FILE", help="project file (*.survey) to open or create")
    parser.add_argument("--demo", action="store_true", help="virtual building, virtual devices")
    parser.add_argument(
        "--screenshot",
        type=Path,
        metavar="DIR",
        help="write a PNG of each tab (in a realistic demo state) to DIR and quit",
    )
    parser.add_argument(
        "--config-dir",
        type=Path,
        metavar="DIR",
        help="settings folder (default: the user's configuration folder)",
    )
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    # Qt is imported only when the GUI is really wanted: the other commands stay headless.
    from surveyor.ui.app import run_gui

    return run_gui(db=args.db, demo=args.demo, screenshot_dir=args.screenshot, config_dir=args.config_dir)
