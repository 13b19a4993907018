"""Schema of the ``*.survey`` file, its ordered forward migrations, and the checks done before opening.

The file follows the SQLite application-file-format idea (as GeoPackage does): ``PRAGMA
application_id`` marks it as ours, ``PRAGMA user_version`` and the ``meta`` table carry the schema
version, and every migration ``n → n+1`` runs in one transaction, so an interrupted upgrade leaves
the file at version ``n``.

A file is inspected from its raw 100-byte SQLite header *before* any connection is opened, so a file
that is not SQLite, not ours, truncated or from a newer Surveyor is refused without a byte of it
being touched (an SQLite connection may checkpoint or create journals; reading the header does not).
"""

from __future__ import annotations

import os
import sqlite3
import struct
from dataclasses import dataclass
from pathlib import Path

from surveyor.errors import ResourceError, UserInputError

#: ``PRAGMA application_id`` of a survey file: the ASCII bytes ``SRVY``.
APPLICATION_ID = 0x53525659

SQLITE_MAGIC = b"SQLite format 3\x00"

# Each entry takes the schema from version i to i+1 (the list index is the old version).
# Never edit a released entry: add a new one. Large BLOBs live in their own tables (``image_data``,
# ``features``) so listing captures never reads them. ``DROP COLUMN`` needs SQLite ≥ 3.35.
MIGRATIONS: tuple[tuple[str, ...], ...] = (
    # 0 → 1: sites, floors, cameras, calibrations, grid points, images, captures, sensor samples.
    (
        """CREATE TABLE meta (key TEXT PRIMARY KEY, value TEXT NOT NULL)""",
        """CREATE TABLE sites (
            id INTEGER PRIMARY KEY,
            name TEXT NOT NULL UNIQUE,
            declination_deg REAL NOT NULL DEFAULT 0.0,
            notes TEXT NOT NULL DEFAULT '')""",
        """CREATE TABLE images (
            id INTEGER PRIMARY KEY,
            sha256 TEXT NOT NULL,
            format TEXT NOT NULL,
            width INTEGER NOT NULL,
            height INTEGER NOT NULL,
            size_bytes INTEGER NOT NULL,
            data BLOB NOT NULL)""",
        """CREATE INDEX images_sha256 ON images(sha256)""",
        """CREATE TABLE floors (
            id INTEGER PRIMARY KEY,
            site_id INTEGER NOT NULL REFERENCES sites(id),
            name TEXT NOT NULL,
            level INTEGER NOT NULL DEFAULT 0,
            plan_image_id INTEGER REFERENCES images(id),
            scale_px_per_m REAL,
            origin_px_x REAL NOT NULL DEFAULT 0.0,
            origin_px_y REAL NOT NULL DEFAULT 0.0,
            rotation_deg REAL NOT NULL DEFAULT 0.0,
            UNIQUE (site_id, name))""",
        """CREATE TABLE cameras (
            id INTEGER PRIMARY KEY,
            name TEXT NOT NULL UNIQUE,
            model TEXT NOT NULL,
            width INTEGER NOT NULL,
            height INTEGER NOT NULL,
            fx REAL NOT NULL, fy REAL NOT NULL, cx REAL NOT NULL, cy REAL NOT NULL,
            dist TEXT NOT NULL,
            device_url TEXT)""",
        """CREATE TABLE calibrations (
            id INTEGER PRIMARY KEY,
            camera_id INTEGER NOT NULL REFERENCES cameras(id),
            created_at TEXT NOT NULL,
            width INTEGER NOT NULL,
            height INTEGER NOT NULL,
            fx REAL NOT NULL, fy REAL NOT NULL, cx REAL NOT NULL, cy REAL NOT NULL,
            dist TEXT NOT NULL,
            rms REAL,
            mean_error REAL,
            per_view_error TEXT NOT NULL DEFAULT '{}',
            used TEXT NOT NULL DEFAULT '[]',
            board_cols INTEGER, board_rows INTEGER, square_mm REAL,
            std_intrinsics TEXT NOT NULL DEFAULT '{}',
            rejected TEXT NOT NULL DEFAULT '{}',
            accepted INTEGER NOT NULL DEFAULT 0,
            source TEXT NOT NULL DEFAULT '')""",
        """CREATE TABLE calibration_images (
            id INTEGER PRIMARY KEY,
            calibration_id INTEGER NOT NULL REFERENCES calibrations(id) ON DELETE CASCADE,
            name TEXT NOT NULL,
            image_id INTEGER NOT NULL REFERENCES images(id),
            UNIQUE (calibration_id, name))""",
        """CREATE TABLE grid_points (
            id INTEGER PRIMARY KEY,
            floor_id INTEGER NOT NULL REFERENCES floors(id),
            label TEXT NOT NULL,
            kind TEXT NOT NULL DEFAULT 'manual',
            planned_x REAL NOT NULL, planned_y REAL NOT NULL, planned_z REAL NOT NULL,
            measured_x REAL, measured_y REAL, measured_z REAL,
            UNIQUE (floor_id, label))""",
        """CREATE TABLE captures (
            id INTEGER PRIMARY KEY,
            name TEXT NOT NULL UNIQUE,
            role TEXT NOT NULL CHECK (role IN ('reference', 'query')),
            floor_id INTEGER REFERENCES floors(id),
            point_id INTEGER REFERENCES grid_points(id),
            heading INTEGER CHECK (heading IS NULL OR heading BETWEEN 1 AND 8),
            camera_id INTEGER NOT NULL REFERENCES cameras(id),
            calibration_id INTEGER REFERENCES calibrations(id),
            image_id INTEGER NOT NULL REFERENCES images(id),
            x REAL NOT NULL, y REAL NOT NULL, z REAL NOT NULL,
            rotation_wc TEXT NOT NULL,
            roll_deg REAL, pitch_deg REAL, yaw_deg REAL,
            rangefinder TEXT NOT NULL DEFAULT '{}',
            quality TEXT NOT NULL DEFAULT '{}',
            operator TEXT NOT NULL DEFAULT '',
            captured_at TEXT NOT NULL,
            source TEXT NOT NULL DEFAULT '')""",
        """CREATE INDEX captures_point ON captures(point_id, heading)""",
        """CREATE TABLE sensor_samples (
            id INTEGER PRIMARY KEY,
            capture_id INTEGER REFERENCES captures(id) ON DELETE CASCADE,
            session TEXT NOT NULL DEFAULT '',
            sensor TEXT NOT NULL,
            t REAL NOT NULL,
            x REAL, y REAL, z REAL,
            source TEXT NOT NULL DEFAULT '')""",
        """CREATE INDEX sensor_samples_capture ON sensor_samples(capture_id)""",
    ),
    # 1 → 2: the feature cache per capture and detector, and opaque caches (retrieval index).
    (
        """CREATE TABLE features (
            capture_id INTEGER NOT NULL REFERENCES captures(id) ON DELETE CASCADE,
            detector TEXT NOT NULL,
            count INTEGER NOT NULL,
            created_at TEXT NOT NULL,
            data BLOB NOT NULL,
            PRIMARY KEY (capture_id, detector))""",
        """CREATE TABLE caches (
            key TEXT PRIMARY KEY,
            created_at TEXT NOT NULL,
            data BLOB NOT NULL)""",
    ),
    # 2 → 3: localization runs and their per-query results.
    (
        """CREATE TABLE runs (
            id INTEGER PRIMARY KEY,
            kind TEXT NOT NULL,
            created_at TEXT NOT NULL,
            program_version TEXT NOT NULL,
            params TEXT NOT NULL DEFAULT '{}',
            summary TEXT NOT NULL DEFAULT '{}')""",
        """CREATE TABLE results (
            id INTEGER PRIMARY KEY,
            run_id INTEGER NOT NULL REFERENCES runs(id) ON DELETE CASCADE,
            query TEXT NOT NULL,
            capture_id INTEGER REFERENCES captures(id) ON DELETE SET NULL,
            method TEXT NOT NULL,
            x REAL, y REAL, z REAL,
            truth_x REAL, truth_y REAL, truth_z REAL,
            error_3d REAL, error_2d REAL,
            error TEXT,
            timings TEXT NOT NULL DEFAULT '{}',
            data TEXT NOT NULL DEFAULT '{}')""",
        """CREATE INDEX results_run ON results(run_id)""",
    ),
    # 3 → 4: image bytes move to their own table, so listing captures (which reads image metadata)
    # touches a compact table instead of one page per image scattered through the file — a cold
    # open of a 2,000-image survey would otherwise read thousands of pages.
    (
        """CREATE TABLE image_data (
            image_id INTEGER PRIMARY KEY REFERENCES images(id) ON DELETE CASCADE,
            data BLOB NOT NULL)""",
        """INSERT INTO image_data(image_id, data) SELECT id, data FROM images""",
        """ALTER TABLE images DROP COLUMN data""",
    ),
    # 4 → 5: the domain as schema — reference planes per floor and survey settings (the solver's)
    # leave the meta table's JSON, so `db merge` carries them; a retake marks the reference it
    # replaces (kept as history, one current reference per point and heading); thumbnails.
    (
        """CREATE TABLE reference_planes (
            id INTEGER PRIMARY KEY,
            floor_id INTEGER NOT NULL REFERENCES floors(id) ON DELETE CASCADE,
            name TEXT NOT NULL,
            axis TEXT NOT NULL CHECK (axis IN ('x', 'y', 'z')),
            coordinate_m REAL NOT NULL,
            extent_from_m REAL,
            extent_to_m REAL,
            UNIQUE (floor_id, name))""",
        """INSERT OR IGNORE INTO reference_planes(
                floor_id, name, axis, coordinate_m, extent_from_m, extent_to_m)
            SELECT f.id, json_extract(p.value, '$.name'), json_extract(p.value, '$.axis'),
                   json_extract(p.value, '$.coordinate_m'), json_extract(p.value, '$.extent_m[0]'),
                   json_extract(p.value, '$.extent_m[1]')
            FROM meta m JOIN floors f ON m.key = 'setting:reference_planes:floor' || f.id,
                 json_each(CASE WHEN json_valid(m.value) THEN m.value ELSE '{}' END, '$.planes') p
            WHERE json_extract(p.value, '$.axis') IN ('x', 'y', 'z')
              AND typeof(json_extract(p.value, '$.coordinate_m')) IN ('integer', 'real')
              AND typeof(json_extract(p.value, '$.name')) = 'text'""",
        """CREATE TABLE settings (key TEXT PRIMARY KEY, value TEXT NOT NULL)""",
        """INSERT INTO settings(key, value)
            SELECT substr(key, 9), value FROM meta
            WHERE key LIKE 'setting:%' AND key NOT LIKE 'setting:reference_planes:floor%'""",
        """DELETE FROM meta WHERE key LIKE 'setting:%'""",
        """ALTER TABLE captures ADD COLUMN replaced_by INTEGER REFERENCES captures(id)""",
        """UPDATE captures SET replaced_by = (
                SELECT max(newer.id) FROM captures newer WHERE newer.role = 'reference'
                AND newer.point_id = captures.point_id AND newer.heading = captures.heading)
            WHERE role = 'reference' AND point_id IS NOT NULL AND heading IS NOT NULL
              AND id < (SELECT max(newer.id) FROM captures newer WHERE newer.role = 'reference'
                        AND newer.point_id = captures.point_id AND newer.heading = captures.heading)""",
        """CREATE UNIQUE INDEX captures_current_reference ON captures(point_id, heading)
            WHERE role = 'reference' AND replaced_by IS NULL
              AND point_id IS NOT NULL AND heading IS NOT NULL""",
        """CREATE TABLE thumbnails (
            image_id INTEGER PRIMARY KEY REFERENCES images(id) ON DELETE CASCADE,
            max_side INTEGER NOT NULL,
            data BLOB NOT NULL)""",
    ),
    # 5 → 6: a calibration keeps its evidence — every view's pose, corners (with their board
    # indices) and residuals, for residual plots and recalibrating later; the lens model (fisheye
    # calibrations are stored too), the distortion model chosen, σ of every term, the board kind.
    (
        """ALTER TABLE calibrations ADD COLUMN lens_model TEXT NOT NULL DEFAULT 'pinhole'""",
        """ALTER TABLE calibrations ADD COLUMN distortion_model TEXT NOT NULL DEFAULT ''""",
        """ALTER TABLE calibrations ADD COLUMN std TEXT NOT NULL DEFAULT '{}'""",
        """ALTER TABLE calibrations ADD COLUMN board_kind TEXT NOT NULL DEFAULT 'checkerboard'""",
        """ALTER TABLE calibrations ADD COLUMN marker_mm REAL""",
        """ALTER TABLE calibrations ADD COLUMN dictionary TEXT""",
        """CREATE TABLE calibration_views (
            id INTEGER PRIMARY KEY,
            calibration_id INTEGER NOT NULL REFERENCES calibrations(id) ON DELETE CASCADE,
            name TEXT NOT NULL,
            used INTEGER NOT NULL,
            error_px REAL,
            rvec TEXT,
            tvec_mm TEXT,
            corner_ids TEXT NOT NULL DEFAULT '[]',
            corners TEXT NOT NULL DEFAULT '[]',
            residuals TEXT NOT NULL DEFAULT '[]',
            rejected_corners TEXT NOT NULL DEFAULT '[]',
            UNIQUE (calibration_id, name))""",
    ),
    # 6 → 7: a capture can be deleted softly: ``deleted_at`` (UTC time) marks it, it stays in the
    # file (image, samples, features, its retake history) and can be restored; it is no longer a
    # current capture, so the one-current-reference index skips it (a new shot may take its slot).
    (
        """ALTER TABLE captures ADD COLUMN deleted_at TEXT""",
        """DROP INDEX captures_current_reference""",
        """CREATE UNIQUE INDEX captures_current_reference ON captures(point_id, heading)
            WHERE role = 'reference' AND replaced_by IS NULL AND deleted_at IS NULL
              AND point_id IS NOT NULL AND heading IS NOT NULL""",
    ),
)

