"""Checkerboard corner detection: robust, refined, time-limited, order-independent.

Per image (:func:`detect_board`):

1. ``findChessboardCornersSB`` with ``CALIB_CB_NORMALIZE_IMAGE`` (the sector-based detector;
   handles blur and noise), on a copy of at most 640 px (then at full size if that fails);
2. if it fails, the classic ``findChessboardCorners`` (measured on the shared Bouguet sets: SB
   alone misses the close, strongly distorted views, the classic detector finds them);
3. each corner refined at full resolution on the local saddle model in a window that follows the
   projected squares (:mod:`calib_wizard.corners`); a corner that is no saddle, has too little
   contrast or wandered off is dropped (``Detection.ids`` lists the corners kept), the view stays.
   Measured against ground truth (``benchmarks/calibration_corners.py``) this holds on oblique
   and blurred views where ``cornerSubPix``'s square window and SB's own refinement do not.

ChArUco boards (:class:`~calib_wizard.board.Board` with ``kind="charuco"``) are found by
``cv2.aruco.CharucoDetector`` instead of steps 1–2; partial views count.

A cheap probe (``findChessboardCornersSBWithMeta`` with ``CALIB_CB_LARGER``) also reports the
size of the board actually visible, so a wrong ``--corners`` is named (:func:`board_size_mismatch`).

Many images (:func:`detect_images`) run in worker *processes* with a per-image time limit: the
detectors can run for minutes on some images, and a process, unlike a thread, can be stopped.
Results come back in input order whatever order the workers finish in.
"""

from __future__ import annotations

import multiprocessing
import os
import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field
from multiprocessing.connection import wait
from pathlib import Path

import cv2
import numpy as np

from calib_wizard.board import Board, describe_size
from calib_wizard.corners import WINDOW_SQUARES, refine_corners_local, refine_grid
from surveyor.errors import UserInputError
from surveyor.fileio import read_image
from surveyor.progress import Progress, report

#: Image suffixes a folder source picks up (case-insensitive).
IMAGE_SUFFIXES = (".jpg", ".jpeg", ".png", ".bmp", ".tif", ".tiff", ".pgm", ".ppm", ".webp")

# Measured on the shared sets: NORMALIZE_IMAGE finds all 26 views at ≈40 ms each; EXHAUSTIVE and
# ACCURACY cost 3-4× the time and find fewer (cornerSubPix refines afterwards anyway).
_SB_FLAGS = cv2.CALIB_CB_NORMALIZE_IMAGE
_CLASSIC_FLAGS = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE

#: The board is searched for in a copy no larger than this (px, longer side), then refined at full
#: resolution: at 912×684 the SB search costs 0.05 instead of 0.077 CPU seconds (measured), and
#: the saddle refinement recovers full accuracy from the ≤1 px start.
SEARCH_MAX_SIDE = 640

#: A view keeps its place only while at least this fraction of its corners survive refinement.
MIN_CORNERS_KEPT = 0.5

#: Default per-image time limit of :func:`detect_images`, seconds.
DEFAULT_TIME_LIMIT_S = 20.0


@dataclass
class Detection:
    """The outcome of looking for the board in one image.

    Attributes
    ----------
    name:
        Display name (the file name for files); views are identified by it.
    corners:
        Refined inner corners, shape ``(M, 2)``, float32, pixels; ``None`` if not found.
    ids:
        Which board corners ``corners`` are (indices into ``Board.object_points()``), ``(M,)``;
        ``None`` when all ``rows * cols`` corners are there in board order.
    image_size:
        ``(width, height)`` in pixels, ``None`` if the image could not be read.
    method:
        ``"sb"`` or ``"classic"`` (which detector found it), ``""`` if none did.
    reason:
        Why there are no corners (``""`` when found).
    seconds:
        Wall time spent on this image.
    visible_size:
        ``(cols, rows)`` of the board the probe saw, larger side first, or ``None``.
    source:
        The file path, if the image came from a file.
    """

    name: str
    corners: np.ndarray | None
    image_size: tuple[int, int] | None
    method: str = ""
    reason: str = ""
    seconds: float = 0.0
    visible_size: tuple[int, int] | None = None
    source: str | None = field(default=None, repr=False)
    ids: np.ndarray | None = None

    @property
    def found(self) -> bool:
        return self.corners is not None

    def corner_ids(self, board: Board) -> np.ndarray:
        """Board indices of :attr:`corners` (``arange`` for a complete view)."""
        if self.ids is not None:
            return np.asarray(self.ids, np.int64)
        return np.arange(board.n_corners if self.corners is None else len(self.corners))


