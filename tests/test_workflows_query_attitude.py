"""The query phone's attitude from a phone log at each photo's EXIF time (``localize --phone-log``).

The EXIF blocks are written by Pillow (a real third-party EXIF writer, ``PIL.Image.Exif``), the
phone log in Sensor Logger's CSV layout (``tszheichoi/awesome-sensor-logger`` README:
``time,seconds_elapsed,z,y,x``, ``time`` in epoch nanoseconds) from the e-compass forward model.
"""

from __future__ import annotations

import datetime as dt
import json
import math
from pathlib import Path

import numpy as np
import pytest
from helpers import run
from PIL import Image

from surveyor.errors import UserInputError
from surveyor.geometry.attitude import expected_phone_readings, look_rotation, rotation_angle_between
from surveyor.workflows.query_attitude import attitudes_from_phone_log, photo_time

FIELD_NED_UT = 48.0 * np.array([math.cos(math.radians(60)), 0.0, math.sin(math.radians(60))])
SHOT = dt.datetime(2026, 5, 6, 10, 11, 12, tzinfo=dt.timezone(dt.timedelta(hours=2)))


def photo(path: Path, when: str | None, subsec: str | None = None, offset: str | None = None,
          image: np.ndarray | None = None) -> Path:
    """A JPEG with Pillow-written EXIF DateTimeOriginal / SubSecTimeOriginal / OffsetTimeOriginal."""
    exif = Image.Exif()
    ifd = exif.get_ifd(0x8769)
    for tag, value in ((0x9003, when), (0x9291, subsec), (0x9011, offset)):
        if value is not None:
            ifd[tag] = value
    pixels = np.zeros((48, 64, 3), np.uint8) if image is None else image[:, :, ::-1]
    Image.fromarray(pixels).save(path, "JPEG", exif=exif)
    return path


def sensor_logger(folder: Path, R_wc: np.ndarray, start: float, seconds: float = 4.0) -> Path:
    """A still phone with camera attitude ``R_wc`` logged at 50 Hz from POSIX time ``start``."""
    folder.mkdir()
    acc, mag = expected_phone_readings(R_wc, FIELD_NED_UT)
    for name, (x, y, z) in (("TotalAcceleration.csv", acc), ("Magnetometer.csv", mag)):
        rows = [f"{round((start + i * 0.02) * 1e9)},{i * 0.02},{z},{y},{x}" for i in range(int(seconds * 50))]
        (folder / name).write_text("time,seconds_elapsed,z,y,x\n" + "\n".join(rows) + "\n")
    return folder / "TotalAcceleration.csv"


def test_photo_time_from_exif_with_its_own_offset_or_the_given_one(tmp_path):
    with_offset = photo(tmp_path / "a.jpg", "2026:05:06 10:11:12", "25", "+02:00")
    assert photo_time(with_offset) == pytest.approx(SHOT.timestamp() + 0.25)
    assert photo_time(with_offset, "-07:00") == pytest.approx(SHOT.timestamp() + 0.25)  # the photo's wins
    bare = photo(tmp_path / "b.jpg", "2026:05:06 10:11:12")
    with pytest.raises(UserInputError, match=r"no OffsetTimeOriginal.*--utc-offset"):
        photo_time(bare)
    assert photo_time(bare, "+02:00") == pytest.approx(SHOT.timestamp())
    with pytest.raises(UserInputError, match="no EXIF DateTimeOriginal"):
        photo_time(photo(tmp_path / "c.jpg", None))
    with pytest.raises(UserInputError, match="UTC offset must look like"):
        photo_time(bare, "2h")


def test_attitude_from_the_log_at_the_photo_s_moment(tmp_path):
    R_wc = look_rotation(math.radians(135), math.radians(-4), math.radians(2))
    log = sensor_logger(tmp_path / "rec", R_wc, SHOT.timestamp() - 2.0)
    shot = photo(tmp_path / "q.jpg", "2026:05:06 10:11:12", offset="+02:00")
    attitudes = attitudes_from_phone_log([shot], log)
    assert math.degrees(rotation_angle_between(attitudes["q.jpg"], R_wc)) < 0.01
    late = photo(tmp_path / "late.jpg", "2026:05:06 10:21:12", offset="+02:00")  # ten minutes after
    with pytest.raises(UserInputError, match=r"late\.jpg: the phone log .* no attitude.*covers 2026-05-06"):
        attitudes_from_phone_log([late], log)


def test_localize_takes_the_attitude_from_the_phone_log(capsys, tmp_path, monkeypatch):
    """End to end through the CLI: the prior reaches the solver (the stored result's attitude)."""
    import surveyor.workflows.localize as localize

    seen = []
    original = localize.SurveyLocalizer.localize

    def spy(self, queries, *args, **kwargs):
        seen.extend(q.prior_R_wc for q in queries)
        return original(self, queries, *args, **kwargs)

    monkeypatch.setattr(localize.SurveyLocalizer, "localize", spy)
    R_wc = look_rotation(math.radians(90))
    log = sensor_logger(tmp_path / "rec", R_wc, SHOT.timestamp() - 2.0)
    survey_path = tmp_path / "s.survey"
    _small_survey(survey_path)
    image = np.random.default_rng(0).integers(0, 255, (228, 304, 3), dtype=np.uint8)
    shot = photo(tmp_path / "q.jpg", "2026:05:06 10:11:12", offset="+02:00", image=image)
    code, _, err = run(capsys, "localize", "--db", survey_path, shot, "--phone-log", log,
                       "--json", tmp_path / "out.json")
    assert code == 0, err
    assert len(seen) == 1 and math.degrees(rotation_angle_between(seen[0], R_wc)) < 0.01
    assert json.loads((tmp_path / "out.json").read_text())[0]["query"] == "q.jpg"
    code, _, err = run(capsys, "localize", "--db", survey_path, shot, "--phone-log", log, "--attitude", log)
    assert code == 2 and "not allowed with argument" in err  # argparse: one or the other


def _small_survey(path: Path) -> None:
    """Four references of the virtual hall at 304×228 (enough for k = 3)."""
    from db import create_survey
    from surveyor.geometry.camera import paper_camera
    from surveyor.sim.building import VirtualBuilding
    from surveyor.sim.world import capture_references
    from surveyor.workflows.virtual import add_virtual_captures

    building = VirtualBuilding(0, wall_texel_m=0.02, floor_texel_m=0.04)
    points = VirtualBuilding.dense_block()[:2]
    refs = capture_references(building, points, rng=np.random.default_rng(0), headings=(1, 5),
                              camera=paper_camera().scaled(304, 228))
    with create_survey(path) as survey:
        add_virtual_captures(survey, refs, points=points)
