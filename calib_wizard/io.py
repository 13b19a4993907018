"""Calibration and intrinsics files: cli-json JSON, OpenCV FileStorage YAML/XML, ROS camera_info YAML.

- JSON: the ``surveyor calibrate --json`` format of ``protocols/cli-json.md`` (exact field names),
  plus ``model``, ``std`` (all terms), ``notes``, ``cross_validation`` and ``views`` (pose and
  corners of every used view, so an import can show residuals again).
- OpenCV YAML: the keys of OpenCV's own calibration sample (``camera_matrix``,
  ``distortion_coefficients``, ``image_width``, ``avg_reprojection_error``, …), written and read
  by ``cv2.FileStorage``; OpenCV 2.4's capitalised spellings (``Camera_Matrix``, ``image_Width``)
  are read too (key names are compared without case).
- ROS ``camera_info`` YAML (``camera_calibration_parsers`` layout), written and read with PyYAML;
  the block style of ``camera_info_manager_py`` (``yaml.dump`` of the message, lists one item per
  line, possibly tagged ``!!python/tuple``) is read as well.

Every file says which lens model its coefficients belong to (``model`` / ``distortion_model`` /
``fisheye_model``); :func:`read_intrinsics` names it, and each reader refuses a model it cannot
use instead of reading, say, four fisheye coefficients as k1 k2 p1 p2. A file that names no model
is pinhole (plumb_bob), as ROS's own parser assumes.

Every writer is atomic (temporary file + ``os.replace``); :func:`load` picks the reader from the
content.
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import yaml

from calib_wizard.board import Board
from calib_wizard.calibrate import MODELS, CalibrationResult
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
                   "corners": result.image_points[name].tolist(),
                   "ids": [int(i) for i in result.ids(name)]}  # which board corner each one is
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
    if not isinstance(data, dict):
        raise UserInputError("not a calibration JSON (expected an object)")
    info = intrinsics_from_fields({str(k).lower(): v for k, v in data.items()})
    try:
        corners, square = data.get("corners"), data.get("square_mm")
        board = Board(int(corners[0]), int(corners[1]), float(square)) if corners and square else None
        views = data.get("views") or {}
        std = dict(data.get("std") or data.get("std_intrinsics") or {})
        return CalibrationResult(
            image_size=info.image_size, board=board, camera_matrix=info.camera_matrix,
            dist=np.asarray(info.dist, np.float64),
            model=_wizard_model(info.declared if info.declared is not None else "k1k2p1p2k3"),
            rms=float(data["rms"]) if data.get("rms") is not None else float("nan"),
            per_view_error={k: float(v) for k, v in (data.get("per_view_error") or {}).items()},
            rejected=dict(data.get("rejected") or {}), std={k: float(v) for k, v in std.items()},
            poses={n: (np.array(v["rvec"], np.float64), np.array(v["tvec_mm"], np.float64))
                   for n, v in views.items()},
            image_points={n: np.array(v["corners"], np.float32) for n, v in views.items()},
            corner_ids=_view_corner_ids(views, data.get("corner_ids") or {}, board),
            notes=list(data.get("notes") or []), acceptance_px=float(data.get("acceptance_px", 0.5)),
        )
    except (KeyError, TypeError, ValueError, IndexError, AttributeError) as error:
        raise UserInputError(f"not a calibration JSON ({type(error).__name__}: {error})") from None


def _view_corner_ids(views: dict, top_level: dict, board: Board | None) -> dict[str, np.ndarray]:
    """Each view's board corner indices: its ``ids``, else the ``corner_ids`` map ``calibrate --json``
    wrote before views carried them; a view with neither uses every corner in order."""
    out = {}
    for name, view in views.items():
        ids = view.get("ids", top_level.get(name))
        if ids is None:
            continue
        ids = np.asarray(ids, np.int64).reshape(-1)
        n_corners = len(view["corners"])
        if len(ids) != n_corners or (ids < 0).any() or (board is not None and (ids >= board.n_corners).any()):
            raise ValueError(f"view {name!r}: {len(ids)} corner ids for {n_corners} corners, or an id "
                             "outside the board")
        out[str(name)] = ids
    return out


def write_json(result: CalibrationResult, path: str | os.PathLike) -> None:
    write_text_atomic(path, json.dumps(to_json_dict(result), indent=2) + "\n")


def read_json(path: str | os.PathLike) -> CalibrationResult:
    fmt, fields = file_fields(path)
    try:
        if fmt != "json":
            raise UserInputError("not a calibration JSON")
        return from_json_dict(fields)
    except UserInputError as error:
        raise UserInputError(f"{path}: {error}") from None


# --- the lens model a file declares ------------------------------------------------------------

#: Names files use for OpenCV's pinhole (Brown–Conrady) model: ours, ROS's, OpenCV's, COLMAP's.
PINHOLE_NAMES = frozenset({
    "pinhole", "plumb_bob", "rational_polynomial", "radtan", "brown", "brown_conrady", "opencv",
    "full_opencv", "simple_pinhole", "simple_radial", "radial",
    *(m for m in MODELS if m not in ("auto", "fisheye")),
})
#: Names for OpenCV's fisheye (equidistant, Kannala–Brandt k1..k4) model.
FISHEYE_NAMES = frozenset({"fisheye", "equidistant", "opencv_fisheye", "kannala_brandt", "kb4"})


def lens_model(declared: object, fisheye_flag: object = None) -> str:
    """``"pinhole"``, ``"fisheye"`` or the declared name (lower case) of a model neither reader takes.

    ``declared`` is the file's ``model``/``distortion_model`` (``None`` when absent: pinhole, as
    ROS assumes); ``fisheye_flag`` OpenCV's ``fisheye_model`` 0/1 (ours writes both).
    """
    flag = None
    if fisheye_flag is not None:
        if isinstance(fisheye_flag, str) or fisheye_flag not in (0, 1):
            raise UserInputError(f"fisheye_model must be 0 or 1, got {str(fisheye_flag)[:20]!r}")
        flag = bool(fisheye_flag)
    if declared is None or (isinstance(declared, str) and not declared.strip()):
        return "fisheye" if flag else "pinhole"
    name = str(declared).strip().lower()
    kind = "pinhole" if name in PINHOLE_NAMES else "fisheye" if name in FISHEYE_NAMES else name
    if flag is not None and kind in ("pinhole", "fisheye") and flag != (kind == "fisheye"):
        raise UserInputError(f"distortion_model {declared!r} contradicts fisheye_model {int(flag)}")
    return kind


def _wizard_model(declared: object) -> str:
    """The calibration model name for a declared model (``k1k2p1p2k3`` for any pinhole)."""
    kind = lens_model(declared)
    if kind == "fisheye":
        return "fisheye"
    if kind != "pinhole":
        raise UserInputError(f"distortion model {declared!r} is not supported "
                             "(pinhole/plumb_bob or fisheye/equidistant)")
    name = str(declared).strip().lower()
    return name if name in MODELS else "k1k2p1p2k3"


# --- reading any intrinsics file --------------------------------------------------------------


@dataclass(frozen=True)
class Intrinsics:
    """What an intrinsics file says, checked: size, K, distortion and the lens model.

    ``model`` is ``"pinhole"``, ``"fisheye"`` or the file's own name for another model (which no
    reader here can use); ``declared`` is the model as the file writes it (``None``: not said).
    ``fields`` holds the file's top-level values by lower-case key (board, errors, …).
    """

    image_size: tuple[int, int]
    camera_matrix: np.ndarray
    dist: tuple[float, ...]
    model: str
    declared: str | None
    camera_name: str | None
    fields: dict[str, Any]


_K_KEYS = ("camera_matrix", "cameramatrix", "k", "intrinsic_matrix")
_DIST_KEYS = ("distortion_coefficients", "dist_coeffs", "distcoeffs", "dist", "d")
_MODEL_KEYS = ("model", "distortion_model", "camera_model")
_MAX_SIDE = 100_000  # pixels; a larger "image size" is a typo or a hostile file


def _first(fields: dict[str, Any], keys: tuple[str, ...]) -> Any:
    return next((fields[k] for k in keys if fields.get(k) is not None), None)


def _numbers(value: Any, what: str, count: int | None = None) -> np.ndarray:
    """``value`` (a list, nested lists, a ``{rows, cols, data}`` map or an array) as finite floats."""
    if isinstance(value, dict):
        value = value.get("data")
    try:
        array = np.asarray(value, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise UserInputError(f"{what} is not a list of numbers (got {str(value)[:40]!r})") from None
    if value is None or isinstance(value, (str, bytes, bool)) or array.dtype != np.float64:
        raise UserInputError(f"{what} is not a list of numbers (got {str(value)[:40]!r})")
    if count is not None and array.size != count:
        raise UserInputError(f"{what} needs {count} numbers, got {array.size}")
    if not np.isfinite(array).all():
        raise UserInputError(f"{what} holds a value that is not a finite number")
    return array


def _image_size(fields: dict[str, Any]) -> tuple[int, int]:
    pair = fields.get("image_size")
    if pair is None:
        pair = [_first(fields, ("image_width", "width")), _first(fields, ("image_height", "height"))]
        if None in pair:
            raise UserInputError("no image size (image_width/image_height or image_size)")
    values = _numbers(pair, "image size", 2)
    if not all(v == int(v) and 0 < v <= _MAX_SIDE for v in values):
        raise UserInputError(f"image size must be two whole numbers of pixels, got {values.tolist()}")
    return int(values[0]), int(values[1])


def _camera_matrix(fields: dict[str, Any], size: tuple[int, int]) -> np.ndarray:
    value = _first(fields, _K_KEYS)
    if value is None and all(fields.get(k) is not None for k in ("fx", "fy", "cx", "cy")):
        value = [fields["fx"], 0, fields["cx"], 0, fields["fy"], fields["cy"], 0, 0, 1]
    if value is None:
        raise UserInputError("no 3×3 camera matrix (camera_matrix or fx, fy, cx, cy)")
    K = _numbers(value, "camera_matrix", 9).reshape(3, 3)
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    if not (fx > 0 and fy > 0):
        raise UserInputError(f"focal lengths must be positive, got fx = {fx:g}, fy = {fy:g}")
    if K[1, 0] != 0 or K[2, 0] != 0 or K[2, 1] != 0 or K[2, 2] != 1:
        raise UserInputError("camera_matrix is not of the form [[fx, s, cx], [0, fy, cy], [0, 0, 1]]")
    if abs(K[0, 1]) > 1e-9 * fx:
        raise UserInputError(f"camera_matrix has skew {K[0, 1]:g}, which Surveyor's camera model lacks")
    width, height = size
    if not (0 <= cx <= width and 0 <= cy <= height):
        raise UserInputError(f"principal point ({cx:g}, {cy:g}) lies outside the {width}×{height} image "
                             "(intrinsics for another resolution?)")
    return K


def _declared_model(fields: dict[str, Any]) -> Any:
    """The model the file declares. Several keys may say it (Kalibr-style ``camera_model: pinhole``
    with ``distortion_model: equidistant``): a model no reader takes wins, then fisheye."""
    said = [fields[k] for k in _MODEL_KEYS if fields.get(k) is not None]
    kinds = [lens_model(value) for value in said]
    for wanted in (lambda kind: kind not in ("pinhole", "fisheye"), lambda kind: kind == "fisheye"):
        for value, kind in zip(said, kinds, strict=True):
            if wanted(kind):
                return value
    return said[0] if said else None


#: The distortion lengths OpenCV's pinhole functions take (k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [τx τy]]]]).
PINHOLE_DIST_COUNTS = (4, 5, 8, 12, 14)


def _check_distortion_count(count: int, model: str) -> None:
    """Refuse a vector OpenCV would reject or misread (3 numbers are not k1 k2 k3, they are nothing)."""
    if count == 0:
        return  # no distortion
    if model == "fisheye" and count != 4:
        raise UserInputError(f"{count} distortion coefficients for a fisheye lens; it takes 4 (k1..k4)")
    if count not in PINHOLE_DIST_COUNTS:
        raise UserInputError(f"{count} distortion coefficients; OpenCV takes 4, 5, 8, 12 or 14 "
                             "(k1 k2 p1 p2 [k3 [k4 k5 k6 [s1..s4 [τx τy]]]])")


def intrinsics_from_fields(fields: dict[str, Any]) -> Intrinsics:
    """Check and interpret the top-level values of an intrinsics file (keys in lower case)."""
    size = _image_size(fields)
    K = _camera_matrix(fields, size)
    dist_value = _first(fields, _DIST_KEYS)
    if dist_value is None:
        # A misspelt key (ROS files in the wild say "distortion_coefficents") would silently
        # mean no distortion; only a file without any such key has none.
        unknown = sorted(k for k in fields if "dist" in k and k not in _MODEL_KEYS)
        if unknown:
            raise UserInputError(f"unknown key {unknown[0]!r} (distortion_coefficients?); no distortion read")
    dist = () if dist_value is None else tuple(_numbers(dist_value, "distortion_coefficients").tolist())
    declared = _declared_model(fields)
    model = lens_model(declared, fields.get("fisheye_model"))
    _check_distortion_count(len(dist), model)
    name = fields.get("camera_name")
    return Intrinsics(size, K, dist, model, None if declared is None else str(declared),
                      None if name is None else str(name), fields)


class _RosLoader(yaml.SafeLoader):
    """Safe YAML, plus the ``!!python/tuple`` that ``yaml.dump`` of a rospy message writes."""


_RosLoader.add_constructor("tag:yaml.org,2002:python/tuple",
                           lambda loader, node: loader.construct_sequence(node))


def _yaml_fields(text: str) -> dict[str, Any]:
    try:
        data = yaml.load(text, Loader=_RosLoader)  # a SafeLoader subclass
    except yaml.YAMLError as error:
        mark = getattr(error, "problem_mark", None)
        where = f" at line {mark.line + 1}" if mark is not None else ""
        raise UserInputError(f"not valid YAML{where} ({getattr(error, 'problem', None) or error})") from None
    if not isinstance(data, dict):
        raise UserInputError("not an intrinsics file (no key: value map)")
    return {str(k).lower(): v for k, v in data.items()}


def _storage_value(node: cv2.FileNode) -> Any:
    if node.empty() or node.isNone():
        return None
    if node.isString():
        return node.string()
    if node.isInt() or node.isReal():
        return node.real()
    if node.isSeq():
        return [_storage_value(node.at(i)) for i in range(node.size())]
    keys = node.keys()
    if {"rows", "cols", "dt", "data"} <= set(keys):
        return node.mat()
    return {key: _storage_value(node.getNode(key)) for key in keys}


def _storage_fields(path: Path, text: str) -> dict[str, Any]:
    flags = cv2.FILE_STORAGE_READ | cv2.FILE_STORAGE_MEMORY
    try:
        storage = cv2.FileStorage(text, flags)
        try:
            root = storage.root()
            if not root.isMap():
                raise UserInputError("not an intrinsics file (no key/value map)")
            return {key.lower(): _storage_value(root.getNode(key)) for key in root.keys()}  # noqa: SIM118 (a FileNode, not a dict)
        finally:
            storage.release()
    except (cv2.error, SystemError) as error:
        raise UserInputError(f"cannot parse as OpenCV YAML/XML/JSON ({_parse_reason(error)})") from None


def _parse_reason(error: BaseException) -> str:
    """OpenCV's parse error as words: its parser puts ``(LINE): what`` where the function goes."""
    cv_error = error if isinstance(error, cv2.error) else error.__cause__  # SystemError wraps it
    where = str(getattr(cv_error, "func", "") or "")
    if where.startswith("(") and "):" in where:
        line, what = where[1:].split("):", 1)
        return f"line {line}: {what.strip()}"
    return str(getattr(cv_error, "err", "") or "syntax error")


