"""Floor from the barometer (issue 14): the pressure table, the floor restriction, the phone formats.

Pressure formats from the apps' own sources:
* phyphox: ``phyphox/phyphox-android`` ``app/src/main/assets/experiments/pressure.phyphox``
  (``<sensor type="pressure" outputX="pressure" outputT="p_time">``, export set "Raw Data" with
  columns ``"Time (s)"`` and ``"Pressure (hPa)"``) written by ``DataExport.java``'s CSV flavours
  (quoted names, ``0.000000000E0`` numbers, ``;`` with a decimal comma);
* Sensor Logger: ``tszheichoi/awesome-sensor-logger`` ``UNITS.md`` ("Barometer: relativeAltitude
  is in meters since the start of the recording; pressure is in millibars (mbar, equivalently
  hPa)") with ``Barometer.csv``'s header ``time,seconds_elapsed,relativeAltitude,pressure`` (epoch ns);
* SensorStream IMU+GPS: id 85 = pressure, one value (``shared/protocols/phone-sensors.md`` §3).
"""

from __future__ import annotations

import datetime as dt
import math
from pathlib import Path

import numpy as np
import pytest
from PIL import Image

from db import create_survey
from surveyor.devices.phone_file import PhoneLogFile
from surveyor.devices.phone_udp import parse_sensorstream_line
from surveyor.errors import UserInputError
from surveyor.geometry.attitude import expected_phone_readings, look_rotation
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.results import LocalizationResult, RetrievedReference
from surveyor.sim.barometer import SURVEY_EPOCH_S, VirtualBarometer, Weather
from surveyor.sim.floors import FloorSpec, MultiFloorBuilding, make_queries, survey_floors
from surveyor.survey.barometer import HPA_PER_M, FloorTable, PressureObservation, estimate_offset
from surveyor.workflows.floors import BarometerSettings, FloorContext, add_floor_survey, localize_on_floors
from surveyor.workflows.localize import Query, SurveyLocalizer
from surveyor.workflows.query_attitude import pressures_from_phone_log
from surveyor.workflows.settings import solver_params

STEP_HPA = HPA_PER_M * 3.8


def walked_survey(drift, floors=3, per_floor=40, rng=None, noise=0.01):
    """Readings of a survey walked floor by floor (30 s per capture, 5 min of stairs) with ``drift(t)``."""
    rng = rng or np.random.default_rng(0)
    obs, t = [], SURVEY_EPOCH_S
    for f in range(floors):
        for _ in range(per_floor):
            obs.append(PressureObservation(f, t, 1013.0 - STEP_HPA * f + drift(t) + rng.normal(0, noise)))
            t += 30.0
        t += 300.0
    return obs, t


# --- the table -----------------------------------------------------------------------------------


def test_floor_table_removes_the_weather_drift_of_the_survey():
    # 1.2 hPa of weather over the survey (more than two floors' steps) plus a slow wave.
    def drift(t):
        return 1.2 * (t - SURVEY_EPOCH_S) / 4000.0 + 0.1 * math.sin((t - SURVEY_EPOCH_S) / 900.0)

    obs, end = walked_survey(drift)
    table = FloorTable.calibrate(obs)
    steps = [table.levels_hpa[f] - table.levels_hpa[0] for f in (1, 2)]
    assert steps == pytest.approx([-STEP_HPA, -2 * STEP_HPA], abs=0.03)
    assert table.floors == [0, 1, 2]
    assert table.residual_sigma_hpa < 0.03
    # Without the drift model the floor means are off by a floor step or so: the test needs the model.
    naive = [np.mean([o.hpa for o in obs if o.floor == f]) for f in range(3)]
    assert abs((naive[2] - naive[0]) + 2 * STEP_HPA) > 0.5
    # A reading on floor 1 at the end of the survey (weather +1.2 hPa) is floor 1.
    t = end - 400.0
    estimate = table.classify(1013.0 - STEP_HPA + drift(t), t)
    assert estimate.status == "ok" and estimate.candidates == (1,)


