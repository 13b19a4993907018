"""The project file under faults (issue 13 items 2, 3, 7, 11): races, full disks, permissions,
locks, kills. Each test runs the real command line as a subprocess (``benchmarks.hostile``)."""

from __future__ import annotations

import os
import shutil
import sqlite3
import subprocess
import sys
from pathlib import Path

import pytest

from benchmarks.hostile import (
    creation_race,
    is_clear_error,
    kill_loop,
    run_surveyor,
    start_worker,
    survey_with_captures,
    write_back_kill_loop,
    write_intrinsics,
    write_pose_csv,
)
from db import open_survey
from db.check import check_survey

needs_setpriv = pytest.mark.skipif(os.geteuid() == 0 and shutil.which("setpriv") is None,
                                   reason="running as root without setpriv: permissions are not enforced")


def names_in(path: Path) -> set[str]:
    with open_survey(path, readonly=True) as survey:
        assert check_survey(survey).ok, check_survey(survey).problems
        return survey.capture_names()


def side_files(folder: Path) -> list[str]:
    return sorted(p.name for p in folder.iterdir() if p.name.endswith(("-wal", "-shm", ".new", ".creating")))


@pytest.mark.slow
def test_two_processes_creating_one_new_file_never_lose_an_import(tmp_path):
    """Item 2: 20 runs of two creators (every fourth an import racing `db merge` into the new file)."""
    report = creation_race(tmp_path, runs=20, merge_every=4)
    assert report.runs == 20
    assert report.lost == []
    assert report.both_imported + report.one_refused == 20


def test_disk_full_at_the_write_back_says_so_and_keeps_the_survey(tmp_path):
    """Item 3: the file size limit hit while the import is written back into an existing file."""
    survey = tmp_path / "site.survey"
    before = set(survey_with_captures(survey, "old", 3))
    csv_path, new = write_pose_csv(tmp_path / "in", "big", 150, seed=4)
    size = survey.stat().st_size
    outcome = run_surveyor(["import", "csv", csv_path, "--intrinsics", write_intrinsics(tmp_path),
                            "--db", survey], cwd=tmp_path, file_size_limit=size + 400_000)
    assert is_clear_error(outcome), outcome.stderr
    assert outcome.returncode == 1  # ResourceError: the machine, not the input
    assert "disk full" in outcome.stderr
    # Never "truncated": the survey opens, passes db check and holds all it held, plus the import
    # (committed, its pages kept in the -wal until there is room).
    info = run_surveyor(["db", "check", survey], cwd=tmp_path)
    assert info.returncode == 0, info.stderr
    assert names_in(survey) in (before, before | set(new))


def test_disk_full_while_creating_leaves_nothing(tmp_path):
    csv_path, _ = write_pose_csv(tmp_path / "in", "big", 150, seed=5)
    target = tmp_path / "new.survey"
    outcome = run_surveyor(["import", "csv", csv_path, "--intrinsics", write_intrinsics(tmp_path),
                            "--db", target], cwd=tmp_path, file_size_limit=300_000)
    assert is_clear_error(outcome) and "disk full" in outcome.stderr, outcome.stderr
    assert not target.exists()
    assert side_files(tmp_path) == []


@needs_setpriv
def test_permissions_are_named_not_called_damage(tmp_path):
    """Item 7: a read-only folder and a read-only file each get their own message."""
    folder = tmp_path / "ro"
    folder.mkdir()
    survey = folder / "site.survey"
    survey_with_captures(survey, "p", 2)
    csv_path, _ = write_pose_csv(tmp_path / "in", "n", 2, seed=6)
    args = ["import", "csv", csv_path, "--intrinsics", write_intrinsics(tmp_path), "--db", survey]
    folder.chmod(0o555)
    try:
        outcome = run_surveyor(args, cwd=tmp_path, unprivileged=True)
        assert is_clear_error(outcome) and "folder" in outcome.stderr and "read-only" in outcome.stderr
        assert "damaged survey file" not in outcome.stderr
        # Reading still works and leaves nothing behind.
        reading = run_surveyor(["db", "info", survey], cwd=tmp_path, unprivileged=True)
        assert reading.returncode == 0, reading.stderr
    finally:
        folder.chmod(0o755)
    survey.chmod(0o444)
    outcome = run_surveyor(args, cwd=tmp_path, unprivileged=True)
    assert is_clear_error(outcome) and "read-only file" in outcome.stderr, outcome.stderr
    assert run_surveyor(["db", "check", survey], cwd=tmp_path, unprivileged=True).returncode == 0
    assert side_files(folder) == []