def read_file_bytes(path: str | os.PathLike, missing: str = "no such file") -> bytes:
    """A file's bytes, or one line naming it (``missing`` says what a missing file is)."""
    try:
        return Path(path).read_bytes()
    except FileNotFoundError:
        raise UserInputError(f"{path}: {missing}") from None
    except OSError as error:
        raise UserInputError(f"{path}: cannot read ({error.strerror or error})") from None


def read_text_file(path: str | os.PathLike, missing: str = "no such file") -> str:
    """A text file's contents: UTF-8 (a BOM allowed), no NUL byte; else one line naming the file
    and the line (``missing`` says what a missing file is, e.g. "no such intrinsics file")."""
    path = Path(path)
    data = read_file_bytes(path, missing)
    if b"\0" in data:
        line = data[:data.index(b"\0")].count(b"\n") + 1
        raise UserInputError(f"{path} line {line}: holds a NUL byte (not a text file)")
    try:
        return data.decode("utf-8-sig")
    except UnicodeDecodeError as error:
        line = data[:error.start].count(b"\n") + 1
        raise UserInputError(f"{path} line {line}: not UTF-8 text (byte 0x{data[error.start]:02x}); "
                             "save it as UTF-8") from None


def file_fields(path: str | os.PathLike) -> tuple[str, dict[str, Any]]:
    """``(format, top-level values by lower-case key)`` of a JSON, OpenCV or ROS intrinsics file."""
    path = Path(path)
    text = read_text_file(path, "no such intrinsics file")
    stripped = text.lstrip()
    try:
        # OpenCV's own files first: its YAML ("%YAML:1.0", OpenCV 5's "%YAML 1.2" with
        # !!opencv-matrix), XML, and JSON ("type_id": "opencv-matrix", ".Nan" that json refuses).
        if stripped.startswith(("%YAML:", "<?xml", "<opencv_storage")) or "opencv-matrix" in text:
            return "opencv", _storage_fields(path, text)
        if stripped.startswith("{"):
            try:
                data = json.loads(text)
            except json.JSONDecodeError as error:
                raise UserInputError(f"not valid JSON ({error.msg}, line {error.lineno})") from None
            if not isinstance(data, dict):
                raise UserInputError("expected a JSON object with intrinsics")
            return "json", {str(k).lower(): v for k, v in data.items()}
        return "ros", _yaml_fields(text)
    except UserInputError as error:
        raise UserInputError(f"{path}: {error}") from None


