"""Surveyor's labels beside a foreign model: ``surveyor.json`` in a COLMAP or kapture export.

COLMAP has no place for a capture's role (reference/query), grid point and heading, nor for a
camera's name; kapture keeps roles (mapping/query) and sensor names but not grid points or
headings. The exporters write them here and the importers read them back, so a round trip keeps
them; other tools ignore the file::

    {"format": "surveyor-labels", "version": 1,
     "cameras": {"1": "pocket2"},                         # model camera id → camera name
     "points": {"P01": {"planned": [1.2, 3.6, 1.5], "kind": "corridor"}},
     "captures": {"P01_h1.jpg": {"role": "query", "point": "P01", "heading": 1}}}

Everything is checked on reading (one clear line for a bad file); labels and names with control
characters are refused, so they cannot reach a terminal.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from db.models import ROLES
from db.repository import Survey
from surveyor.errors import UserInputError
from surveyor.fileio import write_text_atomic

SIDECAR_NAME = "surveyor.json"
_FORMAT = "surveyor-labels"
_MAX_TEXT = 200


@dataclass(frozen=True)
class CaptureLabels:
    role: str | None = None
    point: str | None = None
    heading: int | None = None


@dataclass
class Labels:
    """What ``surveyor.json`` holds (see the module docstring)."""

    cameras: dict[str, str] = field(default_factory=dict)
    points: dict[str, tuple[list[float], str]] = field(default_factory=dict)
    captures: dict[str, CaptureLabels] = field(default_factory=dict)


def survey_labels(survey: Survey, captures: list, camera_ids: dict[int, int]) -> Labels:
    """The labels of ``captures`` (CaptureRecords); ``camera_ids`` maps survey camera id → model id."""
    names = {c.id: c.name for c in survey.cameras()}
    used_points = {c.point_label for c in captures if c.point_label}
    return Labels(
        cameras={str(model_id): names[camera_id] for camera_id, model_id in camera_ids.items()},
        points={p.label: ([float(v) for v in p.planned], p.kind) for p in survey.grid_points()
                if p.label in used_points},
        captures={c.name: CaptureLabels(c.role, c.point_label, c.heading) for c in captures})


def write_labels(out_dir: Path, labels: Labels) -> Path:
    document = {
        "format": _FORMAT, "version": 1, "cameras": labels.cameras,
        "points": {label: {"planned": planned, "kind": kind}
                   for label, (planned, kind) in labels.points.items()},
        "captures": {name: {k: v for k, v in vars(c).items() if v is not None}
                     for name, c in labels.captures.items()},
    }
    text = json.dumps(document, indent=1, ensure_ascii=False) + "\n"
    return write_text_atomic(out_dir / SIDECAR_NAME, text)


def checked_text(value: Any, what: str) -> str:
    """``value`` if it is a short text without control characters (a label or name to print)."""
    if not isinstance(value, str) or not value.strip() or len(value) > _MAX_TEXT:
        raise UserInputError(f"{what} must be a text of 1–{_MAX_TEXT} characters, got {str(value)[:40]!r}")
    if any(ord(ch) < 32 or 127 <= ord(ch) < 160 for ch in value):
        raise UserInputError(f"{what} {value[:40]!r} holds control characters")
    return value


def _map(value: Any, what: str) -> dict:
    if not isinstance(value, dict):
        raise UserInputError(f"{what} must be a JSON object")
    return value


def _capture(name: str, entry: Any) -> CaptureLabels:
    entry = _map(entry, f"captures[{name!r}]")
    role, point, heading = entry.get("role"), entry.get("point"), entry.get("heading")
    if role is not None and role not in ROLES:
        raise UserInputError(f"capture {name!r}: role must be reference or query, got {role!r}")
    if heading is not None and (isinstance(heading, bool) or heading not in range(1, 9)):
        raise UserInputError(f"capture {name!r}: heading must be 1…8, got {heading!r}")
    point = None if point is None else checked_text(point, f"capture {name!r}: point")
    return CaptureLabels(role, point, heading)


def _point(label: str, entry: Any) -> tuple[list[float], str]:
    entry = _map(entry, f"points[{label!r}]")
    planned = entry.get("planned")
    if not (isinstance(planned, list) and len(planned) == 3
            and all(isinstance(v, (int, float)) and not isinstance(v, bool) and math.isfinite(v)
                    for v in planned)):
        raise UserInputError(f"point {label!r}: planned must be three finite numbers (metres)")
    return [float(v) for v in planned], checked_text(entry.get("kind", "imported"), f"point {label!r}: kind")


def read_labels(model_dir: Path, names: set[str]) -> Labels | None:
    """``model_dir/surveyor.json`` checked against the model's image ``names``, or ``None`` when the
    model has none (a foreign model)."""
    path = model_dir / SIDECAR_NAME
    if not path.exists():
        return None
    try:
        data = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as error:
        raise UserInputError(f"{path}: cannot read ({error})") from None
    try:
        data = _map(data, "the file")
        if data.get("format") != _FORMAT or data.get("version") != 1:
            raise UserInputError(f"not a {_FORMAT} version 1 file")
        extra = sorted(set(_map(data.get("captures", {}), "captures")) - names)
        if extra:
            raise UserInputError(f"names images the model lacks: {', '.join(extra[:5])}")
        return Labels(
            cameras={str(k): checked_text(v, f"camera {k}: name") for k, v in _map(data.get("cameras", {}),
                                                                            "cameras").items()},
            points={checked_text(k, "point label"): _point(k, v) for k, v in _map(data.get("points", {}),
                                                                          "points").items()},
            captures={k: _capture(k, v) for k, v in _map(data.get("captures", {}), "captures").items()})
    except UserInputError as error:
        raise UserInputError(f"{path}: {error}") from None


def add_missing_points(survey: Survey, labels: Labels | None, first_positions: dict[str, Any]) -> None:
    """Create the grid points the captures name that ``survey`` lacks: at their planned position from
    ``labels``, else at the first capture's position (``first_positions``: label → C_w)."""
    have = {p.label for p in survey.grid_points(survey.default_floor_id())}
    for label, position in first_positions.items():
        if label in have:
            continue
        if labels is not None and label in labels.points:
            planned, kind = labels.points[label]
            survey.add_grid_point(label, *planned, kind=kind)
        else:
            survey.add_grid_point(label, *position, kind="imported")
