"""A capture is one transaction, survives SIGKILL at any moment, and two processes share the file.

This file is also the worker script the tests start (``python test_db_atomic.py ROLE FILE …``).
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

SAMPLES_PER_CAPTURE = 200
ROOT = Path(__file__).resolve().parents[1]


def _capture(survey, name: str, camera_id: int, rng: np.random.Generator):
    import cv2

    from db import NewCapture, SensorSample
    from surveyor.geometry.attitude import look_rotation

    # Noise compresses badly: ~60 KB per image, so a capture spans many pages and a kill
    # regularly lands inside one.
    image = cv2.imencode(".jpg", (rng.random((240, 320)) * 255).astype(np.uint8))[1].tobytes()
    samples = [SensorSample("accelerometer" if i % 2 else "magnetometer", i * 0.01, *rng.normal(size=3))
               for i in range(SAMPLES_PER_CAPTURE)]
    return NewCapture(name=name, image=image, camera_id=camera_id, position=rng.normal(size=3),
                      rotation_wc=look_rotation(float(rng.uniform(-3, 3))), sensor_samples=samples,
                      features={"orb": rng.bytes(5000), "sift": rng.bytes(3000)})


def writer(path: str, prefix: str, count: int, seed: int) -> None:
    """Add ``count`` captures, printing each name only after its commit returned."""
    from db import open_survey

    rng = np.random.default_rng(seed)
    with open_survey(path) as survey:
        camera_id = survey.cameras()[0].id
        print("ready", flush=True)
        for i in range(count):
            name = f"{prefix}_{i:04d}.jpg"
            survey.add_capture(_capture(survey, name, camera_id, rng))
            print(name, flush=True)


def holder(path: str, name: str) -> None:
    """Write a capture inside an open transaction, say so, and wait there to be killed."""
    from db import open_survey

    with open_survey(path) as survey, survey.transaction():
        survey.add_capture(_capture(survey, name, survey.cameras()[0].id, np.random.default_rng(1)))
        print("inside", flush=True)
        time.sleep(60)


def reader(path: str, count: int, seed: int) -> None:
    """The background worker: read captures and features, write result runs."""
    from db import ResultRow, open_survey

    rng = np.random.default_rng(seed)
    with open_survey(path) as survey:
        print("ready", flush=True)
        for i in range(count):
            captures = survey.captures()
            for capture in captures[-3:]:
                assert survey.features(capture.id, "orb") is not None
                survey.image_bytes(capture.id)
            results = [ResultRow(query=c.name, method="tds", estimate=c.position + rng.normal(0, 0.1, 3),
                                 truth=c.position, capture_id=c.id) for c in captures[-5:]]
            survey.add_run("evaluate", {"i": i}, results)
        print("done", flush=True)


def _start(*args: str) -> subprocess.Popen:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.Popen([sys.executable, __file__, *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)


def _new_survey(path: Path) -> None:
    from db import create_survey
    from surveyor.geometry.camera import paper_camera

    with create_survey(path) as survey:
        survey.add_camera(paper_camera(), name="cam")


def test_sigkill_during_capture_loop_loses_no_committed_capture_and_leaves_no_half(tmp_path):
    from db import open_survey
    from db.check import check_survey

    path = tmp_path / "kill.survey"
    _new_survey(path)
    rng = np.random.default_rng(7)
    committed: set[str] = set()
    kills = 10
    for round_ in range(kills):
        process = _start("writer", str(path), f"r{round_}", "1000", str(round_))
        assert process.stdout.readline().strip() == "ready", process.stderr.read()
        # Kill after a random number of commits (0…5) plus a random delay: at a random point of
        # the next capture (encoding, inside the transaction, or committing).
        for _ in range(int(rng.integers(0, 6))):
            committed.add(process.stdout.readline().strip())
        time.sleep(float(rng.uniform(0.0, 0.03)))
        process.send_signal(signal.SIGKILL)
        process.wait()
        process.stdout.close()
        process.stderr.close()

        with open_survey(path) as survey:
            integrity = survey.conn.execute("PRAGMA integrity_check").fetchall()
            assert integrity == [("ok",)]
            report = check_survey(survey)
            assert report.ok, report.problems
            names = survey.capture_names()
            assert committed <= names, committed - names
            for capture in survey.captures():
                # Every capture present is whole: samples and both feature sets.
                assert len(survey.sensor_samples(capture_id=capture.id)) == SAMPLES_PER_CAPTURE
                assert survey.features(capture.id, "orb") is not None
                assert survey.features(capture.id, "sift") is not None
            orphans = survey.conn.execute(
                "SELECT count(*) FROM sensor_samples WHERE capture_id IS NULL").fetchone()[0]
            assert orphans == 0
            images = survey.conn.execute("SELECT count(*) FROM images").fetchone()[0]
            assert images == len(names)
    assert len(committed) > 0


def test_sigkill_inside_the_capture_transaction_leaves_no_trace(tmp_path):
    from db import open_survey
    from db.check import check_survey

    path = tmp_path / "hold.survey"
    _new_survey(path)
    process = _start("holder", str(path), "half.jpg")
    assert process.stdout.readline().strip() == "inside", process.stderr.read()
    process.send_signal(signal.SIGKILL)
    process.wait()
    process.stdout.close()
    process.stderr.close()
    with open_survey(path) as survey:
        assert check_survey(survey).ok
        assert survey.captures() == []
        counts = survey.counts()
        assert counts["images"] == counts["sensor_samples"] == counts["features"] == 0


def test_two_processes_write_and_read_without_database_locked(tmp_path):
    from db import open_survey

    path = tmp_path / "busy.survey"
    _new_survey(path)
    gui = _start("writer", str(path), "gui", "60", "1")
    worker = _start("reader", str(path), "60", "2")
    _gui_out, gui_err = gui.communicate(timeout=120)
    worker_out, worker_err = worker.communicate(timeout=120)
    assert gui.returncode == 0, gui_err
    assert worker.returncode == 0, worker_err
    assert "locked" not in gui_err + worker_err
    assert worker_out.split()[-1] == "done"
    with open_survey(path) as survey:
        assert len(survey.captures()) == 60
        assert len(survey.runs("evaluate")) == 60


if __name__ == "__main__":
    role, *rest = sys.argv[1:]
    if role == "writer":
        writer(rest[0], rest[1], int(rest[2]), int(rest[3]))
    elif role == "holder":
        holder(rest[0], rest[1])
    else:
        reader(rest[0], int(rest[1]), int(rest[2]))