def read_intrinsics(path: str | os.PathLike) -> Intrinsics:
    """The checked intrinsics of a calibration JSON, OpenCV FileStorage YAML/XML or ROS camera_info.

    Raises
    ------
    UserInputError
        Unreadable or unparseable file, no size or camera matrix, values that are not finite
        numbers, a focal length ≤ 0, a principal point outside the image; one line naming the file.
    """
    _fmt, fields = file_fields(path)
    try:
        return intrinsics_from_fields(fields)
    except UserInputError as error:
        raise UserInputError(f"{path}: {error}") from None


# --- OpenCV FileStorage YAML ----------------------------------------------------------------------


def write_opencv_yaml(result: CalibrationResult, path: str | os.PathLike) -> None:
    """OpenCV FileStorage YAML with the keys of OpenCV's calibration sample."""
    path = Path(path)
    # FileStorage wants a file name; the temporary keeps the suffix it would choose the format by.
    with replacing(path, suffix=path.suffix or ".yaml") as tmp:
        storage = cv2.FileStorage(str(tmp), cv2.FILE_STORAGE_WRITE)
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


def _result_from_fields(fields: dict[str, Any]) -> CalibrationResult:
    """A :class:`CalibrationResult` (no views) from a non-JSON file's values."""
    info = intrinsics_from_fields(fields)
    model = _wizard_model(info.declared if info.declared is not None else info.model)
    board = None
    keys = ("board_width", "board_height", "square_size")
    if all(fields.get(k) is not None for k in keys):
        cols, rows, square = _numbers([fields[k] for k in keys], "board_width, board_height, square_size")
        board = Board(int(cols), int(rows), float(square))
    rms = fields.get("avg_reprojection_error")
    rms = float(rms) if isinstance(rms, (int, float)) and math.isfinite(rms) else float("nan")
    return CalibrationResult(image_size=info.image_size, board=board, camera_matrix=info.camera_matrix,
                             dist=np.asarray(info.dist, np.float64), model=model, rms=rms,
                             per_view_error={})