def test_a_held_lock_names_its_holder(tmp_path):
    survey = tmp_path / "site.survey"
    survey_with_captures(survey, "p", 2)
    holder = start_worker("hold", survey)
    try:
        assert holder.stdout.readline().strip() == "holding", holder.stderr.read()
        csv_path, _ = write_pose_csv(tmp_path / "in", "n", 2, seed=7)
        outcome = run_surveyor(["import", "csv", csv_path, "--intrinsics", write_intrinsics(tmp_path),
                                "--db", survey], cwd=tmp_path, env={"SURVEYOR_LOCK_WAIT_S": "0.5"})
    finally:
        holder.kill()
        holder.communicate()
    assert is_clear_error(outcome), outcome.stderr
    assert f"locked by PID {holder.pid}" in outcome.stderr and "not damaged" in outcome.stderr


def test_damage_is_still_called_damage(tmp_path):
    survey = tmp_path / "site.survey"
    survey_with_captures(survey, "p", 30)
    data = bytearray(survey.read_bytes())
    data[4096 * 3: 4096 * 3 + 64] = b"\xff" * 64  # a b-tree page header
    survey.write_bytes(bytes(data))
    outcome = run_surveyor(["db", "check", survey], cwd=tmp_path)
    assert is_clear_error(outcome) and "damaged" in outcome.stderr, outcome.stderr


def test_read_only_commands_leave_no_side_files_and_db_copy_is_one_file(tmp_path):
    """Item 11: info/check/export open read-only without -wal/-shm left; db copy holds everything."""
    survey = tmp_path / "site.survey"
    names = set(survey_with_captures(survey, "p", 4))
    for args in (["db", "info", survey], ["db", "check", survey], ["export", "csv", "--db", survey,
                                                                   tmp_path / "out"]):
        outcome = run_surveyor(args, cwd=tmp_path)
        assert outcome.returncode == 0, outcome.stderr
        assert side_files(tmp_path) == [], args
    info = run_surveyor(["db", "info", survey], cwd=tmp_path)
    assert "surveyor db copy" in info.stdout
    copy = tmp_path / "handed-on.survey"
    assert run_surveyor(["db", "copy", survey, copy], cwd=tmp_path).returncode == 0
    assert names_in(copy) == names
    again = run_surveyor(["db", "copy", survey, copy], cwd=tmp_path)
    assert is_clear_error(again) and "already exists" in again.stderr


def test_db_copy_takes_the_commits_a_killed_writer_left_in_the_wal(tmp_path):
    survey = tmp_path / "site.survey"
    survey_with_captures(survey, "p", 1)
    # A writer that dies with its last commits still in the -wal (no checkpoint ran).
    conn = sqlite3.connect(survey, isolation_level=None)
    conn.execute("PRAGMA wal_autocheckpoint = 0")
    conn.execute("INSERT INTO settings(key, value) VALUES ('late', '1')")
    assert Path(f"{survey}-wal").stat().st_size > 0
    copy = tmp_path / "copy.survey"
    assert run_surveyor(["db", "copy", survey, copy], cwd=tmp_path).returncode == 0
    conn.close()
    with open_survey(copy, readonly=True) as copied:
        assert copied.setting("late") == 1


def test_temporaries_of_dead_processes_are_removed_on_the_next_open(tmp_path):
    survey = tmp_path / "site.survey"
    survey_with_captures(survey, "p", 1)
    # 999999999 is above any kernel's pid_max: no process has it.
    stale = [tmp_path / ".site.survey.999999999.new", tmp_path / ".site.survey.999999999.new-wal"]
    for path in stale:
        path.write_bytes(b"x" * 1000)
    mine = tmp_path / f".site.survey.{os.getpid()}.new"  # a live process's is kept
    mine.write_bytes(b"x")
    csv_path, _ = write_pose_csv(tmp_path / "in", "n", 1, seed=8)
    outcome = run_surveyor(["import", "csv", csv_path, "--intrinsics", write_intrinsics(tmp_path),
                            "--db", survey], cwd=tmp_path)
    assert outcome.returncode == 0, outcome.stderr
    assert not any(p.exists() for p in stale) and mine.exists()


