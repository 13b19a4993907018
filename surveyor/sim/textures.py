"""Procedural textures for the virtual building (deterministic by seed, no downloaded assets).

Every texture is drawn at a fixed metric resolution (``texel_m`` metres per texel) and stored as
a mip pyramid (:class:`Texture`) so the renderer can pick a pre-filtered level by the pixel's
footprint on the surface: far surfaces do not shimmer.

The content is chosen for feature matching: posters, signs, notice boards and whiteboards with
random shapes and random letters, door panels with wood grain, floor and ceiling tiles whose
colour and marbling vary tile by tile. Nothing repeats exactly (repeated patterns give wrong
matches), all randomness comes from the ``rng`` passed in.
"""

from __future__ import annotations

import string
from dataclasses import dataclass

import cv2
import numpy as np

#: Number of mip levels below the base texture (level ``L`` has texels ``2**L`` times larger).
MIP_LEVELS = 6
_ALIGN = 2**MIP_LEVELS
_FONTS = (
    cv2.FONT_HERSHEY_SIMPLEX,
    cv2.FONT_HERSHEY_DUPLEX,
    cv2.FONT_HERSHEY_COMPLEX,
    cv2.FONT_HERSHEY_TRIPLEX,
    cv2.FONT_HERSHEY_PLAIN,
)
_LETTERS = string.ascii_uppercase + string.digits


@dataclass(frozen=True)
class Texture:
    """A surface texture as a mip pyramid.

    Attributes
    ----------
    levels:
        ``levels[L]`` is a uint8 BGR image ``(h / 2**L, w / 2**L, 3)``; level 0 is the full texture.
    texel_m:
        Size of one level-0 texel on the surface, metres.
    """

    levels: tuple[np.ndarray, ...]
    texel_m: float

    @classmethod
    def from_image(cls, image: np.ndarray, texel_m: float) -> Texture:
        """Build the pyramid from a level-0 BGR image (height and width multiples of ``2**MIP_LEVELS``)."""
        if image.shape[0] % _ALIGN or image.shape[1] % _ALIGN:
            raise ValueError(f"texture size must be a multiple of {_ALIGN}, got {image.shape[:2]}")
        levels = [image]
        for _ in range(MIP_LEVELS):
            # pyrDown is a Gaussian low-pass then decimation: the pre-filter that stops aliasing.
            levels.append(cv2.pyrDown(levels[-1]))
        return cls(tuple(levels), float(texel_m))


def texture_shape(width_m: float, height_m: float, texel_m: float) -> tuple[int, int]:
    """``(rows, cols)`` of a texture covering ``width_m × height_m``, rounded up to the mip alignment."""
    cols = int(np.ceil(width_m / texel_m / _ALIGN)) * _ALIGN
    rows = int(np.ceil(height_m / texel_m / _ALIGN)) * _ALIGN
    return rows, cols


def fractal_noise(rng: np.random.Generator, rows: int, cols: int, cell: float, octaves: int = 4,
                  persistence: float = 0.55, stretch: tuple[float, float] = (1.0, 1.0)) -> np.ndarray:
    """Smooth value noise, float32 ``(rows, cols)`` with zero mean and unit-ish standard deviation.

    ``cell`` is the feature size of the coarsest octave in texels; each further octave halves it.
    ``stretch = (sy, sx)`` elongates the features (wood grain: large ``sy``).
    """
    out = np.zeros((rows, cols), np.float32)
    amplitude, total = 1.0, 0.0
    for octave in range(octaves):
        size = cell / 2**octave
        gy = max(2, int(rows / max(size * stretch[0], 1.0)) + 2)
        gx = max(2, int(cols / max(size * stretch[1], 1.0)) + 2)
        grid = rng.standard_normal((gy, gx)).astype(np.float32)
        out += amplitude * cv2.resize(grid, (cols, rows), interpolation=cv2.INTER_CUBIC)
        total += amplitude**2
        amplitude *= persistence
    return out / np.float32(np.sqrt(total))


