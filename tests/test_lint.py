"""The house rules: ruff-clean, the import graph runs one way, functions stay readable in length."""

from __future__ import annotations

import ast
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_ruff_check_is_clean() -> None:
    ruff = shutil.which("ruff") or str(Path(sys.executable).with_name("ruff"))
    proc = subprocess.run(
        [ruff, "check", "--no-cache", "headingkit", "tests", "benchmarks"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        check=False,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr


# ------------------------------------------------------------------------------------------------ import graph
PACKAGE = ROOT / "headingkit"
NUMERIC_STAGES = ("calibration", "fusion", "recal", "simulation")
"""Pure numerics: arrays and settings in, arrays and results out."""
EDGES = ("canbus", "recording", "offline", "commands", "cli", "pipeline", "session", "sources", "config", "vehicle")
"""What the numeric stages never import: I/O, wiring, command lines and the vehicle config."""
PIPELINE_USERS = ("headingkit.session", "headingkit.offline", "headingkit.commands.run")
"""Who may import ``headingkit.pipeline``: the session, the offline workflows and the command that runs it."""


def _module_name(path: Path) -> str:
    parts = list(path.relative_to(ROOT).with_suffix("").parts)
    return ".".join(parts[:-1] if parts[-1] == "__init__" else parts)


def _imports(path: Path) -> set[str]:
    """Every module a file imports, anywhere in it (function-level and TYPE_CHECKING imports included)."""
    name = _module_name(path)
    package = name.split(".") if path.name == "__init__.py" else name.split(".")[:-1]
    found: set[str] = set()
    for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
        if isinstance(node, ast.Import):
            found.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            base = package[: len(package) - node.level + 1] if node.level else []
            module = ".".join([*base, node.module] if node.module else base)
            found.add(module)
            found.update(f"{module}.{alias.name}" for alias in node.names)  # `from headingkit import pipeline`
    return found


def _graph() -> dict[str, set[str]]:
    return {_module_name(p): _imports(p) for p in sorted(PACKAGE.rglob("*.py"))}


def _within(module: str, *packages: str) -> bool:
    return any(module == p or module.startswith(p + ".") for p in packages)


def test_canbus_imports_nothing_of_the_simulator() -> None:
    bad = {m: sorted(d for d in deps if _within(d, "headingkit.simulation")) for m, deps in _graph().items()}
    assert {m: d for m, d in bad.items() if d and _within(m, "headingkit.canbus")} == {}


def test_only_the_session_offline_and_run_import_the_pipeline() -> None:
    users = sorted(m for m, deps in _graph().items() if "headingkit.pipeline" in deps)
    assert users, "the import scan found no user of headingkit.pipeline at all"
    assert [m for m in users if not _within(m, *PIPELINE_USERS)] == []


def test_numeric_stages_import_no_edge_and_run_one_way() -> None:
    """calibration → fusion → recal, never back, and none of them reaches an I/O or wiring module."""
    order = ("calibration", "fusion", "recal")
    problems = []
    for module, deps in _graph().items():
        parts = module.split(".")
        if len(parts) < 2 or parts[1] not in NUMERIC_STAGES:
            continue
        stage = parts[1]
        later = (*order[order.index(stage) + 1 :], "simulation") if stage in order else ()
        banned = tuple(f"headingkit.{p}" for p in (*EDGES, *later))
        problems += [f"{module} imports {d}" for d in sorted(deps) if _within(d, *banned)]
        problems += [f"{module} imports {d}" for d in sorted(deps) if _within(d, "can", "cantools", "mcap", "typer")]
    assert problems == []


def test_the_import_scan_sees_imports_inside_functions() -> None:
    """Guard of the scan itself: commands import their stages inside the command functions."""
    deps = _imports(PACKAGE / "commands" / "run.py")
    assert "headingkit.session" in deps and "headingkit.config" in deps


# ------------------------------------------------------------------------------------------------ function length
MAX_BODY_LINES = 120
"""Longest function body anywhere, lines (signature and docstring not counted)."""
MAX_COMMAND_BODY_LINES = 60
"""Longest function body in ``headingkit/commands/`` (commands parse, call and report)."""
EXEMPT: set[str] = set()  # no function is exempt


Definition = ast.FunctionDef | ast.AsyncFunctionDef | ast.ClassDef


def _nested_definitions(node: ast.AST) -> list[Definition]:
    """Functions and classes defined directly inside ``node`` (not inside another nested one)."""
    found: list[Definition] = []
    for child in ast.iter_child_nodes(node):
        if isinstance(child, Definition):
            found.append(child)
        else:
            found += _nested_definitions(child)
    return found


def _body_lines(fn: ast.FunctionDef | ast.AsyncFunctionDef) -> int:
    """Lines from the first statement after the docstring to the end, less nested functions and classes (they are
    measured on their own). Blank and comment lines inside count: they are part of what a reader scrolls through."""
    body = fn.body
    first = body[0]
    if isinstance(first, ast.Expr) and isinstance(first.value, ast.Constant) and isinstance(first.value.value, str):
        body = body[1:]
    if not body:
        return 0
    span = (fn.end_lineno or body[0].lineno) - body[0].lineno + 1
    for inner in _nested_definitions(fn):
        start = min([d.lineno for d in inner.decorator_list] + [inner.lineno])
        span -= (inner.end_lineno or inner.lineno) - start + 1
    return span


def _function_lengths() -> list[tuple[int, str]]:
    lengths = []
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(ROOT).as_posix()
        for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
            if isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef):
                lengths.append((_body_lines(node), f"{rel}:{node.name}"))
    return sorted(lengths, reverse=True)


def test_no_function_body_over_the_bounds(capsys: pytest.CaptureFixture[str]) -> None:
    lengths = _function_lengths()
    with capsys.disabled():
        print("\nlongest function bodies (lines): " + ", ".join(f"{name} {n}" for n, name in lengths[:8]))
    too_long = [
        f"{name} {n} > {bound}"
        for n, name in lengths
        for bound in [MAX_COMMAND_BODY_LINES if name.startswith("headingkit/commands/") else MAX_BODY_LINES]
        if n > bound and name not in EXEMPT
    ]
    assert too_long == []
    assert {name for _, name in lengths} >= EXEMPT, "an exempt function no longer exists: drop it from EXEMPT"


def test_the_length_measure_skips_signature_docstring_and_nested_functions() -> None:
    source = (
        "def outer(\n    a: int,\n    b: int,\n) -> None:\n"
        '    """Doc\n    string."""\n'
        "    x = 1\n\n    # comment\n"
        "    def inner() -> None:\n        y = 2\n        z = 3\n"
        "    return None\n"
    )
    outer = ast.parse(source).body[0]
    assert isinstance(outer, ast.FunctionDef)
    inner = outer.body[2]
    assert isinstance(inner, ast.FunctionDef)
    assert _body_lines(outer) == 4  # x = 1, blank, comment, return (the 3 lines of inner are its own)
    assert _body_lines(inner) == 2
