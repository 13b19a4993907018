"""Recorded phone logs as their apps write them (issue 11 items 1, 3, 4 and attitude sanity at import).

Formats from the apps' own sources and documentation:
* phyphox: ``phyphox/phyphox-android`` ``DataExport.java`` — the five CSV flavours
  (``CsvFormat(',', '.')``, ``('\\t', '.')``, ``(';', '.')``, ``('\\t', ',')``, ``(';', ',')``), quoted
  header names, numbers in Java's ``0.000000000E0`` pattern, ``NaN`` for a missing cell, the zip
  with one ``<set>.csv`` per export set plus ``meta/device.csv`` and ``meta/time.csv``; the header
  names of ``resources/surveyor.phyphox`` (Android) and iOS's ``"X (m/s^2)"`` / ``"X (µT)"``.
* Sensor Logger: ``tszheichoi/awesome-sensor-logger`` ``README.md`` (``metadata.csv`` fields
  version, device name, recording time, platform; the JSON export's record shape), ``UNITS.md``
  (iOS logs only Accelerometer.csv without gravity plus Gravity.csv; uncalibrated acceleration in
  g on iOS unless standardised), ``CROSSPLATFORM.md`` / ``COORDINATES.md`` (iOS acceleration and
  gravity negated on all axes unless "Standardise Units & Frames" is on; flat phone: −z on iOS).
"""

from __future__ import annotations

import json
import math
import zipfile
from pathlib import Path

import numpy as np
import pytest

from surveyor.devices.registry import open_device
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import (
    STANDARD_GRAVITY,
    expected_phone_readings,
    look_rotation,
    rotation_angle_between,
)

FIELD_NED = 48.0 * np.array([math.cos(math.radians(64)), 0.0, math.sin(math.radians(64))])
TRUE_R_WC = look_rotation(math.radians(-70), math.radians(5), math.radians(-2))
ACC, MAG = expected_phone_readings(TRUE_R_WC, FIELD_NED)  # Android axes, upright camera
N = 60
T0_NS = 1_698_501_144_401_773_000  # the README's first JSON timestamp


def java_sci(value: float, decimal: str = ".") -> str:
    """Java's DecimalFormat("0.000000000E0") as DataExport.java writes numbers."""
    mantissa, exponent = f"{value:.9E}".split("E")
    return f"{mantissa}E{int(exponent)}".replace(".", decimal)


def phyphox_csv(names: list[str], columns: list[list[float]], separator: str, decimal: str) -> str:
    header = separator.join(f'"{name}"' for name in names) + "\n"
    rows = [separator.join(java_sci(c[i], decimal) for c in columns) + "\n" for i in range(len(columns[0]))]
    return header + "".join(rows)


def phyphox_sets(acc_names, mag_names, separator, decimal) -> dict[str, str]:
    t = [i * 0.02 for i in range(N)]
    acc = [t] + [[ACC[k]] * N for k in range(3)]
    mag = [t] + [[MAG[k]] * N for k in range(3)]
    return {
        "Accelerometer.csv": phyphox_csv(acc_names, acc, separator, decimal),
        "Magnetometer.csv": phyphox_csv(mag_names, mag, separator, decimal),
    }


ANDROID_ACC = ["Time (s)", "Acceleration x (m/s^2)", "Acceleration y (m/s^2)", "Acceleration z (m/s^2)"]
ANDROID_MAG = ["Time (s)", "Magnetic field x (µT)", "Magnetic field y (µT)", "Magnetic field z (µT)"]
IOS_ACC = ["Time (s)", "X (m/s^2)", "Y (m/s^2)", "Z (m/s^2)"]
IOS_MAG = ["Time (s)", "X (µT)", "Y (µT)", "Z (µT)"]
FLAVOURS = [(",", "."), ("\t", "."), (";", "."), ("\t", ","), (";", ",")]  # DataExport.exportFormats


def assert_true_attitude(source, t: float = 0.6) -> None:
    estimate = source.attitude_at(t, 0.6)
    assert math.degrees(rotation_angle_between(estimate.R_wc, TRUE_R_WC)) < 0.3
    assert abs(math.degrees(estimate.roll_rad)) < 10  # never upside down


@pytest.mark.parametrize(("separator", "decimal"), FLAVOURS)
@pytest.mark.parametrize(("acc_names", "mag_names"), [(ANDROID_ACC, ANDROID_MAG), (IOS_ACC, IOS_MAG)])
def test_phyphox_csv_five_flavours_both_platforms(tmp_path, separator, decimal, acc_names, mag_names):
    for name, text in phyphox_sets(acc_names, mag_names, separator, decimal).items():
        (tmp_path / name).write_text(text, encoding="utf-8")
    source = open_device("phone", f"file:{tmp_path}")
    assert source.format.startswith("phyphox")
    assert source.accepted == 2 * N and source.rejects.total == 0
    assert_true_attitude(source)


