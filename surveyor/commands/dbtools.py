"""``surveyor db info|check|merge|upgrade|copy|delete|restore|deleted``.

Thin: parse arguments, call :mod:`db`, print. Bad input raises :class:`UserInputError` (exit 2).
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from db import open_survey
from db.check import check_survey
from db.copying import copy_survey
from db.merge import merge_surveys
from db.opening import damage_as_user_error
from surveyor.errors import UserInputError
from surveyor.fileio import check_output_file, write_text_atomic
from surveyor.terminal import for_terminal
from surveyor.workflows.capture import delete_capture, deleted_captures, describe_capture, restore_capture


def register(subparsers: argparse._SubParsersAction) -> None:
    dbp = subparsers.add_parser("db", help="inspect, check, merge, upgrade or copy survey files")
    db_sub = dbp.add_subparsers(dest="action", metavar="ACTION", required=True)
    info = db_sub.add_parser("info", help="counts, sites, calibrations, size")
    info.add_argument("file", metavar="FILE", type=Path)
    info.add_argument("--json", type=Path, metavar="OUT")
    info.set_defaults(func=_info)
    check = db_sub.add_parser("check", help="integrity + consistency (hashes, foreign keys, poses)")
    check.add_argument("file", metavar="FILE", type=Path)
    check.set_defaults(func=_check)
    merge = db_sub.add_parser("merge", help="merge surveys into a new file; conflicts are reported")
    merge.add_argument("out", metavar="OUT", type=Path)
    merge.add_argument("inputs", metavar="IN", type=Path, nargs="+")
    merge.add_argument("--rename", action="store_true",
                       help="keep both sides of a conflict, renaming the later one LABEL@INPUT")
    merge.set_defaults(func=_merge)
    upgrade = db_sub.add_parser("upgrade", help="migrate an older survey file to this program's schema")
    upgrade.add_argument("file", metavar="FILE", type=Path)
    upgrade.set_defaults(func=_upgrade)
    copy = db_sub.add_parser("copy", help="copy a survey to a new file: one consistent file to hand on")
    copy.add_argument("file", metavar="FILE", type=Path)
    copy.add_argument("out", metavar="OUT", type=Path)
    copy.set_defaults(func=_copy)
    for name, what, func in (("delete", "delete captures (kept in the file as deleted, restorable)", _delete),
                             ("restore", "restore deleted captures", _restore)):
        sub = db_sub.add_parser(name, help=what)
        sub.add_argument("file", metavar="FILE", type=Path)
        sub.add_argument("captures", metavar="CAPTURE", nargs="+", help="capture name or id")
        sub.set_defaults(func=func)
    deleted = db_sub.add_parser("deleted", help="list the deleted captures")
    deleted.add_argument("file", metavar="FILE", type=Path)
    deleted.set_defaults(func=_deleted)



def survey_info(path: Path) -> dict:
    """What ``surveyor db info`` reports, as a dict (also its ``--json``)."""
    with damage_as_user_error(path), open_survey(path, readonly=True) as survey:
        size = path.stat().st_size + sum(p.stat().st_size for p in (Path(f"{path}-wal"),) if p.exists())
        return {
            "file": str(path),
            "size_bytes": size,
            "meta": survey.meta(),
            "counts": survey.counts(),
            "sites": [s["name"] for s in survey.sites()],
            "floors": [f"{f['site']}/{f['name']}" for f in survey.floors()],
            "cameras": [{"id": c.id, "name": c.name, "model": c.model, **c.camera.to_dict()}
                        for c in survey.cameras()],
            "calibrations": [{"id": c.id, "camera_id": c.camera_id, "created_at": c.created_at,
                              "rms": c.rms, "mean_error": c.mean_error, "accepted": c.accepted,
                              "views": len(c.used)} for c in survey.calibrations()],
        }


def _info(args: argparse.Namespace) -> int:
    check_output_file(args.json)
    info = survey_info(args.file)
    counts = info["counts"]
    print(f"{info['file']}: {info['size_bytes'] / 1e6:.1f} MB, schema {info['meta']['schema_version']}, "
          f"last written by surveyor {info['meta'].get('program_version', '?')}")
    sites, floors = (for_terminal(", ".join(info[key])) for key in ("sites", "floors"))
    print(f"  sites: {sites}; floors: {floors}")
    print(f"  captures: {counts['captures']} ({counts['references']} references, "
          f"{counts['queries']} queries, {counts['deleted']} deleted), "
          f"grid points: {counts['grid_points']}, sensor samples: {counts['sensor_samples']}")
    print(f"  cameras: {counts['cameras']}, calibrations: {counts['calibrations']}, "
          f"cached features: {counts['features']}, runs: {counts['runs']}")
    for cal in info["calibrations"]:
        rms = "—" if cal["rms"] is None else f"{cal['rms']:.3f} px"
        print(f"    calibration {cal['id']} (camera {cal['camera_id']}): rms {rms}, "
              f"{'accepted' if cal['accepted'] else 'not accepted'}")
    print(f"  to hand it on, copy it with `surveyor db copy {args.file} OUT.survey` (one consistent file)")
    if args.json:
        write_text_atomic(args.json, json.dumps(info, indent=1) + "\n")
    return 0


def _check(args: argparse.Namespace) -> int:
    with damage_as_user_error(args.file), open_survey(args.file, readonly=True) as survey:
        report = check_survey(survey)
    checked = ", ".join(f"{n} {what}" for what, n in report.checked.items() if what != "foreign_keys")
    if report.ok:
        print(f"{args.file}: ok (integrity, foreign keys, {checked})")
        return 0
    for problem in report.problems:
        print(f"  {for_terminal(problem)}")
    raise UserInputError(f"{args.file}: damaged survey file, {len(report.problems)} problem(s): "
                         f"{for_terminal(report.problems[0])}")


def _merge(args: argparse.Namespace) -> int:
    for path in args.inputs:
        if path.resolve() == args.out.resolve():
            raise UserInputError(f"{args.out}: the output cannot also be an input")
    with damage_as_user_error(args.out):
        report = merge_surveys(args.out, args.inputs, rename=args.rename)
    print(f"merged {len(report.inputs)} surveys into {args.out}: {report.captures} captures, "
          f"{report.grid_points} grid points, {report.duplicates_skipped} identical captures skipped")
    for line in report.renamed:
        print(f"  renamed: {for_terminal(line)}")
    for line in report.replaced:
        print(f"  replaced: {for_terminal(line)}")
    return 0


def _upgrade(args: argparse.Namespace) -> int:
    with damage_as_user_error(args.file), open_survey(args.file) as survey:
        print(f"{args.file}: schema {survey.meta()['schema_version']}")
    return 0


def _copy(args: argparse.Namespace) -> int:
    if args.out.resolve() == args.file.resolve():
        raise UserInputError(f"{args.out}: the copy cannot be the file itself")
    size = copy_survey(args.file, args.out)
    print(f"copied {args.file} to {args.out} ({size / 1e6:.1f} MB, one file: nothing beside it is needed)")
    return 0


def _delete(args: argparse.Namespace) -> int:
    """All or nothing: one transaction for every capture named."""
    with damage_as_user_error(args.file), open_survey(args.file) as survey, survey.transaction():
        done = [delete_capture(survey, which) for which in args.captures]
    for capture in done:
        print(f"deleted {for_terminal(describe_capture(capture))}")
    print(f"  `surveyor db restore {args.file} NAME` brings a deleted capture back")
    return 0


def _restore(args: argparse.Namespace) -> int:
    with damage_as_user_error(args.file), open_survey(args.file) as survey, survey.transaction():
        done = [restore_capture(survey, which) for which in args.captures]
    for capture in done:
        state = "current" if capture.replaced_by is None else "history of a retake"
        print(f"restored {for_terminal(describe_capture(capture))}: {state}")
    return 0


def _deleted(args: argparse.Namespace) -> int:
    with damage_as_user_error(args.file), open_survey(args.file, readonly=True) as survey:
        captures = deleted_captures(survey)
    for capture in captures:
        print(f"{capture.id}\t{for_terminal(capture.name)}\tdeleted {capture.deleted_at}\t"
              f"{for_terminal(describe_capture(capture))}")
    print(f"{args.file}: {len(captures)} deleted capture(s)")
    return 0
