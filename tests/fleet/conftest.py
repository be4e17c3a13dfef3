"""A generated fleet for the fleet tests: three simulated vans × six two-minute drives, one log per day.

* ``van-a`` (sensor-error seed 0) and ``van-c`` (seed 2): calibrations that stay good;
* ``van-b`` (seed 1): a hard-iron change of 20 % of H (a toolbox) before its fourth log, while its calibration file
  stays as it was (online recalibration is off in the demo configs, so the stale calibration stays live);
* ``van-c``'s third log is cut to 60 % of its bytes (a copy interrupted), and a file of garbage named ``.mcap`` sits
  beside the logs.

The fleet is written once per session (≈ 10 s); the CLI runs over it are shared by the tests that read them.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from fleet_helpers import DURATION_S, LOGS_PER_VEHICLE, TRUNCATE_FRACTION, TRUNCATED, VEHICLES, Fleet

from headingkit.offline.fleet.demo import make_demo_fleet


@pytest.fixture(scope="session")
def fleet(tmp_path_factory: pytest.TempPathFactory) -> Fleet:
    root = tmp_path_factory.mktemp("fleet")
    demo = make_demo_fleet(root, VEHICLES, logs_per_vehicle=LOGS_PER_VEHICLE, duration_s=DURATION_S)
    truncated = demo.logs[TRUNCATED[0]][TRUNCATED[1]]
    data = truncated.read_bytes()
    truncated.write_bytes(data[: int(len(data) * TRUNCATE_FRACTION)])
    broken = root / "logs" / "broken.mcap"
    broken.write_bytes(np.random.default_rng(0).bytes(4096))  # garbage, the same every run
    return Fleet(demo, root / "logs", truncated, broken)


@pytest.fixture(scope="session")
def recalibrated_none(fleet: Fleet, tmp_path_factory: pytest.TempPathFactory, cli_session) -> Path:  # type: ignore[no-untyped-def]
    """`headingkit fleet recalibrate LOGS --out DIR --scheduler none`."""
    out = tmp_path_factory.mktemp("none") / "report"
    res = cli_session("fleet", "recalibrate", str(fleet.logs_dir), "--out", str(out), "--scheduler", "none")
    assert res.returncode == 0, res.stderr
    return out


@pytest.fixture(scope="session")
def recalibrated_local(fleet: Fleet, tmp_path_factory: pytest.TempPathFactory) -> Path:
    """The same on a Dask LocalCluster of two worker processes, started and closed by the command — run as its own
    process (as a user runs it), with warnings as errors there too, so that nothing of the cluster (worker processes,
    multiprocessing's resource tracker) outlives it beside the tests."""
    out = tmp_path_factory.mktemp("local") / "report"
    cmd = [sys.executable, "-W", "error", "-m", "headingkit.cli", "fleet", "recalibrate", str(fleet.logs_dir),
           "--out", str(out), "--scheduler", "local", "--workers", "2"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=600, check=False)
    assert done.returncode == 0, done.stderr
    assert "Warning" not in done.stderr and "Traceback" not in done.stderr, done.stderr
    return out


@pytest.fixture
def fleet_cli(cli_session):  # type: ignore[no-untyped-def]
    """``fleet_cli(COMMAND, SOURCE, OUT, *OPTIONS)``: ``headingkit fleet COMMAND SOURCE --out OUT`` in this process, on
    ``--scheduler none`` unless the options name another."""

    def run(command: str, source: Path | str, out: Path, *options: str):  # type: ignore[no-untyped-def]
        scheduler = () if "--scheduler" in options else ("--scheduler", "none")
        return cli_session("fleet", command, str(source), "--out", str(out), *scheduler, *options)

    return run