def test_classify_between_floors_is_ambiguous_and_far_off_is_outside():
    obs, _ = walked_survey(lambda t: 0.0)
    table = FloorTable.calibrate(obs)
    t = obs[-1].t
    between = table.classify(1013.0 - 0.5 * STEP_HPA, t, query_sigma_hpa=0.1)
    assert between.status == "ambiguous" and set(between.candidates) == {0, 1}
    assert table.classify(1013.0 + 3.0, t).status == "outside"
    assert table.classify(1013.0 - 2 * STEP_HPA, t).candidates == (2,)
    # The query phone reads 0.9 hPa high: given as its offset, the floor is right again.
    assert table.classify(1013.0 - STEP_HPA + 0.9, t, offset_hpa=0.9).candidates == (1,)
    assert table.classify(1013.0 - STEP_HPA + 0.9, t).candidates != (1,)
    # Hours after the survey the drift is unknown: the candidates widen instead of guessing.
    assert len(table.classify(1013.0 - STEP_HPA, t + 6 * 3600).candidates) > 1
    with pytest.raises(ValueError, match="2 readings per floor"):
        FloorTable.calibrate(obs[:1])


def test_offset_vote_needs_a_clear_majority():
    true = -0.8
    # Distinct-floor queries agree; look-alike floors put some votes a whole floor off.
    votes = [true + d for d in (0.01, -0.02, 0.0, 0.015, -0.01)]
    votes += [true + STEP_HPA] * 2 + [true - STEP_HPA] * 2
    estimate = estimate_offset(votes, floor_spacing_hpa=STEP_HPA)
    assert estimate.ok and estimate.offset_hpa == pytest.approx(true, abs=0.02)
    few = estimate_offset(votes[:2], floor_spacing_hpa=STEP_HPA)
    assert not few.ok and "agree" in few.reason
    split = estimate_offset([true] * 4 + [true + STEP_HPA] * 4, floor_spacing_hpa=STEP_HPA)
    assert not split.ok and "equally supported" in split.reason


# --- the restriction (workflow) --------------------------------------------------------------------


def _fake_solver(ref_floor: dict[int, int], look_alike: set[int], z_of: dict[int, float], seed: int = 0):
    """A solver that cannot tell look-alike floors apart: it retrieves copies from any of them."""
    rng = np.random.default_rng(seed)
    calls: list[set] = []

    def localize(query_floor: int, exclude):
        calls.append(set(exclude or ()))
        floors = sorted(look_alike) if query_floor in look_alike else [query_floor]
        left = [r for r in ref_floor if r not in (exclude or ())]
        allowed = [f for f in floors if any(ref_floor[r] == f for r in left)]
        picked = [int(rng.choice(allowed)) for _ in range(3)]
        refs = [next(r for r in left if ref_floor[r] == f and r % 10 == k)
                for k, f in enumerate(picked)]
        retrieved = [RetrievedReference(r, f"r{r}", 50.0, np.zeros(3), 40, True) for r in refs]
        position = np.array([1.0, 0.0, z_of[picked[0]]])
        return {"fused": LocalizationResult("q", position, np.eye(3), "fused", "fused", retrieved,
                                            0.01, 0.9, 0.05, {})}

    return localize, calls


def one_by_one(localize):
    """A batch runner for :func:`localize_on_floors`: ``localize(i, exclude)`` per job, in order."""
    return lambda jobs: [localize(i, exclude) for i, exclude in jobs]


