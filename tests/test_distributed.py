"""Batch work on a real Dask LocalCluster: the same numbers as the serial run, bit for bit.

The leave-one-out check (with the reference features extracted on the workers, on a survey
whose cache is cold) and ``surveyor evaluate --queries --workers 2`` are run twice, serially and
on a cluster, and every method's position, attitude, retrieved references and failure reasons
are compared exactly. Then: cancelling stops the futures; no Dask, a bad or unreachable
scheduler are one line and exit 2.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import sys
import threading

import cv2
import numpy as np
import pytest
from helpers import run
from polling import poll

from db import create_survey, open_survey
from surveyor.geometry.camera import paper_camera
from surveyor.geometry.pipeline import LocalizationResult
from surveyor.progress import Cancelled, Progress
from surveyor.sim.building import VirtualBuilding
from surveyor.sim.world import capture_references, make_queries
from surveyor.survey.plan import GridPoint
from surveyor.workflows import distributed
from surveyor.workflows.distributed import ClusterOptions, cluster_options
from surveyor.workflows.localizability import check_localizability

pytest.importorskip("distributed")  # the `test` extra installs it: CI runs these for real

METHODS = ("fused", "tds", "centroid")
TIMINGS = ("timings_ms", "ms_per_query", "mean_ms", "ms")
SETTINGS = {"features": "orb", "retrieval_features": "orb", "max_features": 500,
            # a retrieval index even for 12 references, so its broadcast (as bytes) is tested too
            "index_min_references": 8}


@pytest.fixture(scope="module")
def survey_file(tmp_path_factory):
    """3 grid points × 4 headings of the virtual hall at 304×228, ORB, plus two query images."""
    root = tmp_path_factory.mktemp("distributed")
    building = VirtualBuilding(0, wall_texel_m=0.02, floor_texel_m=0.04)
    camera = paper_camera().scaled(304, 228)
    rng = np.random.default_rng(0)
    points = tuple(VirtualBuilding.dense_block()[:3])
    refs = capture_references(building, points, rng=rng, headings=(1, 3, 5, 7), camera=camera)
    path = root / "d.survey"
    from surveyor.workflows.virtual import add_virtual_captures

    with create_survey(path, site="hall", floor="ground") as survey:
        add_virtual_captures(survey, refs)
        survey.set_setting("localizer", SETTINGS)
    off_grid = [GridPoint("q0", points[0].x + 0.3, points[0].y + 0.2),
                GridPoint("q1", points[1].x - 0.2, points[1].y + 0.3)]
    rows = []
    for p, h in zip(off_grid, (1, 5), strict=True):
        q = make_queries(building, [p], rng, headings=(h,), camera=camera)[0]
        cv2.imwrite(str(root / f"{q.label}.png"), q.image)
        rows.append([f"{q.label}.png", *q.true_C_w])
    with open(root / "truth.csv", "w", newline="") as handle:
        csv.writer(handle).writerows([["image", "x", "y", "z"], *rows])
    return path


def _copy(path, tmp_path, name):
    copy = tmp_path / name
    shutil.copy(path, copy)
    return copy


def _same(a: LocalizationResult, b: LocalizationResult) -> None:
    """Exactly the same result (timings aside)."""
    for name in ("position", "R_wc"):
        x, y = getattr(a, name), getattr(b, name)
        assert (x is None) == (y is None), name
        if x is not None:
            assert np.array_equal(x, y), (name, x, y)  # bit for bit, not approximately
    assert (a.method_used, a.error, a.note) == (b.method_used, b.error, b.note)
    assert [(r.id, r.name) for r in a.retrieved] == [(r.id, r.name) for r in b.retrieved]
    for name in ("residual_m", "quality", "uncertainty_m"):
        x, y = getattr(a, name), getattr(b, name)
        assert x == y or (math.isnan(x) and math.isnan(y)), name


def _features(path):
    with open_survey(path, readonly=True) as survey:
        return {cid: blob for cid, blob in survey.features_for("orb:500:spread").items()}


def test_leave_one_out_on_two_worker_processes_is_the_serial_run(survey_file, tmp_path):
    serial_file = _copy(survey_file, tmp_path, "s.survey")
    cluster_file = _copy(survey_file, tmp_path, "c.survey")
    with open_survey(serial_file) as survey:
        serial = check_localizability(survey, methods=METHODS)
    messages: list[str] = []
    with open_survey(cluster_file) as survey:
        spread = check_localizability(survey, methods=METHODS, cluster=ClusterOptions(2),
                                      progress=Progress(lambda f, m: messages.append(m)))
    # cold caches: every feature set was extracted (here serially, there on the workers) and stored
    assert serial.extracted == spread.extracted == 12 and spread.cached == 0
    assert any("extracting the features of 12 references on 2 workers" in m for m in messages)
    assert any("localizing on 2 workers" in m for m in messages)
    assert _features(serial_file) == _features(cluster_file)  # the same bytes in the file
    a, b = serial.report, spread.report
    assert [e.name for e in a.entries] == [e.name for e in b.entries]  # the same order
    assert a.methods == b.methods == list(METHODS)
    for x, y in zip(a.entries, b.entries, strict=True):
        assert np.array_equal(x.truth, y.truth)
        for method in METHODS:
            _same(x.results[method], y.results[method])
    assert a.summary("fused").n == 12 and a.summary("fused").failures < 12  # a real check, not all failures
    assert _without_timings(a.to_json()) == _without_timings(b.to_json())


def _without_timings(data):
    if isinstance(data, dict):
        return {k: _without_timings(v) for k, v in data.items() if k not in TIMINGS}
    if isinstance(data, list):
        return [_without_timings(v) for v in data]
    return data


def test_evaluate_queries_with_workers_writes_the_serial_json(survey_file, tmp_path, capsys):
    path = _copy(survey_file, tmp_path, "e.survey")
    truth = survey_file.parent / "truth.csv"
    code, _, err = run(capsys, "evaluate", "--db", path, "--queries", truth,
                       "--json", tmp_path / "serial.json")
    assert code == 0, err
    code, out, err = run(capsys, "evaluate", "--db", path, "--queries", truth, "--workers", "2",
                         "--json", tmp_path / "cluster.json")
    assert code == 0, err
    assert "reference features: 12 cached, 0 extracted" in out
    serial = json.loads((tmp_path / "serial.json").read_text())
    spread = json.loads((tmp_path / "cluster.json").read_text())
    assert len(serial["per_query"]) == 2
    assert _without_timings(serial) == _without_timings(spread)  # float repr round-trips exactly


def test_cancel_stops_the_cluster_run(survey_file, tmp_path):
    progress = Progress()
    seen: list[str] = []

    def cancel_once_localizing(fraction: float, message: str) -> None:
        seen.append(message)
        if "localizing on" in message:
            progress.cancel()

    progress = Progress(cancel_once_localizing)
    path = _copy(survey_file, tmp_path, "x.survey")
    before = set(threading.enumerate())
    with open_survey(path) as survey, pytest.raises(Cancelled):
        check_localizability(survey, methods=("fused",), progress=progress,
                             cluster=ClusterOptions(2, processes=False))
    assert not any("localized 12 references" in m for m in seen)

    def left() -> list[threading.Thread]:  # Dask's one process-wide offload pool may stay
        return [t for t in threading.enumerate()
                if t not in before and t.is_alive() and not t.name.startswith("Dask-Offload")]

    assert poll(lambda: not left(), 5.0), left()  # the client, the cluster and its workers are closed


def test_serial_options_import_no_dask():
    assert cluster_options(None, None) is None and cluster_options(1, None) is None
    assert cluster_options(2, None) == ClusterOptions(2)


def test_without_dask_the_cli_says_so_in_one_line(survey_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setitem(sys.modules, "distributed", None)  # `import distributed` raises ImportError
    code, out, err = run(capsys, "evaluate", "--db", survey_file, "--leave-one-out", "--workers", "2")
    assert code == 2 and out == ""
    assert err.count("\n") == 1 and "need Dask" in err and "surveyor[cluster]" in err
    code, out, err = run(capsys, "coverage", "--db", survey_file, "--scheduler", "tcp://127.0.0.1:8786")
    assert code == 2 and out == "" and err.count("\n") == 1 and "need Dask" in err


def test_unreachable_scheduler_is_one_line_and_exit_2(survey_file, tmp_path, capsys, monkeypatch):
    monkeypatch.setattr(distributed, "DEFAULT_TIMEOUT_S", 1.0)
    path = _copy(survey_file, tmp_path, "u.survey")
    code, _, err = run(capsys, "evaluate", "--db", path, "--leave-one-out", "--scheduler", "tcp://127.0.0.1:9")
    assert code == 2 and "cannot reach the Dask scheduler at tcp://127.0.0.1:9 within 1 s" in err
    assert err.count("\n") == 1
    code, _, err = run(capsys, "evaluate", "--db", path, "--leave-one-out", "--scheduler", "127.0.0.1:8786")
    assert code == 2 and "not a scheduler address like tcp://HOST:8786" in err
    code, _, err = run(capsys, "evaluate", "--db", path, "--leave-one-out", "--workers", "2",
                       "--scheduler", "tcp://127.0.0.1:9")
    assert code == 2 and "not allowed with argument" in err


def test_local_workers_start_lean_and_deaf_to_ctrl_c():
    """The workers import the solver, not the project file (cluster_tasks, not db), and ignore
    SIGINT (Ctrl+C reaches the whole process group; this process cancels and closes them)."""
    import signal

    with distributed.open_cluster(ClusterOptions(2)) as cluster:
        assert cluster is not None
        assert signal.getsignal(signal.SIGINT) is signal.default_int_handler  # restored here
        client = cluster.client  # waits for the workers
        found = client.run(eval, "sorted(m for m in ('db', 'sqlite3', 'surveyor.workflows.localize', "
                                 "'surveyor.geometry.pipeline') if m in __import__('sys').modules)")
        assert list(found.values()) == [["surveyor.geometry.pipeline"]] * 2, found
        handlers = client.run(signal.getsignal, signal.SIGINT)
        assert list(handlers.values()) == [signal.SIG_IGN] * 2


def test_cancel_while_the_local_cluster_starts():
    progress = Progress()
    before = set(threading.enumerate())
    with distributed.open_cluster(ClusterOptions(2, processes=False), progress) as cluster:
        assert cluster is not None
        progress.cancel()
        with pytest.raises(Cancelled):
            cluster.client  # noqa: B018  (the first use waits for the start, checking for cancel)

    def left() -> list[threading.Thread]:
        return [t for t in threading.enumerate()
                if t not in before and t.is_alive() and not t.name.startswith("Dask-Offload")]

    assert poll(lambda: not left(), 5.0), left()


def test_chunk_plan_keeps_item_order_blocks_and_small_tails():
    plan = distributed._chunk_plan(96, 8, 2)
    assert [i for part, _ in plan for i in part] == list(range(96))  # results reassemble in order
    assert [b for _, b in plan] == sorted(b for _, b in plan)  # one contiguous block per worker
    assert [len(p) for p, b in plan if b == 0] == [8, 8, 8, 8, 8, 4, 2, 1, 1]  # the tail halves
    order = distributed._block_order([b for _, b in plan])
    assert sorted(order) == list(range(len(plan))) and [plan[i][1] for i in order[:4]] == [0, 1, 0, 1]


def test_a_second_pass_with_the_same_localizer_reuses_the_broadcast():
    """The references go to the workers once per localizer: a second call (an evaluation's second
    floor pass) gets the same payload, so the workers keep their Localizers and structures; another
    localizer is sent anew."""
    from surveyor.geometry.attitude import look_rotation
    from surveyor.geometry.features import extract_features
    from surveyor.geometry.pipeline import Localizer, LocalizerParams, ReferenceView

    rng = np.random.default_rng(0)
    image = cv2.GaussianBlur(cv2.resize(rng.integers(0, 256, (30, 40), dtype=np.uint8), (320, 240),
                                        interpolation=cv2.INTER_NEAREST), (3, 3), 0)
    views = [ReferenceView(i, f"r{i}", paper_camera(), look_rotation(0.0), np.array([i, 0.0, 1.5]),
                           {"orb": extract_features(image, "orb", 200)}) for i in range(2)]
    params = LocalizerParams(k=1, features="orb", retrieval_features="orb")
    first, other = Localizer(views, params), Localizer(views, params)
    with distributed.open_cluster(ClusterOptions(2, processes=False)) as cluster:
        assert cluster is not None
        sent = cluster.broadcast(first)
        assert cluster.broadcast(first) is sent
        assert cluster.broadcast(other) is not sent
        assert cluster.broadcast(other) is cluster.broadcast(other)
