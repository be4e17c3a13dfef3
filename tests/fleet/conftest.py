"""A generated fleet for the fleet tests: three simulated vans × six two-minute drives, one log per day.

* ``van-a`` (sensor-error seed 0) and ``van-c`` (seed 2): calibrations that stay good;
* ``van-b`` (seed 1): a hard-iron change of 20 % of H (a toolbox) before its fourth log, while its calibration file
  stays as it was (online recalibration is off in the demo configs, so the stale calibration stays live);
* ``van-c``'s third log is cut to 60 % of its bytes (a copy interrupted), and a file of garbage named ``.mcap`` sits
  beside the logs.

The fleet is written once per session (≈ 10 s); the CLI runs over it are shared by the tests that read them.
"""

from __future__ import annotations

import contextlib
import io
import json
import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest

from headingkit.offline.fleet.demo import DemoFleet, DemoVehicle, make_demo_fleet

VEHICLES = (
    DemoVehicle(name="van-a", errors_seed=0),
    DemoVehicle(name="van-b", errors_seed=1, drift_from_log=3),
    DemoVehicle(name="van-c", errors_seed=2),
)
LOGS_PER_VEHICLE = 6
DURATION_S = (
    120.0  # two minutes of ordinary driving per log: the three after the drift turn through 94 % of the compass
)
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


@pytest.fixture(scope="session")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Fleet:
    root = tmp_path_factory.mktemp("fleet")
    demo = make_demo_fleet(root, VEHICLES, logs_per_vehicle=LOGS_PER_VEHICLE, duration_s=DURATION_S)
    truncated = demo.logs[TRUNCATED[0]][TRUNCATED[1]]
    data = truncated.read_bytes()
    truncated.write_bytes(data[: int(len(data) * TRUNCATE_FRACTION)])
    broken = root / "logs" / "broken.mcap"
    broken.write_bytes(os.urandom(4096))
    return Fleet(demo, root / "logs", truncated, broken)


def read_summary(directory: Path) -> dict[str, Any]:
    return json.loads((directory / "summary.json").read_text(encoding="utf-8"))


@pytest.fixture(scope="session")
def recalibrated_none(fleet: Fleet, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`headingkit fleet recalibrate LOGS --out DIR --scheduler none`."""
    out = tmp_path_factory.mktemp("none") / "report"
    res = invoke("fleet", "recalibrate", str(fleet.logs_dir), "--out", str(out), "--scheduler", "none")
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="session")
def recalibrated_local(fleet: Fleet, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same on a Dask LocalCluster of two worker processes (started and closed by the command)."""
    out = tmp_path_factory.mktemp("local") / "report"
    res = invoke(
        "fleet", "recalibrate", str(fleet.logs_dir), "--out", str(out), "--scheduler", "local", "--workers", "2"
    )
    assert res.returncode == 0, res.stderr
    return out