def read_gray(path: str | os.PathLike) -> np.ndarray:
    """Read an image file as 8-bit grey, shape ``(H, W)``.

    Raises
    ------
    UserInputError
        If the file is missing or does not decode (corrupt, truncated, not an image).
    """
    return read_image(path, Path(path).name, gray=True)


def to_gray(image: np.ndarray) -> np.ndarray:
    """8-bit single-channel view of ``image`` (grey, BGR or BGRA)."""
    if image.ndim == 3:
        code = cv2.COLOR_BGRA2GRAY if image.shape[2] == 4 else cv2.COLOR_BGR2GRAY
        image = cv2.cvtColor(image, code)
    if image.dtype != np.uint8:
        image = cv2.normalize(image, None, 0, 255, cv2.NORM_MINMAX).astype(np.uint8)
    return image


def refine_corners(gray: np.ndarray, corners: np.ndarray,
                   board: Board) -> tuple[np.ndarray, np.ndarray | None]:
    """Local refinement of a full grid (:mod:`calib_wizard.corners`): the kept corners
    ``(M, 2)`` and their board indices (``None`` when every corner was kept)."""
    refined = refine_grid(gray, corners, board.rows, board.cols)
    if refined.good.all():
        return refined.points, None
    ids = np.flatnonzero(refined.good)
    return refined.points[ids], ids


#: The size probe runs on a copy no larger than this: measured on the 26 shared views it names the
#: whole 9×6 board in 18 of them at 400 px against 13 at 640 px (partial boards probe smaller at
#: full detail), and costs 0.023 instead of 0.038 CPU s.
PROBE_MAX_SIDE = 400


def _search_copy(gray: np.ndarray, max_side: int = SEARCH_MAX_SIDE) -> tuple[np.ndarray, float]:
    """``gray`` shrunk to at most ``max_side`` pixels and the scale used (≤ 1)."""
    scale = min(1.0, max_side / max(gray.shape[:2]))
    if scale >= 1.0:
        return gray, 1.0
    return cv2.resize(gray, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA), scale


def probe_visible_size(gray: np.ndarray) -> tuple[int, int] | None:
    """Size of the checkerboard visible in ``gray`` (inner corners, larger first), or None.

    Uses the SB detector's "larger than the pattern" mode from a 3×3 seed on a copy of at most
    :data:`PROBE_MAX_SIDE` px: fast (≈25 ms) and independent of the size the user entered.
    """
    small, _ = _search_copy(gray, PROBE_MAX_SIDE)
    try:
        found, _, meta = cv2.findChessboardCornersSBWithMeta(small, (3, 3), cv2.CALIB_CB_LARGER)
    except cv2.error:
        return None
    if not found or meta is None:
        return None
    a, b = meta.shape[:2]
    return (max(a, b), min(a, b))


def _find_checkerboard(gray: np.ndarray, board: Board, fast: bool) -> tuple[np.ndarray | None, str]:
    """The SB search (small copy, then full size), then the classic detector; unrefined corners
    ``(N, 1, 2)`` and which detector found them."""
    small, scale = _search_copy(gray)
    found, raw = cv2.findChessboardCornersSB(small, board.pattern_size, flags=_SB_FLAGS)
    if found and scale < 1.0:
        raw = (raw + 0.5) / scale - 0.5  # pixel centres of the search copy -> full image
    elif not found and scale < 1.0 and not fast:
        found, raw = cv2.findChessboardCornersSB(gray, board.pattern_size, flags=_SB_FLAGS)
    if found:
        return raw, "sb"
    if not fast:
        found, raw = cv2.findChessboardCorners(gray, board.pattern_size, flags=_CLASSIC_FLAGS)
        if found:
            return raw, "classic"
    return None, ""