def test_session_offset_keeps_every_query_on_its_floor_in_a_repeated_building():
    floors = {0: 10, 1: 11, 2: 12}  # floor index → floor id; 1 and 2 look the same
    ref_floor = {fid * 10 + k: fid for fid in floors.values() for k in range(3)}
    obs, end = walked_survey(lambda t: 0.0)
    table = FloorTable.calibrate([PressureObservation(floors[o.floor], o.t, o.hpa) for o in obs])
    context = FloorContext({10: "L0", 11: "L1", 12: "L2", None: "-"}, dict(ref_floor), table)
    offset = -0.9  # the query phone's barometer
    truth = [0] * 4 + [1, 2] * 6
    readings = [(1013.0 - STEP_HPA * f + offset + 0.01 * (i % 3), end + 600 + 20 * i)
                for i, f in enumerate(truth)]
    solver, calls = _fake_solver(ref_floor, {11, 12}, {10: 1.5, 11: 5.3, 12: 9.1})
    done = localize_on_floors(len(truth), readings, one_by_one(lambda i, ex: solver(floors[truth[i]], ex)),
                              context, "fused")
    for (results, decision), f in zip(done, truth, strict=True):
        assert decision.offset_hpa == pytest.approx(offset, abs=0.05)
        assert decision.floor == f"L{f}"
        assert {ref_floor[r.id] for r in results["fused"].retrieved} == {floors[f]}
    assert any(d.status == "disagrees" and "images alone said" in d.note for _, d in done)
    # A query on L2 re-localized never had an L1 reference to choose from.
    for exclude in calls[len(truth):]:
        assert exclude & {r for r, fid in ref_floor.items() if fid == 11} or exclude & {
            r for r, fid in ref_floor.items() if fid == 12}


def test_without_enough_localized_queries_the_barometer_is_not_used():
    floors = {0: 10, 1: 11}
    ref_floor = {fid * 10 + k: fid for fid in floors.values() for k in range(3)}
    obs, end = walked_survey(lambda t: 0.0, floors=2)
    table = FloorTable.calibrate([PressureObservation(floors[o.floor], o.t, o.hpa) for o in obs])
    context = FloorContext({10: "L0", 11: "L1"}, dict(ref_floor), table)
    solver, _ = _fake_solver(ref_floor, {10, 11}, {10: 1.5, 11: 5.3})
    readings = [(1012.0, end), (None, None)]
    done = localize_on_floors(2, readings, one_by_one(lambda i, ex: solver(10, ex)), context, "fused")
    assert done[0][1].status == "not calibrated" and "barometer not used" in done[0][1].note
    assert done[1][1].status == "no barometer"


@pytest.fixture(scope="module")
def repeated_survey(tmp_path_factory):
    """Two identical floors (one texture seed), 4 points × 2 headings each, tiny images."""
    building = MultiFloorBuilding([FloorSpec("L1", 1, 5), FloorSpec("L2", 2, 5)],
                                  wall_texel_m=0.04, floor_texel_m=0.08)
    camera = paper_camera().scaled(192, 144)
    weather = Weather(1)
    rng = np.random.default_rng(3)
    barometer = VirtualBarometer.create(weather, rng)
    refs = survey_floors(building, rng, barometer=barometer, camera=camera, headings=(1, 5),
                         labels=("C02", "C03", "C04", "C05"))
    survey = create_survey(tmp_path_factory.mktemp("floors") / "tower.survey", floor="L1")
    add_floor_survey(survey, building, refs)
    localizer = SurveyLocalizer(survey, solver_params(survey, max_features=300))
    yield building, survey, barometer, refs, camera, localizer
    survey.close()


def test_pressure_table_comes_from_the_stored_reference_samples(repeated_survey):
    _, survey, _, _, _, localizer = repeated_survey
    table = localizer.floors.table
    assert table is not None and len(table.levels_hpa) == 2
    ids = {f["name"]: f["id"] for f in survey.floors()}
    step = table.levels_hpa[ids["L1"]] - table.levels_hpa[ids["L2"]]
    assert step == pytest.approx(STEP_HPA, abs=0.05)
    stored = survey.sensor_samples(capture_id=survey.captures("reference")[0].id, sensor="pressure")
    assert len(stored) == 10 and all(1000 < s.x < 1020 for s in stored)
    assert len(survey.captures("reference")) == 16 and len(survey.grid_points(ids["L2"])) == 17