def _colour(rng: np.random.Generator, lo: int = 0, hi: int = 256) -> tuple[int, int, int]:
    b, g, r = (int(v) for v in rng.integers(lo, hi, 3))
    return b, g, r


def _saturated(rng: np.random.Generator) -> tuple[int, int, int]:
    """A random saturated BGR colour (via HSV), so neighbouring shapes contrast."""
    hsv = np.array([[[rng.integers(0, 180), rng.integers(150, 256), rng.integers(90, 256)]]], np.uint8)
    b, g, r = (int(v) for v in cv2.cvtColor(hsv, cv2.COLOR_HSV2BGR)[0, 0])
    return b, g, r


def _random_word(rng: np.random.Generator, lo: int, hi: int) -> str:
    return "".join(rng.choice(list(_LETTERS), int(rng.integers(lo, hi + 1))))


def _put_text_fit(img: np.ndarray, text: str, x: int, y: int, width: int, colour, font: int,
                  thickness: int) -> int:
    """Draw ``text`` with its left baseline at ``(x, y)`` scaled to ``width`` pixels; returns its height."""
    (tw, th), _ = cv2.getTextSize(text, font, 1.0, thickness)
    scale = width / max(tw, 1)
    cv2.putText(img, text, (x, y), font, scale, colour, thickness, cv2.LINE_AA)
    return int(th * scale)