#: Fewest ChArUco corners a partial view is kept with (the calibration's minimum per view).
MIN_CHARUCO_CORNERS = 6


def _find_charuco(gray: np.ndarray, board: Board) -> tuple[np.ndarray | None, np.ndarray | None]:
    """The visible ChArUco corners, refined like checkerboard corners, and their board indices.

    OpenCV numbers the corners as :meth:`Board.object_points` orders them (row-major, x along the
    columns). Each corner's projected square sides come from the homography of the visible
    corners, so the same refinement window applies to partial views.
    """
    corners, ids, _, _ = cv2.aruco.CharucoDetector(board.charuco()).detectBoard(gray)
    if ids is None or len(ids) < MIN_CHARUCO_CORNERS:
        return None, None
    ids = ids.ravel().astype(np.int64)
    points = corners.reshape(-1, 2).astype(np.float64)
    plane = board.object_points()[ids, :2].astype(np.float64)
    homography, _ = cv2.findHomography(plane, points, 0)
    if homography is None:
        return None, None
    step = board.square_mm
    sides = [cv2.perspectiveTransform((plane + offset).reshape(-1, 1, 2), homography).reshape(-1, 2)
             for offset in ((step, 0), (-step, 0), (0, step), (0, -step))]
    u, v = (sides[0] - sides[1]) / 2, (sides[2] - sides[3]) / 2
    # The markers start (square - marker) / 2 from each corner: the window stays inside that gap.
    gap = (board.square_mm - float(board.marker_mm or 0.0)) / 2 / board.square_mm
    refined = refine_corners_local(gray, points, u, v, half=min(WINDOW_SQUARES, 0.8 * gap))
    keep = refined.good
    if keep.sum() < MIN_CHARUCO_CORNERS:
        return None, None
    return refined.points[keep], ids[keep]


def detect_board(
    gray: np.ndarray, board: Board, *, name: str = "image", probe: bool = True, fast: bool = False
) -> Detection:
    """Find and refine the board's inner corners in one grey image.

    Parameters
    ----------
    gray:
        ``(H, W)`` uint8 (colour is converted).
    board:
        The board to look for.
    probe:
        Also report the visible board size (for the wrong-size suggestion).
    fast:
        Live-preview mode: only the SB search on the small copy, no full-size retry and no
        classic fallback (tens of milliseconds per frame; the classic detector can take
        seconds on a frame without a board).
    """
    start = time.perf_counter()
    gray = to_gray(gray)
    height, width = gray.shape[:2]
    reason, ids = "", None
    if board.is_charuco:
        corners, ids = _find_charuco(gray, board)
        method = "charuco" if corners is not None else ""
        if corners is None:
            reason = f"no ChArUco corners found ({board.dictionary} markers)"
        probe = False
    else:
        corners, method = _find_checkerboard(gray, board, fast)
        if corners is not None:
            corners, ids = refine_corners(gray, corners, board)
            if len(corners) < MIN_CORNERS_KEPT * board.n_corners:
                corners, ids = None, None
                reason = "board found, but most corners are not sharp enough to use"
        else:
            reason = f"board not found ({board.cols}×{board.rows} inner corners)"
    visible = probe_visible_size(gray) if probe else None
    return Detection(
        name=name, corners=corners, image_size=(width, height), method=method, reason=reason,
        seconds=time.perf_counter() - start, visible_size=visible, ids=ids,
    )


def detect_file(path: str | os.PathLike, board: Board, *, probe: bool = True) -> Detection:
    """:func:`detect_board` on a file; unreadable files give a Detection with the reason."""
    path = Path(path)
    start = time.perf_counter()
    try:
        gray = read_gray(path)
    except UserInputError as error:
        return Detection(path.name, None, None, reason=str(error).split(": ", 1)[-1],
                         seconds=time.perf_counter() - start, source=str(path))
    detection = detect_board(gray, board, name=path.name, probe=probe)
    detection.source = str(path)
    return detection