def test_query_on_the_upper_repeated_floor_never_gets_lower_floor_references(repeated_survey):
    building, survey, barometer, refs, camera, localizer = repeated_survey
    ids = {f["name"]: f["id"] for f in survey.floors()}
    by_id = {c.id: c.floor_id for c in survey.captures("reference")}
    rng = np.random.default_rng(9)
    t = float(refs[-1].pressure_t[0]) + 60.0  # type: ignore[index]
    for index in (1, 0):  # the upper floor first
        local = building.building(index)
        q = make_queries(local, [(9.0, 0.2)], rng, headings=(1, 5), camera=camera)
        for vq in q:
            z = vq.true_C_w[2] + building.elevation_m(index)
            _, values = barometer.read(z, t, rng)
            query = Query("q", vq.image, None, vq.phone_R_wc, None, camera, float(np.median(values)), t)
            result = localizer.localize([query], barometer=BarometerSettings(offset_hpa=0.0))[0]
            floors = {by_id[r.id] for r in result.result.retrieved}
            assert floors <= {ids[building.floors[index].name]}, (index, floors)
            assert result.floor is not None and result.floor.barometer == (building.floors[index].name,)
            assert result.floor.to_json()["barometer_floors"] == [building.floors[index].name]
            no_baro = localizer.localize([Query("q", vq.image, None, vq.phone_R_wc, None, camera)])[0]
            assert no_baro.floor is not None and no_baro.floor.status == "no barometer"


def test_evaluate_with_pressure_gives_the_same_floors_serially_and_on_two_workers(repeated_survey):
    """The floor passes run as batches, so a Dask cluster gives the serial decisions and positions."""
    pytest.importorskip("distributed")
    from surveyor.workflows.distributed import cluster_options
    from surveyor.workflows.evaluate import evaluate_queries

    building, survey, barometer, refs, camera, localizer = repeated_survey
    rng = np.random.default_rng(11)
    t = float(refs[-1].pressure_t[0]) + 60.0  # type: ignore[index]
    queries = []
    for index in (1, 0):
        for vq in make_queries(building.building(index), [(9.0, 0.2)], rng, headings=(1, 5), camera=camera):
            z = vq.true_C_w[2] + building.elevation_m(index)
            _, values = barometer.read(z, t, rng)
            truth = vq.true_C_w + np.array([0.0, 0.0, building.elevation_m(index)])
            queries.append(Query(f"q{index}{len(queries)}", vq.image, truth, vq.phone_R_wc, None, camera,
                                 float(np.median(values)), t))
    serial = evaluate_queries(survey, queries, methods=("fused",), localizer=localizer)
    spread = evaluate_queries(survey, queries, methods=("fused",), localizer=localizer,
                              cluster=cluster_options(2, None))
    floors = [entry["floor"] for entry in serial.to_json()["per_query"]]
    assert all(f is not None and f["status"] != "no barometer" for f in floors)
    assert floors == [entry["floor"] for entry in spread.to_json()["per_query"]]
    for a, b in zip(serial.queries, spread.queries, strict=True):
        assert np.array_equal(a.result.position, b.result.position)


# --- phone formats ---------------------------------------------------------------------------------


def _attitude_logs(folder: Path, start_ns: int, n: int = 100) -> None:
    acc, mag = expected_phone_readings(look_rotation(0.3), 48.0 * np.array([0.5, 0.0, 0.866]))
    for name, (x, y, z) in (("Gravity.csv", acc), ("Magnetometer.csv", mag)):
        rows = [f"{start_ns + i * 20_000_000},{i * 0.02},{z},{y},{x}" for i in range(n)]
        (folder / name).write_text("time,seconds_elapsed,z,y,x\n" + "\n".join(rows) + "\n")


