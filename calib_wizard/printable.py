"""A printable checkerboard at exact physical scale: PDF (vector), SVG (vector) or PNG (with DPI).

The page carries the board, a label with its size ("12×8 inner corners (13×9 squares), 15 mm")
and a 50 mm scale bar to check the print with a ruler (print at 100 %, no "fit to page"). The
PDF is written by hand: one page, one content stream of filled rectangles and Helvetica text, no
dependency. The page is A4, turned to landscape or grown to A3 / a custom size when the board
does not fit with a 10 mm margin.
"""

from __future__ import annotations

import os
import struct
import zlib
from pathlib import Path

import cv2
import numpy as np

from calib_wizard.board import Board
from surveyor.errors import UserInputError
from surveyor.fileio import write_bytes_atomic

MM_PER_INCH = 25.4
PT_PER_MM = 72.0 / MM_PER_INCH
MARGIN_MM = 10.0
LABEL_MM = 22.0  # room under the board for the label and the scale bar
SCALE_BAR_MM = 50.0
_PAGES = (("A4", 210.0, 297.0), ("A3", 297.0, 420.0))
#: Largest page written (mm a side): a wide-format plotter's roll.
MAX_PAGE_MM = 2000.0
#: Largest PNG written, megapixels (a 2 m page at 300 dpi is 23 × 16 kpx ≈ 370 Mpx).
MAX_PNG_MEGAPIXELS = 400.0


def label(board: Board) -> str:
    cols, rows = board.pattern_size
    sq_c, sq_r = board.squares
    text = (f"{cols}x{rows} inner corners ({sq_c}x{sq_r} squares), {board.square_mm:g} mm squares - "
            f"--corners {cols}x{rows} --square {board.square_mm:g}")
    if board.is_charuco:
        text = (f"ChArUco {text} --charuco {board.dictionary} --marker {board.marker_mm:g}")
    return text


def page_size_mm(board: Board) -> tuple[float, float]:
    """The smallest standard page (A4, A3, either orientation) that holds the board, else a custom one.

    Raises
    ------
    UserInputError
        If the page would be larger than :data:`MAX_PAGE_MM` a side.
    """
    width, height = board.size_mm
    need_w, need_h = width + 2 * MARGIN_MM, height + 2 * MARGIN_MM + LABEL_MM
    if max(need_w, need_h) > MAX_PAGE_MM:
        raise UserInputError(
            f"the board would be {width / 1000:g}×{height / 1000:g} m; at most {MAX_PAGE_MM / 1000:g} m a "
            "side is printed (check --square, in millimetres, and --corners)"
        )
    for _, short, long in _PAGES:
        for page in ((short, long), (long, short)):
            if need_w <= page[0] and need_h <= page[1]:
                return page
    return (float(np.ceil(need_w)), float(np.ceil(need_h)))


Rect = tuple[float, float, float, float]