def read_opencv_yaml(path: str | os.PathLike) -> CalibrationResult:
    """Read an OpenCV FileStorage calibration (ours, OpenCV's sample's, OpenCV 2.4's capitalised keys)."""
    try:
        return _result_from_fields(_storage_fields(Path(path), read_text_file(path)))
    except UserInputError as error:
        raise UserInputError(f"{path}: {error}") from None


# --- ROS camera_info YAML ------------------------------------------------------------------------


def _ros_projection(result: CalibrationResult) -> np.ndarray:
    """P as ROS's mono calibrator writes it at alpha 0 (``camera_calibration/calibrator.py``,
    ``set_alpha``): pinhole, the optimal new camera matrix; fisheye, K itself."""
    K = np.asarray(result.camera_matrix, np.float64)
    new_k: np.ndarray = K
    if not result.is_fisheye:
        new_k, _ = cv2.getOptimalNewCameraMatrix(K, np.asarray(result.dist, np.float64), result.image_size,
                                                 0.0, result.image_size)
    projection = np.zeros((3, 4))
    projection[:, :3] = new_k
    return projection


def to_ros_yaml(result: CalibrationResult, camera_name: str = "camera") -> str:
    """ROS ``camera_info`` YAML (``plumb_bob`` or ``equidistant``) in the layout of ROS's own writer
    (block maps, ``data`` as one flow list); the camera name quoted whenever YAML needs it."""
    width, height = result.image_size

    def matrix(rows: int, cols: int, values) -> dict:
        return {"rows": rows, "cols": cols, "data": [float(v) for v in np.ravel(values)]}

    dist = np.asarray(result.dist, np.float64)
    document = {
        "image_width": int(width), "image_height": int(height), "camera_name": str(camera_name),
        "camera_matrix": matrix(3, 3, result.camera_matrix),
        "distortion_model": "equidistant" if result.is_fisheye else "plumb_bob",
        "distortion_coefficients": matrix(1, dist.size, dist),
        "rectification_matrix": matrix(3, 3, np.eye(3)),
        "projection_matrix": matrix(3, 4, _ros_projection(result)),
    }
    return yaml.safe_dump(document, sort_keys=False, default_flow_style=None, width=10_000,
                          allow_unicode=True)


def write_ros_yaml(result: CalibrationResult, path: str | os.PathLike, camera_name: str = "camera") -> None:
    write_text_atomic(path, to_ros_yaml(result, camera_name))


def from_ros_yaml(text: str) -> CalibrationResult:
    """Read ROS camera_info YAML text (ROS's flow layout or camera_info_manager_py's block style)."""
    return _result_from_fields(_yaml_fields(text))


def read_ros_yaml(path: str | os.PathLike) -> CalibrationResult:
    try:
        return from_ros_yaml(read_text_file(path))
    except UserInputError as error:
        raise UserInputError(f"{path}: {error}") from None


# --- any of them ------------------------------------------------------------------------------------


def load(path: str | os.PathLike) -> CalibrationResult:
    """Read a calibration in any of the three formats (chosen from the content)."""
    fmt, fields = file_fields(path)
    try:
        if fmt == "json":
            return from_json_dict(fields)
        if not any(k in fields for k in (*_K_KEYS, "fx")):
            raise UserInputError("not a calibration in JSON, OpenCV YAML or ROS camera_info YAML "
                                 "(no camera_matrix)")
        return _result_from_fields(fields)
    except UserInputError as error:
        raise UserInputError(f"{path}: {error}") from None
