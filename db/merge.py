"""Merge surveys from several teams into one new file (``surveyor db merge OUT IN...``).

Sites, floors and cameras are matched by name; grid points by floor and label; captures by name.
Identical things (same grid point position within 1 mm, same image hash and pose) are merged. A
*conflict* — the same grid point label at another position, the same capture name with other
content — is never resolved silently: by default the merge stops and lists every conflict, writing
nothing; with ``rename=True`` both are kept, the later one renamed ``LABEL@INPUT`` (the input's
file stem), and every rename is reported. Reference planes (per floor, by name) and settings (the
solver's) are merged the same way; two settings that differ are a conflict (with ``rename`` the
first input's value is kept). Localization runs are not merged (they describe one file). A deleted
capture is carried as deleted (restorable in the output, never a current reference there).
"""

from __future__ import annotations

import contextlib
import dataclasses
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from db.check import require_sound
from db.models import NewCapture
from db.opening import new_survey_in_place, open_survey
from db.survey import Survey
from surveyor.errors import UserInputError
from surveyor.survey.position import FloorReferences

POSITION_TOLERANCE_M = 1e-3


@dataclass
class MergeReport:
    """What a merge did: counts, conflicts (each one line) and the renames applied."""

    inputs: list[str] = field(default_factory=list)
    captures: int = 0
    grid_points: int = 0
    duplicates_skipped: int = 0
    deleted: int = 0
    conflicts: list[str] = field(default_factory=list)
    renamed: list[str] = field(default_factory=list)
    replaced: list[str] = field(default_factory=list)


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
    """Merge ``in_paths`` into the new file ``out_path`` (built under a temporary name, placed only
    if ``out_path`` is still absent).

    Raises
    ------
    UserInputError
        ``out_path`` exists or is an input, an input cannot be opened or is malformed (as ``db
        check`` says), or there are conflicts and ``rename`` is false (the message lists them).
    """
    out_path = Path(out_path)
    paths = [Path(p) for p in in_paths]
    if not paths:
        raise UserInputError("db merge: give at least one input survey")
    if out_path.exists():
        raise UserInputError(f"{out_path}: already exists (merge writes a new file)")
    if len({p.resolve() for p in paths}) != len(paths):
        raise UserInputError("db merge: the same input is given twice")
    report = MergeReport(inputs=[str(p) for p in paths])
    with contextlib.ExitStack() as stack:
        inputs = [stack.enter_context(open_survey(p, readonly=True)) for p in paths]
        for survey in inputs:
            require_sound(survey)
        report.conflicts = find_conflicts(inputs) + _setting_conflicts(inputs) + _plane_conflicts(inputs)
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
    return report


def _setting_conflicts(inputs: list[Survey]) -> list[str]:
    """Settings (the solver's) that two inputs set to different values."""
    seen: dict[str, tuple[object, Path]] = {}
    conflicts = []
    for survey in inputs:
        for key, value in survey.settings().items():
            if key in seen and seen[key][0] != value:
                conflicts.append(f"setting {key!r}: {seen[key][0]!r} in {seen[key][1].name}, "
                                 f"{value!r} in {survey.path.name}")
            seen.setdefault(key, (value, survey.path))
    return conflicts


def _plane_conflicts(inputs: list[Survey]) -> list[str]:
    """Reference planes of one floor (site/floor names) with the same name but another axis or place."""
    seen: dict[tuple[str, str, str], tuple[tuple, Path]] = {}
    conflicts = []
    for survey in inputs:
        for floor in survey.floors():
            references = survey.reference_planes(floor["id"])
            for plane in (references.planes.values() if references else ()):
                key, value = (floor["site"], floor["name"], plane.name), (plane.axis, plane.coordinate_m)
                if key in seen and (seen[key][0][0] != value[0]
                                    or abs(seen[key][0][1] - value[1]) > POSITION_TOLERANCE_M):
                    conflicts.append(f"reference plane {plane.name!r} on {key[0]}/{key[1]}: {seen[key][0]} "
                                     f"in {seen[key][1].name}, {value} in {survey.path.name}")
                seen.setdefault(key, (value, survey.path))
    return conflicts


