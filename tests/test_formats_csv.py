"""Hostile CSVs and hostile names (issue 13 items 1 and 9): one clear line, nothing written outside.

- A NUL byte, a 131072-character field (Python's csv limit), non-UTF-8 bytes: one line, exit 2.
- An image column of ``../other/g_h1.jpg`` or an absolute path is refused at import even when the
  file exists, so such a name never enters a survey.
- A hostile ``.survey`` (names edited in the file to ``../…`` or absolute paths) exports nothing:
  CSV, COLMAP and kapture check every name before the first write.
"""

from __future__ import annotations

import re
import sqlite3
from pathlib import Path

import numpy as np
import pytest
from helpers import jpeg, run
from hypothesis import given, settings
from hypothesis import strategies as st

from db import NewCapture, create_survey, open_survey
from db.colmap import export_colmap
from db.csvio import export_csv, import_csv, read_pose_csv
from db.kapture import export_kapture
from surveyor.errors import UserInputError
from surveyor.fileio import safe_relative_path
from surveyor.geometry.attitude import look_rotation
from surveyor.geometry.camera import CameraModel

CAMERA = CameraModel(64, 48, 50, 50, 32, 24)
HEADER = b"image,x,y,z,roll,pitch,yaw\n"


@pytest.mark.parametrize(("body", "message"), [
    (b"a.jpg,1,2,3,0,0\x00,0\n", "line 2: holds a NUL byte"),
    (b"a.jpg,1,2," + b"9" * 131072 + b",0,0,0\n", "line 2: .*(longer than 4096|field larger)"),
    (b"a.jpg,1,2," + b"1" * 5000 + b",0,0,0\n", "line 2: a value longer than 4096 characters"),
    (b'a.jpg,1,2,"' + b"x" * 200000 + b'",0,0,0\n', r"line 2: not a valid CSV \(field larger than"),
    (b"a.jpg,1,2,3,0,0,0\n\xe9t\xe9.jpg,1,2,3,0,0,0\n", "line 3: not UTF-8 text \\(byte 0xe9\\)"),
])
def test_hostile_csv_bytes_give_one_clear_line(tmp_path, capsys, body, message):
    (tmp_path / "a.jpg").write_bytes(jpeg(1))
    (tmp_path / "p.csv").write_bytes(HEADER + body)
    with pytest.raises(UserInputError, match=message):
        import_csv(tmp_path / "p.csv", tmp_path / "a.survey", CAMERA)
    (tmp_path / "i.json").write_text('{"image_size": [64, 48], "fx": 50, "fy": 50, "cx": 32, "cy": 24}')
    code, _out, err = run(capsys, "import", "csv", tmp_path / "p.csv", "--intrinsics", tmp_path / "i.json",
                          "--db", tmp_path / "a.survey")
    assert code == 2 and len(err.strip().splitlines()) == 1 and "Traceback" not in err, err
    assert not (tmp_path / "a.survey").exists()


@pytest.mark.parametrize("name", ["../other/g_h1.jpg", "{abs}", "ok/../../other/g_h1.jpg", "sub\\..\\x.jpg",
                                  "bell\a.jpg"])
def test_hostile_image_column_is_refused_even_when_the_file_exists(tmp_path, name):
    other = tmp_path / "other"
    other.mkdir()
    (other / "g_h1.jpg").write_bytes(jpeg(1))
    csv_dir = tmp_path / "csv"
    csv_dir.mkdir()
    name = name.replace("{abs}", str(other / "g_h1.jpg"))
    (csv_dir / "p.csv").write_text(f"image,x,y,z,roll,pitch,yaw\n{name},1,2,1.5,90,-90,0\n")
    with pytest.raises(UserInputError, match=r"line 2: image name .*refused"):
        import_csv(csv_dir / "p.csv", tmp_path / "a.survey", CAMERA)
    assert not (tmp_path / "a.survey").exists()


def test_an_overflowing_quaternion_is_not_read_as_no_rotation(tmp_path):
    (tmp_path / "a.jpg").write_bytes(jpeg(1))
    (tmp_path / "p.csv").write_text("image,x,y,z,qw,qx,qy,qz\na.jpg,1,2,1.5,1e300,1e300,0,0\n")
    with pytest.raises(UserInputError, match=r"line 2: quaternion of length 1.41421e\+300, not a rotation"):
        read_pose_csv(tmp_path / "p.csv")
    (tmp_path / "p.csv").write_text("image,x,y,z,roll,pitch,yaw\na.jpg,1,2,1.5,1e300,0,0\n")
    with pytest.raises(UserInputError, match="line 2: roll, pitch, yaw are degrees within ±360"):
        read_pose_csv(tmp_path / "p.csv")


def test_subfolder_names_still_import_and_export(tmp_path):
    (tmp_path / "day1").mkdir()
    (tmp_path / "day1" / "p1.jpg").write_bytes(jpeg(1))
    (tmp_path / "p.csv").write_text("image,x,y,z,roll,pitch,yaw\nday1/p1.jpg,1,2,1.5,90,-90,0\n")
    import_csv(tmp_path / "p.csv", tmp_path / "a.survey", CAMERA)
    with open_survey(tmp_path / "a.survey", readonly=True) as survey:
        export_csv(survey, tmp_path / "out")
    assert (tmp_path / "out" / "day1" / "p1.jpg").read_bytes() == jpeg(1)


