"""What the localization pipeline returns: per-query results, retrieved references, lines.

:class:`LocalizationResult` is the ``surveyor localize --json`` object (``to_json``); the CLI, the
GUI and the benchmarks read its ``position``, ``method_used``, ``quality``, ``uncertainty_m`` and
``note``. :func:`to_localization_result` wraps a solver result
(:class:`~surveyor.geometry.methods.MethodResult`) with its pair evidence.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from surveyor.geometry.attitude import yaw_pitch_roll
from surveyor.geometry.methods import MethodResult, PairEvidence


@dataclass
class RetrievedReference:
    """One retrieved reference in a :class:`LocalizationResult`.

    ``id`` is the :attr:`ReferenceView.id` (e.g. the project file's capture id), ``index`` its
    position in the localizer's reference list.
    """

    id: object
    name: str
    score: float
    position: np.ndarray
    inliers: int
    used: bool
    pose_reason: str | None = None
    index: int = -1

    def to_json(self) -> dict:
        return {
            "id": _json_id(self.id),
            "name": self.name,
            "score": float(self.score),
            "position": [float(v) for v in self.position],
            "inliers": int(self.inliers),
            "used": bool(self.used),
            "pose_reason": self.pose_reason,
        }


@dataclass(frozen=True)
class PairLine:
    """The world line of one retrieved reference, for display (see :mod:`surveyor.geometry.lines`).

    Attributes
    ----------
    ref_id:
        The reference's :attr:`ReferenceView.id`.
    origin:
        ``(3,)`` reference centre, metres.
    direction:
        ``(3,)`` unit direction from the reference towards the query (world frame).
    weight:
        The pair's essential-matrix inliers (what ``ndis`` weights by).
    used:
        Whether the method used this line.
    residual_m:
        Distance of the estimate to the line (NaN without an estimate).
    """

    ref_id: object
    origin: np.ndarray
    direction: np.ndarray
    weight: float
    used: bool
    residual_m: float

    def to_json(self) -> dict:
        return {
            "id": _json_id(self.ref_id),
            "origin": [float(v) for v in self.origin],
            "direction": [float(v) for v in self.direction],
            "weight": float(self.weight),
            "used": bool(self.used),
            "residual_m": float(self.residual_m) if math.isfinite(self.residual_m) else None,
        }


def _json_id(value: object) -> int | str:
    return int(value) if isinstance(value, (int, np.integer)) else str(value)


@dataclass
class LocalizationResult:
    """The localization of one query image by one method.

    Attributes
    ----------
    query:
        Query name (file name).
    position:
        ``(3,)`` metres, or ``None`` with ``error`` set.
    R_wc:
        ``(3, 3)`` estimated query attitude, or ``None``.
    method, method_used:
        Requested and actually used method.
    retrieved:
        The retrieved references, best first.
    residual_m:
        RMS distance of ``position`` to the lines of the pairs used (NaN if none).
    quality, uncertainty_m, note:
        From :class:`~surveyor.geometry.methods.MethodResult`.
    timings_ms:
        ``features``, ``retrieval``, ``pose``, ``solve``, ``total``.
    error:
        Why the query could not be localized (``None`` on success).
    lines:
        The world line of every retrieved reference whose pair has a pose (:class:`PairLine`).
    """

    query: str
    position: np.ndarray | None
    R_wc: np.ndarray | None
    method: str
    method_used: str | None
    retrieved: list[RetrievedReference]
    residual_m: float
    quality: float
    uncertainty_m: float
    timings_ms: dict[str, float]
    error: str | None = None
    note: str = ""
    lines: list[PairLine] = field(default_factory=list)

    @property
    def ok(self) -> bool:
        return self.position is not None

    def to_json(self) -> dict:
        """The ``surveyor localize --json`` object (protocols/cli-json.md) plus extra fields."""

        def num(v: float) -> float | None:
            return float(v) if v is not None and math.isfinite(v) else None

        euler = None
        if self.R_wc is not None:
            yaw, pitch, roll = yaw_pitch_roll(self.R_wc)
            euler = {"yaw": math.degrees(yaw), "pitch": math.degrees(pitch), "roll": math.degrees(roll)}
        return {
            "query": self.query,
            "position": None if self.position is None else [float(v) for v in self.position],
            "rotation_wc": None if self.R_wc is None else [[float(v) for v in row] for row in self.R_wc],
            "method": self.method,
            "method_used": self.method_used,
            "retrieved": [r.to_json() for r in self.retrieved],
            "residual_m": num(self.residual_m),
            "timings_ms": {k: float(v) for k, v in self.timings_ms.items()},
            "error": self.error,
            "quality": num(self.quality),
            "uncertainty_m": num(self.uncertainty_m),
            "attitude_deg": euler,
            "note": self.note,
            "lines": [line.to_json() for line in self.lines],
        }


_STAGES = ("features", "retrieval", "pose", "solve", "total")


def failure_result(
    query: str, method: str, error: str, timings: dict[str, float], retrieved=(), lines=()
) -> LocalizationResult:
    return LocalizationResult(
        query,
        None,
        None,
        method,
        None,
        list(retrieved),
        float("nan"),
        0.0,
        float("nan"),
        {s: timings.get(s, 0.0) for s in _STAGES},
        error=error,
        lines=list(lines),
    )


def _index(ref_id: object) -> int:
    return int(ref_id) if isinstance(ref_id, (int, np.integer)) else -1


def to_localization_result(
    name: str,
    res: MethodResult,
    pairs: Sequence[PairEvidence],
    timings: dict[str, float],
    ids: Sequence[object] | None = None,
    raw: bool = False,
) -> LocalizationResult:
    """Wrap a solver result with its pair evidence into a :class:`LocalizationResult`.

    ``ids`` are the references' :attr:`ReferenceView.id` (default: the pairs' ``ref_id``, i.e.
    the position in the localizer's list); ``raw``: the lines come from the unrefined poses
    (:attr:`SolverParams.paper_poses`) for the paper's methods.
    """
    ids = list(ids) if ids is not None else [p.ref_id for p in pairs]
    retrieved = [
        RetrievedReference(
            ref_id, p.name, p.score, p.C_w, p.pose.inliers, bool(u), p.pose.reason, index=_index(p.ref_id)
        )
        for ref_id, p, u in zip(ids, pairs, res.used, strict=True)
    ]
    line_raw = raw and res.method != "fused"
    lines = []
    for ref_id, p, u, r in zip(ids, pairs, res.used, res.residuals_m, strict=True):
        if p.pose.usable:
            wl = p.line(weight=float(p.pose.inliers), raw=line_raw)
            lines.append(PairLine(ref_id, wl.origin, wl.direction, wl.weight, bool(u), float(r)))
    used_res = res.residuals_m[res.used & np.isfinite(res.residuals_m)]
    residual = float(np.sqrt(np.mean(used_res**2))) if used_res.size else float("nan")
    if res.position is None:
        return failure_result(name, res.method, res.error or "not localized", timings, retrieved, lines)
    return LocalizationResult(
        name,
        res.position,
        res.R_wc,
        res.method,
        res.method_used,
        retrieved,
        residual,
        res.quality,
        res.uncertainty_m,
        {s: timings.get(s, 0.0) for s in _STAGES},
        note=res.note,
        lines=lines,
    )