def list_images(paths: Sequence[str | os.PathLike]) -> list[Path]:
    """Expand files and folders into image files, sorted by name within each folder.

    Raises
    ------
    UserInputError
        If a path does not exist or nothing that looks like an image is found.
    """
    files: list[Path] = []
    for raw in paths:
        path = Path(raw)
        if path.is_dir():
            files.extend(sorted(p for p in path.iterdir() if p.suffix.lower() in IMAGE_SUFFIXES))
        elif path.is_file():
            files.append(path)
        else:
            raise UserInputError(f"{path}: no such file or folder")
    if not files:
        shown = ", ".join(str(p) for p in paths) or "(nothing given)"
        raise UserInputError(f"no images found in {shown} (looked for {', '.join(IMAGE_SUFFIXES)})")
    return files


# --- many images, in worker processes with a time limit ------------------------------------------


def _serve(conn) -> None:
    """Worker process loop: receive ``(index, path, board, probe)``, send the Detection."""
    conn.send("ready")  # the time limit starts counting only once imports are done
    while True:
        try:
            job = conn.recv()
        except EOFError:
            return
        if job is None:
            return
        index, path, board, probe = job
        try:
            detection = detect_file(path, board, probe=probe)
        except cv2.error as error:  # an OpenCV assertion on a strange image: that image only
            detection = Detection(Path(path).name, None, None, reason=f"detector error ({error.err})",
                                  source=str(path))
        conn.send((index, detection))


class _Worker:
    def __init__(self, context) -> None:
        self.conn, child = context.Pipe()
        self.process = context.Process(target=_serve, args=(child,), daemon=True)
        self.process.start()
        child.close()
        self.job: tuple[int, Path] | None = None
        self.started = 0.0
        self.ready = False

    def submit(self, index: int, path: Path, board: Board, probe: bool) -> None:
        self.conn.send((index, str(path), board, probe))
        self.job, self.started = (index, path), time.perf_counter()

    def stop(self, kill: bool = False) -> None:
        if kill:
            self.process.kill()
        else:
            try:
                self.conn.send(None)
            except (BrokenPipeError, OSError):
                self.process.kill()
        self.process.join(timeout=5)
        self.conn.close()


def detect_images(
    paths: Sequence[str | os.PathLike],
    board: Board,
    *,
    time_limit_s: float | None = DEFAULT_TIME_LIMIT_S,
    workers: int | None = None,
    probe: bool = True,
    progress: Progress | None = None,
) -> list[Detection]:
    """Detect the board in many image files; one :class:`Detection` per path, in input order.

    Parameters
    ----------
    paths:
        Image files (see :func:`list_images` to expand folders).
    time_limit_s:
        Per-image limit in seconds; an image over it is given up with that reason and its worker
        process is killed and replaced. ``None`` runs everything in this process, unlimited.
    workers:
        Worker processes (default: CPU count, at most the number of images).
    progress:
        Progress and cancellation; on cancel the workers are killed and ``Cancelled`` raised.

    Notes
    -----
    Workers are *spawned* (not forked: the GUI calls this from a thread of a process with Qt
    threads), so a script calling this needs the usual ``if __name__ == "__main__":`` guard.
    """
    files = [Path(p) for p in paths]
    results: list[Detection | None] = [None] * len(files)
    if time_limit_s is None:
        for index, path in enumerate(files):
            report(progress, index / max(len(files), 1), f"detecting {path.name}")
            results[index] = detect_file(path, board, probe=probe)
        report(progress, 1.0, "detection done")
        return [r for r in results if r is not None]

    # spawn, not fork: the GUI calls this from a worker thread of a process that has Qt threads.
    context = multiprocessing.get_context("spawn")
    n_workers = max(1, min(workers or os.cpu_count() or 1, len(files)))
    pending = list(enumerate(files))[::-1]
    pool = [_Worker(context) for _ in range(n_workers)]
    done = 0
    try:
        while done < len(files):
            for worker in pool:
                if worker.ready and worker.job is None and pending:
                    worker.submit(*pending.pop(), board, probe)
            ready = wait([w.conn for w in pool if w.job is not None or not w.ready], timeout=0.1)
            for slot in range(len(pool)):
                finished = _poll(pool, slot, ready, context, time_limit_s)
                if finished is None:
                    continue
                index, detection = finished
                results[index] = detection
                done += 1
                report(progress, done / len(files), f"detected {done} of {len(files)}: {detection.name}")
            if progress is not None:
                progress.check()
    except BaseException:
        for worker in pool:
            worker.stop(kill=True)
        raise
    for worker in pool:
        worker.stop()
    return [r for r in results if r is not None]