def test_sensor_logger_barometer_csv_gives_pressure_samples(tmp_path):
    start_ns = 1698501144401773000
    _attitude_logs(tmp_path, start_ns)
    (tmp_path / "Barometer.csv").write_text(
        "time,seconds_elapsed,relativeAltitude,pressure\n"
        f"{start_ns},0.0,0,1009.8270263671875\n"
        f"{start_ns + 500_000_000},0.5,0.0843,1009.81689453125\n"
        f"{start_ns + 1_000_000_000},1.0,0.1687,1009.8067626953125\n"
        f"{start_ns + 1_500_000_000},1.5,0.1687,not-a-number\n"
        f"{start_ns + 1_600_000_000},1.6,0.1687,100.98\n")  # kPa: no air pressure in hPa
    log = PhoneLogFile("file:x", tmp_path / "Magnetometer.csv")
    pressure = [s for s in log.samples(-math.inf) if s.sensor == "pressure"]
    assert [round(s.x, 3) for s in pressure] == [1009.827, 1009.817, 1009.807]
    assert pressure[0].t == pytest.approx(start_ns * 1e-9)
    assert log.pressure_at(start_ns * 1e-9 + 0.5) == pytest.approx(1009.8169, abs=1e-3)
    counts = log.rejects.counts()
    assert counts.get("implausible pressure") == 1 and counts.get("bad row", 0) >= 1


def test_sensor_logger_http_push_barometer_gives_pressure_samples(no_leaked_threads):
    """Sensor Logger pushes the same sensors as its CSV export, by lower-case name
    (``tszheichoi/awesome-sensor-logger`` PUSHING.md schema): ``barometer`` with ``values.pressure``
    in hPa (mbar) and ``relativeAltitude`` — the ``Barometer.csv`` columns."""
    import http.client
    import json

    from surveyor.devices.registry import open_device
    from tests.polling import poll

    source = open_device("phone", "sensorlogger:http://127.0.0.1:0")
    try:
        assert poll(lambda: source.port != 0 and "listening" in source.status.reason, 3.0)
        t0 = 1_698_501_144_401_773_000
        acc, mag = expected_phone_readings(look_rotation(0.3), 48.0 * np.array([0.5, 0.0, 0.866]))
        gravity, field = (dict(zip("xyz", map(float, v), strict=True)) for v in (acc, mag))
        payload = []
        for i in range(10):
            t = t0 + i * 100_000_000
            payload += [{"name": "gravity", "time": t, "values": gravity},
                        {"name": "magnetometer", "time": t, "values": field},
                        {"name": "barometer", "time": t,
                         "values": {"relativeAltitude": 0.01 * i, "pressure": 1009.8 - 0.001 * i}}]
        payload.append({"name": "barometer", "time": t0, "values": {"pressure": 100.98}})  # kPa
        payload.append({"name": "barometer", "time": t0, "values": {"relativeAltitude": 1.0}})
        body = json.dumps({"messageId": 1, "payload": payload}).encode()
        connection = http.client.HTTPConnection("127.0.0.1", source.port, timeout=3.0)
        connection.request("POST", "/data", body, {"Content-Type": "application/json"})
        assert connection.getresponse().status == 200
        connection.close()
        pressure = [s for s in source.samples(-math.inf) if s.sensor == "pressure"]
        assert [round(s.x, 3) for s in pressure] == [round(1009.8 - 0.001 * i, 3) for i in range(10)]
        assert source.pressure_at(pressure[4].t, window_s=0.15) == pytest.approx(1009.796)
        counts = source.rejects.counts()
        assert counts.get("implausible pressure") == 1 and counts.get("bad sample") == 1
    finally:
        source.close()