#: The schema version this program writes.
SCHEMA_VERSION = len(MIGRATIONS)


@dataclass(frozen=True)
class Header:
    """What the raw SQLite header of a file says (no connection opened).

    Attributes
    ----------
    application_id, user_version:
        ``PRAGMA application_id`` and ``PRAGMA user_version`` (our schema version).
    page_size, page_count:
        Page size in bytes and the database size in pages (0 when the header's count is stale).
    """

    application_id: int
    user_version: int
    page_size: int
    page_count: int


def read_header(path: Path) -> Header:
    """Read and validate the 100-byte SQLite header of ``path``.

    Raises
    ------
    UserInputError
        The file is missing, empty, not SQLite or truncated.
    """
    try:
        with open(path, "rb") as handle:
            raw = handle.read(100)
            size = os.fstat(handle.fileno()).st_size
    except FileNotFoundError:
        raise UserInputError(f"{path}: no such survey file") from None
    except PermissionError:
        raise ResourceError(f"{path}: no permission to read the file") from None
    except IsADirectoryError:
        raise UserInputError(f"{path}: is a folder, not a survey file") from None
    except OSError as error:
        raise ResourceError(f"{path}: cannot read ({error.strerror})") from None
    if len(raw) < 100 or raw[:16] != SQLITE_MAGIC:
        raise UserInputError(f"{path}: not a survey file (not an SQLite database)")
    (page_size,) = struct.unpack(">H", raw[16:18])
    page_size = 65536 if page_size == 1 else page_size
    change_counter, page_count = struct.unpack(">II", raw[24:32])
    (version_valid_for,) = struct.unpack(">I", raw[92:96])
    (user_version,) = struct.unpack(">i", raw[60:64])
    (application_id,) = struct.unpack(">i", raw[68:72])
    if page_size < 512 or page_size & (page_size - 1):
        raise UserInputError(f"{path}: damaged survey file (bad SQLite header)")
    # The in-header page count is only trustworthy when written by SQLite ≥ 3.7.0 in step with the
    # change counter; then a shorter file has lost its tail (copy cut short, disk full).
    if change_counter != version_valid_for:
        page_count = 0
    # A partial write-back (disk full during a checkpoint) also leaves the file shorter than its
    # header says, with the missing pages still in the -wal: SQLite reads them from there.
    wal = Path(f"{path}-wal")
    if page_count and size < page_count * page_size and not (wal.exists() and wal.stat().st_size):
        raise UserInputError(
            f"{path}: truncated survey file ({size} bytes, the header expects {page_count * page_size})"
        )
    return Header(application_id & 0xFFFFFFFF, user_version, page_size, page_count)


