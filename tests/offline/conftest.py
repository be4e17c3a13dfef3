"""Recordings for the offline tests, made with the real CLI (`headingkit run --simulate`).

One simulated ground-vehicle drive (scenario ``ground-calibration``: slow full circles both ways, tilt ≤ 3.5°) of
the built-in simulated van (sensor-error seed 0: hard iron [6.6, 6.8, 22.1] µT, symmetric soft iron with
off-diagonals up to 0.044, misalignment up to 1.4°), recorded twice: once with the shipped (good) calibration and
once with a deliberately wrong one. The vehicle config rotates files every 50 s so each drive spans several files.
"""

from __future__ import annotations

import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pytest

from headingkit.calibration import Calibration
from headingkit.simulation import simulate
from headingkit.sources import simulation_epoch
from headingkit.vehicle import data_decimal_year

REPO = Path(__file__).resolve().parents[2]
DURATION_S = 150.0  # enough for ≥ one full circle each way (azimuth coverage 100 %) and keeps the stage fast
ROTATE_S = 40.0  # 150 s → files of 40, 40, 40 and 30 s: the last one long enough to cut inside it


@dataclass(frozen=True)
class Vehicle:
    """A vehicle config in a temporary directory and the recording of one drive."""

    config: Path
    calibration: Path
    logs: list[Path]


def write_vehicle(directory: Path, calibration: Calibration, *, name: str = "testvan") -> tuple[Path, Path]:
    """A copy of configs/simulated.toml (Berlin: WMM known) with its own calibration file and 50 s file rotation."""
    directory.mkdir(parents=True, exist_ok=True)
    text = (REPO / "configs" / "simulated.toml").read_text(encoding="utf-8")
    text = text.replace('name = "simulated"', f'name = "{name}"')
    text = text.replace('file = "simulated.cal.toml"', 'file = "vehicle.cal.toml"')
    text = text.replace("max_duration_s = 3600.0", f'max_duration_s = {ROTATE_S}\nfsync = "never"')
    text = text.replace("enabled = true                # NMEA", "enabled = false               # NMEA")
    config = directory / "vehicle.toml"
    config.write_text(text, encoding="utf-8")
    cal_path = directory / "vehicle.cal.toml"
    calibration.save(cal_path)
    return config, cal_path


def record(config: Path, log_dir: Path) -> list[Path]:
    """`headingkit run --simulate --scenario ground-calibration` into ``log_dir``; the files of the drive."""
    cmd = [sys.executable, "-m", "headingkit.cli", "run", "--simulate", "--scenario", "ground-calibration",
           "--duration", str(DURATION_S), "--vehicle", str(config), "--log-dir", str(log_dir), "--quiet"]  # fmt: skip
    done = subprocess.run(cmd, capture_output=True, text=True, timeout=300, check=False)
    assert done.returncode == 0, done.stderr
    files = sorted(log_dir.rglob("*.mcap"))
    assert len(files) >= 3, files
    return files


def wrong_calibration(good: Calibration) -> Calibration:
    """The shipped calibration with 10 µT of extra hard iron (z too), 5 % scale error on x and no rotation."""
    import dataclasses

    soft = good.soft_iron.copy()
    soft[0] *= 1.05
    return dataclasses.replace(
        good, hard_iron=good.hard_iron + np.array([6.0, -5.0, 10.0]), soft_iron=soft, rotation=np.eye(3), model="full"
    )


@pytest.fixture(scope="session")
def shipped_calibration() -> Calibration:
    return Calibration.load(REPO / "configs" / "simulated.cal.toml")


@pytest.fixture(scope="session")
def truth():
    """The simulated drive the recordings were made from (same seeds, WMM date of the recording)."""
    year = data_decimal_year(simulation_epoch())
    return simulate("ground-calibration", duration_s=DURATION_S, errors_seed=0, seed=0, decimal_year=year)


@pytest.fixture(scope="session")
def good_drive(tmp_path_factory, shipped_calibration) -> Vehicle:
    base = tmp_path_factory.mktemp("good")
    config, cal = write_vehicle(base / "vehicle", shipped_calibration)
    return Vehicle(config, cal, record(config, base / "logs"))


@pytest.fixture(scope="session")
def wrong_drive(tmp_path_factory, shipped_calibration) -> Vehicle:
    base = tmp_path_factory.mktemp("wrong")
    config, cal = write_vehicle(base / "vehicle", wrong_calibration(shipped_calibration))
    return Vehicle(config, cal, record(config, base / "logs"))


@pytest.fixture
def vehicle_copy(tmp_path, good_drive) -> Vehicle:
    """A private copy of the good drive's vehicle directory (tests that write the calibration file)."""
    d = tmp_path / "vehicle"
    shutil.copytree(good_drive.config.parent, d)
    return Vehicle(d / "vehicle.toml", d / "vehicle.cal.toml", good_drive.logs)


@pytest.fixture(scope="module")
def cli_module(cli_session):  # type: ignore[no-untyped-def]
    """Like the project's ``cli`` fixture, usable from module-scoped fixtures (output captured by redirection)."""
    return cli_session