def black_cells(board: Board) -> list[Rect]:
    """Every black rectangle of the board (x, y, w, h), mm from the board's top-left corner.

    A checkerboard: its black squares. A ChArUco board: OpenCV's layout, the squares without a
    marker in black and each marker's black bit cells (its 1-cell black border included).
    """
    s = board.square_mm
    cols, rows = board.squares
    if not board.is_charuco:
        return [(i * s, j * s, s, s) for j in range(rows) for i in range(cols) if (i + j) % 2 == 0]
    charuco = board.charuco()
    dictionary = charuco.getDictionary()
    cells_per_side = dictionary.markerSize + 2
    cell = float(board.marker_mm or 0.0) / cells_per_side
    with_marker = set()
    rects: list[Rect] = []
    for marker_id, corners in zip(charuco.getIds().ravel(), charuco.getObjPoints(), strict=True):
        x, y = corners.reshape(-1, 3)[:, :2].min(axis=0)
        with_marker.add((int((x + cell) // s), int((y + cell) // s)))
        bits = dictionary.generateImageMarker(int(marker_id), cells_per_side)
        rects += [(x + c * cell, y + r * cell, cell, cell)
                  for r in range(cells_per_side) for c in range(cells_per_side) if bits[r, c] < 128]
    rects += [(i * s, j * s, s, s) for j in range(rows) for i in range(cols) if (i, j) not in with_marker]
    return rects


def _layout(board: Board) -> tuple[tuple[float, float], float, float, list[Rect]]:
    """Page size, board origin (top-left, mm from the page's top-left) and black rectangles (x, y, w, h)."""
    page = page_size_mm(board)
    x0 = (page[0] - board.size_mm[0]) / 2
    y0 = MARGIN_MM
    return page, x0, y0, [(x0 + x, y0 + y, w, h) for x, y, w, h in black_cells(board)]


def to_svg(board: Board) -> str:
    """SVG text with mm units (``width="…mm"`` and a viewBox in mm)."""
    page, x0, y0, squares = _layout(board)
    text_y = y0 + board.size_mm[1] + 8
    bar_y = text_y + 4
    rects = "\n".join(f'  <rect x="{x:.4f}" y="{y:.4f}" width="{w:.4f}" height="{h:.4f}"/>'
                      for x, y, w, h in squares)
    return (
        f'<?xml version="1.0" encoding="UTF-8"?>\n'
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{page[0]:g}mm" height="{page[1]:g}mm" '
        f'viewBox="0 0 {page[0]:g} {page[1]:g}">\n'
        f'  <rect x="0" y="0" width="{page[0]:g}" height="{page[1]:g}" fill="white"/>\n'
        f'  <g fill="black">\n{rects}\n'
        f'  <rect x="{x0:.4f}" y="{bar_y:.4f}" width="{SCALE_BAR_MM:g}" height="1.5"/>\n  </g>\n'
        f'  <text x="{x0:.4f}" y="{text_y:.4f}" font-family="Helvetica, Arial, sans-serif" '
        f'font-size="3.5">{label(board)}</text>\n'
        f'  <text x="{x0 + SCALE_BAR_MM + 2:.4f}" y="{bar_y + 1.5:.4f}" font-family="Helvetica, Arial, '
        f'sans-serif" font-size="3">{SCALE_BAR_MM:g} mm: check with a ruler, print at 100 %</text>\n'
        f'</svg>\n'
    )


def to_pdf(board: Board) -> bytes:
    """A one-page vector PDF; 1 mm on paper = 72/25.4 pt."""
    page, x0, y0, squares = _layout(board)
    page_h = page[1]

    def pt(v: float) -> str:
        return f"{v * PT_PER_MM:.3f}"

    ops = ["0 g"]
    # PDF's origin is bottom-left: flip y.
    ops += [f"{pt(x)} {pt(page_h - y - h)} {pt(w)} {pt(h)} re f" for x, y, w, h in squares]
    text_y = y0 + board.size_mm[1] + 8
    bar_y = text_y + 4
    ops.append(f"{pt(x0)} {pt(page_h - bar_y - 1.5)} {pt(SCALE_BAR_MM)} {pt(1.5)} re f")
    escaped = label(board).replace("\\", "\\\\").replace("(", "\\(").replace(")", "\\)")
    ops.append(f"BT /F1 10 Tf {pt(x0)} {pt(page_h - text_y)} Td ({escaped}) Tj ET")
    ops.append(f"BT /F1 8 Tf {pt(x0 + SCALE_BAR_MM + 2)} {pt(page_h - bar_y - 1.5)} Td "
               f"({SCALE_BAR_MM:g} mm: check with a ruler, print at 100 %) Tj ET")
    content = "\n".join(ops).encode("ascii")
    objects = [
        b"<< /Type /Catalog /Pages 2 0 R >>",
        b"<< /Type /Pages /Kids [3 0 R] /Count 1 >>",
        (f"<< /Type /Page /Parent 2 0 R /MediaBox [0 0 {pt(page[0])} {pt(page[1])}] "
         f"/Resources << /Font << /F1 5 0 R >> >> /Contents 4 0 R >>").encode("ascii"),
        b"<< /Length %d >>\nstream\n" % len(content) + content + b"\nendstream",
        b"<< /Type /Font /Subtype /Type1 /BaseFont /Helvetica /Encoding /WinAnsiEncoding >>",
    ]
    out = bytearray(b"%PDF-1.4\n%\xe2\xe3\xcf\xd3\n")
    offsets = []
    for number, body in enumerate(objects, start=1):
        offsets.append(len(out))
        out += b"%d 0 obj\n" % number + body + b"\nendobj\n"
    xref = len(out)
    out += b"xref\n0 %d\n0000000000 65535 f \n" % (len(objects) + 1)
    out += b"".join(b"%010d 00000 n \n" % o for o in offsets)
    out += b"trailer\n<< /Size %d /Root 1 0 R >>\nstartxref\n%d\n%%%%EOF\n" % (len(objects) + 1, xref)
    return bytes(out)


def to_png(board: Board, dpi: float = 300.0) -> bytes:
    """A raster page at ``dpi`` with the physical resolution stored in a pHYs chunk."""
    if not 50 <= dpi <= 2400:
        raise UserInputError(f"--dpi must be between 50 and 2400, got {dpi:g}")
    page, board_x0, _, squares = _layout(board)
    px_per_mm = dpi / MM_PER_INCH
    megapixels = page[0] * page[1] * px_per_mm ** 2 / 1e6
    if megapixels > MAX_PNG_MEGAPIXELS:
        raise UserInputError(f"a {page[0]:g}×{page[1]:g} mm page at {dpi:g} dpi is {megapixels:.0f} Mpx "
                             f"(at most {MAX_PNG_MEGAPIXELS:g}); lower --dpi or write a PDF or SVG")
    image = np.full((round(page[1] * px_per_mm), round(page[0] * px_per_mm)), 255, np.uint8)
    for x, y, w, h in squares:
        top, bottom = round(y * px_per_mm), round((y + h) * px_per_mm)
        image[top:bottom, round(x * px_per_mm) : round((x + w) * px_per_mm)] = 0
    x0 = round(board_x0 * px_per_mm)
    text_y = round((MARGIN_MM + board.size_mm[1] + 8) * px_per_mm)
    scale = 3.5 * px_per_mm / 22.0  # Hershey simplex cap height ≈ 22 px at scale 1
    cv2.putText(image, label(board), (x0, text_y), cv2.FONT_HERSHEY_SIMPLEX, scale, 0,
                max(1, round(scale * 1.5)), cv2.LINE_AA)
    bar_top = round((MARGIN_MM + board.size_mm[1] + 12) * px_per_mm)
    bar_end = x0 + round(SCALE_BAR_MM * px_per_mm)
    image[bar_top: bar_top + round(1.5 * px_per_mm), x0:bar_end] = 0
    cv2.putText(image, f"{SCALE_BAR_MM:g} mm: check with a ruler, print at 100 %",
                (bar_end + round(2 * px_per_mm), bar_top + round(1.5 * px_per_mm)), cv2.FONT_HERSHEY_SIMPLEX,
                scale * 0.85, 0, max(1, round(scale * 1.2)), cv2.LINE_AA)
    ok, data = cv2.imencode(".png", image)
    if not ok:
        raise UserInputError("cannot encode the PNG")
    return _with_phys(data.tobytes(), dpi)


def _with_phys(png: bytes, dpi: float) -> bytes:
    """Insert a pHYs chunk (pixels per metre) after IHDR so printers know the scale."""
    ppm = round(dpi / MM_PER_INCH * 1000)
    body = b"pHYs" + struct.pack(">IIB", ppm, ppm, 1)
    chunk = struct.pack(">I", 9) + body + struct.pack(">I", zlib.crc32(body) & 0xFFFFFFFF)
    ihdr_end = 8 + 4 + 4 + 13 + 4
    return png[:ihdr_end] + chunk + png[ihdr_end:]


def write_board(board: Board, path: str | os.PathLike, *, dpi: float = 300.0) -> Path:
    """Write the board as PDF, SVG or PNG (chosen by the suffix); return the path."""
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".pdf":
        data = to_pdf(board)
    elif suffix == ".svg":
        data = to_svg(board).encode("utf-8")
    elif suffix == ".png":
        data = to_png(board, dpi)
    else:
        raise UserInputError(f"{path.name}: choose a .pdf, .svg or .png file name")
    try:
        write_bytes_atomic(path, data)
    except OSError as error:
        raise UserInputError(f"{path}: cannot write ({error.strerror or error})") from None
    return path
