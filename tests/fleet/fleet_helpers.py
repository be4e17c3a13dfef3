"""Shared pieces of the fleet tests: the generated fleet's layout and its summaries."""

from __future__ import annotations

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


def read_summary(directory: Path) -> dict[str, Any]:
    return json.loads((directory / "summary.json").read_text(encoding="utf-8"))