@pytest.mark.parametrize("text", [
    '"Time (s)","Pressure (hPa)"\n0.000000000E0,1.013251953E3\n1.001531250E-1,1.013249878E3\n'
    '2.003052500E-1,1.013246826E3\n',
    '"Time (s)";"Pressure (hPa)"\n0,000000000E0;1,013251953E3\n1,001531250E-1;1,013249878E3\n'
    '2,003052500E-1;1,013246826E3\n',
])
def test_phyphox_pressure_export_is_read_in_both_decimal_styles(tmp_path, text):
    from surveyor.devices.phone_logs import parse_csv, read_pressure

    series = read_pressure({"raw data.csv": parse_csv(text, "Raw Data.csv")})
    assert series.t == pytest.approx([0.0, 0.100153125, 0.20030525])
    assert series.hpa == pytest.approx([1013.251953, 1013.249878, 1013.246826])
    assert series.source == "Raw Data.csv"


def test_sensorstream_pressure_id_85():
    stamp, sensors = parse_sensorstream_line(
        "890.71558, 3, 0.076, 9.809, 0.565, 5, -21.660,-36.960,-28.140, 85, 1008.213")
    assert stamp == pytest.approx(890.71558) and sensors[85] == (1008.213,)


def test_query_pressure_from_a_barometer_log_at_the_photo_time(tmp_path):
    shot = dt.datetime(2026, 5, 6, 10, 11, 12, tzinfo=dt.timezone(dt.timedelta(hours=2)))
    exif = Image.Exif()
    exif.get_ifd(0x8769).update({0x9003: "2026:05:06 10:11:12", 0x9011: "+02:00"})
    photo = tmp_path / "q.jpg"
    Image.fromarray(np.zeros((24, 32, 3), np.uint8)).save(photo, "JPEG", exif=exif)
    log = tmp_path / "rec"
    log.mkdir()
    start = round((shot.timestamp() - 5) * 1e9)
    rows = [f"{start + i * 100_000_000},{i / 10},0,{1005.0 + 0.001 * i}" for i in range(100)]
    header = "time,seconds_elapsed,relativeAltitude,pressure\n"
    (log / "Barometer.csv").write_text(header + "\n".join(rows) + "\n")
    readings = pressures_from_phone_log([photo], log)
    hpa, when = readings["q.jpg"]
    assert when == pytest.approx(shot.timestamp()) and hpa == pytest.approx(1005.05, abs=0.002)
    late = tmp_path / "late"
    late.mkdir()
    (late / "Barometer.csv").write_text("time,seconds_elapsed,relativeAltitude,pressure\n" + rows[0] + "\n")
    with pytest.raises(UserInputError, match="no pressure at the photo's time"):
        pressures_from_phone_log([photo], late)
    empty = tmp_path / "none"
    empty.mkdir()
    _attitude_logs(empty, start)
    with pytest.raises(UserInputError, match="no barometer"):
        pressures_from_phone_log([photo], empty)


def test_virtual_phone_pressure_follows_height_and_stays_out_of_the_attitude_noise():
    from surveyor.devices.virtual import VirtualOperatorPose, VirtualPhoneSource
    from surveyor.sim.building import VirtualBuilding
    from surveyor.sim.world import make_phone

    building = VirtualBuilding(0, wall_texel_m=0.04, floor_texel_m=0.08)
    clock = [SURVEY_EPOCH_S]
    operator = VirtualOperatorPose(C_w=(2.0, 0.0, 1.0))
    baro = VirtualBarometer(Weather(0), offset_hpa=0.3)
    phone = VirtualPhoneSource("virtual:", operator, make_phone(building, np.random.default_rng(1)),
                               np.random.default_rng(2), clock=lambda: clock[0], barometer=baro)
    low = phone.pressure_at(clock[0] - 0.5)
    operator.set(C_w=(2.0, 0.0, 2.5))
    clock[0] += 3.0
    high = phone.pressure_at(clock[0] - 0.5)
    assert low - high == pytest.approx(1.5 * HPA_PER_M, abs=0.04)
    assert any(s.sensor == "pressure" for s in phone.samples(clock[0] - 1.0))
    phone.close()


