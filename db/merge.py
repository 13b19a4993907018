"""Merge surveys from several teams into one new file (``surveyor db merge OUT IN...``).

Sites, floors and cameras are matched by name; grid points by floor and label; captures by name.
Identical things (same grid point position within 1 mm, same image hash and pose) are merged. A
*conflict* — the same grid point label at another position, the same capture name with other
content — is never resolved silently: by default the merge stops and lists every conflict, writing
nothing; with ``rename=True`` both are kept, the later one renamed ``LABEL@INPUT`` (the input's
file stem), and every rename is reported. Localization runs are not merged (they describe one file).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from db.models import NewCapture
from db.repository import Survey, new_survey_in_place, open_survey
from surveyor.errors import UserInputError

POSITION_TOLERANCE_M = 1e-3


@dataclass
class MergeReport:
    """What a merge did: counts, conflicts (each one line) and the renames applied."""

    inputs: list[str] = field(default_factory=list)
    captures: int = 0
    grid_points: int = 0
    duplicates_skipped: int = 0
    conflicts: list[str] = field(default_factory=list)
    renamed: list[str] = field(default_factory=list)


def _tag(path: Path) -> str:
    return path.stem


def find_conflicts(inputs: list[Survey]) -> list[str]:
    """Every grid point label or capture name that two inputs use for different things."""
    conflicts: list[str] = []
    points: dict[tuple[str, str, str], tuple[np.ndarray, Path]] = {}
    captures: dict[str, tuple[str, np.ndarray, Path]] = {}
    for survey in inputs:
        floors = {f["id"]: (f["site"], f["name"]) for f in survey.floors()}
        for point in survey.grid_points():
            key = (*floors[point.floor_id], point.label)
            if key in points:
                other, where = points[key]
                if np.abs(other - point.planned).max() > POSITION_TOLERANCE_M:
                    conflicts.append(
                        f"grid point {key[2]!r} on {key[0]}/{key[1]}: {np.round(other, 3).tolist()} in "
                        f"{where.name}, {np.round(point.planned, 3).tolist()} in {survey.path.name}")
            else:
                points[key] = (point.planned, survey.path)
        for capture in survey.captures():
            signature = np.concatenate([capture.position, capture.rotation_wc.ravel()])
            if capture.name in captures:
                digest, other, where = captures[capture.name]
                if digest != capture.image_sha256 or np.abs(other - signature).max() > 1e-9:
                    conflicts.append(f"capture {capture.name!r}: different image or pose in {where.name} "
                                     f"and {survey.path.name}")
            else:
                captures[capture.name] = (capture.image_sha256, signature, survey.path)
    return conflicts


def merge_surveys(out_path: str | Path, in_paths: list[str | Path], *, rename: bool = False) -> MergeReport:
    """Merge ``in_paths`` into the new file ``out_path`` (built under a temporary name, then moved).

    Raises
    ------
    UserInputError
        ``out_path`` exists or is an input, an input cannot be opened, or there are conflicts and
        ``rename`` is false (the message lists them).
    """
    out_path = Path(out_path)
    paths = [Path(p) for p in in_paths]
    if not paths:
        raise UserInputError("db merge: give at least one input survey")
    if out_path.exists():
        raise UserInputError(f"{out_path}: already exists (merge writes a new file)")
    if len({p.resolve() for p in paths}) != len(paths):
        raise UserInputError("db merge: the same input is given twice")
    inputs = [open_survey(p, readonly=True) for p in paths]
    report = MergeReport(inputs=[str(p) for p in paths])
    try:
        report.conflicts = find_conflicts(inputs)
        if report.conflicts and not rename:
            raise UserInputError(
                f"{len(report.conflicts)} conflict(s), nothing written (use --rename to keep both): "
                + "; ".join(report.conflicts))
        first_site = inputs[0].sites()[0]
        first_floor = inputs[0].floors()[0]
        with new_survey_in_place(out_path, site=first_site["name"], floor=first_floor["name"],
                                 declination_deg=first_site["declination_deg"]) as out:
            for survey in inputs:
                _copy(survey, out, report)
    finally:
        for survey in inputs:
            survey.close()
    return report


def _copy(src: Survey, out: Survey, report: MergeReport) -> None:
    tag = _tag(src.path)
    sites = {s["name"]: s["id"] for s in out.sites()}
    site_map = {}
    for site in src.sites():
        if site["name"] not in sites:
            sites[site["name"]] = out.add_site(site["name"], declination_deg=site["declination_deg"],
                                               notes=site["notes"])
        site_map[site["id"]] = sites[site["name"]]
    floors = {(f["site_id"], f["name"]): f["id"] for f in out.floors()}
    floor_map = {}
    for floor in src.floors():
        key = (site_map[floor["site_id"]], floor["name"])
        if key not in floors:
            floors[key] = out.add_floor(
                floor["name"], site_id=key[0], level=floor["level"],
                plan_image=src.floor_plan(floor["id"]), scale_px_per_m=floor["scale_px_per_m"],
                origin_px=(floor["origin_px_x"], floor["origin_px_y"]), rotation_deg=floor["rotation_deg"])
        floor_map[floor["id"]] = floors[key]

    cameras = {c.name: c for c in out.cameras()}
    camera_map = {}
    for record in src.cameras():
        existing = cameras.get(record.name)
        if existing is not None and existing.camera == record.camera:
            camera_map[record.id] = existing.id
            continue
        name = record.name if existing is None else f"{record.name}@{tag}"
        if existing is not None:
            report.renamed.append(
                f"camera {record.name!r} from {src.path.name} → {name!r} (other intrinsics)")
        camera_map[record.id] = out.add_camera(record.camera, name=name, model=record.model,
                                               device_url=record.device_url)
        cameras[name] = out.cameras()[-1]
    calibration_map = {}
    for cal in src.calibrations():
        calibration_map[cal.id] = out.add_calibration(
            image_size=cal.camera.size, fx=cal.camera.fx, fy=cal.camera.fy, cx=cal.camera.cx,
            cy=cal.camera.cy, dist=cal.camera.dist, rms=cal.rms, mean_error=cal.mean_error,
            per_view_error=cal.per_view_error, used=cal.used, rejected=cal.rejected, board=cal.board,
            square_mm=cal.square_mm, std_intrinsics=cal.std_intrinsics,
            images=src.calibration_images(cal.id), accepted=cal.accepted,
            camera_id=camera_map[cal.camera_id], apply_to_camera=False, source=cal.source)

    point_labels: dict[int, str] = {}
    for point in src.grid_points():
        floor_id = floor_map[point.floor_id]
        same = {p.label: p for p in out.grid_points(floor_id)}
        label = point.label
        if label in same:
            if np.abs(same[label].planned - point.planned).max() <= POSITION_TOLERANCE_M:
                point_labels[point.id] = label
                continue
            label = f"{point.label}@{tag}"
            report.renamed.append(f"grid point {point.label!r} from {src.path.name} → {label!r}")
        out.add_grid_point(label, *point.planned, kind=point.kind, floor_id=floor_id, measured=point.measured)
        point_labels[point.id] = label
        report.grid_points += 1

    existing = {c.name: c for c in out.captures()}
    for capture in src.captures():
        name = capture.name
        if name in existing:
            other = existing[name]
            if (other.image_sha256 == capture.image_sha256
                    and np.abs(other.position - capture.position).max() <= 1e-9
                    and np.abs(other.rotation_wc - capture.rotation_wc).max() <= 1e-9):
                report.duplicates_skipped += 1
                continue
            name = f"{Path(name).stem}@{tag}{Path(name).suffix}"
            report.renamed.append(f"capture {capture.name!r} from {src.path.name} → {name!r}")
        out.add_capture(NewCapture(
            name=name, image=src.image_bytes(capture.id), camera_id=camera_map[capture.camera_id],
            position=capture.position, rotation_wc=capture.rotation_wc, role=capture.role,
            floor_id=floor_map.get(capture.floor_id),
            point_label=point_labels.get(capture.point_id) if capture.point_id is not None else None,
            heading=capture.heading,
            calibration_id=calibration_map.get(capture.calibration_id),
            euler_deg=capture.euler_deg, rangefinder=capture.rangefinder, quality=capture.quality,
            operator=capture.operator, captured_at=capture.captured_at, source=capture.source,
            sensor_samples=src.sensor_samples(capture_id=capture.id), features=src.features_of(capture.id)))
        report.captures += 1