def check_openable(path: Path, header: Header) -> None:
    """Refuse a foreign file or one from a newer Surveyor, from its header alone.

    Raises
    ------
    UserInputError
        The file is not ours, or its schema is newer than :data:`SCHEMA_VERSION`.
    """
    if header.application_id != APPLICATION_ID:
        raise UserInputError(
            f"{path}: not a survey file (an SQLite database of another application, "
            f"application_id {header.application_id:#010x})"
        )
    refuse_newer(path, header.user_version)


def refuse_newer(path: Path, version: int) -> None:
    """Raise :class:`UserInputError` when schema ``version`` is newer than this program's."""
    if version > SCHEMA_VERSION:
        raise UserInputError(
            f"{path}: written by a newer Surveyor (schema version {version}, this program reads up "
            f"to {SCHEMA_VERSION}); upgrade Surveyor to open it. The file was not changed."
        )


def migrate(conn: sqlite3.Connection, from_version: int, *, to_version: int = SCHEMA_VERSION,
            program_version: str) -> int:
    """Apply migrations ``from_version → to_version`` in order, one transaction each.

    Parameters
    ----------
    conn:
        A connection in autocommit mode (``isolation_level=None``) with no open transaction.
    from_version:
        The file's current schema version (0 for an empty, freshly created file).
    to_version:
        Target version (tests stop early to build files of every older version).
    program_version:
        Stored in ``meta`` as the program that last wrote the schema.

    Returns
    -------
    int
        The version reached.
    """
    for version in range(from_version, to_version):
        conn.execute("BEGIN IMMEDIATE")
        try:
            for statement in MIGRATIONS[version]:
                conn.execute(statement)
            if version == 0:
                conn.execute(f"PRAGMA application_id = {APPLICATION_ID}")
                conn.execute(
                    "INSERT INTO meta(key, value) VALUES ('application', 'surveyor'), "
                    "('created_with', ?)",
                    (program_version,),
                )
            conn.execute(
                "INSERT OR REPLACE INTO meta(key, value) VALUES ('schema_version', ?), "
                "('program_version', ?)",
                (str(version + 1), program_version),
            )
            conn.execute(f"PRAGMA user_version = {version + 1}")
            conn.execute("COMMIT")
        except BaseException:
            conn.execute("ROLLBACK")
            raise
    return max(from_version, to_version)