def test_cli_localize_with_a_pressure_csv_reports_the_floor(repeated_survey, tmp_path, capsys):
    import json

    import cv2
    from helpers import run

    building, survey, barometer, refs, camera, _ = repeated_survey
    rng = np.random.default_rng(21)
    vq = make_queries(building.building(1), [(9.0, 0.2)], rng, headings=(1,), camera=camera)[0]
    cv2.imwrite(str(tmp_path / "q.png"), vq.image)
    t = float(refs[-1].pressure_t[0]) + 30.0  # type: ignore[index]
    _, values = barometer.read(vq.true_C_w[2] + building.elevation_m(1), t, rng)
    (tmp_path / "p.csv").write_text(f"image,pressure_hpa,time\nq.png,{np.median(values):.3f},{t}\n")
    code, out, err = run(capsys, "localize", "--db", survey.path, tmp_path / "q.png", "--pressure",
                         tmp_path / "p.csv", "--pressure-offset", "0", "--json", tmp_path / "out.json")
    assert code == 0, err
    floor = json.loads((tmp_path / "out.json").read_text())[0]["floor"]
    assert floor["barometer_floors"] == ["L2"] and floor["status"] == "restricted"
    assert "(restricted)" in out
    (tmp_path / "bad.csv").write_text("image,pressure_hpa\nq.png,101.3\n")  # kPa
    code, _, err = run(capsys, "localize", "--db", survey.path, tmp_path / "q.png", "--pressure",
                       tmp_path / "bad.csv")
    assert code == 2 and "outside 300" in err and len(err.strip().splitlines()) == 1


def test_phyphox_remote_access_polls_the_pressure_buffers():
    import json
    import time

    from polling import poll
    from test_devices_phone import FakePhyphox

    from surveyor.devices.base import DeviceState
    from surveyor.devices.registry import open_device

    class WithBarometer(FakePhyphox):
        """The experiment of resources/surveyor-barometer.phyphox: a pressure input as well."""

        def __init__(self) -> None:
            super().__init__()
            self.buffers["pressure"] = ("p_time", "pressure", "", "")

        def series(self, sensor: str) -> dict:
            if sensor != "pressure":
                return super().series(sensor)
            n = int((time.monotonic() - self.t0) * 10) if self.measuring else 0  # 10 Hz
            return {"p_time": [i / 10 for i in range(n)], "pressure": [1009.75 + 0.001 * i for i in range(n)]}

        def handle(self, path: str, query: dict) -> tuple[int, bytes]:
            if path != "/config":
                return super().handle(path, query)
            inputs = [{"source": s, "outputs": [{"x": n[1]}, {"y": n[2]}, {"z": n[3]}, {"t": n[0]}]}
                      for s, n in self.buffers.items() if s != "pressure"]
            inputs.append({"source": "pressure", "outputs": [{"x": "pressure"}, {"t": "p_time"}]})
            return 200, json.dumps({"title": "Surveyor attitude + barometer", "inputs": inputs}).encode()

    fake = WithBarometer()
    source = open_device("phone", f"phyphox:{fake.url}?poll_s=0.05")
    try:
        assert source.wait_for_state(DeviceState.READY, timeout_s=3.0), source.status
        assert poll(lambda: len([s for s in source.samples(-math.inf) if s.sensor == "pressure"]) >= 5)
        pressure = [s for s in source.samples(-math.inf) if s.sensor == "pressure"]
        assert len({s.t for s in pressure}) == len(pressure)  # none delivered twice
        assert all(1009.7 < s.x < 1010.0 for s in pressure)
        assert any("%7Cp_time" in r for r in fake.requests)  # later polls use the threshold
        assert 1009.7 < source.pressure_at(pressure[-1].t) < 1010.0
    finally:
        source.close()
        fake.close()