def _poll(pool: list[_Worker], slot: int, ready: list, context,
          time_limit_s: float) -> tuple[int, Detection] | None:
    """The job ``pool[slot]`` finished or gave up on, as ``(index, detection)``, else None; a
    worker that died or ran over the limit is replaced in ``pool``."""
    worker = pool[slot]
    if not worker.ready:
        if worker.conn in ready:
            worker.ready = worker.conn.recv() == "ready"
        return None
    if worker.job is None:
        return None
    index, path = worker.job
    if worker.conn in ready:
        try:
            index, detection = worker.conn.recv()
        except (EOFError, OSError):  # the worker died (e.g. a crash inside OpenCV)
            detection = Detection(path.name, None, None, reason="the detector crashed", source=str(path))
            pool[slot] = _replace(worker, context)
    elif time.perf_counter() - worker.started > time_limit_s:
        detection = Detection(path.name, None, None, reason=f"detector gave up after {time_limit_s:g} s",
                              seconds=time.perf_counter() - worker.started, source=str(path))
        pool[slot] = _replace(worker, context)
    else:
        return None
    worker.job = None
    return index, detection


def _replace(worker: _Worker, context) -> _Worker:
    worker.stop(kill=True)
    return _Worker(context)


# --- the wrong-size probe ----------------------------------------------------------------------

#: A larger board than entered is reported when the probe sees it in at least this fraction of the
#: readable images (partial views of the right board probe smaller, never larger).
LARGER_BOARD_FRACTION = 0.25


@dataclass(frozen=True)
class SizeMismatch:
    """The images show another board than the one entered.

    Attributes
    ----------
    visible:
        ``(cols, rows)`` inner corners the probe saw most often (larger first).
    images, readable:
        In how many of the readable images it was seen.
    entered:
        ``(cols, rows)`` entered.
    found:
        In how many images the entered board was found (a sub-board of a larger one is found).
    """

    visible: tuple[int, int]
    images: int
    readable: int
    entered: tuple[int, int]
    found: int

    @property
    def sub_board(self) -> bool:
        """The visible board contains the entered one (only part of each view would be used)."""
        big, small = self.visible
        return big >= max(self.entered) and small >= min(self.entered)

    def message(self) -> str:
        cols, rows = self.visible
        text = (f"these images show {describe_size(cols, rows)} (in {self.images} of {self.readable} "
                f"images); you entered {self.entered[0]}×{self.entered[1]}")
        if self.sub_board and self.found:
            text += (f", found as a part of the board in {self.found} images: the rest of each view and "
                     "of the coverage would be thrown away")
        return text


def board_size_mismatch(detections: Sequence[Detection], board: Board) -> SizeMismatch | None:
    """The mismatch when the images show another board size than ``board``, else None.

    A board larger than the entered one (the entered size is then found as a sub-board) is
    reported when the probe sees it in at least :data:`LARGER_BOARD_FRACTION` of the images; a
    smaller or differently shaped one only when it is seen at least as often as the entered board
    is found.
    """
    readable = [d for d in detections if d.image_size is not None]
    votes = Counter(d.visible_size for d in readable
                    if d.visible_size is not None and not board.same_size(*d.visible_size))
    if not votes or board.kind != "checkerboard":
        return None
    (cols, rows), count = votes.most_common(1)[0]
    found = sum(d.found for d in readable)
    mismatch = SizeMismatch((cols, rows), count, len(readable), board.pattern_size, found)
    enough = count >= max(1.0, LARGER_BOARD_FRACTION * len(readable))
    if mismatch.sub_board and enough:
        return mismatch
    return mismatch if count >= found else None


def suggest_board_size(detections: Sequence[Detection], board: Board) -> str | None:
    """:func:`board_size_mismatch` as a message (None when the size is right)."""
    mismatch = board_size_mismatch(detections, board)
    return mismatch.message() if mismatch is not None else None
