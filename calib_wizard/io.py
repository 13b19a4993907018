"""Export and import calibrations: cli-json JSON, OpenCV FileStorage YAML, ROS camera_info YAML.

- JSON: the ``surveyor calibrate --json`` format of ``protocols/cli-json.md`` (exact field names),
  plus ``model``, ``std`` (all terms), ``notes``, ``cross_validation`` and ``views`` (pose and
  corners of every used view, so an import can show residuals again).
- OpenCV YAML: the keys of OpenCV's own calibration sample (``camera_matrix``,
  ``distortion_coefficients``, ``image_width``, ``avg_reprojection_error``, …), written and read
  by ``cv2.FileStorage``.
- ROS ``camera_info`` YAML (``camera_calibration_parsers`` layout). PyYAML is not a dependency:
  the format is small and fixed, so it is written here and read by :func:`_parse_simple_yaml`,
  which handles exactly that layout (block mappings, flow lists ``[...]`` over several lines,
  comments, quoted strings).

Every writer is atomic (temporary file + ``os.replace``); :func:`load` picks the reader from the
content.
"""

from __future__ import annotations

import json
import os
from pathlib import Path

import cv2
import numpy as np

from calib_wizard.board import Board
from calib_wizard.calibrate import CalibrationResult
from surveyor.errors import UserInputError
from surveyor.fileio import replacing, write_text_atomic

_DIST_NAMES = ("k1", "k2", "p1", "p2", "k3")


# --- JSON ---------------------------------------------------------------------------------------


def to_json_dict(result: CalibrationResult) -> dict:
    """The cli-json calibration object (field names fixed by ``protocols/cli-json.md``)."""
    board = result.board
    data = {
        "image_size": list(result.image_size),
        "corners": list(board.pattern_size) if board else None,
        "square_mm": board.square_mm if board else None,
        "camera_matrix": result.camera_matrix.tolist(),
        "fx": result.fx, "fy": result.fy, "cx": result.cx, "cy": result.cy,
        "dist": [float(v) for v in result.dist],
        "rms": result.rms,
        "mean_error": result.mean_error,
        "per_view_error": dict(result.per_view_error),
        "used": result.used,
        "rejected": dict(result.rejected),
        "std_intrinsics": {k: result.std[k] for k in ("fx", "fy", "cx", "cy") if k in result.std},
        "accepted": result.accepted,
        "acceptance_px": result.acceptance_px,
        "model": result.model,
        "std": dict(result.std),
        "notes": list(result.notes),
        "views": {
            name: {"rvec": rvec.tolist(), "tvec_mm": tvec.tolist(),
                   "corners": result.image_points[name].tolist()}
            for name, (rvec, tvec) in result.poses.items() if name in result.image_points
        },
    }
    cv = result.cross_validation
    if cv is not None:
        data["cross_validation"] = {"median_px": cv.median_px, "p95_px": cv.p95_px, "max_px": cv.max_px,
                                    "halves": [list(h) for h in cv.halves]}
    return data


def from_json_dict(data: dict) -> CalibrationResult:
    """Inverse of :func:`to_json_dict` (the extras are optional: a bare cli-json object works)."""
    try:
        corners, square = data.get("corners"), data.get("square_mm")
        board = Board(int(corners[0]), int(corners[1]), float(square)) if corners and square else None
        views = data.get("views") or {}
        std = dict(data.get("std") or data.get("std_intrinsics") or {})
        return CalibrationResult(
            image_size=(int(data["image_size"][0]), int(data["image_size"][1])), board=board,
            camera_matrix=np.array(data["camera_matrix"], np.float64).reshape(3, 3),
            dist=np.array(data["dist"], np.float64), model=data.get("model", "k1k2p1p2k3"),
            rms=float(data["rms"]) if data.get("rms") is not None else float("nan"),
            per_view_error={k: float(v) for k, v in (data.get("per_view_error") or {}).items()},
            rejected=dict(data.get("rejected") or {}), std={k: float(v) for k, v in std.items()},
            poses={n: (np.array(v["rvec"], np.float64), np.array(v["tvec_mm"], np.float64))
                   for n, v in views.items()},
            image_points={n: np.array(v["corners"], np.float32) for n, v in views.items()},
            notes=list(data.get("notes") or []), acceptance_px=float(data.get("acceptance_px", 0.5)),
        )
    except (KeyError, TypeError, ValueError, IndexError) as error:
        raise UserInputError(f"not a calibration JSON ({type(error).__name__}: {error})") from None


