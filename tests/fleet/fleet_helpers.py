"""Shared pieces of the fleet tests: the generated fleet's layout and an in-process CLI runner."""

from __future__ import annotations

import contextlib
import io
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from headingkit.offline.fleet.demo import DemoFleet, DemoVehicle

VEHICLES = (
    DemoVehicle(name="van-a", errors_seed=0),
    DemoVehicle(name="van-b", errors_seed=1, drift_from_log=3),
    DemoVehicle(name="van-c", errors_seed=2),
)
LOGS_PER_VEHICLE = 6
# two minutes of ordinary driving per log: the three after van-b's drift turn through 94 % of the compass together
DURATION_S = 120.0
TRUNCATED = ("van-c", 2)
TRUNCATE_FRACTION = 0.6


@dataclass(frozen=True)
class Fleet:
    demo: DemoFleet
    logs_dir: Path
    truncated: Path
    broken: Path


class CliRun:
    def __init__(self, code: int, out: str, err: str) -> None:
        self.returncode, self.stdout, self.stderr = code, out, err


def invoke(*args: str) -> CliRun:
    """``headingkit ARGS`` in this process through the real error handler (usable from session fixtures)."""
    from headingkit.cli import main

    out, err = io.StringIO(), io.StringIO()
    code = 0
    with contextlib.redirect_stdout(out), contextlib.redirect_stderr(err):
        try:
            main(list(args))
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else (0 if exc.code is None else 1)
    return CliRun(code, out.getvalue(), err.getvalue())


def read_summary(directory: Path) -> dict[str, Any]:
    return json.loads((directory / "summary.json").read_text(encoding="utf-8"))