@pytest.mark.slow
def test_kill_loop_then_the_file_alone_is_whole(tmp_path):
    """Item 11's kill loop, short (benchmarks/hostile.py runs 50): every kind of writer killed; and
    kills INSIDE the write-back, with the file copied alone throughout it and right after the
    kill. The in-place write-back (SQLite's checkpoint) left such copies truncated in 2 to 5 of 6
    kills; the atomic one (db.writeback) never may: every copy opens, passes db check and holds
    every capture reported committed."""
    report = kill_loop(tmp_path / "loop", kills=10, seed=11)
    assert sum(report.kills.values()) == 10 and len(report.kills) == 5
    assert report.failures == []
    assert report.raw_copy_failures == []
    inside = write_back_kill_loop(tmp_path / "inside", kills=6, seed=2)
    assert inside.kills["write-back"] == 6 and inside.reported >= 12  # copies taken
    assert inside.failures == []
    assert inside.raw_copy_failures == []


def test_a_second_open_in_the_same_process_keeps_the_first_ones_locks(tmp_path):
    """The GUI opens a second Survey of its project for a background job: reading the header with
    plain file I/O closed a descriptor of the file, which drops every POSIX lock of the process on
    it, SQLite's too; the next process to close the file then took itself for the last one and
    deleted the -wal and -shm the GUI was still writing into."""
    survey = tmp_path / "site.survey"
    survey_with_captures(survey, "p", 2)
    with open_survey(survey) as first:
        with open_survey(survey, readonly=True) as second:
            assert len(second.captures()) == 2
        script = ("import sqlite3, sys; c = sqlite3.connect(sys.argv[1]); "
                  "c.execute('SELECT count(*) FROM captures').fetchone(); c.close()")
        other = subprocess.run([sys.executable, "-c", script, str(survey)], capture_output=True, text=True)
        assert other.returncode == 0, other.stderr
        assert Path(f"{survey}-shm").exists() and Path(f"{survey}-wal").exists()
        assert len(first.captures()) == 2


def test_the_write_back_replaces_the_file_only_when_alone_and_keeps_its_mode(tmp_path):
    survey = tmp_path / "site.survey"
    survey_with_captures(survey, "p", 1)
    survey.chmod(0o640)
    before = survey.stat().st_ino
    with open_survey(survey) as writer:
        writer.set_setting("a", 1)
        assert survey.stat().st_ino != before  # replaced, not changed in place
        assert Path(f"{survey}-wal").stat().st_size == 0
        # Another process reading it: the commit stays in the -wal, the file is left alone.
        script = ("import sqlite3, sys, time; c = sqlite3.connect(sys.argv[1]); "
                  "c.execute('SELECT count(*) FROM captures').fetchone(); print('reading', flush=True); "
                  "sys.stdin.readline()")
        reader = subprocess.Popen([sys.executable, "-c", script, str(survey)], stdin=subprocess.PIPE,
                                  stdout=subprocess.PIPE, text=True)
        assert reader.stdout is not None and reader.stdout.readline().strip() == "reading"
        held = survey.stat().st_ino
        writer.set_setting("b", 2)
        assert survey.stat().st_ino == held and Path(f"{survey}-wal").stat().st_size > 0
        reader.communicate("\n")
        writer.set_setting("c", 3)  # alone again: written back
        assert survey.stat().st_ino != held
    assert oct(survey.stat().st_mode & 0o777) == oct(0o640)
    assert side_files(tmp_path) == []
    copy = tmp_path / "alone.survey"
    shutil.copyfile(survey, copy)
    with open_survey(copy, readonly=True) as copied:
        assert [copied.setting(k) for k in "abc"] == [1, 2, 3]
