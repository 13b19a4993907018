"""``surveyor import colmap|kapture|csv`` and ``export colmap|kapture|csv``.

Thin: parse arguments, call :mod:`db`, print. Bad input raises :class:`UserInputError` (exit 2).
"""

from __future__ import annotations

import argparse
import errno
import os
from pathlib import Path

from db import Survey, open_survey
from db.colmap import export_colmap, import_colmap
from db.csvio import export_csv, import_csv
from db.intrinsics import load_named_intrinsics
from db.kapture import export_kapture, import_kapture
from db.repository import damage_as_user_error
from surveyor.errors import ResourceError, UserInputError

_ROLE_HELP = "role of every imported image (default: from surveyor.json / the split, else reference)"


def register(subparsers: argparse._SubParsersAction) -> None:
    imp = subparsers.add_parser("import", help="import a COLMAP model, a kapture dataset or a pose CSV "
                                               "into a survey file")
    imp_sub = imp.add_subparsers(dest="format", metavar="FORMAT", required=True)
    colmap = imp_sub.add_parser("colmap", help="COLMAP model, binary (cameras.bin, images.bin) or text")
    colmap.add_argument("model_dir", metavar="MODEL_DIR", type=Path)
    colmap.add_argument("--images", required=True, type=Path, metavar="DIR", help="folder of the images")
    colmap.add_argument("--db", required=True, type=Path, metavar="FILE",
                        help="survey file (created if missing)")
    colmap.add_argument("--role", choices=("reference", "query"), default=None, help=_ROLE_HELP)
    colmap.set_defaults(func=_import_colmap)
    kapture = imp_sub.add_parser("kapture", help="kapture folder (sensors/…) or mapping/ + query/ split")
    kapture.add_argument("root", metavar="KAPTURE_DIR", type=Path)
    kapture.add_argument("--db", required=True, type=Path, metavar="FILE",
                         help="survey file (created if missing)")
    kapture.add_argument("--role", choices=("reference", "query"), default=None, help=_ROLE_HELP)
    kapture.set_defaults(func=_import_kapture)
    csv_parser = imp_sub.add_parser("csv", help="pose CSV: image,x,y,z + roll,pitch,yaw or qw,qx,qy,qz")
    csv_parser.add_argument("csv", metavar="POSES.csv", type=Path)
    csv_parser.add_argument("--images", type=Path, metavar="DIR", help="image folder (default: the CSV's)")
    csv_parser.add_argument("--intrinsics", required=True, type=Path, metavar="FILE",
                            help="calibration JSON, OpenCV FileStorage YAML/XML or ROS camera_info YAML "
                                 "(pinhole model)")
    csv_parser.add_argument("--db", required=True, type=Path, metavar="FILE")
    csv_parser.set_defaults(func=_import_csv)

    exp = subparsers.add_parser("export", help="export a survey file as a COLMAP model, a kapture dataset "
                                               "or a pose CSV")
    exp.add_argument("format", choices=("colmap", "kapture", "csv"))
    exp.add_argument("--db", required=True, type=Path, metavar="FILE")
    exp.add_argument("out_dir", metavar="OUT_DIR", type=Path)
    exp.add_argument("--role", choices=("reference", "query"), default=None,
                     help="only these captures (colmap, csv; kapture writes mapping/ and query/)")
    exp.add_argument("--binary", action="store_true",
                     help="colmap: cameras.bin/images.bin (COLMAP's default)")
    exp.add_argument("--no-images", action="store_true", help="write the model/CSV only")
    exp.set_defaults(func=_export)


def _import_colmap(args: argparse.Namespace) -> int:
    with damage_as_user_error(args.db):
        summary = import_colmap(args.model_dir, args.images, args.db, role=args.role)
    print(f"imported {summary.captures} images, {summary.cameras} camera(s) into {args.db}; "
          f"{summary.units_note}")
    return 0


def _import_kapture(args: argparse.Namespace) -> int:
    with damage_as_user_error(args.db):
        summary = import_kapture(args.root, args.db, role=args.role)
    print(f"imported {summary.captures} images, {summary.cameras} camera(s) into {args.db}; "
          f"{summary.units_note}")
    return 0


def _import_csv(args: argparse.Namespace) -> int:
    intrinsics, name = load_named_intrinsics(args.intrinsics)
    with damage_as_user_error(args.db):
        n = import_csv(args.csv, args.db, intrinsics, images_dir=args.images,
                       camera_name=name or "csv-camera", intrinsics_source=str(args.intrinsics))
    print(f"imported {n} images into {args.db}")
    return 0


def _check_out_dir(out_dir: Path) -> None:
    """Refuse an export folder that cannot be written, before the survey is read."""
    if out_dir.exists() and not out_dir.is_dir():
        raise UserInputError(f"{out_dir}: exists and is not a folder")
    existing = next(p for p in (out_dir, *out_dir.parents) if p.exists())
    if not existing.is_dir() or not os.access(existing, os.W_OK | os.X_OK):
        raise UserInputError(f"{out_dir}: cannot be written (no permission in {existing})")


def _write_failed(out_dir: Path, error: OSError) -> ResourceError:
    if error.errno in (errno.ENOSPC, errno.EDQUOT, errno.EFBIG):
        reason = "disk full (or the file size limit reached)"
    elif error.errno in (errno.EACCES, errno.EPERM, errno.EROFS):
        reason = "no permission"
    else:
        reason = error.strerror or str(error)
    return ResourceError(f"{out_dir}: cannot write the export: {reason}; the survey is untouched, the "
                         "export there is incomplete")


def _export(args: argparse.Namespace) -> int:
    _check_out_dir(args.out_dir)
    if args.format != "colmap" and args.binary:
        raise UserInputError("--binary is for export colmap only")
    if args.format == "kapture" and args.role:
        raise UserInputError("export kapture writes references to mapping/ and queries to query/; "
                             "--role does not apply")
    with damage_as_user_error(args.db), open_survey(args.db, readonly=True) as survey:
        try:
            _write_export(args, survey)
        except OSError as error:
            raise _write_failed(args.out_dir, error) from None
    return 0


def _write_export(args: argparse.Namespace, survey: Survey) -> None:
    images = not args.no_images
    if args.format == "colmap":
        n = export_colmap(survey, args.out_dir, role=args.role, write_images=images, binary=args.binary)
        kind = "binary" if args.binary else "text"
        print(f"wrote a COLMAP {kind} model of {n} images (+ surveyor.json) to {args.out_dir}")
    elif args.format == "kapture":
        counts = export_kapture(survey, args.out_dir, write_images=images)
        print(f"wrote kapture to {args.out_dir}: {counts['mapping']} mapping, {counts['query']} query images")
    else:
        print(f"wrote {export_csv(survey, args.out_dir, role=args.role, write_images=images)}")