def test_phyphox_zip_export_with_meta_folder(tmp_path):
    archive = tmp_path / "Surveyor attitude 2026-12-17 11-20-03.zip"  # DataExport's file name pattern
    with zipfile.ZipFile(archive, "w") as z:
        for name, text in phyphox_sets(ANDROID_ACC, ANDROID_MAG, ";", ",").items():
            z.writestr(name, text)
        z.writestr("meta/device.csv", '"property";"value"\n"deviceModel";"Pixel 7"\n')
        z.writestr("meta/time.csv", '"event";"experiment time";"system time";"system time text"\n')
    source = open_device("phone", f"file:{archive}")
    assert source.format == "phyphox (decimal comma)"
    assert_true_attitude(source)


def test_phyphox_nan_cells_are_counted_not_fatal(tmp_path):
    sets = phyphox_sets(ANDROID_ACC, ANDROID_MAG, "\t", ",")
    lines = sets["Magnetometer.csv"].splitlines()
    lines[5] = "\t".join(["1,000000000E-1", "NaN", "NaN", "NaN"])  # DataExport writes NaN for no data
    sets["Magnetometer.csv"] = "\n".join(lines) + "\n"
    for name, text in sets.items():
        (tmp_path / name).write_text(text)
    source = open_device("phone", f"file:{tmp_path}")
    assert source.rejects.counts() == {"bad row": 1}
    assert_true_attitude(source)


def test_phyphox_export_of_one_sensor_only_is_one_clear_line(tmp_path):
    (tmp_path / "Raw Data.csv").write_text(phyphox_sets(IOS_ACC, IOS_MAG, ",", ".")["Accelerometer.csv"])
    with pytest.raises(UserInputError, match=r"Raw Data\.csv: phyphox export without magnetometer"):
        open_device("phone", f"file:{tmp_path / 'Raw Data.csv'}")


# --- Sensor Logger -----------------------------------------------------------------------------


def sensor_logger_csv(values: np.ndarray, scale: float = 1.0) -> str:
    lines = ["time,seconds_elapsed,z,y,x"]  # Sensor Logger's column order
    for i in range(N):
        x, y, z = values * scale
        lines.append(f"{T0_NS + i * 20_000_000},{i * 0.02},{z},{y},{x}")
    return "\n".join(lines) + "\n"


def write_ios_recording(folder: Path, metadata: str | None, *, standardised_values: bool = False) -> None:
    """An iOS recording: Accelerometer.csv (no gravity), Gravity.csv, Magnetometer.csv (+ metadata)."""
    folder.mkdir()
    sign = 1.0 if standardised_values else -1.0  # raw iOS: gravity negated on all axes
    (folder / "Gravity.csv").write_text(sensor_logger_csv(ACC, sign))
    (folder / "Accelerometer.csv").write_text(sensor_logger_csv(np.array([0.06, -0.001, -0.10])))
    (folder / "Magnetometer.csv").write_text(sensor_logger_csv(MAG))
    if metadata is not None:
        (folder / "Metadata.csv").write_text(metadata)


META_HEADER = "version,device name,recording time,platform,standardisation\n"
T_MID = T0_NS * 1e-9 + 0.6


def test_ios_recording_with_default_settings_is_not_upside_down(tmp_path):
    write_ios_recording(tmp_path / "rec", META_HEADER + "3,iPhone 15,2026-12-17_10-00-00,iOS,false\n")
    source = open_device("phone", f"file:{tmp_path / 'rec' / 'Gravity.csv'}")
    assert "Gravity.csv" in source.format and source.platform == "ios"
    assert_true_attitude(source, T_MID)


def test_ios_recording_with_standardisation_on(tmp_path):
    write_ios_recording(tmp_path / "rec", META_HEADER + "3,iPhone 15,2026-12-17_10-00-00,iOS,true\n",
                        standardised_values=True)
    source = open_device("phone", f"file:{tmp_path / 'rec'}")
    assert source.platform == "android"  # Android axes
    assert_true_attitude(source, T_MID)


def test_ios_recording_without_metadata_is_refused_naming_the_cause_then_platform_ios_reads_it(tmp_path):
    write_ios_recording(tmp_path / "rec", None)
    with pytest.raises(UserInputError, match=r"upside down.*platform=ios") as refused:
        open_device("phone", f"file:{tmp_path / 'rec'}")
    assert "\n" not in str(refused.value)
    source = open_device("phone", f"file:{tmp_path / 'rec'}?platform=ios")
    assert_true_attitude(source, T_MID)


def test_metadata_that_contradicts_the_gravity_is_refused(tmp_path):
    # Metadata says standardised, but the values are raw iOS: gravity points the camera down.
    write_ios_recording(tmp_path / "rec", META_HEADER + "3,iPhone 15,2026-12-17_10-00-00,iOS,true\n")
    with pytest.raises(UserInputError, match=r"Standardise Units & Frames on.*try platform=ios"):
        open_device("phone", f"file:{tmp_path / 'rec'}")