def write_json(result: CalibrationResult, path: str | os.PathLike) -> None:
    write_text_atomic(path, json.dumps(to_json_dict(result), indent=2) + "\n")


def read_json(path: str | os.PathLike) -> CalibrationResult:
    try:
        data = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise UserInputError(f"{path}: cannot read calibration JSON ({error})") from None
    return from_json_dict(data)


# --- OpenCV FileStorage YAML ----------------------------------------------------------------------


def write_opencv_yaml(result: CalibrationResult, path: str | os.PathLike) -> None:
    """OpenCV FileStorage YAML with the keys of OpenCV's calibration sample."""
    path = Path(path)
    # FileStorage wants a file name; the temporary keeps the suffix it would choose the format by.
    with replacing(path, suffix=path.suffix or ".yaml") as tmp:
        storage = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE | cv2.FILE_STORAGE_FORMAT_YAML)
        try:
            width, height = result.image_size
            storage.write("image_width", int(width))
            storage.write("image_height", int(height))
            if result.board is not None:
                storage.write("board_width", int(result.board.cols))
                storage.write("board_height", int(result.board.rows))
                storage.write("square_size", float(result.board.square_mm))
            storage.write("nr_of_frames", len(result.per_view_error))
            storage.write("fisheye_model", int(result.is_fisheye))
            storage.write("distortion_model", result.model)
            storage.write("camera_matrix", np.asarray(result.camera_matrix, np.float64))
            storage.write("distortion_coefficients", np.asarray(result.dist, np.float64).reshape(-1, 1))
            storage.write("avg_reprojection_error", float(result.rms))
            storage.write("mean_view_error", float(result.mean_error))
            if result.per_view_error:
                storage.write("per_view_reprojection_errors",
                              np.array(list(result.per_view_error.values()), np.float64).reshape(-1, 1))
        finally:
            storage.release()


def read_opencv_yaml(path: str | os.PathLike) -> CalibrationResult:
    """Read an OpenCV FileStorage calibration (ours or OpenCV's sample's)."""
    try:
        storage = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    except cv2.error as error:
        raise UserInputError(f"{path}: not an OpenCV FileStorage file ({error.err})") from None
    try:
        K = storage.getNode("camera_matrix").mat()
        dist = storage.getNode("distortion_coefficients").mat()
        if K is None or dist is None:
            raise UserInputError(f"{path}: no camera_matrix / distortion_coefficients")
        width = int(storage.getNode("image_width").real())
        height = int(storage.getNode("image_height").real())
        board = None
        if not storage.getNode("board_width").empty() and not storage.getNode("square_size").empty():
            board = Board(int(storage.getNode("board_width").real()),
                          int(storage.getNode("board_height").real()),
                          float(storage.getNode("square_size").real()))
        model_node = storage.getNode("distortion_model")
        model = model_node.string() if not model_node.empty() else (
            "fisheye" if int(storage.getNode("fisheye_model").real() or 0) else "k1k2p1p2k3")
        rms_node = storage.getNode("avg_reprojection_error")
        rms = float(rms_node.real()) if not rms_node.empty() else float("nan")
    finally:
        storage.release()
    return CalibrationResult(image_size=(width, height), board=board, camera_matrix=K.astype(np.float64),
                             dist=dist.ravel().astype(np.float64), model=model, rms=rms, per_view_error={})


# --- ROS camera_info YAML ------------------------------------------------------------------------


def _flow(values) -> str:
    return "[" + ", ".join(repr(float(v)) for v in np.ravel(values)) + "]"