def _text_lines(rng: np.random.Generator, img: np.ndarray, x0: int, y0: int, x1: int, y1: int,
                colour, line_h: int) -> None:
    """Fill a box with lines of random 'words' (text-like blobs of varying length)."""
    y = y0 + line_h
    font = _FONTS[int(rng.integers(len(_FONTS)))]
    scale = cv2.getFontScaleFromHeight(font, max(line_h * 2 // 3, 2), 1)
    while y < y1:
        x = x0
        while x < x1:
            word = _random_word(rng, 1, 8).lower() if rng.random() < 0.7 else _random_word(rng, 1, 5)
            (tw, _), _ = cv2.getTextSize(word, font, scale, 1)
            if x + tw > x1:
                break
            cv2.putText(img, word, (x, y), font, scale, colour, 1, cv2.LINE_AA)
            x += tw + max(line_h // 2, 2)
        y += int(line_h * rng.uniform(1.2, 1.8))


def poster(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """A poster: coloured background, random shapes, a big random title and lines of 'text'."""
    dark = rng.random() < 0.35
    bg = _colour(rng, 10, 70) if dark else _colour(rng, 170, 250)
    ink = (235, 235, 235) if dark else (25, 25, 25)
    img = np.empty((rows, cols, 3), np.uint8)
    img[:] = bg
    for _ in range(int(rng.integers(4, 10))):
        kind = rng.integers(4)
        c = _saturated(rng)
        cx, cy = int(rng.integers(0, cols)), int(rng.integers(rows // 5, rows))
        size = int(rng.uniform(0.06, 0.3) * min(rows, cols)) + 2
        if kind == 0:
            cv2.circle(img, (cx, cy), size, c, -1, cv2.LINE_AA)
        elif kind == 1:
            cv2.rectangle(img, (cx - size, cy - size // 2), (cx + size, cy + size), c, -1)
        elif kind == 2:
            pts = (rng.uniform(-size, size, (3, 2)) + np.array([cx, cy])).astype(np.int32)
            cv2.fillPoly(img, [pts], c, cv2.LINE_AA)
        else:
            p2 = (cx + int(rng.integers(-2 * size, 2 * size)), cy + int(rng.integers(-2 * size, 2 * size)))
            cv2.line(img, (cx, cy), p2, c, max(2, size // 6), cv2.LINE_AA)
    margin = max(cols // 12, 2)
    title_h = _put_text_fit(img, _random_word(rng, 3, 9), margin, margin + rows // 7, cols - 2 * margin,
                            ink, _FONTS[int(rng.integers(4))], max(2, cols // 120))
    body_top = margin + rows // 7 + title_h // 2 + margin
    if rng.random() < 0.8:
        y0 = int(rng.uniform(body_top, rows * 0.6))
        _text_lines(rng, img, margin, y0, cols - margin, rows - margin, ink, max(rows // 28, 6))
    cv2.rectangle(img, (0, 0), (cols - 1, rows - 1), _colour(rng, 0, 256), max(2, cols // 80))
    return img


def sign(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """A small high-contrast sign: coloured plate, big letters or a number, sometimes an arrow."""
    plate = _saturated(rng) if rng.random() < 0.6 else _colour(rng, 200, 256)
    ink = (255, 255, 255) if sum(plate) < 380 else (20, 20, 20)
    img = np.empty((rows, cols, 3), np.uint8)
    img[:] = plate
    m = max(cols // 10, 2)
    text = _random_word(rng, 2, 5) if rng.random() < 0.6 else str(int(rng.integers(1, 999)))
    text_w = cols - 2 * m if rng.random() < 0.5 else (cols - 2 * m) * 2 // 3
    _put_text_fit(img, text, m, rows * 2 // 3, text_w, ink, _FONTS[int(rng.integers(4))],
                  max(2, rows // 14))
    if text_w < cols - 2 * m:
        # An arrow in the free third: a strong, asymmetric corner structure.
        ax0, ax1, ay = m + text_w + m // 2, cols - m, rows // 2
        cv2.arrowedLine(img, (ax0, ay) if rng.random() < 0.5 else (ax1, ay),
                        (ax1, ay) if rng.random() < 0.5 else (ax0, ay), ink, max(2, rows // 10),
                        cv2.LINE_AA, tipLength=0.4)
    cv2.rectangle(img, (0, 0), (cols - 1, rows - 1), ink, max(1, rows // 25))
    return img


def notice_board(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """Cork board with pinned sheets of random text."""
    cork = fractal_noise(rng, rows, cols, 12, 4)
    img = np.empty((rows, cols, 3), np.uint8)
    base = np.array([60, 110, 160], np.float32)
    img[:] = np.clip(base + 25 * cork[..., None], 0, 255).astype(np.uint8)
    for _ in range(int(rng.integers(4, 9))):
        w = int(rng.uniform(0.15, 0.35) * cols)
        h = int(w * rng.uniform(1.0, 1.5))
        x0, y0 = int(rng.integers(0, max(cols - w, 1))), int(rng.integers(0, max(rows - h, 1)))
        sheet = _colour(rng, 215, 256)
        cv2.rectangle(img, (x0, y0), (x0 + w, y0 + h), sheet, -1)
        _text_lines(rng, img, x0 + w // 10, y0 + h // 10, x0 + w * 9 // 10, y0 + h * 9 // 10,
                    (40, 40, 40), max(h // 14, 5))
        cv2.circle(img, (x0 + w // 2, y0 + 4), 3, _saturated(rng), -1)
    cv2.rectangle(img, (0, 0), (cols - 1, rows - 1), (40, 60, 90), max(3, cols // 60))
    return img


def whiteboard(rng: np.random.Generator, rows: int, cols: int) -> np.ndarray:
    """A whiteboard with marker scribbles, boxes and handwriting-like text."""
    img = np.empty((rows, cols, 3), np.uint8)
    img[:] = (238, 240, 240)
    for _ in range(int(rng.integers(6, 14))):
        c = (int(rng.integers(0, 80)), int(rng.integers(0, 80)), int(rng.integers(0, 200)))
        if rng.random() < 0.5:
            pts = np.cumsum(rng.normal(0, cols / 25, (int(rng.integers(4, 12)), 2)), axis=0)
            pts += (rng.uniform(0.1, 0.9) * cols, rng.uniform(0.1, 0.9) * rows)
            cv2.polylines(img, [pts.astype(np.int32)], False, c, max(2, cols // 250), cv2.LINE_AA)
        else:
            x0, y0 = int(rng.uniform(0, 0.8) * cols), int(rng.uniform(0.05, 0.9) * rows)
            font = cv2.FONT_HERSHEY_SCRIPT_SIMPLEX if rng.random() < 0.5 else cv2.FONT_HERSHEY_PLAIN
            scale = cv2.getFontScaleFromHeight(font, max(rows // 14, 4), 2)
            cv2.putText(img, _random_word(rng, 3, 10).lower(), (x0, y0), font, scale, c, 2, cv2.LINE_AA)
    cv2.rectangle(img, (0, 0), (cols - 1, rows - 1), (170, 170, 175), max(3, cols // 100))
    return img


def _paste(dst: np.ndarray, src: np.ndarray, row: int, col: int) -> None:
    """Copy ``src`` into ``dst`` at ``(row, col)``, clipped to ``dst``."""
    r1, c1 = min(row + src.shape[0], dst.shape[0]), min(col + src.shape[1], dst.shape[1])
    if r1 > row >= 0 and c1 > col >= 0:
        dst[row:r1, col:c1] = src[: r1 - row, : c1 - col]


def door(rng: np.random.Generator, rows: int, cols: int, texel_m: float) -> np.ndarray:
    """A wooden door in its frame: grain, panels, a handle and a room-number plate."""
    grain = fractal_noise(rng, rows, cols, 40, 4, stretch=(12.0, 1.0))
    tone = np.array(_colour(rng, 0, 1)) + np.array([40, 80, 125]) * rng.uniform(0.6, 1.2)
    img = np.clip(tone + (18 * grain)[..., None], 0, 255).astype(np.uint8)
    frame = max(int(0.05 / texel_m), 2)
    cv2.rectangle(img, (0, 0), (cols - 1, rows - 1), _colour(rng, 60, 200), frame)
    if rng.random() < 0.6:
        # Recessed panels drawn as darker outlines.
        px, py = cols // 6, rows // 12
        cv2.rectangle(img, (px, py), (cols - px, rows // 2 - py // 2), (30, 50, 80), max(2, frame // 3))
        cv2.rectangle(img, (px, rows // 2 + py // 2), (cols - px, rows - py), (30, 50, 80),
                      max(2, frame // 3))
    handle_y = rows - int(1.0 / texel_m)
    hx = cols - int(0.12 / texel_m) if rng.random() < 0.5 else int(0.12 / texel_m)
    cv2.rectangle(img, (hx - int(0.07 / texel_m), handle_y - 3), (hx + int(0.07 / texel_m), handle_y + 3),
                  (190, 190, 195), -1)
    cv2.circle(img, (hx, handle_y), int(0.03 / texel_m), (160, 160, 165), -1, cv2.LINE_AA)
    plate_w, plate_h = int(0.22 / texel_m), int(0.10 / texel_m)
    py0 = rows - int(1.65 / texel_m)
    _paste(img, sign(rng, max(plate_h, 2), max(plate_w, 2)), py0, (cols - plate_w) // 2)
    return img


def _wainscot(rng: np.random.Generator, img: np.ndarray, top: int, bottom: int, m: float) -> None:
    """Lower-wall cladding between rows ``top`` and ``bottom``: wood panels of random widths and
    tones, or a band of ceramic tiles with random colours; a chair rail on top."""
    cols = img.shape[1]
    if rng.random() < 0.6:
        c = 0
        while c < cols:
            w = int(rng.uniform(0.4, 0.9) * m)
            grain = fractal_noise(rng, bottom - top, w, 0.3 * m, 4, stretch=(8.0, 1.0))
            tone = np.array([50, 90, 140], np.float32) * rng.uniform(0.7, 1.25)
            panel = np.clip(tone + (16 * grain)[..., None], 0, 255).astype(np.uint8)
            cv2.rectangle(panel, (0, 0), (w - 1, bottom - top - 1), (25, 45, 70), max(2, int(0.01 * m)))
            _paste(img, panel, top, c)
            c += w
    else:
        size = int(rng.uniform(0.1, 0.2) * m)
        base = np.array(_colour(rng, 120, 230), np.float32)
        for r in range(top, bottom, size):
            for c in range(0, cols, size):
                tile = np.clip(base + rng.normal(0, 18, 3), 0, 255)
                img[r:min(r + size, bottom), c:c + size] = tile
                img[r:min(r + size, bottom), c:c + 1] = 90
            img[r:r + 1, :] = 90
    img[max(top - int(0.03 * m), 0):top] = _colour(rng, 40, 160)


def _scuffs(rng: np.random.Generator, img: np.ndarray, count: int, top: int, bottom: int, m: float) -> None:
    """Scuff marks, scratches, tape residue and small stickers: the wear that gives bare
    painted walls their few distinctive corners."""
    cols = img.shape[1]
    for _ in range(count):
        x, y = int(rng.uniform(0, cols)), int(rng.uniform(top, bottom))
        kind = rng.random()
        if kind < 0.45:
            length = rng.uniform(0.03, 0.25) * m
            angle = rng.uniform(0, np.pi)
            end = (int(x + length * np.cos(angle)), int(y + length * np.sin(angle)))
            tone = int(rng.integers(40, 120))
            cv2.line(img, (x, y), end, (tone, tone, tone), max(1, int(rng.uniform(0.002, 0.008) * m)),
                     cv2.LINE_AA)
        elif kind < 0.75:
            w, h = int(rng.uniform(0.02, 0.08) * m), int(rng.uniform(0.02, 0.06) * m)
            cv2.rectangle(img, (x, y), (x + w, y + h), _colour(rng, 150, 256), -1)
            if rng.random() < 0.5:
                cv2.putText(img, _random_word(rng, 1, 3), (x + 1, y + h - 1), _FONTS[0],
                            cv2.getFontScaleFromHeight(_FONTS[0], max(h * 2 // 3, 2), 1), (30, 30, 30), 1,
                            cv2.LINE_AA)
        else:
            axes = (int(rng.uniform(0.01, 0.06) * m), int(rng.uniform(0.005, 0.03) * m))
            shade = _colour(rng, 90, 170)
            cv2.ellipse(img, (x, y), axes, rng.uniform(0, 180), 0, 360, shade, -1, cv2.LINE_AA)


def wall(rng: np.random.Generator, width_m: float, height_m: float, texel_m: float,
         doors_m: tuple[float, ...] = (), markers_m: tuple[tuple[float, float], ...] = (),
         density: float = 1.0) -> np.ndarray:
    """A painted wall with skirting, often wainscoting, wear marks, doors, posters, signs, boards
    and small fixtures.

    Parameters
    ----------
    width_m, height_m:
        Wall size in metres; column 0 is the left end as seen from the room, row 0 the top.
    doors_m:
        Left edges (metres along the wall) of 0.9 m × 2.1 m doors.
    markers_m:
        ``(s, z)`` centres (metres along the wall, metres above the floor) of fiducial markers:
        a black disc of radius 6 cm on a 24 cm white square (for geometric tests).
    density:
        Items per metre of wall, about.

    Returns
    -------
    uint8 BGR image ``texture_shape(width_m, height_m, texel_m) + (3,)``.
    """
    rows, cols = texture_shape(width_m, height_m, texel_m)
    m = 1.0 / texel_m  # texels per metre

    def r_of(z: float) -> int:
        return round((height_m - z) * m)

    base = np.array(_colour(rng, 175, 235), np.float32)
    noise = fractal_noise(rng, rows, cols, 0.8 * m, 5)
    fine = rng.standard_normal((rows, cols)).astype(np.float32)
    img = base + (9.0 * noise + 3.0 * fine)[..., None]
    # Grime near the floor, a gentle vertical shading gradient (lighting from the ceiling).
    z = height_m - (np.arange(rows, dtype=np.float32) + 0.5) / m
    img *= (0.92 + 0.08 * np.clip(z / height_m, 0, 1))[:, None, None]
    img = np.clip(img, 0, 255).astype(np.uint8)
    if rng.random() < 0.7:
        _wainscot(rng, img, r_of(0.95), r_of(0.12), m)
    _scuffs(rng, img, int(width_m * 5), r_of(1.9), r_of(0.15), m)
    skirting = _colour(rng, 30, 110)
    img[r_of(0.12):, :] = skirting
    img[r_of(0.12):r_of(0.12) + 2, :] = 20
    occupied: list[tuple[float, float]] = []
    for s0 in doors_m:
        d = door(rng, r_of(0.0) - r_of(2.1), int(0.9 * m), texel_m)
        _paste(img, d, r_of(2.1), int(s0 * m))
        occupied.append((s0 - 0.1, s0 + 1.0))
    for s, zc in markers_m:
        half, rad = int(0.12 * m), int(0.06 * m)
        cs, rz = round(s * m), round((height_m - zc) * m)
        img[rz - half:rz + half, cs - half:cs + half] = 255
        # Sub-texel accurate disc centre (shift=4: 1/16 texel), so tests can locate it precisely.
        cv2.circle(img, (round((s * m - 0.5) * 16), round(((height_m - zc) * m - 0.5) * 16)),
                   rad * 16, (0, 0, 0), -1, cv2.LINE_AA, shift=4)
        occupied.append((s - 0.2, s + 0.2))
    n_items = round(width_m * density)
    for _ in range(n_items * 3):
        if n_items <= 0:
            break
        kind = rng.choice(["poster", "poster", "sign", "board", "white", "fixture"])
        w = {"poster": rng.uniform(0.45, 1.0), "sign": rng.uniform(0.25, 0.5),
             "board": rng.uniform(0.8, 1.6), "white": rng.uniform(1.2, 2.0), "fixture": 0.12}[kind]
        if w > width_m - 0.2:
            continue
        s0 = rng.uniform(0.1, width_m - w - 0.1)
        if any(s0 < b and s0 + w > a for a, b in occupied):
            continue
        occupied.append((s0 - 0.08, s0 + w + 0.08))
        n_items -= 1
        tex, z_top = _wall_item(rng, str(kind), w, int(w * m), m)
        _paste(img, tex, r_of(z_top), int(s0 * m))
    return img


def _wall_item(rng: np.random.Generator, kind: str, w: float, wc: int, m: float) -> tuple[np.ndarray, float]:
    """One item of :func:`wall`, ``wc`` texels wide: its texture and the height of its top (m).

    The random draws are in the order the benchmark world was made with (its textures must not
    change): height, texture, top.
    """
    if kind == "poster":
        h = w * rng.uniform(1.2, 1.5)
        return poster(rng, int(h * m), wc), rng.uniform(1.7, 2.3)
    if kind == "sign":
        h = w * rng.uniform(0.3, 0.6)
        return sign(rng, int(h * m), wc), rng.uniform(1.6, 2.6)
    if kind == "board":
        h = rng.uniform(0.6, 1.0)
        return notice_board(rng, int(h * m), wc), rng.uniform(1.8, 2.2)
    if kind == "white":
        h = rng.uniform(0.9, 1.2)
        return whiteboard(rng, int(h * m), wc), rng.uniform(2.0, 2.3)
    # Switch plate / socket / extinguisher box: small but strong corners.
    h = rng.uniform(0.08, 0.35)
    tex = np.empty((int(h * m), wc, 3), np.uint8)
    tex[:] = (30, 30, 200) if h > 0.25 else _colour(rng, 200, 256)
    cv2.rectangle(tex, (0, 0), (wc - 1, tex.shape[0] - 1), (80, 80, 80), 1)
    cv2.circle(tex, (wc // 2, tex.shape[0] // 2), max(wc // 6, 1), (60, 60, 60), -1)
    return tex, rng.uniform(0.4, 1.5)


def floor_tiles(rng: np.random.Generator, width_m: float, depth_m: float, texel_m: float,
                tile_m: float = 0.6) -> np.ndarray:
    """Stone floor tiles: per-tile colour and marbling, grout lines, scattered decals and stains."""
    rows, cols = texture_shape(width_m, depth_m, texel_m)
    m = 1.0 / texel_m
    base = np.array(_colour(rng, 120, 190), np.float32)
    n_ty, n_tx = int(np.ceil(rows / (tile_m * m))) + 1, int(np.ceil(cols / (tile_m * m))) + 1
    # Tiles differ mostly in lightness, a little in hue (real stone), never exactly alike.
    tile_tone = (rng.normal(0, 14, (n_ty, n_tx, 1)) + rng.normal(0, 4, (n_ty, n_tx, 3))).astype(np.float32)
    ty = (np.arange(rows) / (tile_m * m)).astype(np.int32)
    tx = (np.arange(cols) / (tile_m * m)).astype(np.int32)
    img = base + tile_tone[ty[:, None], tx[None, :]]
    marble = fractal_noise(rng, rows, cols, 0.5 * m, 5)
    veins = np.abs(fractal_noise(rng, rows, cols, 0.7 * m, 4))
    img += (12.0 * marble - 25.0 * np.exp(-veins * 8.0))[..., None]
    img = np.clip(img, 0, 255).astype(np.uint8)
    grout = max(1, round(0.006 * m))
    for k in range(n_ty):
        img[int(k * tile_m * m):int(k * tile_m * m) + grout] = 70
    for k in range(n_tx):
        img[:, int(k * tile_m * m):int(k * tile_m * m) + grout] = 70
    for _ in range(int(width_m * depth_m / 6) + 1):
        # Decals (arrows, tape marks, stains) break the tile periodicity.
        cx, cy = int(rng.uniform(0, cols)), int(rng.uniform(0, rows))
        if rng.random() < 0.4:
            c = (0, 200, 230) if rng.random() < 0.5 else (255, 255, 255)
            length = int(rng.uniform(0.3, 0.8) * m)
            ang = rng.uniform(0, 2 * np.pi)
            cv2.arrowedLine(img, (cx, cy), (cx + int(length * np.cos(ang)), cy + int(length * np.sin(ang))),
                            c, max(2, int(0.04 * m)), cv2.LINE_AA, tipLength=0.35)
        else:
            axes = (int(rng.uniform(0.05, 0.3) * m), int(rng.uniform(0.05, 0.3) * m))
            tone = _colour(rng, 50, 120)
            cv2.ellipse(img, (cx, cy), axes, rng.uniform(0, 180), 0, 360, tone, -1, cv2.LINE_AA)
    return img


def ceiling_tiles(rng: np.random.Generator, width_m: float, depth_m: float, texel_m: float,
                  tile_m: float = 0.6) -> np.ndarray:
    """Suspended ceiling: speckled acoustic tiles, T-bar grid, light panels, vents, detectors.

    Each tile gets its own tone and some get water stains: the T-bar grid alone is a repeated
    pattern whose corners would match anywhere.
    """
    rows, cols = texture_shape(width_m, depth_m, texel_m)
    m = 1.0 / texel_m
    step = round(tile_m * m)
    speck = rng.standard_normal((rows, cols)).astype(np.float32)
    img: np.ndarray = 205 + 10 * fractal_noise(rng, rows, cols, 0.4 * m, 4) + 9 * speck
    tone = rng.normal(0, 7, (rows // step + 1, cols // step + 1)).astype(np.float32)
    img += tone[(np.arange(rows) // step)[:, None], (np.arange(cols) // step)[None, :]]
    img = cv2.cvtColor(np.clip(img, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    for _ in range(int(width_m * depth_m / 3) + 1):
        # Water stains: soft brownish blobs of random size and shape.
        centre = (int(rng.uniform(0, cols)), int(rng.uniform(0, rows)))
        axes = (int(rng.uniform(0.05, 0.25) * m), int(rng.uniform(0.05, 0.25) * m))
        reach = 2 * max(axes) + 8
        x0, x1 = max(centre[0] - reach, 0), min(centre[0] + reach, cols)
        y0, y1 = max(centre[1] - reach, 0), min(centre[1] + reach, rows)
        blob = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.ellipse(blob, (centre[0] - x0, centre[1] - y0), axes, rng.uniform(0, 180), 0, 360, 255, -1)
        alpha = cv2.GaussianBlur(blob, (0, 0), max(axes) / 3 + 1).astype(np.float32) / 255
        stain = np.array([120, 150, 175], np.float32) * rng.uniform(0.8, 1.1)
        region = img[y0:y1, x0:x1].astype(np.float32)
        a = 0.5 * alpha[..., None]
        img[y0:y1, x0:x1] = (region * (1 - a) + stain * a).astype(np.uint8)
    bar = max(1, round(0.02 * m))
    for r in range(0, rows, step):
        img[r:r + bar] = 150
    for c in range(0, cols, step):
        img[:, c:c + bar] = 150
    n_ty, n_tx = rows // step, cols // step
    for ty in range(n_ty):
        for tx in range(n_tx):
            u = rng.random()
            r0, c0 = ty * step + bar, tx * step + bar
            if u < 0.12:
                # Light panel: bright with a louvre grid of random pitch.
                img[r0:r0 + step - bar, c0:c0 + step - bar] = 250
                pitch = int(rng.integers(4, 9))
                img[r0:r0 + step - bar:pitch, c0:c0 + step - bar] = 200
            elif u < 0.17:
                cv2.rectangle(img, (c0 + step // 6, r0 + step // 6), (c0 + step * 5 // 6, r0 + step * 5 // 6),
                              (120, 120, 125), max(1, bar // 2))
                for k in range(int(rng.integers(3, 7))):
                    rr = r0 + step // 6 + (k + 1) * step * 2 // 3 // 8
                    img[rr:rr + bar, c0 + step // 6:c0 + step * 5 // 6] = 110
            elif u < 0.2:
                centre = (c0 + int(rng.uniform(0.2, 0.8) * step), r0 + int(rng.uniform(0.2, 0.8) * step))
                cv2.circle(img, centre, int(0.05 * m), (235, 235, 235), -1, cv2.LINE_AA)
                cv2.circle(img, (c0 + step // 2, r0 + step // 2), max(2, int(0.01 * m)), (20, 20, 200), -1)
    return img


def concrete(rng: np.random.Generator, width_m: float, height_m: float, texel_m: float) -> np.ndarray:
    """Painted concrete for columns: blotchy noise, a painted band and a large column number."""
    rows, cols = texture_shape(width_m, height_m, texel_m)
    m = 1.0 / texel_m
    g = 150 + 20 * fractal_noise(rng, rows, cols, 0.3 * m, 5) + 6 * rng.standard_normal((rows, cols))
    img = cv2.cvtColor(np.clip(g, 0, 255).astype(np.uint8), cv2.COLOR_GRAY2BGR)
    band = _saturated(rng)
    img[int(0.8 * m):int(1.0 * m)] = band
    label = _random_word(rng, 1, 2) + str(int(rng.integers(1, 99)))
    _put_text_fit(img, label, cols // 10, int(1.5 * m), cols * 8 // 10, (30, 30, 30), _FONTS[0],
                  max(2, int(0.015 * m)))
    return img