def test_wrong_mount_is_refused(tmp_path):
    write_ios_recording(tmp_path / "rec", META_HEADER + "3,iPhone 15,2026-12-17_10-00-00,iOS,false\n")
    # Portrait gravity read with the landscape mount: the camera would lie on its side (90°): allowed;
    # a log recorded with the phone upside down in portrait is not.
    flipped = ACC * np.array([1.0, -1.0, 1.0])
    (tmp_path / "rec" / "Gravity.csv").write_text(sensor_logger_csv(flipped, -1.0))
    with pytest.raises(UserInputError, match=r"mount=rear-portrait"):
        open_device("phone", f"file:{tmp_path / 'rec'}")


def test_ios_uncalibrated_accelerometer_is_in_g(tmp_path):
    folder = tmp_path / "rec"
    folder.mkdir()
    (folder / "AccelerometerUncalibrated.csv").write_text(sensor_logger_csv(ACC, -1.0 / STANDARD_GRAVITY))
    (folder / "Magnetometer.csv").write_text(sensor_logger_csv(MAG))
    (folder / "Metadata.csv").write_text(META_HEADER + "3,iPhone 15,2026-12-17_10-00-00,iOS,false\n")
    source = open_device("phone", f"file:{folder}")
    assert "AccelerometerUncalibrated.csv" in source.format
    assert_true_attitude(source, T_MID)


def test_accelerometer_without_gravity_alone_is_refused(tmp_path):
    folder = tmp_path / "rec"
    folder.mkdir()
    (folder / "Accelerometer.csv").write_text(sensor_logger_csv(np.array([0.06, -0.001, -0.10])))
    (folder / "Magnetometer.csv").write_text(sensor_logger_csv(MAG))
    with pytest.raises(UserInputError, match=r"no accelerometer with gravity.*Accelerometer\.csv is without"):
        open_device("phone", f"file:{folder / 'Magnetometer.csv'}")


def test_sensor_logger_json_export(tmp_path):
    records = [  # the README's record shape: every value a string, grouped by sensor, sorted by time
        {"sensor": "Accelerometer", "time": "1698501144401773000", "seconds_elapsed": "0.21677294921875",
         "z": "-0.10382747650146484", "y": "-0.0009566396474838257", "x": "0.06110857427120209"},
    ]
    for sensor, values in (("Gravity", ACC), ("Magnetometer", MAG)):
        for i in range(N):
            records.append({"sensor": sensor, "time": str(T0_NS + i * 20_000_000),
                            "seconds_elapsed": str(i * 0.02),
                            "z": str(values[2]), "y": str(values[1]), "x": str(values[0])})
    path = tmp_path / "recording.json"
    path.write_text(json.dumps(records, indent=2))
    source = open_device("phone", f"file:{path}")
    assert "Gravity.json" in source.format
    assert_true_attitude(source, T_MID)


@pytest.mark.parametrize("text", ["[1, 2]", '{"sensor": "Gravity"}', "not json"])
def test_bad_json_is_one_line(tmp_path, text):
    (tmp_path / "x.json").write_text(text)
    with pytest.raises(UserInputError, match=r"x\.json"):
        open_device("phone", f"file:{tmp_path / 'x.json'}")


def test_bad_csv_message_names_the_given_file_not_a_sibling(tmp_path):
    (tmp_path / "bad.csv").write_text("a,b,c\n1,2,3\n")
    (tmp_path / "other.csv").write_bytes(b"\xff\xfe not utf-8")
    with pytest.raises(UserInputError) as refused:
        open_device("phone", f"file:{tmp_path / 'bad.csv'}")
    assert "bad.csv" in str(refused.value) and "other.csv" not in str(refused.value)


def test_platform_option_is_checked():
    with pytest.raises(UserInputError, match="platform must be"):
        open_device("phone", "file:/tmp/x.csv?platform=windows")


def test_sensor_logger_zip_export(tmp_path):
    folder = tmp_path / "rec"
    write_ios_recording(folder, META_HEADER + "3,iPhone 15,2026-12-17_10-00-00,iOS,false\n")
    archive = tmp_path / "2026-12-17_10-00-00.zip"
    with zipfile.ZipFile(archive, "w") as z:
        for path in folder.iterdir():
            z.write(path, f"2026-12-17_10-00-00/{path.name}")
    source = open_device("phone", f"file:{archive}")
    assert source.platform == "ios" and "Gravity.csv" in source.format
    assert_true_attitude(source, T_MID)


def test_phyphox_set_with_both_sensors_and_two_time_columns(tmp_path):
    # One export set holding both sensors, each after its own "Time (s)" column.
    t = [i * 0.02 for i in range(N)]
    acc = [[ACC[k]] * N for k in range(3)]
    mag = [[MAG[k]] * N for k in range(3)]
    columns = [t, *acc, [v + 0.01 for v in t], *mag]
    names = ANDROID_ACC + ANDROID_MAG
    (tmp_path / "Raw Data.csv").write_text(phyphox_csv(names, columns, ";", ","))
    source = open_device("phone", f"file:{tmp_path / 'Raw Data.csv'}")
    mag_times = [s.t for s in source.samples(-math.inf) if s.sensor == "mag"]
    assert mag_times[0] == pytest.approx(0.01)  # the magnetometer's own time column
    assert_true_attitude(source)