def to_ros_yaml(result: CalibrationResult, camera_name: str = "camera") -> str:
    """ROS ``camera_info`` YAML text (``plumb_bob`` or ``equidistant``); P as ROS's calibrator
    writes it for a monocular camera (the optimal new camera matrix, alpha 0)."""
    width, height = result.image_size
    K, dist = result.camera_matrix, np.asarray(result.dist, np.float64)
    if result.is_fisheye:
        model = "equidistant"
        new_k = cv2.fisheye.estimateNewCameraMatrixForUndistortRectify(K, dist, result.image_size, np.eye(3))
    else:
        model = "plumb_bob"
        new_k, _ = cv2.getOptimalNewCameraMatrix(K, dist, result.image_size, 0.0, result.image_size)
    projection = np.zeros((3, 4))
    projection[:, :3] = new_k

    def matrix(name: str, rows: int, cols: int, values) -> str:
        return f"{name}:\n  rows: {rows}\n  cols: {cols}\n  data: {_flow(values)}\n"

    return (
        f"image_width: {int(width)}\nimage_height: {int(height)}\ncamera_name: {camera_name}\n"
        + matrix("camera_matrix", 3, 3, K)
        + f"distortion_model: {model}\n"
        + matrix("distortion_coefficients", 1, len(dist), dist)
        + matrix("rectification_matrix", 3, 3, np.eye(3))
        + matrix("projection_matrix", 3, 4, projection)
    )


def write_ros_yaml(result: CalibrationResult, path: str | os.PathLike, camera_name: str = "camera") -> None:
    write_text_atomic(path, to_ros_yaml(result, camera_name))


def _scalar(text: str):
    text = text.strip()
    if len(text) >= 2 and text[0] == text[-1] and text[0] in "'\"":
        return text[1:-1]
    if text.startswith("["):
        inner = text[1:-1].strip()
        return [_scalar(item) for item in inner.split(",")] if inner else []
    try:
        return int(text)
    except ValueError:
        pass
    try:
        return float(text)
    except ValueError:
        return text


def _parse_simple_yaml(text: str) -> dict:
    """Block mappings of scalars / flow lists, as ROS writes camera_info (see module docstring)."""
    lines: list[tuple[int, str]] = []
    pending = ""
    for raw in text.splitlines():
        if not raw.strip() or raw.lstrip().startswith("#") or raw.strip() == "---":
            continue
        line = raw.split(" #", 1)[0].rstrip()
        if pending:  # continuation of a flow list
            pending += " " + line.strip()
        else:
            indent = len(line) - len(line.lstrip())
            pending = line.strip()
        if pending.count("[") > pending.count("]"):
            continue
        lines.append((indent, pending))
        pending = ""
    root: dict = {}
    stack: list[tuple[int, dict]] = [(-1, root)]
    for indent, line in lines:
        key, sep, value = line.partition(":")
        if not sep:
            raise UserInputError(f"not a camera_info YAML line: {line!r}")
        while stack[-1][0] >= indent:
            stack.pop()
        parent = stack[-1][1]
        if value.strip():
            parent[key.strip()] = _scalar(value)
        else:
            child: dict = {}
            parent[key.strip()] = child
            stack.append((indent, child))
    return root


def from_ros_yaml(text: str) -> CalibrationResult:
    data = _parse_simple_yaml(text)
    try:
        K = np.array(data["camera_matrix"]["data"], np.float64).reshape(3, 3)
        dist = np.array(data["distortion_coefficients"]["data"], np.float64)
        size = (int(data["image_width"]), int(data["image_height"]))
        model = "fisheye" if data.get("distortion_model") == "equidistant" else "k1k2p1p2k3"
    except (KeyError, TypeError, ValueError) as error:
        raise UserInputError(f"not a ROS camera_info YAML ({type(error).__name__}: {error})") from None
    return CalibrationResult(image_size=size, board=None, camera_matrix=K, dist=dist, model=model,
                             rms=float("nan"), per_view_error={})


def read_ros_yaml(path: str | os.PathLike) -> CalibrationResult:
    try:
        return from_ros_yaml(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError) as error:
        raise UserInputError(f"{path}: cannot read ({error})") from None


# --- any of them ------------------------------------------------------------------------------------


def load(path: str | os.PathLike) -> CalibrationResult:
    """Read a calibration in any of the three formats (chosen from the content)."""
    path = Path(path)
    try:
        head = path.read_text(encoding="utf-8", errors="replace")[:4096]
    except OSError as error:
        raise UserInputError(f"{path}: cannot read ({error.strerror or error})") from None
    stripped = head.lstrip()
    if stripped.startswith("{"):
        return read_json(path)
    if stripped.startswith("%YAML") or "opencv-matrix" in head or stripped.startswith("<?xml"):
        return read_opencv_yaml(path)
    if "camera_matrix" in head:
        return read_ros_yaml(path)
    raise UserInputError(f"{path}: not a calibration in JSON, OpenCV YAML or ROS camera_info YAML")
