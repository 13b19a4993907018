"""``surveyor board --corners 12x8 --square 15 [--charuco [DICT] --marker MM] --out board.pdf|svg|png``:
a printable checkerboard or ChArUco board."""

from __future__ import annotations

import argparse
from pathlib import Path

from calib_wizard.board import DEFAULT_DICTIONARY, Board, parse_size
from calib_wizard.printable import page_size_mm, write_board
from surveyor.errors import UserInputError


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
    add_charuco_arguments(parser)
    parser.set_defaults(func=handler)


def add_charuco_arguments(parser: argparse.ArgumentParser) -> None:
    """``--charuco [DICT]`` and ``--marker MM`` (shared with ``surveyor calibrate``)."""
    parser.add_argument("--charuco", nargs="?", const=DEFAULT_DICTIONARY, metavar="DICT",
                        help=f"a ChArUco board (ArUco markers in the white squares; default dictionary "
                        f"{DEFAULT_DICTIONARY}): partial views count")
    parser.add_argument("--marker", type=float, metavar="MM",
                        help="ChArUco marker side in mm (default 0.75 of the square)")


def board_from_args(cols: int, rows: int, args: argparse.Namespace) -> Board:
    """The board of ``--corners``/``--squares``, ``--square``, ``--charuco`` and ``--marker``."""
    if args.marker is not None and args.charuco is None:
        raise UserInputError("--marker is for ChArUco boards: add --charuco")
    if args.charuco is None:
        return Board(cols, rows, args.square)
    return Board(cols, rows, args.square, kind="charuco", marker_mm=args.marker, dictionary=args.charuco)


def handler(args: argparse.Namespace) -> int:
    if args.corners:
        cols, rows = parse_size(args.corners)
    else:
        square_cols, square_rows = parse_size(args.squares)
        cols, rows = square_cols - 1, square_rows - 1
    board = board_from_args(cols, rows, args)
    if not 50 <= args.dpi <= 2400:  # also refuses NaN
        raise UserInputError(f"--dpi must be between 50 and 2400, got {args.dpi:g}")
    path = write_board(board, args.out, dpi=args.dpi)
    width, height = page_size_mm(board)
    print(f"wrote {path}: {board.describe()}, board {board.size_mm[0]:g}×{board.size_mm[1]:g} mm "
          f"on a {width:g}×{height:g} mm page; print at 100 %")
    return 0
