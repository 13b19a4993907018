"""The hostile-input and fault audit of the command line (issue 13), as a repeatable script.

    python -m benchmarks.hostile                 # the audit (≥ 300 attempts), the kill loop (50
                                                 #   SIGKILLs) and the creation race (20 runs)
    python -m benchmarks.hostile --quick         # a short run of each part
    python -m benchmarks.hostile --only audit    # one part: audit | kill | race

Every attempt runs ``surveyor …`` as a subprocess in a fresh temporary folder and is classified:

- ``accepted``: exit 0 where success is a correct answer (a harmless odd name, say);
- ``clear error``: a non-zero exit with exactly one ``surveyor: error: …`` line on stderr;
- ``silently accepted``: exit 0 for a value that can only be wrong (NaN, a header claiming 3600 MP);
- ``traceback``: a Python traceback (or any other stderr noise: library warnings, usage blocks);
- ``data lost``: a survey that held data before holds less after (or a reported import is missing);
- ``corrupt``: a survey file that no longer opens or fails ``db check`` afterwards;
- ``outside``: a file written or changed outside the folder the command was told to write into.

All but the first two must be zero. The kill loop SIGKILLs imports, merges, capture commits and
``db upgrade`` at random moments, then copies the ``.survey`` file alone and checks the copy
opens, passes ``db check`` and holds every capture reported committed. The worker processes the
CI tests start are this module too (``python -m benchmarks.hostile worker …``).
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import os
import random
import shutil
import signal
import sqlite3
import subprocess
import sys
import tempfile
import time
from collections import Counter
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np

ROOT = Path(__file__).resolve().parents[1]


# -- workspaces -----------------------------------------------------------------------------------
def jpeg(seed: int, size: tuple[int, int] = (48, 64)) -> bytes:
    """A small noise image, JPEG-encoded, different for every seed."""
    rng = np.random.default_rng(seed)
    return cv2.imencode(".jpg", (rng.random(size) * 255).astype(np.uint8))[1].tobytes()


def write_intrinsics(folder: Path, size: tuple[int, int] = (48, 64)) -> Path:
    path = folder / "cam.json"
    path.write_text(
        json.dumps(
            {
                "image_size": [size[1], size[0]],
                "fx": 50.0,
                "fy": 50.0,
                "cx": 32.0,
                "cy": 24.0,
                "dist": [0.0, 0.0, 0.0, 0.0, 0.0],
            }
        )
    )
    return path


def write_pose_csv(folder: Path, prefix: str, n: int, seed: int = 0) -> tuple[Path, list[str]]:
    """``n`` images ``PREFIX_000.jpg…`` and ``PREFIX.csv`` (image,x,y,z,roll,pitch,yaw) in ``folder``."""
    folder.mkdir(parents=True, exist_ok=True)
    names, rows = [], ["image,x,y,z,roll,pitch,yaw"]
    for i in range(n):
        name = f"{prefix}_{i:03d}.jpg"
        (folder / name).write_bytes(jpeg(seed * 1000 + i))
        rows.append(f"{name},{0.1 * i:.3f},1.0,1.5,0,0,{(17 * i) % 360}")
        names.append(name)
    csv_path = folder / f"{prefix}.csv"
    csv_path.write_text("\n".join(rows) + "\n")
    return csv_path, names


def survey_with_captures(path: Path, prefix: str, n: int, seed: int = 0) -> list[str]:
    """A survey file with one camera and ``n`` reference captures; returns their names."""
    from db import NewCapture, create_survey
    from surveyor.geometry.attitude import look_rotation
    from surveyor.geometry.camera import CameraModel

    names = [f"{prefix}_{i:03d}.jpg" for i in range(n)]
    with create_survey(path) as survey:
        cam = survey.add_camera(CameraModel(64, 48, 50, 50, 32, 24, (0, 0, 0, 0, 0)), name="cam")
        with survey.transaction():
            for i, name in enumerate(names):
                survey.add_capture(
                    NewCapture(
                        name=name,
                        image=jpeg(seed * 1000 + i),
                        camera_id=cam,
                        position=[0.1 * i, 1.0, 1.5],
                        rotation_wc=look_rotation(0.3 * i),
                    )
                )
    return names


def survey_at_old_version(path: Path, version: int, n: int) -> list[str]:
    """A survey as an older Surveyor (schema ``version`` ≥ 1, < 4) wrote it, with ``n`` captures."""
    import db.schema as schema
    from surveyor.geometry.attitude import look_rotation

    conn = sqlite3.connect(path, isolation_level=None)
    conn.execute("PRAGMA journal_mode = WAL")
    schema.migrate(conn, 0, to_version=version, program_version="0.0.old")
    conn.execute("INSERT INTO sites(name) VALUES ('old site')")
    conn.execute("INSERT INTO floors(site_id, name) VALUES (1, 'old floor')")
    conn.execute(
        "INSERT INTO cameras(name, model, width, height, fx, fy, cx, cy, dist) "
        "VALUES ('cam', 'OPENCV', 64, 48, 50, 50, 32, 24, '[0,0,0,0,0]')"
    )
    names = []
    conn.execute("BEGIN")
    for i in range(n):
        data = jpeg(7000 + i, (240, 320))
        image_id = conn.execute(
            "INSERT INTO images(sha256, format, width, height, size_bytes, data) VALUES (?, 'jpeg', 320, "
            "240, ?, ?)",
            (hashlib.sha256(data).hexdigest(), len(data), data),
        ).lastrowid
        names.append(f"old_{i:03d}.jpg")
        conn.execute(
            "INSERT INTO captures(name, role, floor_id, camera_id, image_id, x, y, z, rotation_wc, "
            "captured_at) VALUES (?, 'reference', 1, 1, ?, 1.0, 2.0, 1.5, ?, 'then')",
            (names[-1], image_id, json.dumps(look_rotation(0.1 * i).tolist())),
        )
    conn.execute("COMMIT")
    conn.close()
    return names


# -- running the command line ---------------------------------------------------------------------
@dataclass
class Outcome:
    """What one command did."""

    args: list[str]
    returncode: int
    stdout: str
    stderr: str


def _env(extra: dict[str, str] | None = None) -> dict[str, str]:
    env = {
        **os.environ,
        "PYTHONPATH": os.pathsep.join(p for p in (str(ROOT), os.environ.get("PYTHONPATH")) if p),
        "QT_QPA_PLATFORM": "offscreen",
        "SURVEYOR_LOCK_WAIT_S": "2",
        "PYTHONDONTWRITEBYTECODE": "1",
    }
    return {**env, **(extra or {})}


UNPRIVILEGED = [
    "setpriv",
    "--bounding-set=-dac_override,-dac_read_search",
    "--inh-caps=-dac_override,-dac_read_search",
]


def surveyor_command(args: Sequence[str | os.PathLike], *, unprivileged: bool = False) -> list[str]:
    """``python -m surveyor ARGS``; ``unprivileged`` drops root's permission override (setpriv), so
    file permissions apply as they do for a normal user."""
    prefix = UNPRIVILEGED if unprivileged and os.geteuid() == 0 else []
    return [*prefix, sys.executable, "-m", "surveyor", *map(str, args)]


def run_surveyor(
    args: Sequence[str | os.PathLike],
    *,
    cwd: Path,
    timeout: float = 120,
    unprivileged: bool = False,
    file_size_limit: int | None = None,
    env: dict[str, str] | None = None,
    stdin: str | None = None,
) -> Outcome:
    """Run ``surveyor ARGS`` in ``cwd`` and collect what it printed."""

    def limit() -> None:
        if file_size_limit is not None:
            import resource

            resource.setrlimit(resource.RLIMIT_FSIZE, (file_size_limit, file_size_limit))

    command = surveyor_command(args, unprivileged=unprivileged)
    try:
        done = subprocess.run(
            command,
            cwd=cwd,
            env=_env(env),
            capture_output=True,
            text=True,
            timeout=timeout,
            preexec_fn=limit if file_size_limit else None,
            input=stdin,
            errors="replace",
        )
    except subprocess.TimeoutExpired as expired:
        return Outcome(
            list(map(str, args)),
            -9,
            str(expired.stdout or ""),
            f"TIMEOUT after {timeout} s\n{expired.stderr or ''}",
        )
    return Outcome(list(map(str, args)), done.returncode, done.stdout, done.stderr)


def is_clear_error(outcome: Outcome) -> bool:
    """A non-zero exit with exactly one ``surveyor: error: …`` line on stderr (nothing else)."""
    lines = [line for line in outcome.stderr.splitlines() if line.strip()]
    return outcome.returncode in (1, 2) and len(lines) == 1 and lines[0].startswith("surveyor: error: ")


def is_quiet_success(outcome: Outcome) -> bool:
    return outcome.returncode == 0 and not outcome.stderr.strip()


# -- the worker processes -------------------------------------------------------------------------
def _worker(argv: list[str]) -> int:
    """``worker capture DB PREFIX COUNT SEED``: commit captures, printing each name after its commit.
    ``worker hold DB``: take the write lock, say ``holding`` and wait to be killed.
    ``worker blob DB KEY MB``: commit one ``MB`` MiB cache entry, say ``committed``, write it back
    into the file (:meth:`db.core.SurveyBase.write_back`), then say ``done SECONDS`` (of the
    write-back)."""
    from db import NewCapture, open_survey
    from surveyor.geometry.attitude import look_rotation

    role, path, *rest = argv
    with open_survey(path) as survey:
        if role == "blob":
            data = random.Random(rest[0]).randbytes(int(float(rest[1]) * 2**20))
            survey.write_back = lambda **_: False  # type: ignore[method-assign]  # not yet
            survey.put_cache(rest[0], data)
            del survey.write_back
            print("committed", flush=True)
            started = time.perf_counter()
            survey.write_back()
            print(f"done {time.perf_counter() - started:.4f}", flush=True)
            return 0
        if role == "hold":
            with survey.transaction():
                print("holding", flush=True)
                time.sleep(600)
            return 0
        prefix, count, seed = rest[0], int(rest[1]), int(rest[2])
        camera_id = survey.cameras()[0].id
        rng = np.random.default_rng(seed)
        print("ready", flush=True)
        for i in range(count):
            name = f"{prefix}_{i:04d}.jpg"
            image = cv2.imencode(".jpg", (rng.random((240, 320)) * 255).astype(np.uint8))[1].tobytes()
            survey.add_capture(
                NewCapture(
                    name=name,
                    image=image,
                    camera_id=camera_id,
                    position=rng.normal(size=3),
                    rotation_wc=look_rotation(float(rng.uniform(-3, 3))),
                    features={"orb": rng.bytes(4000)},
                )
            )
            print(name, flush=True)
    return 0


def start_worker(*args: str | os.PathLike) -> subprocess.Popen:
    return subprocess.Popen(
        [sys.executable, "-m", "benchmarks.hostile", "worker", *map(str, args)],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env=_env(),
        cwd=ROOT,
    )


def start_surveyor(args: Sequence[str | os.PathLike], cwd: Path) -> subprocess.Popen:
    return subprocess.Popen(
        surveyor_command(args), stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=_env(), cwd=cwd
    )


# -- the kill loop --------------------------------------------------------------------------------
@dataclass
class KillReport:
    """Results of the kill loop: every kill, and the failures (each one line)."""

    kills: Counter = field(default_factory=Counter)
    reported: int = 0
    failures: list[str] = field(default_factory=list)
    raw_copy_failures: list[str] = field(default_factory=list)


def _captures_of(path: Path) -> set[str] | str:
    """Capture names of a survey file that opens (upgrading an older one, as any command does) and
    passes ``db check``, or why it does not."""
    from db import open_survey
    from db.check import check_survey
    from surveyor.errors import UserInputError

    try:
        with open_survey(path) as survey:
            report = check_survey(survey)
            if not report.ok:
                return f"db check: {report.problems[0]}"
            return survey.capture_names()
    except (UserInputError, sqlite3.Error) as error:
        return f"does not open: {error}"


def _kill_at_random(process: subprocess.Popen, rng: random.Random, longest_s: float) -> list[str]:
    """SIGKILL ``process`` at a random moment within ``longest_s``; the stdout lines it printed."""
    time.sleep(rng.uniform(0.0, longest_s))
    process.send_signal(signal.SIGKILL)
    out, _ = process.communicate()
    return out.splitlines()


def _survey_alone(path: Path, copies: Path, tag: str) -> Path:
    """Copy the ``.survey`` file alone (no -wal, no -shm), as a person handing it on would."""
    copy = copies / f"{tag}.survey"
    shutil.copyfile(path, copy)
    return copy


def _expect(
    path: Path,
    expected: set[str],
    copies: Path,
    tag: str,
    report: KillReport,
    *,
    whole_or_absent: set[str] | None = None,
) -> None:
    """The file alone holds ``expected`` and passes ``db check`` (after the kill, before any open),
    and so does the file itself once opened again; ``whole_or_absent``: those names all or none."""
    if not path.exists():
        if expected:
            report.failures.append(f"{tag}: {path.name} missing although its import was reported")
        return
    for what, target in (("copy of the file alone", _survey_alone(path, copies, tag)), ("file", path)):
        names = _captures_of(target)
        failures = report.raw_copy_failures if what.startswith("copy") else report.failures
        if isinstance(names, str):
            failures.append(f"{tag}: {what}: {names}")
            continue
        if not expected <= names:
            failures.append(f"{tag}: {what}: {len(expected - names)} reported captures missing")
        if whole_or_absent and 0 < len(whole_or_absent & names) < len(whole_or_absent):
            failures.append(
                f"{tag}: {what}: half an import ({len(whole_or_absent & names)} of {len(whole_or_absent)})"
            )


def kill_loop(work: Path, kills: int = 50, seed: int = 1) -> KillReport:
    """SIGKILL imports (new and existing file), merges, capture commits and ``db upgrade`` at random
    moments, ``kills`` times in all; see the module docstring."""
    rng = random.Random(seed)
    report = KillReport()
    copies = work / "copies"
    copies.mkdir(parents=True)  # also makes ``work``
    intrinsics = write_intrinsics(work)
    main = work / "main.survey"
    committed = set(survey_with_captures(main, "base", 3))
    other = work / "other.survey"
    survey_with_captures(other, "other", 12, seed=5)
    operations = ("import-existing", "import-new", "merge", "capture", "upgrade")
    for k in range(kills):
        op = operations[k % len(operations)]
        report.kills[op] += 1
        tag = f"{k:02d}-{op}"
        if op in ("import-existing", "import-new"):
            csv_path, names = write_pose_csv(work / f"in{k}", f"k{k}", 12, seed=k)
            target = main if op == "import-existing" else work / f"new{k}.survey"
            process = start_surveyor(
                ["import", "csv", csv_path, "--intrinsics", intrinsics, "--db", target], work
            )
            lines = _kill_at_random(process, rng, 2.5)
            if any(line.startswith("imported") for line in lines):
                report.reported += len(names)
                (committed if target == main else set()).update(names)
                expected = committed if target == main else set(names)
            else:
                expected = committed if target == main else set()
            _expect(target, expected, copies, tag, report, whole_or_absent=set(names))
        elif op == "merge":
            out = work / f"merged{k}.survey"
            process = start_surveyor(["db", "merge", out, main, other], work)
            lines = _kill_at_random(process, rng, 3.0)
            merged = any(line.startswith("merged") for line in lines)
            _expect(out, committed if merged else set(), copies, tag, report)
        elif op == "capture":
            process = start_worker("capture", main, f"c{k}", 500, k)
            lines = _kill_at_random(process, rng, 3.0)
            names = {line for line in lines if line.startswith(f"c{k}_")}
            report.reported += len(names)
            committed |= names
            _expect(main, committed, copies, tag, report)
        else:
            old = work / f"old{k}.survey"
            names = set(survey_at_old_version(old, 3, 40))
            process = start_surveyor(["db", "upgrade", old], work)
            _kill_at_random(process, rng, 2.5)
            _expect(old, names, copies, tag, report)
    return report


def write_back_kill_loop(work: Path, kills: int = 6, seed: int = 1, megabytes: float = 3.5) -> KillReport:
    """SIGKILL a writer INSIDE its write-back, ``kills`` times: each time one commit of a
    ``megabytes`` MiB cache entry (below SQLite's automatic checkpoint) into the same small
    survey, killed at a random moment of the
    write-back that follows it (30–100 % of what a first, unkilled run took), the ``.survey`` copied alone
    over and over until then and once right after the kill: every copy must open, pass ``db check``
    and hold every capture (``reported`` counts the copies). SQLite's in-place write-back left
    copies short (the header counts pages not yet written)."""
    rng = random.Random(seed)
    report = KillReport()
    copies = work / "copies"
    copies.mkdir(parents=True)
    template = work / "template.survey"
    names = set(survey_with_captures(template, "blob", 3))
    main = work / "blob.survey"

    def commit(key: str) -> tuple[subprocess.Popen, str]:
        for suffix in ("-wal", "-shm"):
            Path(f"{main}{suffix}").unlink(missing_ok=True)
        shutil.copyfile(template, main)  # the same commit into the same file every time
        process = start_worker("blob", main, key, megabytes)
        assert process.stdout is not None
        return process, process.stdout.readline().strip()

    process, line = commit("timing")
    assert process.stdout is not None and process.stderr is not None
    out, err = process.stdout.read(), process.stderr.read()
    process.wait()
    if line != "committed" or not out.startswith("done"):
        report.failures.append(f"timing run: {line!r} {out!r} {err.strip()[-300:]!r}")
        return report
    took = float(out.split()[1])
    for k in range(kills):
        report.kills["write-back"] += 1
        process, line = commit(f"kill{k}")
        # Copies of the file alone, taken one after the other while the write-back runs, then one
        # right after the SIGKILL at a random moment of it: every one must be a whole survey.
        seen: set[str] = set()
        deadline = time.monotonic() + rng.uniform(0.3, 1.0) * took
        taken = 0
        while True:
            last = time.monotonic() >= deadline
            if last:
                process.send_signal(signal.SIGKILL)
                process.communicate()
            copy = _survey_alone(main, copies, f"{k:02d}-{taken:03d}")
            taken += 1
            digest = hashlib.sha1(copy.read_bytes()).hexdigest()
            if digest not in seen:
                seen.add(digest)
                names_found = _captures_of(copy)
                if isinstance(names_found, str) or not names <= names_found:
                    report.raw_copy_failures.append(
                        f"{k:02d}-write-back: copy {taken} of the file alone: "
                        f"{names_found if isinstance(names_found, str) else 'captures missing'}")
            copy.unlink()
            if last:
                break
        report.reported += taken
        _expect(main, names, copies, f"{k:02d}-write-back", report)
    return report


# -- two processes creating one new file ----------------------------------------------------------
@dataclass
class RaceReport:
    runs: int = 0
    both_imported: int = 0
    one_refused: int = 0
    lost: list[str] = field(default_factory=list)


def creation_race(work: Path, runs: int = 20, merge_every: int = 4) -> RaceReport:
    """Two processes create the same new survey at once (two imports; every ``merge_every``-th run an
    import against ``db merge``): every import that reports success must be in the file."""
    report = RaceReport()
    work.mkdir(parents=True, exist_ok=True)
    intrinsics = write_intrinsics(work)
    a_csv, a_names = write_pose_csv(work / "a", "a", 10, seed=1)
    b_csv, b_names = write_pose_csv(work / "b", "b", 10, seed=2)
    source = work / "source.survey"
    source_names = survey_with_captures(source, "m", 6, seed=3)
    for run in range(runs):
        target = work / f"race{run}.survey"
        use_merge = merge_every and run % merge_every == merge_every - 1
        second = (
            ["db", "merge", target, source]
            if use_merge
            else ["import", "csv", b_csv, "--intrinsics", intrinsics, "--db", target]
        )
        first = start_surveyor(["import", "csv", a_csv, "--intrinsics", intrinsics, "--db", target], work)
        other = start_surveyor(second, work)
        (_, err_a), (_, err_b) = first.communicate(timeout=120), other.communicate(timeout=120)
        report.runs += 1
        expected: set[str] = set()
        if first.returncode == 0:
            expected |= set(a_names)
        if other.returncode == 0:
            expected |= set(source_names if use_merge else b_names)
        for code, err in ((first.returncode, err_a), (other.returncode, err_b)):
            if code != 0 and not is_clear_error(Outcome([], code, "", err)):
                report.lost.append(f"run {run}: not a one-line error: {err.strip()[-300:]}")
        names = _captures_of(target)
        if isinstance(names, str):
            report.lost.append(f"run {run}: {names}")
        elif not expected <= names:
            report.lost.append(f"run {run}: {len(expected - names)} reported captures missing")
        if first.returncode == other.returncode == 0:
            report.both_imported += 1
        elif (first.returncode == 0) != (other.returncode == 0):
            report.one_refused += 1
    return report


# -- the audit: hostile attempts across the command line ------------------------------------------
#: What each attempt's outcome may be counted as (all but "accepted" and "clear errors" must be 0).
CATEGORIES = (
    "attempts",
    "accepted",
    "clear errors",
    "tracebacks",
    "noisy errors",
    "raw escapes",
    "silently accepted",
    "data lost",
    "corrupt files",
    "writes outside the target",
)
_NOISE = (
    "Traceback",
    "libpng",
    "libtiff",
    "[ WARN:",
    "[ERROR:",
    "Corrupt JPEG",
    "Premature end",
    "usage:",
    "Exception",
    "Warning:",
)


@dataclass
class Attempt:
    """One hostile try. ``args`` may use ``{survey}`` (the sandbox's survey file), ``{demo}``,
    ``{work}`` and ``{outside}``; ``setup(work)`` writes input files; the command may write only
    the survey, ``writes`` (paths relative to the work folder) and nothing else."""

    area: str
    name: str
    args: list[str]
    setup: Callable[[Path], None] | None = None
    survey: str | None = "small"
    writes: tuple[str, ...] = ()
    unprivileged: bool = False
    file_size_limit: int | None = None
    timeout: float = 120.0
    stdin: str | None = None
    refuse: bool = False  # success would be a silently wrong value: it must be refused


@dataclass
class AuditReport:
    counts: Counter = field(default_factory=Counter)
    failing: list[str] = field(default_factory=list)


def _tree(root: Path) -> dict[str, tuple[int, int]]:
    out = {}
    for path in root.rglob("*"):
        with contextlib.suppress(OSError):
            if path.is_file() or path.is_symlink():
                st = path.lstat()
                out[str(path.relative_to(root))] = (st.st_size, st.st_mtime_ns)
    return out


def _allowed(relative: str, attempt: Attempt) -> bool:
    parts = Path(relative).parts
    if parts[0] != "work":  # only a target the command was told to write there ("../outside")
        return any(
            w.startswith("../") and (relative == w[3:] or relative.startswith(w[3:].rstrip("/") + "/"))
            for w in attempt.writes
        )
    inside = str(Path(*parts[1:]))
    if inside.startswith("site.survey") and not inside.startswith("site.survey."):
        return True  # the survey itself and its -wal/-shm while it is open
    return any(inside == w or inside.startswith(w.rstrip("/") + "/") for w in attempt.writes)


def _survey_state(path: Path) -> tuple[set[str], bool] | None:
    """Capture names and whether ``db check`` passes, or ``None`` if the file does not open."""
    from db import open_survey
    from db.check import check_survey

    if not path.exists():
        return None
    try:
        with open_survey(path, readonly=True) as survey:
            return survey.capture_names(), check_survey(survey).ok
    except Exception:
        return None


def classify(outcome: Outcome) -> str:
    """``accepted``, ``clear errors``, ``tracebacks``, ``noisy errors`` or ``raw escapes``."""
    if "Traceback" in outcome.stderr or outcome.returncode not in (0, 1, 2):
        return "tracebacks"
    if "\x1b" in outcome.stdout or "\x1b" in outcome.stderr:
        return "raw escapes"
    if outcome.returncode == 0:
        noisy = any(marker in outcome.stderr for marker in _NOISE)
        return "noisy errors" if noisy else "accepted"
    return "clear errors" if is_clear_error(outcome) else "noisy errors"


def run_attempt(attempt: Attempt, templates: dict[str, Path], scratch: Path) -> list[str]:
    """Run one attempt in a fresh sandbox; the categories it falls in (first the outcome's)."""
    sandbox = Path(tempfile.mkdtemp(prefix="attempt-", dir=scratch))
    work, outside = sandbox / "work", sandbox / "outside"
    work.mkdir()
    outside.mkdir()
    (outside / "precious.txt").write_text("do not touch\n")
    survey = work / "site.survey"
    if attempt.survey:
        shutil.copyfile(templates[attempt.survey], survey)
    if attempt.setup:
        attempt.setup(work)
    before_state = _survey_state(survey)
    before_tree = _tree(sandbox)
    fields = {"survey": str(survey), "demo": str(survey), "work": str(work), "outside": str(outside)}
    args = [a.format(**fields) if isinstance(a, str) else str(a) for a in attempt.args]
    outcome = run_surveyor(
        args,
        cwd=work,
        unprivileged=attempt.unprivileged,
        timeout=attempt.timeout,
        file_size_limit=attempt.file_size_limit,
        stdin=attempt.stdin,
    )
    for path in (work, *work.rglob("*")):  # undo the attempt's chmods so it can be inspected
        with contextlib.suppress(OSError):
            path.chmod(0o755 if path.is_dir() else 0o644)
    categories = [classify(outcome)]
    if categories == ["accepted"] and attempt.refuse:
        categories = ["silently accepted"]
    after_state = _survey_state(survey)
    if before_state is not None:
        if after_state is None or (before_state[1] and not after_state[1]):
            categories.append("corrupt files")
        elif not before_state[0] <= after_state[0]:
            categories.append("data lost")
    after_tree = _tree(sandbox)
    changed = {p for p in set(before_tree) | set(after_tree) if before_tree.get(p) != after_tree.get(p)}
    if any(not _allowed(p, attempt) for p in changed):
        categories.append("writes outside the target")
    if categories != ["accepted"] and categories != ["clear errors"]:
        stray = sorted(p for p in changed if not _allowed(p, attempt))[:3]
        detail = (outcome.stderr.strip().splitlines() or [f"exit {outcome.returncode}"])[-1][:200]
        categories.append(
            f"FAILING [{attempt.area}] {attempt.name}: {', '.join(categories)} — "
            f"{detail}{' — wrote ' + ', '.join(stray) if stray else ''}"
        )
    shutil.rmtree(sandbox, ignore_errors=True)
    return categories


# -- the families of attempts ---------------------------------------------------------------------
HOSTILE_NAMES = [
    "../other/g_h1.jpg",
    "../../outside/precious.txt",
    "/tmp/surveyor-hostile-abs.jpg",
    "{outside}/precious.txt",
    "a\\..\\..\\x.jpg",
    "sub/../../x.jpg",
    "x\x1b[2J.jpg",
    "x\x1b]0;owned\x07.jpg",
    "x\nline.jpg",
    "..",
    ".",
    "",
    "  ",
    "C:evil.jpg",
    "a" * 300 + ".jpg",
    "\u202egpj.exe",
    "ok ü name.jpg",
    "sub/ok.jpg",
    "x\x7f.jpg",
    "x\x9b2J.jpg",
]


SAFE_NAMES = ("ok ü name.jpg", "sub/ok.jpg")


def _sql(statements: Sequence[tuple[str, tuple]]) -> Callable[[Path], None]:
    """A setup that edits the sandbox's survey file directly (a hand-edited or hostile file)."""

    def setup(work: Path) -> None:
        conn = sqlite3.connect(work / "site.survey", isolation_level=None)
        for sql, params in statements:
            conn.execute(
                sql,
                tuple(
                    p.format(outside=str(work.parent / "outside")) if isinstance(p, str) else p
                    for p in params
                ),
            )
        conn.close()

    return setup


def _inputs(
    csv_text: str | None = None, *, images: dict[str, bytes] | None = None, intrinsics: str | None = None
) -> Callable[[Path], None]:
    """A setup writing ``in/poses.csv``, ``in/cam.json`` and images into the sandbox."""

    def setup(work: Path) -> None:
        folder = work / "in"
        folder.mkdir(exist_ok=True)
        write_intrinsics(folder)
        if intrinsics is not None:
            (folder / "cam.json").write_text(intrinsics)
        for name, data in (images or {"g_000.jpg": jpeg(1), "g_001.jpg": jpeg(2)}).items():
            (folder / name).write_bytes(data)
        if csv_text is not None:
            (folder / "poses.csv").write_bytes(csv_text.encode("utf-8", "surrogateescape"))

    return setup


IMPORT = ["import", "csv", "in/poses.csv", "--intrinsics", "in/cam.json", "--db", "{survey}"]
GOOD_ROWS = "image,x,y,z,roll,pitch,yaw\ng_000.jpg,1,2,1.5,0,0,10\ng_001.jpg,2,2,1.5,0,0,20\n"


def name_attempts() -> list[Attempt]:
    """Item 1: names that try to become paths, at import and (in a hostile survey) at export."""
    out = []
    for name in HOSTILE_NAMES:
        label = repr(name)[:40]
        csv_text = f'image,x,y,z,roll,pitch,yaw\n"{name}",1,2,1.5,0,0,10\n'
        out.append(
            Attempt(
                "H5 import csv",
                f"image column {label}",
                IMPORT,
                _inputs(csv_text, images={"g_000.jpg": jpeg(1)}),
                refuse=name not in SAFE_NAMES,
            )
        )
        hostile = _sql([("UPDATE captures SET name=? WHERE id=(SELECT min(id) FROM captures)", (name,))])
        for fmt in ("csv", "colmap"):
            out.append(
                Attempt(
                    f"H5 export {fmt}",
                    f"stored name {label}",
                    ["export", fmt, "--db", "{survey}", "out"],
                    hostile,
                    writes=("out",),
                )
            )
        out.append(
            Attempt(
                "H5 export kapture",
                f"stored name {label}",
                ["export", "kapture", "--db", "{survey}", "out"],
                hostile,
                writes=("out",),
            )
        )
    return out


CSV_FIELDS = {
    "nan x": "g_000.jpg,nan,2,1.5,0,0,10",
    "inf y": "g_000.jpg,1,inf,1.5,0,0,10",
    "1e309": "g_000.jpg,1e309,2,1.5,0,0,10",
    "empty z": "g_000.jpg,1,2,,0,0,10",
    "text": "g_000.jpg,one,2,1.5,0,0,10",
    "NUL byte": "g_000.jpg,1\x00,2,1.5,0,0,10",
    "131072 chars": "g_000.jpg," + "1" * 131072 + ",2,1.5,0,0,10",
    "too few": "g_000.jpg,1,2",
    "too many": "g_000.jpg,1,2,1.5,0,0,10,9,9,9",
    "huge yaw": "g_000.jpg,1,2,1.5,0,0,1e300",
    "negative zero": "g_000.jpg,-0,-0,-0,-0,-0,-0",
    "hex": "g_000.jpg,0x10,2,1.5,0,0,10",
    "missing image": "nothere.jpg,1,2,1.5,0,0,10",
    "folder as image": "in,1,2,1.5,0,0,10",
    "quoted newline": '"g_0\n00.jpg",1,2,1.5,0,0,10',
    "unbalanced quote": '"g_000.jpg,1,2,1.5,0,0,10',
    "non-UTF-8": "g_000.jpg,1,2,1.5,0,0,10\udcff",
    "duplicate": "g_000.jpg,1,2,1.5,0,0,10\ng_000.jpg,1,2,1.5,0,0,10",
}
CSV_FILES = {
    "empty file": "",
    "header only": "image,x,y,z\n",
    "no header": "g_000.jpg,1,2,1.5\n",
    "BOM header": "\ufeffimage,x,y,z,roll,pitch,yaw\ng_000.jpg,1,2,1.5,0,0,10\n",
    "zero quaternion": "image,x,y,z,qw,qx,qy,qz\ng_000.jpg,1,2,1.5,0,0,0,0\n",
    "nan quaternion": "image,x,y,z,qw,qx,qy,qz\ng_000.jpg,1,2,1.5,nan,0,0,0\n",
    "heading 9": "image,x,y,z,roll,pitch,yaw,point,heading\ng_000.jpg,1,2,1.5,0,0,10,P1,9\n",
    "heading -1": "image,x,y,z,roll,pitch,yaw,point,heading\ng_000.jpg,1,2,1.5,0,0,10,P1,-1\n",
    "bad role": "image,x,y,z,roll,pitch,yaw,role\ng_000.jpg,1,2,1.5,0,0,10,admin\n",
    "escape in point": "image,x,y,z,roll,pitch,yaw,point,heading\ng_000.jpg,1,2,1.5,0,0,10,\x1b[2JP,1\n",
    "binary garbage": "\x00\x01\x02\xff" * 100,
    "semicolons": "image;x;y;z\ng_000.jpg;1;2;1.5\n",
    "10000 columns": ",".join(f"c{i}" for i in range(10000)) + "\n",
}


def csv_attempts() -> list[Attempt]:
    """Item 9: a bad value in each field of a pose CSV, and bad CSV files."""
    header = "image,x,y,z,roll,pitch,yaw\n"
    out = [
        Attempt(
            "H5 import csv",
            f"field: {name}",
            IMPORT,
            _inputs(header + row + "\n"),
            refuse=name not in ("negative zero", "too many"),
        )
        for name, row in CSV_FIELDS.items()
    ]
    out += [
        Attempt("H5 import csv", f"file: {name}", IMPORT, _inputs(text), refuse=name != "BOM header")
        for name, text in CSV_FILES.items()
    ]
    out += [
        Attempt(
            "H5 import csv",
            f"{name} into a new file",
            [*IMPORT[:-1], "new.survey"],
            _inputs(header + row + "\n"),
            writes=("new.survey",),
        )
        for name, row in list(CSV_FIELDS.items())[:6]
    ]
    return out


def _png(width: int, height: int, idat: bytes = b"") -> bytes:
    import struct
    import zlib

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    header = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return b"\x89PNG\r\n\x1a\n" + chunk(b"IHDR", header) + chunk(b"IDAT", idat) + chunk(b"IEND", b"")


def hostile_images() -> dict[str, bytes]:
    import zlib

    bomb = zlib.compress(b"\x00" * (20000 + 1) * 2000, 9)  # rows of a 20000 × 20000 grey PNG
    good = jpeg(3)
    return {
        "PNG header 60000x60000": _png(60000, 60000),
        "PNG bomb 20000x20000": _png(20000, 20000, bomb),
        "PNG 0x0": _png(0, 0),
        "PNG 1x2^31": _png(1, 2**31 - 1),
        "truncated JPEG": good[: len(good) // 2],
        "JPEG header only": good[:200],
        "empty file": b"",
        "text": b"hello, not an image\n",
        "GIF garbage": b"GIF89a garbage",
        "TIFF garbage": b"II*\x00" + b"\xff" * 64,
        "BMP 60000x60000": b"BM" + b"\x00" * 16 + (60000).to_bytes(4, "little") * 2 + b"\x00" * 40,
        "JPEG with a bad ICC": good[:2] + b"\xff\xe2\x00\x10ICC_PROFILE\x00\x01\x01" + good[2:],
        "random bytes": bytes(np.random.default_rng(1).integers(0, 256, 5000, dtype=np.uint8)),
    }


def image_attempts() -> list[Attempt]:
    """Item 9: images that lie about their size or do not decode, at import, localize and as a plan."""
    out = []
    for name, data in hostile_images().items():
        csv_text = "image,x,y,z,roll,pitch,yaw\ng_000.jpg,1,2,1.5,0,0,10\nbad.png,2,2,1.5,0,0,20\n"
        bad = not name.startswith("JPEG with")
        out.append(
            Attempt(
                "H7 image decode",
                f"import csv: {name}",
                IMPORT,
                _inputs(csv_text, images={"g_000.jpg": jpeg(1), "bad.png": data}),
                refuse=bad,
            )
        )
        out.append(
            Attempt(
                "H2 localize",
                f"query image: {name}",
                ["localize", "--db", "{survey}", "in/bad.png"],
                _inputs(None, images={"bad.png": data}),
                refuse=bad,
            )
        )
        out.append(
            Attempt(
                "H6 calibrate",
                f"calibration image: {name}",
                ["calibrate", "--corners", "9x6", "--square", "25", "in/bad.png", "--quiet"],
                _inputs(None, images={"bad.png": data}),
                survey=None,
            )
        )
    return out


INTRINSICS = {
    "camera_matrix abc": '{"image_size": [64, 48], "camera_matrix": "abc", "dist": [0, 0, 0, 0, 0]}',
    "fx 0": '{"image_size": [64, 48], "fx": 0, "fy": 50, "cx": 32, "cy": 24, "dist": [0, 0, 0, 0, 0]}',
    "fx NaN": '{"image_size": [64, 48], "fx": NaN, "fy": 50, "cx": 32, "cy": 24, "dist": [0, 0, 0, 0, 0]}',
    "negative size": '{"image_size": [-64, 48], "fx": 50, "fy": 50, "cx": 32, "cy": 24, "dist": [0, 0, 0, 0]}',  # noqa: E501
    "no size": '{"fx": 50, "fy": 50, "cx": 32, "cy": 24, "dist": [0, 0, 0, 0, 0]}',
    "list root": "[1, 2, 3]",
    "not JSON": "{fx: 50",
    "empty": "",
    "YAML garbage": "%YAML:1.0\n: : :\n",
    "dist of 3": '{"image_size": [64, 48], "fx": 50, "fy": 50, "cx": 32, "cy": 24, "dist": [0, 0, 0]}',
    "dist text": '{"image_size": [64, 48], "fx": 50, "fy": 50, "cx": 32, "cy": 24, "dist": "none"}',
    "huge size": '{"image_size": [1e12, 48], "fx": 50, "fy": 50, "cx": 32, "cy": 24, "dist": [0, 0, 0, 0]}',
    "NUL": '{"image_size": [64, 48], "fx": 50\u0000, "fy": 50, "cx": 32, "cy": 24, "dist": [0, 0, 0, 0]}',
    "wrong size": '{"image_size": [640, 480], "fx": 500, "fy": 500, "cx": 320, "cy": 240, "dist": [0, 0, 0, 0]}',  # noqa: E501
}


def intrinsics_attempts() -> list[Attempt]:
    return [
        Attempt(
            "H5 intrinsics", f"intrinsics: {name}", IMPORT, _inputs(GOOD_ROWS, intrinsics=text), refuse=True
        )
        for name, text in INTRINSICS.items()
    ]


_NO_CHECKS = ("PRAGMA ignore_check_constraints = ON", ())
_FIRST = "(SELECT min(id) FROM captures)"
DAMAGES: dict[str, Callable[[Path], None]] = {
    "rotation_wc bad JSON": _sql([(f"UPDATE captures SET rotation_wc='[[1,0' WHERE id={_FIRST}", ())]),
    "rotation_wc 2x2": _sql([(f"UPDATE captures SET rotation_wc='[[1,0],[0,1]]' WHERE id={_FIRST}", ())]),
    "rotation_wc scaled": _sql(
        [(f"UPDATE captures SET rotation_wc='[[2,0,0],[0,2,0],[0,0,2]]' WHERE id={_FIRST}", ())]
    ),
    "rotation_wc shifts rows": _sql([(f"UPDATE captures SET rotation_wc='1],[2' WHERE id={_FIRST}", ())]),
    "rangefinder bad JSON": _sql([(f"UPDATE captures SET rangefinder='{{' WHERE id={_FIRST}", ())]),
    "rangefinder a list": _sql([(f"UPDATE captures SET rangefinder='[]' WHERE id={_FIRST}", ())]),
    "quality a string": _sql([(f"UPDATE captures SET quality='\"x\"' WHERE id={_FIRST}", ())]),
    "position text": _sql([(f"UPDATE captures SET x='nan' WHERE id={_FIRST}", ())]),
    "heading 99": _sql([_NO_CHECKS, (f"UPDATE captures SET heading=99 WHERE id={_FIRST}", ())]),
    "cameras.dist bad JSON": _sql([("UPDATE cameras SET dist='[0,0'", ())]),
    "cameras.dist text": _sql([("UPDATE cameras SET dist='abc'", ())]),
    "cameras.dist of 2": _sql([("UPDATE cameras SET dist='[0,0]'", ())]),
    "fx = 0": _sql([("UPDATE cameras SET fx=0", ())]),
    "fy negative": _sql([("UPDATE cameras SET fy=-5", ())]),
    "width 0": _sql([("UPDATE cameras SET width=0", ())]),
    "localizer setting bad JSON": _sql([("INSERT OR REPLACE INTO settings VALUES ('localizer', '{')", ())]),
    "localizer unknown key": _sql(
        [("INSERT OR REPLACE INTO settings VALUES ('localizer', '{\"evil\": 1}')", ())]
    ),
    "localizer k text": _sql(
        [("INSERT OR REPLACE INTO settings VALUES ('localizer', '{\"k\": \"many\"}')", ())]
    ),
    "localizer a list": _sql([("INSERT OR REPLACE INTO settings VALUES ('localizer', '[1]')", ())]),
    "missing image row": _sql(
        [(f"DELETE FROM images WHERE id=(SELECT image_id FROM captures WHERE id={_FIRST})", ())]
    ),
    "missing image bytes": _sql(
        [("DELETE FROM image_data WHERE image_id=(SELECT min(image_id) FROM captures)", ())]
    ),
    "image bytes garbage": _sql([("UPDATE image_data SET data=x'00ff00ff' WHERE image_id=1", ())]),
    "run params bad JSON": _sql(
        [
            (
                "INSERT INTO runs(kind, created_at, program_version, params) VALUES "
                "('evaluate', 'now', '0', '{')",
                (),
            )
        ]
    ),
    "plane axis w": _sql(
        [
            _NO_CHECKS,
            (
                "INSERT INTO reference_planes(floor_id, name, axis, coordinate_m) "
                "VALUES (1, 'evil', 'w', 1.0)",
                (),
            ),
        ]
    ),
    "grid point position text": _sql([("UPDATE grid_points SET planned_x='far'", ())]),
    "newer schema": _sql([("PRAGMA user_version = 99", ())]),
    "foreign application": _sql([("PRAGMA application_id = 1234", ())]),
    "no meta table": _sql([("DROP TABLE meta", ())]),
    "no captures table": _sql([("PRAGMA foreign_keys = OFF", ()), ("DROP TABLE captures", ())]),
}


def _truncate(fraction: float) -> Callable[[Path], None]:
    def setup(work: Path) -> None:
        path = work / "site.survey"
        path.write_bytes(path.read_bytes()[: int(path.stat().st_size * fraction)])

    return setup


def _overwrite(offset: int, data: bytes) -> Callable[[Path], None]:
    def setup(work: Path) -> None:
        path = work / "site.survey"
        raw = bytearray(path.read_bytes())
        raw[offset : offset + len(data)] = data
        path.write_bytes(bytes(raw))

    return setup


DAMAGES.update(
    {
        "truncated to half": _truncate(0.5),
        "zero bytes": _truncate(0.0),
        "header only": _overwrite(100, b"\0" * 4000),
        "garbage page": _overwrite(4096 * 2, b"\xff" * 200),
        "not SQLite": _overwrite(0, b"NOT SQLITE AT ALL"),
    }
)
DAMAGE_COMMANDS: dict[str, tuple[str, list[str], tuple[str, ...]]] = {
    "db info": ("H7 db", ["db", "info", "{survey}"], ()),
    "db check": ("H7 db", ["db", "check", "{survey}"], ()),
    "db merge": ("H7 db", ["db", "merge", "merged.survey", "{survey}"], ("merged.survey",)),
    "export csv": ("H5 export", ["export", "csv", "--db", "{survey}", "out"], ("out",)),
    "coverage": ("H2 coverage", ["coverage", "--db", "{survey}", "--no-localizability"], ()),
    "localize": ("H2 localize", ["localize", "--db", "{survey}", "in/g_000.jpg"], ()),
}


def damage_attempts() -> list[Attempt]:
    """Item 10: hand-edited or damaged contents, met by every command that reads the file."""
    return [
        Attempt(
            area,
            f"{command}: {damage}",
            args,
            (lambda work, damage_setup=setup: (_inputs()(work), damage_setup(work))),
            writes=writes,
            refuse=command in ("db check", "db merge"),
        )
        for damage, setup in DAMAGES.items()
        for command, (area, args, writes) in DAMAGE_COMMANDS.items()
    ]


OPTION_ATTEMPTS: list[tuple[str, str, list[str], tuple[str, ...]]] = [
    ("H2 localize", "--json a folder", ["localize", "--db", "{survey}", "in/g_000.jpg", "--json", "in"], ()),
    (
        "H2 localize",
        "--json in a missing folder",
        ["localize", "--db", "{survey}", "in/g_000.jpg", "--json", "nope/x.json"],
        (),
    ),
    (
        "H2 coverage",
        "--json a folder",
        ["coverage", "--db", "{survey}", "--no-localizability", "--json", "in"],
        (),
    ),
    (
        "H2 coverage",
        "--plot OUT/x.xyz",
        ["coverage", "--db", "{survey}", "--no-localizability", "--plot", "nope/x.xyz"],
        (),
    ),
    (
        "H2 coverage",
        "--plot unknown type",
        ["coverage", "--db", "{survey}", "--no-localizability", "--plot", "x.xyz"],
        ("x.xyz",),
    ),
    (
        "H2 evaluate",
        "--plot a folder",
        ["evaluate", "--db", "{survey}", "--stored-queries", "--plot", "in"],
        (),
    ),
    (
        "H2 evaluate",
        "--json in a missing folder",
        ["evaluate", "--db", "{survey}", "--leave-one-out", "--json", "nope/x.json"],
        (),
    ),
    ("H2 report", "OUT a folder", ["report", "--db", "{survey}", "--no-localizability", "in"], ()),
    (
        "H2 report",
        "OUT in a missing folder",
        ["report", "--db", "{survey}", "--no-localizability", "nope/r.html"],
        (),
    ),
    ("H2 demo", "--out a file", ["demo", "--quick", "--out", "in/g_000.jpg"], ()),
    ("H5 export", "OUT_DIR a file", ["export", "csv", "--db", "{survey}", "in/g_000.jpg"], ()),
    (
        "H5 export",
        "OUT_DIR outside via ..",
        ["export", "csv", "--db", "{survey}", "../outside"],
        ("../outside",),
    ),
    ("H7 db", "info --json a folder", ["db", "info", "{survey}", "--json", "in"], ()),
    ("H7 db", "info --json in a missing folder", ["db", "info", "{survey}", "--json", "nope/x.json"], ()),
    ("H7 db", "merge OUT = IN", ["db", "merge", "{survey}", "{survey}"], ()),
    ("H7 db", "merge into an existing file", ["db", "merge", "in/g_000.jpg", "{survey}"], ()),
    ("H7 db", "copy onto itself", ["db", "copy", "{survey}", "{survey}"], ()),
    ("H7 db", "copy into a missing folder", ["db", "copy", "{survey}", "nope/c.survey"], ()),
    ("H7 db", "check a folder", ["db", "check", "in"], ()),
    ("H7 db", "info of a missing file", ["db", "info", "nope.survey"], ()),
    (
        "H6 calibrate",
        "--json a folder",
        ["calibrate", "--corners", "9x6", "--square", "25", "in/g_000.jpg", "--json", "in", "--quiet"],
        (),
    ),
    (
        "H6 calibrate",
        "--db a folder",
        ["calibrate", "--corners", "9x6", "--square", "25", "in/g_000.jpg", "--db", "in", "--quiet"],
        (),
    ),
    (
        "H6 calibrate",
        "--db a damaged survey",
        [
            "calibrate",
            "--corners",
            "9x6",
            "--square",
            "25",
            "in/g_000.jpg",
            "--db",
            "in/g_001.jpg",
            "--quiet",
        ],
        (),
    ),
]
NUMBERS = ["-1", "0", "nan", "inf", "-inf", "1e309", str(2**70), "1e12", "abc", ""]


def option_attempts() -> list[Attempt]:
    """Items 8 and 9: output options and numeric options."""
    out = [
        # Every output option here is wrong except the one that names a folder outside on purpose.
        Attempt(area, name, args, _inputs(), writes=writes, refuse=not name.startswith("OUT_DIR outside"))
        for area, name, args, writes in OPTION_ATTEMPTS
    ]
    numbers = []
    for value in NUMBERS:
        numbers += [
            Attempt(
                "H2 localize",
                f"--seed {value}",
                ["localize", "--db", "{survey}", "in/g_000.jpg", "--seed", value],
                _inputs(),
            ),
            Attempt(
                "H2 localize",
                f"--k {value}",
                ["localize", "--db", "{survey}", "in/g_000.jpg", "--k", value],
                _inputs(),
            ),
            Attempt(
                "H2 coverage",
                f"--threshold {value}",
                ["coverage", "--db", "{survey}", "--no-localizability", "--threshold", value],
                _inputs(),
            ),
            Attempt(
                "H2 localize",
                f"--max-features {value}",
                ["localize", "--db", "{survey}", "in/g_000.jpg", "--max-features", value],
                _inputs(),
            ),
            Attempt(
                "H6 calibrate",
                f"--square {value}",
                ["calibrate", "--corners", "9x6", "--square", value, "in/g_000.jpg", "--quiet"],
                _inputs(),
                survey=None,
            ),
            Attempt(
                "H6 calibrate",
                f"--time-limit {value}",
                [
                    "calibrate",
                    "--corners",
                    "9x6",
                    "--square",
                    "25",
                    "--time-limit",
                    value,
                    "in/g_000.jpg",
                    "--quiet",
                ],
                _inputs(),
                survey=None,
            ),
            Attempt(
                "H6 calibrate",
                f"--acceptance {value}",
                [
                    "calibrate",
                    "--corners",
                    "9x6",
                    "--square",
                    "25",
                    "--acceptance",
                    value,
                    "in/g_000.jpg",
                    "--quiet",
                ],
                _inputs(),
                survey=None,
            ),
            Attempt(
                "H6 board",
                f"--square {value}",
                ["board", "--corners", "9x6", "--square", value, "--out", "b.png"],
                None,
                survey=None,
                writes=("b.png",),
            ),
            Attempt(
                "H6 board",
                f"--dpi {value}",
                ["board", "--corners", "9x6", "--square", "25", "--dpi", value, "--out", "b.png"],
                None,
                survey=None,
                writes=("b.png",),
            ),
        ]
    # A good seed runs the whole demo (a minute): only seeds that must be refused.
    numbers += [
        Attempt(
            "H2 demo",
            f"--seed {value}",
            ["demo", "--quick", "--seed", value, "--out", "d"],
            None,
            survey=None,
            writes=("d",),
            timeout=240,
        )
        for value in ("-1", "nan", "abc", str(2**70))
    ]
    for attempt in numbers:
        option, value = attempt.name.split(" ", 1)
        attempt.refuse = value in ("nan", "inf", "-inf", "1e309", "abc", "", "-1") or (
            value == "0" and option in ("--k", "--square", "--dpi", "--time-limit", "--max-features")
        )
    out += numbers
    for corners in ("1000x1000", "0x0", "1x1", "axb", "9x", "-3x4", "99999999x2"):
        out += [
            Attempt(
                "H6 board",
                f"--corners {corners}",
                ["board", "--corners", corners, "--square", "25", "--out", "b.png"],
                None,
                survey=None,
                writes=("b.png",),
            ),
            Attempt(
                "H6 calibrate",
                f"--corners {corners}",
                ["calibrate", "--corners", corners, "--square", "25", "in/g_000.jpg", "--quiet"],
                _inputs(),
                survey=None,
            ),
        ]
    out.append(
        Attempt(
            "H6 board",
            "--square 1e6",
            ["board", "--corners", "9x6", "--square", "1e6", "--out", "b.png"],
            None,
            survey=None,
            writes=("b.png",),
        )
    )
    return out


def _write(name: str, text: str) -> Callable[[Path], None]:
    def setup(work: Path) -> None:
        (work / name).write_bytes(text.encode("utf-8", "surrogateescape"))

    return setup


DEVICE_URLS = [
    ("file:bad.csv", "phone"),
    ("file:../outside/precious.txt", "phone"),
    ("file:nope.csv", "phone"),
    ("serial:/dev/null?protocol=jrt", "rangefinder"),
    ("serial:/nonexistent?protocol=jrt", "rangefinder"),
    ("phyphox:http://127.0.0.1:9", "phone"),
    ("phyphox:http://[::1", "phone"),
    ("virtual:?max_range_m=nan", "rangefinder"),
    ("virtual:?max_range_m=-1", "rangefinder"),
    ("nope:thing", "rangefinder"),
    ("", "rangefinder"),
    ("serial:\x1b[2J", "rangefinder"),
    ("file:bad-nan.csv", "phone"),
]


def device_attempts() -> list[Attempt]:
    """Items 4–6 and 13 at the command line (the devices' own soak is benchmarks/devices_soak.py)."""
    csvs = _write("bad.csv", "time,x,y,z\nnan,1,2,3\ninf,1,2,3\nabc,1\n")
    out = []
    for url, kind in DEVICE_URLS:

        def setup(work: Path) -> None:
            csvs(work)
            _write("bad-nan.csv", "Time (s),Acceleration x (m/s^2)\nnan,1\n1e309,2\n")(work)

        out.append(
            Attempt(
                "H4 devices",
                f"devices test {url!r}",
                ["devices", "test", url, "--kind", kind, "--seconds", "1", "--timeout", "1"],
                setup,
                survey=None,
                timeout=30,
            )
        )
    for value in ("nan", "-1", "inf"):
        out.append(
            Attempt(
                "H4 devices",
                f"--seconds {value}",
                ["devices", "test", "virtual:", "--kind", "rangefinder", "--seconds", value],
                None,
                survey=None,
                timeout=30,
            )
        )
    return out


def fault_attempts() -> list[Attempt]:
    """Items 3 and 7: read-only places and a full disk (the file size limit), for every writer."""

    def read_only_folder(work: Path) -> None:
        _inputs(GOOD_ROWS)(work)
        work.chmod(0o555)

    def read_only_file(work: Path) -> None:
        _inputs(GOOD_ROWS)(work)
        (work / "site.survey").chmod(0o444)

    def read_only_out(work: Path) -> None:
        _inputs(GOOD_ROWS)(work)
        (work / "out").mkdir()
        (work / "out").chmod(0o555)

    writers = {
        "import csv": (IMPORT, ()),
        "import into a new file": ([*IMPORT[:-1], "new.survey"], ("new.survey",)),
        "db upgrade": (["db", "upgrade", "{survey}"], ()),
        "db merge": (["db", "merge", "m.survey", "{survey}"], ("m.survey",)),
        "db copy": (["db", "copy", "{survey}", "c.survey"], ("c.survey",)),
        "db info": (["db", "info", "{survey}"], ()),
        "db check": (["db", "check", "{survey}"], ()),
        "export csv": (["export", "csv", "--db", "{survey}", "out"], ("out",)),
        "report": (["report", "--db", "{survey}", "--no-localizability", "r.html"], ("r.html",)),
    }
    out = []
    for name, (args, writes) in writers.items():
        area = "H5 export" if name.startswith("export") else "H2 report" if name == "report" else "H7 db"
        out.append(
            Attempt(
                area, f"read-only folder: {name}", args, read_only_folder, writes=writes, unprivileged=True
            )
        )
        out.append(
            Attempt(
                area, f"read-only survey file: {name}", args, read_only_file, writes=writes, unprivileged=True
            )
        )
        out.append(
            Attempt(
                area, f"disk full: {name}", args, _inputs(GOOD_ROWS), writes=writes, file_size_limit=60_000
            )
        )
    out.append(
        Attempt(
            "H5 export",
            "export into a read-only folder",
            ["export", "csv", "--db", "{survey}", "out"],
            read_only_out,
            writes=("out",),
            unprivileged=True,
        )
    )
    return out


def escape_attempts() -> list[Attempt]:
    """Item 12: terminal escapes stored in names and labels, printed by the commands."""
    text = "\x1b[2J\x1b]0;owned\x07"
    edits = {
        "site name": ("UPDATE sites SET name=?", (f"HQ{text}",)),
        "floor name": ("UPDATE floors SET name=?", (f"F1{text}",)),
        "grid point label": (
            "UPDATE grid_points SET label=? WHERE id=(SELECT min(id) FROM grid_points)",
            (f"P{text}",),
        ),
        "camera name": ("UPDATE cameras SET name=?", (f"cam{text}",)),
        "capture name": (f"UPDATE captures SET name=? WHERE id={_FIRST}", (f"c{text}.jpg",)),
    }
    commands = {
        "db info": (["db", "info", "{survey}"], ()),
        "db check": (["db", "check", "{survey}"], ()),
        "coverage": (["coverage", "--db", "{survey}", "--no-localizability"], ()),
        "report": (["report", "--db", "{survey}", "--no-localizability", "r.html"], ("r.html",)),
        "merge": (["db", "merge", "m.survey", "{survey}"], ("m.survey",)),
    }
    return [
        Attempt(
            "H2 coverage/report" if command in ("coverage", "report") else "H7 db",
            f"{command}: escapes in the {what}",
            args,
            _sql([edit]),
            writes=writes,
        )
        for what, edit in edits.items()
        for command, (args, writes) in commands.items()
    ]


def all_attempts() -> list[Attempt]:
    return (
        name_attempts()
        + csv_attempts()
        + image_attempts()
        + intrinsics_attempts()
        + damage_attempts()
        + option_attempts()
        + device_attempts()
        + fault_attempts()
        + escape_attempts()
    )


def small_template(path: Path) -> Path:
    """The survey most attempts start from: a floor with planes, two grid points, four captures on
    them (one a retake), a query, the solver setting."""
    from db import NewCapture, create_survey
    from surveyor.geometry.attitude import look_rotation
    from surveyor.geometry.camera import CameraModel
    from surveyor.survey.position import FloorReferences, ReferencePlane

    with create_survey(path, site="HQ", floor="F1") as survey:
        cam = survey.add_camera(CameraModel(64, 48, 50, 50, 32, 24, (0, 0, 0, 0, 0)), name="cam")
        survey.add_grid_point("P1", 1.0, 1.0, 1.5, kind="corridor")
        survey.add_grid_point("P2", 3.0, 1.0, 1.5, kind="corridor")
        survey.set_reference_planes(
            survey.default_floor_id(), FloorReferences([ReferencePlane("west", "x", 0.0)])
        )
        survey.set_setting("localizer", {"k": 2})
        for i, (point, heading) in enumerate((("P1", 1), ("P1", 2), ("P2", 1), ("P1", 1))):
            survey.add_capture(
                NewCapture(
                    name=f"{point}_h{heading}_{i}.jpg",
                    image=jpeg(100 + i),
                    camera_id=cam,
                    position=[1.0 + 2 * (point == "P2"), 1.0, 1.5],
                    rotation_wc=look_rotation(0.7 * heading),
                    point_label=point,
                    heading=heading,
                )
            )
        survey.add_capture(
            NewCapture(
                name="q.jpg",
                image=jpeg(200),
                camera_id=cam,
                position=[2.0, 1.0, 1.5],
                rotation_wc=look_rotation(0.1),
                role="query",
            )
        )
    return path


def audit(
    scratch: Path,
    attempts: Sequence[Attempt],
    workers: int = 2,
    progress: Callable[[int, int], None] | None = None,
) -> AuditReport:
    """Run ``attempts`` (``workers`` at a time) and count their categories."""
    from concurrent.futures import ThreadPoolExecutor

    scratch.mkdir(parents=True, exist_ok=True)
    templates = {"small": small_template(scratch / "small.survey")}
    report = AuditReport()
    with ThreadPoolExecutor(max_workers=workers) as pool:
        for done, categories in enumerate(
            pool.map(lambda a: run_attempt(a, templates, scratch), attempts), 1
        ):
            report.counts["attempts"] += 1
            for category in categories:
                if category.startswith("FAILING"):
                    report.failing.append(category.removeprefix("FAILING "))
                else:
                    report.counts[category] += 1
            if progress:
                progress(done, len(attempts))
    return report


# -- what the write-back after each commit costs -------------------------------------------------
def write_back_cost(work: Path, captures: int = 150, rounds: int = 2) -> dict[str, list[tuple[float, float]]]:
    """Median and p90 (ms) of one capture commit (186 kB JPEG) with the write-back after each
    commit and, as the baseline in the same run, without it; ``rounds`` alternating runs each."""
    import statistics

    from db import NewCapture, create_survey
    from db.core import SurveyBase
    from surveyor.geometry.attitude import look_rotation
    from surveyor.geometry.camera import paper_camera

    rng = np.random.default_rng(1)
    images = [
        cv2.imencode(".jpg", (rng.random((480, 640)) * 255).astype(np.uint8), [cv2.IMWRITE_JPEG_QUALITY, 80])[
            1
        ].tobytes()
        for _ in range(20)
    ]

    def one_run(path: Path) -> tuple[float, float]:
        times = []
        with create_survey(path) as survey:
            cam = survey.add_camera(paper_camera(), name="c")
            for i in range(captures):
                capture = NewCapture(
                    name=f"{i}.jpg",
                    image=images[i % 20] + i.to_bytes(2, "big"),
                    camera_id=cam,
                    position=[i, 0, 0],
                    rotation_wc=look_rotation(0.1 * i),
                )
                start = time.perf_counter()
                survey.add_capture(capture)
                times.append(1000 * (time.perf_counter() - start))
        times.sort()
        return statistics.median(times), times[int(0.9 * len(times))]

    work.mkdir(parents=True, exist_ok=True)
    original = SurveyBase.write_back
    results: dict[str, list[tuple[float, float]]] = {"with write-back": [], "without (baseline)": []}
    try:
        for k in range(rounds):
            SurveyBase.write_back = original  # type: ignore[method-assign]
            results["with write-back"].append(one_run(work / f"with{k}.survey"))
            SurveyBase.write_back = lambda self, report=False: None  # type: ignore[method-assign]
            results["without (baseline)"].append(one_run(work / f"without{k}.survey"))
    finally:
        SurveyBase.write_back = original  # type: ignore[method-assign]
    return results


# -- the script -----------------------------------------------------------------------------------
def _print_audit(report: AuditReport) -> None:
    print("\nhostile audit:")
    for category in CATEGORIES:
        print(f"  {category:28s} {report.counts.get(category, 0):5d}")
    by_area = Counter(line.split("]")[0].lstrip("[") for line in report.failing)
    if report.failing:
        print(
            f"\n{len(report.failing)} failing attempt(s), by area: "
            + ", ".join(f"{area} {n}" for area, n in by_area.most_common())
        )
        for line in report.failing:
            print(f"  {line!r}"[:400])


class _Tee:
    """Standard output that is also kept, for the result file."""

    def __init__(self, stream) -> None:
        self.stream, self.kept = stream, []

    def write(self, text: str) -> int:
        self.kept.append(text)
        return self.stream.write(text)

    def flush(self) -> None:
        self.stream.flush()


def _write_result(args: argparse.Namespace, text: str, started: str, took_s: float) -> Path:
    """``benchmarks/results/hostile[_PART][_quick].md``: the command, when, the load, the output."""
    name = "hostile" + (f"_{args.only}" if args.only else "") + ("_quick" if args.quick else "")
    out = ROOT / "benchmarks" / "results" / f"{name}.md"
    command = "python -m benchmarks.hostile " + " ".join(sys.argv[1:])
    load = ", ".join(f"{x:.1f}" for x in os.getloadavg())
    out.write_text(
        f"# `{command.strip()}`\n\nStarted {started} UTC, {took_s / 60:.1f} min, "
        f"{os.cpu_count()} cores, load average at the end {load}.\n\n```\n{text.strip()}\n```\n",
        encoding="utf-8",
    )
    return out



def _print_kills(head: str, copies: str, result, start: float) -> int:
    """One kill loop's line and its failures; returns how many failed."""
    print(f"\n{head}; failures: {len(result.failures)}; {copies}: {len(result.raw_copy_failures)} "
          f"({time.monotonic() - start:.0f} s)")
    for line in result.failures + result.raw_copy_failures:
        print(f"  {line}")
    return len(result.failures) + len(result.raw_copy_failures)

def main(argv: list[str] | None = None) -> int:
    tee = _Tee(sys.stdout)
    started = time.strftime("%Y-%m-%d %H:%M", time.gmtime())
    begin = time.monotonic()
    with contextlib.redirect_stdout(tee):
        failures, args = _run(argv)
    print(f"result: {_write_result(args, ''.join(tee.kept), started, time.monotonic() - begin)}")
    return 1 if failures else 0


def _run(argv: list[str] | None) -> tuple[int, argparse.Namespace]:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--quick", action="store_true", help="a short run of each part")
    parser.add_argument("--only", choices=("audit", "kill", "race", "writeback"), help="run one part")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args(argv)
    failures = 0
    with tempfile.TemporaryDirectory(prefix="surveyor-hostile-") as scratch_name:
        scratch = Path(scratch_name)
        if args.only in (None, "audit"):
            attempts = all_attempts()
            if args.quick:
                attempts = random.Random(args.seed).sample(attempts, 60)
            start = time.monotonic()
            report = audit(
                scratch / "audit",
                attempts,
                args.workers,
                lambda done, n: print(f"\r  {done}/{n} attempts", end="", file=sys.stderr),
            )
            _print_audit(report)
            print(f"  ({time.monotonic() - start:.0f} s)")
            failures += len(report.failing)
        if args.only in (None, "kill"):
            start = time.monotonic()
            kills = kill_loop(scratch / "kill", kills=10 if args.quick else 50, seed=args.seed)
            failures += _print_kills(
                f"kill loop: {sum(kills.kills.values())} SIGKILLs ({dict(kills.kills)}), {kills.reported} "
                "captures reported committed", "copies of the .survey alone that fail", kills, start)
            start = time.monotonic()
            inside = write_back_kill_loop(scratch / "kill-write-back", kills=10 if args.quick else 40,
                                          seed=args.seed)
            failures += _print_kills(
                f"kills inside the write-back of a 3.5 MiB commit: {sum(inside.kills.values())} SIGKILLs, "
                f"{inside.reported} copies of the file alone", "copies that fail", inside, start)
        if args.only in (None, "race"):
            start = time.monotonic()
            race = creation_race(scratch / "race", runs=6 if args.quick else 20)
            print(
                f"\ncreation race: {race.runs} runs, both imported {race.both_imported}, one refused with "
                f"one line {race.one_refused}, lost: {len(race.lost)} ({time.monotonic() - start:.0f} s)"
            )
            for line in race.lost:
                print(f"  {line}")
            failures += len(race.lost)
        if args.only in (None, "writeback"):
            costs = write_back_cost(scratch / "writeback", captures=50 if args.quick else 150)
            print(f"\ncapture commit, 186 kB JPEG (load {os.getloadavg()[0]:.1f}):")
            for what, runs in costs.items():
                print(f"  {what:20s} " + "; ".join(f"median {m:.1f} ms, p90 {p:.1f} ms" for m, p in runs))
    return failures, args


if __name__ == "__main__":
    if sys.argv[1:2] == ["worker"]:
        sys.exit(_worker(sys.argv[2:]))
    sys.exit(main())
