"""The calibration session: the pure model the wizard edits (STYLE.md pattern 5).

A :class:`CalibrationSession` holds the board, the views (detections plus, for live captures, the
frame), the views the user dropped, and the latest preliminary and final calibrations. Every
method is quick; the long work is the module functions :func:`detect_files`,
:func:`preliminary_calibration` and :func:`calib_wizard.calibrate.calibrate` (pure,
``progress=``-aware), run by the GUI on a worker and handed back with
:meth:`~CalibrationSession.add_detections` / :meth:`~CalibrationSession.set_result`.
Nothing is written anywhere until :meth:`~CalibrationSession.commit`.
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import cv2
import numpy as np

from calib_wizard import quality
from calib_wizard.board import Board
from calib_wizard.calibrate import CalibrationOptions, CalibrationResult, calibrate
from calib_wizard.detect import (
    Detection,
    SizeMismatch,
    board_size_mismatch,
    detect_images,
    list_images,
    read_gray,
)
from surveyor.errors import UserInputError
from surveyor.progress import Progress


@dataclass
class SessionView:
    """One view of the session.

    Attributes
    ----------
    detection:
        Where the board was found (or why not).
    image:
        The frame for live captures (``None`` for files, which are read from ``detection.source``).
    quality:
        What the view contributes (``None`` when the board was not found).
    redundant:
        The view adds nothing new (close to an earlier one in X/Y/Size/Skew).
    """

    detection: Detection
    image: np.ndarray | None = None
    quality: quality.ViewQuality | None = None
    redundant: bool = False

    @property
    def name(self) -> str:
        return self.detection.name


class CalibrationSession:
    """The state of one calibration from board choice to accepted result.

    Parameters
    ----------
    board:
        The board (can be changed with :meth:`set_board` while there are no views).
    options:
        Calibration options (model etc.); dropped views are kept in :attr:`excluded`.
    rule:
        The ready rule that enables Calibrate.
    """

    def __init__(self, board: Board, options: CalibrationOptions | None = None,
                 rule: quality.ReadyRule | None = None) -> None:
        self.board = board
        self.options = options or CalibrationOptions()
        self.rule = rule or quality.ReadyRule()
        self.views: dict[str, SessionView] = {}
        self.excluded: set[str] = set()
        self.preliminary: CalibrationResult | None = None
        self.result: CalibrationResult | None = None
        #: Bumped whenever the views change, so results computed for older views can be dropped.
        self.generation = 0
        #: Calibrate with the entered board although the images show a larger one.
        self.allow_sub_board = False

    # -- editing -----------------------------------------------------------------------------
    def set_board(self, board: Board) -> None:
        if board != self.board and self.views:
            raise UserInputError("remove the views before changing the board (corners depend on it)")
        self.board = board

    def set_model(self, model: str) -> None:
        """Choose the distortion model (see :data:`calib_wizard.calibrate.MODELS`)."""
        if model != self.options.model:
            self.options = replace(self.options, model=model)
            self._changed()

    def _changed(self) -> None:
        self.generation += 1
        self.preliminary = None
        self.result = None

    def assess(self, detection: Detection) -> SessionView:
        """How ``detection`` would fit in (quality, redundancy) without adding it."""
        view = SessionView(detection)
        corners, size = detection.corners, detection.image_size
        if corners is not None:
            if size is None:  # corners come from a read image, so its size is known
                raise ValueError(f"{detection.name}: corners found but no image size recorded")
            if self.image_size is not None and size != self.image_size:
                return view
            prelim = self.preliminary
            view.quality = quality.view_quality(
                corners, self.board, size,
                prelim.camera_matrix if prelim is not None else None,
                prelim.dist if prelim is not None else None, ids=detection.ids,
            )
            view.redundant = quality.is_redundant(view.quality, self.qualities())
        return view

    def add_detection(self, detection: Detection, image: np.ndarray | None = None) -> SessionView:
        """Add a view (a detection and, for live captures, its frame).

        Raises
        ------
        UserInputError
            Duplicate name, or an image size other than the session's.
        """
        if detection.name in self.views:
            raise UserInputError(f"there is already a view named {detection.name}")
        size, got = self.image_size, detection.image_size
        if detection.found and size is not None and got is not None and got != size:
            raise UserInputError(
                f"{detection.name} is {got[0]}×{got[1]}, the other "
                f"views are {size[0]}×{size[1]}; calibrate one camera mode at a time"
            )
        view = self.assess(detection)
        view.image = image
        self.views[detection.name] = view
        self._changed()
        return view

    def add_detections(self, detections: Sequence[Detection]) -> list[SessionView]:
        """Add many views; a view whose size differs is kept as not usable, with the reason."""
        added = []
        for detection in detections:
            try:
                added.append(self.add_detection(detection))
            except UserInputError as error:
                if detection.name in self.views:
                    raise
                failed = replace(detection, corners=None, reason=str(error).split("; ")[0])
                added.append(self.add_detection(failed))
        return added

    def remove_view(self, name: str) -> None:
        self.views.pop(name)
        self.excluded.discard(name)
        self._changed()

    def clear(self) -> None:
        self.views.clear()
        self.excluded.clear()
        self._changed()

    def set_excluded(self, name: str, excluded: bool = True) -> None:
        """Drop a view from (or return it to) the calibration, keeping it in the session."""
        if name not in self.views:
            raise KeyError(name)
        (self.excluded.add if excluded else self.excluded.discard)(name)
        self._changed()

    def next_capture_name(self, prefix: str = "view", suffix: str = ".png") -> str:
        n = len(self.views) + 1
        while f"{prefix}{n:03d}{suffix}" in self.views:
            n += 1
        return f"{prefix}{n:03d}{suffix}"

    def set_preliminary(self, result: CalibrationResult | None, generation: int) -> bool:
        """Store a preliminary result computed for ``generation``; False (ignored) if stale."""
        if generation != self.generation:
            return False
        self.preliminary = result
        return True

    def set_result(self, result: CalibrationResult, generation: int) -> bool:
        """Store the final result computed for ``generation``; False (ignored) if stale."""
        if generation != self.generation:
            return False
        self.result = result
        return True

    # -- reading -------------------------------------------------------------------------------
    @property
    def image_size(self) -> tuple[int, int] | None:
        for view in self.views.values():
            if view.detection.found:
                return view.detection.image_size
        return None

    def found_views(self) -> list[SessionView]:
        return [v for v in self.views.values() if v.detection.found]

    def usable_views(self) -> list[SessionView]:
        """Found and not dropped by the user."""
        return [v for v in self.found_views() if v.name not in self.excluded]

    def qualities(self) -> list[quality.ViewQuality]:
        return [v.quality for v in self.usable_views() if v.quality is not None]

    def coverage(self, cells: tuple[int, int] = (8, 6)) -> np.ndarray:
        size = self.image_size
        if size is None:
            return np.zeros((cells[1], cells[0]), int)
        corners = [v.detection.corners for v in self.usable_views() if v.detection.corners is not None]
        return quality.coverage_grid(corners, size, cells)

    def bars(self) -> dict[str, float]:
        return quality.bars(self.qualities())

    def checklist(self) -> list[quality.ChecklistItem]:
        return quality.checklist(self.qualities())

    def hint(self) -> str:
        """Where to put the board next: the paper's positions first, then where the preliminary
        calibration's projection is least certain."""
        views = self.qualities()
        prelim = self.preliminary
        if prelim is not None and prelim.uncertainty is not None and \
                set(quality.POSITIONS) <= {v.position for v in views}:
            return prelim.uncertainty.hint()
        return quality.next_hint(views)

    def mismatch(self) -> SizeMismatch | None:
        """The images show another board than :attr:`board` (see :func:`board_size_mismatch`)."""
        return board_size_mismatch([v.detection for v in self.views.values()], self.board)

    def suggestion(self) -> str | None:
        """The wrong-board-size message, if the images show another board."""
        mismatch = self.mismatch()
        return mismatch.message() if mismatch is not None else None

    def problems(self) -> dict[str, str]:
        """Views that cannot be used, name → reason."""
        return {v.name: v.detection.reason for v in self.views.values() if not v.detection.found}

    def readiness(self) -> quality.Readiness:
        prelim = self.preliminary
        state = quality.readiness(
            len(self.usable_views()), quality.coverage_fraction(self.coverage()),
            prelim.rms if prelim is not None else None,
            prelim.relative_std() if prelim is not None else None, self.rule,
        )
        if not self.views:
            return quality.Readiness(False, ["no views yet"])
        mismatch = self.mismatch()
        if not self.found_views():
            message = "the board was not found in any image"
            suggestion = mismatch.message() if mismatch is not None else None
            return quality.Readiness(False, [f"{message}: {suggestion}" if suggestion else message])
        if mismatch is not None and not (mismatch.sub_board and self.allow_sub_board):
            cols, rows = mismatch.visible
            reason = f"{mismatch.message()}; enter {cols}×{rows} on the board page"
            if mismatch.sub_board:
                reason += " or allow the part of the board"
            return quality.Readiness(False, [reason, *state.reasons])
        return state

    def detections(self) -> list[Detection]:
        """Snapshot of all detections (for a worker)."""
        return [v.detection for v in self.views.values()]

    def calibration_options(self) -> CalibrationOptions:
        return replace(self.options, exclude=frozenset(self.excluded))

    def gray(self, name: str) -> np.ndarray:
        """The view's image in grey, ``(H, W)`` uint8."""
        view = self.views[name]
        if view.image is not None:
            image = view.image
            return cv2.cvtColor(image, cv2.COLOR_BGR2GRAY) if image.ndim == 3 else image
        if view.detection.source is None:
            raise UserInputError(f"{name}: the image is not available")
        return read_gray(view.detection.source)

    def image_bytes(self, name: str) -> bytes:
        """Encoded bytes of the view as it would be stored (the file itself, or a PNG of a frame)."""
        view = self.views[name]
        if view.image is None and view.detection.source is not None:
            return Path(view.detection.source).read_bytes()
        ok, data = cv2.imencode(".png", view.image if view.image is not None else self.gray(name))
        if not ok:
            raise UserInputError(f"{name}: cannot encode the image")
        return data.tobytes()

    def commit(self, survey, *, camera_name: str = "camera", camera_id: int | None = None) -> int:
        """Save the final result with all its views into a project file; return its id."""
        if self.result is None:
            raise UserInputError("nothing to save: calibrate first")
        from calib_wizard.store import save_calibration

        images = []
        for name in self.views:
            try:
                images.append((name, self.image_bytes(name)))
            except (OSError, UserInputError):
                continue  # an unreadable view is listed as rejected; there is no image to keep
        return save_calibration(survey, self.result, images, camera_name=camera_name, camera_id=camera_id)


# --- the long work, as plain functions -----------------------------------------------------------


def detect_files(paths: Sequence[str | os.PathLike], board: Board, *, progress: Progress | None = None,
                 time_limit_s: float | None = 20.0) -> list[Detection]:
    """Expand folders and detect the board in every image (worker processes, time-limited)."""
    return detect_images(list_images(paths), board, time_limit_s=time_limit_s, progress=progress)


def preliminary_calibration(detections: Sequence[Detection], board: Board,
                            exclude: frozenset[str] = frozenset(), *,
                            progress: Progress | None = None) -> CalibrationResult | None:
    """A quick fixed-model fit for the ready rule and the pose guesses (None if too few views)."""
    usable = [d for d in detections if d.found and d.name not in exclude]
    if len(usable) < 3:
        return None
    options = CalibrationOptions(model="k1k2p1p2", reject_outliers=False, cross_validate=False)
    try:
        return calibrate(usable, board, options, progress=progress)
    except UserInputError:
        return None