def hostile_survey(path: Path, name: str) -> None:
    """A survey whose capture name was edited in the file (bypassing every check of the API)."""
    with create_survey(path) as survey:
        cam = survey.add_camera(CAMERA, name="cam")
        survey.add_capture(NewCapture("fine.jpg", jpeg(1), cam, [0, 0, 1.5], look_rotation(0.0)))
    with sqlite3.connect(path) as conn:
        conn.execute("UPDATE captures SET name=?", (name,))
    conn.close()


@pytest.mark.parametrize("exporter", [export_csv, export_colmap, export_kapture])
@pytest.mark.parametrize("hostile", ["../../victim.txt", "{abs}"])
def test_hostile_survey_names_never_leave_out_dir(tmp_path, exporter, hostile):
    victim = tmp_path / "victim.txt"
    victim.write_text("precious")
    name = hostile.replace("{abs}", str(victim))
    hostile_survey(tmp_path / "h.survey", name)
    with open_survey(tmp_path / "h.survey", readonly=True) as survey, \
            pytest.raises(UserInputError, match=r"capture name .*refused"):
        exporter(survey, tmp_path / "a" / "out")
    assert victim.read_text() == "precious"
    assert not (tmp_path / "a" / "out").exists()


@settings(max_examples=300, deadline=None)
@given(st.text(alphabet=st.sampled_from("ab./\\:\x00\x1b é\u202e"), max_size=12))
def test_any_name_that_passes_stays_inside_the_folder(name):
    out = Path("/srv/out")
    try:
        relative = safe_relative_path(name)
    except UserInputError:
        return
    target = (out / relative).resolve()
    assert target.is_relative_to(out) and target != out
    assert not any(ord(c) < 32 for c in str(relative))


FIELD = st.one_of(st.sampled_from(["", "1", "-0.5", "nan", "inf", "1e400", "90", "query", "P1", "a.jpg",
                                   "../a.jpg", '"', "\r", "\x00", "\ufeff", "é"]),
                  st.text(max_size=6))


@settings(max_examples=200, deadline=None)
@given(st.lists(st.lists(FIELD, min_size=1, max_size=12), min_size=1, max_size=4),
       st.sampled_from(["image,x,y,z,roll,pitch,yaw", "image,x,y,z,qw,qx,qy,qz,role,point,heading",
                        "image,x"]))
def test_any_csv_is_rows_or_one_clear_error(tmp_path_factory, rows, header):
    path = tmp_path_factory.mktemp("csv") / "p.csv"
    text = header + "\n" + "\n".join(",".join(r) for r in rows) + "\n"
    path.write_bytes(text.encode("utf-8", "surrogatepass"))
    try:
        parsed = read_pose_csv(path)
    except UserInputError as error:
        assert "\n" not in str(error).strip()
        return
    for row in parsed:  # what passes is plausible
        assert row.position.shape == (3,) and all(abs(v) < float("inf") for v in row.position)
        assert not Path(row.name).is_absolute() and ".." not in Path(row.name).parts


def test_the_attitude_csv_gets_the_pose_csv_checks(tmp_path):
    """`surveyor localize --attitude` reads its CSV with the pose CSV's row checks (one parser)."""
    from db.csvio import read_attitude_csv
    from surveyor.geometry.attitude import euler_to_matrix

    path = tmp_path / "a.csv"
    path.write_text("image,roll,pitch,yaw\nq1.jpg,0,0,90\nq2.jpg,0,0,1.57\n")
    table = read_attitude_csv(path)
    assert set(table) == {"q1.jpg", "q2.jpg"}
    np.testing.assert_allclose(table["q1.jpg"], euler_to_matrix(0.0, 0.0, np.radians(90.0)), atol=1e-12)
    for body, said in (
        ("image,roll,pitch,yaw\nq1.jpg,0,0,90\nq1.jpg,0,0,91\n", "duplicate image name 'q1.jpg'"),
        ("image,roll,pitch,yaw\nq1.jpg,0,0,400\n", "radians? another unit?"),
        ("image,qw,qx,qy,qz\nq1.jpg,0,0,0,0\n", "line 2"),
        ("image,roll,pitch,yaw\nq1.jpg,0,0,nan\n", "not finite"),
        ("image,x,y,z\nq1.jpg,0,0,0\n", "needs columns image,roll,pitch,yaw"),
        ("image,roll,pitch,yaw\n" + "q" * 5000 + ",0,0,0\n", "longer than 4096"),
    ):
        path.write_text(body)
        with pytest.raises(UserInputError, match=re.escape(said)):
            read_attitude_csv(path)


def test_the_pressure_csv_gets_the_pose_csv_checks(tmp_path):
    """`surveyor localize --pressure p.csv` reads ``image,pressure_hpa[,time]`` with the same row
    checks as the pose and attitude CSVs (one parser)."""
    from db.csvio import read_pressure_csv

    path = tmp_path / "p.csv"
    path.write_text("image,pressure_hpa,time\nq1.jpg,1009.8,1700000000\nsub/q2.jpg,1009.5,\n\n")
    assert read_pressure_csv(path) == {"q1.jpg": (1009.8, 1700000000.0), "q2.jpg": (1009.5, None)}
    for body, said in (
        ("image,pressure_hpa\nq1.jpg,1009\nq1.jpg,1010\n", "duplicate image name 'q1.jpg'"),
        ("image,pressure_hpa\nq1.jpg,high\n", "line 2: column 'pressure_hpa' is not a number"),
        ("image,pressure_hpa,time\nq1.jpg,1009,inf\n", "not finite"),
        ("image,pressure\nq1.jpg,1009\n", "needs columns image,pressure_hpa"),
        ("image,pressure_hpa\n", "no rows"),
    ):
        path.write_text(body)
        with pytest.raises(UserInputError, match=re.escape(said)):
            read_pressure_csv(path)
