"""The project file adapter: save a calibration with its images, load one back.

The only module of the calibration core that knows the repository API of :mod:`db`
(``Survey.add_calibration`` / ``calibration`` / ``calibration_images``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from calib_wizard.board import Board
from calib_wizard.calibrate import CalibrationResult
from surveyor.errors import UserInputError


def save_calibration(survey, result: CalibrationResult, images: Sequence[tuple[str, bytes]] = (), *,
                     camera_name: str = "camera", camera_id: int | None = None) -> int:
    """Store ``result`` and its view images (``(name, encoded bytes)``) in one transaction.

    Parameters
    ----------
    survey:
        An open :class:`db.Survey`.
    camera_id:
        The camera calibrated; ``None`` creates a camera named ``camera_name``.

    Returns
    -------
    int
        The calibration id.

    Raises
    ------
    UserInputError
        For a fisheye result: the project file's cameras are pinhole (export YAML/JSON instead).
    """
    if result.is_fisheye:
        raise UserInputError(
            "the project file stores pinhole calibrations; export the fisheye one as YAML or JSON"
        )
    std = {k: result.std[k] for k in ("fx", "fy", "cx", "cy") if k in result.std}
    board = result.board
    return survey.add_calibration(
        image_size=result.image_size, fx=result.fx, fy=result.fy, cx=result.cx, cy=result.cy,
        dist=[float(v) for v in result.dist], rms=result.rms, mean_error=result.mean_error,
        per_view_error=result.per_view_error, used=result.used, rejected=result.rejected,
        board=board.pattern_size if board else None, square_mm=board.square_mm if board else None,
        std_intrinsics=std, images=list(images), accepted=result.accepted, camera_id=camera_id,
        camera_name=camera_name, source=f"calib_wizard ({result.model}); " + "; ".join(result.notes),
    )


def load_calibration(survey, calibration_id: int) -> tuple[CalibrationResult, list[tuple[str, bytes]]]:
    """A stored calibration as a :class:`CalibrationResult` (no poses) and its images."""
    record = survey.calibration(calibration_id)
    camera = record.camera
    board = Board(*record.board, record.square_mm) if record.board and record.square_mm else None
    result = CalibrationResult(
        image_size=(camera.width, camera.height), board=board, camera_matrix=camera.K,
        dist=np.asarray(camera.dist, np.float64), model="k1k2p1p2k3",
        rms=float(record.rms) if record.rms is not None else float("nan"),
        per_view_error=dict(record.per_view_error), rejected=dict(record.rejected),
        std=dict(record.std_intrinsics), notes=[record.source] if record.source else [],
    )
    return result, survey.calibration_images(calibration_id)
