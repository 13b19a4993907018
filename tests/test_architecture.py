"""The architecture checks itself: file and function sizes, and the configuration of the layer
and type checks (import-linter contracts and mypy, run by ``.ci/run``) stays complete.

Limits (the product brief): no file over 600 lines in the core and the UI, no function over 80
lines outside tests and benchmarks. Exceptions are listed below with the reason; keep the list
short, and remove an entry when its file or function is split (a stale entry fails the test).
"""

from __future__ import annotations

import ast
import tomllib
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("surveyor", "db", "calib_wizard")
MAX_FILE_LINES = 600
MAX_FUNCTION_LINES = 80

#: path → reason, for files over MAX_FILE_LINES.
FILE_EXCEPTIONS: dict[str, str] = {}
#: "path:function" → reason, for functions over MAX_FUNCTION_LINES.
FUNCTION_EXCEPTIONS: dict[str, str] = {}


def _sources() -> list[Path]:
    return sorted(p for package in PACKAGES for p in (ROOT / package).rglob("*.py"))


def _relative(path: Path) -> str:
    return path.relative_to(ROOT).as_posix()


def _long_functions(path: Path) -> dict[str, int]:
    tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
    out: dict[str, int] = {}
    for node in ast.walk(tree):
        if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
            length = (node.end_lineno or node.lineno) - node.lineno + 1
            if length > MAX_FUNCTION_LINES:
                out[f"{_relative(path)}:{node.name}"] = length
    return out


def test_no_file_over_the_limit():
    sizes = {_relative(p): len(p.read_text(encoding="utf-8").splitlines()) for p in _sources()}
    over = {path: n for path, n in sizes.items() if n > MAX_FILE_LINES}
    assert set(over) - set(FILE_EXCEPTIONS) == set(), f"files over {MAX_FILE_LINES} lines: {over}"
    stale = {path for path in FILE_EXCEPTIONS if sizes.get(path, 0) <= MAX_FILE_LINES}
    assert not stale, f"no longer over the limit, remove from FILE_EXCEPTIONS: {stale}"


def test_no_function_over_the_limit():
    long = {name: n for p in _sources() for name, n in _long_functions(p).items()}
    assert set(long) - set(FUNCTION_EXCEPTIONS) == set(), f"functions over {MAX_FUNCTION_LINES} lines: {long}"
    stale = set(FUNCTION_EXCEPTIONS) - set(long)
    assert not stale, f"no longer over the limit (or gone), remove from FUNCTION_EXCEPTIONS: {stale}"


def _pyproject() -> dict:
    return tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))


def _module_exists(name: str) -> bool:
    path = ROOT.joinpath(*name.split("."))
    return path.with_suffix(".py").is_file() or (path / "__init__.py").is_file()


def test_layer_contracts_name_existing_modules_and_the_whole_calibration_core():
    contracts = _pyproject()["tool"]["importlinter"]["contracts"]
    layers = next(c for c in contracts if c["type"] == "layers")["layers"]
    named = [m.strip() for layer in layers for m in layer.replace("|", ":").split(":")]
    assert named[-1] == "surveyor.geometry" and "surveyor.workflows" in named
    assert all(_module_exists(m) for m in named), named
    no_qt = next(c for c in contracts if c["name"] == "The core never imports Qt")
    assert {"PySide6", "pyqtgraph"} <= set(no_qt["forbidden_modules"])
    core = {m for m in no_qt["source_modules"] if m.startswith("calib_wizard.")}
    # A new calibration module must be listed, or it would escape the "no Qt" contract.
    calib = {f"calib_wizard.{p.stem}" for p in (ROOT / "calib_wizard").glob("*.py") if p.stem != "__init__"}
    assert core == calib, f"list these calibration-core modules in the contracts: {calib - core}"
    for name in no_qt["source_modules"]:
        assert _module_exists(name), name


def test_mypy_checks_the_whole_core_with_no_module_exempt():
    mypy = _pyproject()["tool"]["mypy"]
    assert {"surveyor/geometry", "surveyor/survey", "surveyor/sim", "surveyor/devices", "db",
            "surveyor/workflows", "calib_wizard"} <= set(mypy["files"])
    exempt = [m for o in mypy.get("overrides", []) if o.get("ignore_errors") for m in o["module"]]
    assert not exempt, f"the core is type-clean: fix these modules instead of exempting them: {exempt}"


def test_ci_runs_the_layer_and_type_checks_before_the_tests():
    steps = [line.strip() for line in (ROOT / ".ci" / "run").read_text().splitlines()
             if line.startswith(".venv/bin/")]
    assert [s.split()[0] for s in steps] == [".venv/bin/ruff", ".venv/bin/lint-imports", ".venv/bin/mypy",
                                             ".venv/bin/python"]
    assert "set -euo pipefail" in (ROOT / ".ci" / "run").read_text()  # any failing step fails the run