def _copy(src: Survey, out: Survey, report: MergeReport) -> None:
    tag = _tag(src.path)
    floor_map = _copy_places(src, out, report, tag)
    camera_map, calibration_map = _copy_cameras(src, out, report, tag)
    point_labels = _copy_points(src, out, report, tag, floor_map)
    for key, value in src.settings().items():
        if out.setting(key) is None:
            out.set_setting(key, value)
    _copy_captures(src, out, report, tag, floor_map, camera_map, calibration_map, point_labels)


def _copy_places(src: Survey, out: Survey, report: MergeReport, tag: str) -> dict[int, int]:
    """Sites, floors (with plan and placement) and their reference planes; source → output floor ids."""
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
        _copy_planes(src.reference_planes(floor["id"]), out, floors[key], report, tag, src.path.name)
    return floor_map


def _copy_planes(references: FloorReferences | None, out: Survey, floor_id: int, report: MergeReport,
                 tag: str, source: str) -> None:
    if references is None:
        return
    existing = out.reference_planes(floor_id)
    planes = dict(existing.planes) if existing else {}
    for plane in references.planes.values():
        same = planes.get(plane.name)
        if same is not None and same.axis == plane.axis and abs(
                same.coordinate_m - plane.coordinate_m) <= POSITION_TOLERANCE_M:
            continue
        name = plane.name if same is None else f"{plane.name}@{tag}"
        if same is not None:
            report.renamed.append(f"reference plane {plane.name!r} from {source} → {name!r}")
        planes[name] = dataclasses.replace(plane, name=name)
    out.set_reference_planes(floor_id, FloorReferences(planes.values()))


def _copy_cameras(src: Survey, out: Survey, report: MergeReport,
                  tag: str) -> tuple[dict[int, int], dict[int, int]]:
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
        # The whole record, views included (corners, residuals, poses: the evidence behind it).
        calibration_map[cal.id] = out.store_calibration(
            src.calibration_data(cal.id), images=src.calibration_images(cal.id),
            camera_id=camera_map[cal.camera_id], apply_to_camera=False)
    return camera_map, calibration_map


def _copy_points(src: Survey, out: Survey, report: MergeReport, tag: str,
                 floor_map: dict[int, int]) -> dict[int, str]:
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
        out.add_grid_point(label, *point.planned, kind=point.kind, floor_id=floor_id,
                           measured=None if point.measured is None else point.measured.tolist())
        point_labels[point.id] = label
        report.grid_points += 1
    return point_labels


def _copy_captures(src: Survey, out: Survey, report: MergeReport, tag: str, floor_map: dict[int, int],
                   camera_map: dict[int, int], calibration_map: dict[int, int],
                   point_labels: dict[int, str]) -> None:
    """Captures in id order with their history: a later retake (or another team's reference at the
    same point and heading) becomes the current reference, the earlier one history. A deleted
    capture is copied, then deleted again, so the reference a deleted retake replaced stays history."""
    existing = {c.name: c for c in out.captures(history=True, deleted=True)}
    own = {c.name for c in src.captures(history=True, deleted=True)}
    for capture in src.captures(history=True, deleted=True):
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
        new_id = out.add_capture(NewCapture(
            name=name, image=src.image_bytes(capture.id), camera_id=camera_map[capture.camera_id],
            position=capture.position, rotation_wc=capture.rotation_wc, role=capture.role,
            floor_id=None if capture.floor_id is None else floor_map.get(capture.floor_id),
            point_label=point_labels.get(capture.point_id) if capture.point_id is not None else None,
            heading=capture.heading,
            calibration_id=(None if capture.calibration_id is None
                            else calibration_map.get(capture.calibration_id)),
            euler_deg=capture.euler_deg, rangefinder=capture.rangefinder, quality=capture.quality,
            operator=capture.operator, captured_at=capture.captured_at, source=capture.source,
            sensor_samples=src.sensor_samples(capture_id=capture.id), features=src.features_of(capture.id)))
        report.captures += 1
        if capture.deleted_at is not None:
            out.delete_capture(new_id, at=capture.deleted_at)
            report.deleted += 1
        for old in out.retaken(new_id):
            if old.name not in own:  # another input's reference at the same point and heading
                report.replaced.append(f"{name!r} from {src.path.name} is now the reference of point "
                                       f"{old.point_label} heading {old.heading}; {old.name!r} is history")
