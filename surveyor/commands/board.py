"""``surveyor board --corners 12x8 --square 15 --out board.pdf|svg|png``: a printable board."""

from __future__ import annotations

import argparse
from pathlib import Path

from calib_wizard.board import Board, parse_size
from calib_wizard.printable import page_size_mm, write_board


def register(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "board",
        help="write a printable checkerboard (PDF, SVG or PNG) at exact scale",
        description="Write a checkerboard at exact physical scale, with its size printed on it. "
        "--corners counts inner corners (the paper's 13x9-square board is 12x8); "
        "--squares gives the number of squares instead.",
    )
    size = parser.add_mutually_exclusive_group(required=True)
    size.add_argument("--corners", metavar="COLSxROWS", help="inner corners, e.g. 12x8")
    size.add_argument("--squares", metavar="COLSxROWS", help="squares, e.g. 13x9")
    parser.add_argument("--square", required=True, type=float, metavar="MM", help="square side in mm")
    parser.add_argument("--out", required=True, type=Path, metavar="FILE",
                        help="board.pdf, board.svg or board.png")
    parser.add_argument("--dpi", type=float, default=300.0, help="PNG resolution (default 300)")
    parser.set_defaults(func=handler)


def handler(args: argparse.Namespace) -> int:
    if args.corners:
        board = Board(*parse_size(args.corners), args.square)
    else:
        board = Board.from_squares(*parse_size(args.squares), args.square)
    path = write_board(board, args.out, dpi=args.dpi)
    width, height = page_size_mm(board)
    print(f"wrote {path}: {board.describe()}, board {board.size_mm[0]:g}×{board.size_mm[1]:g} mm "
          f"on a {width:g}×{height:g} mm page; print at 100 %")
    return 0
