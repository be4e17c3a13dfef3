"""Must show (issue 16): a yaw-only drive with the IMU mounted 3° off in yaw and GNSS on the bus.

``recalibrate --fit-mounting --write`` + ``replay`` bring the heading RMSE vs truth to ≤ 0.3° and recover the
mounting yaw within 0.3°, with the yaw from GNSS course (never from ``/truth/*``); without GNSS the same drive is
reported as unobservable in yaw.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

from headingkit.calibration import Calibration
from headingkit.config import load_config
from headingkit.errors import CalibrationError
from headingkit.offline import load_drive, recalibrate
from headingkit.simulation.scenarios import MOUNTING_ERROR_DEG

REPO = Path(__file__).resolve().parents[2]
HEADING_RMSE_BOUND_DEG = 0.3  # the bound after recalibrate + replay
MOUNTING_BOUND_DEG = 0.3  # the bound on the recovered mounting yaw


def _vehicle(directory: Path) -> Path:
    """A copy of the simulated van (its config says the IMU is mounted square) with the shipped calibration."""
    directory.mkdir(parents=True)
    text = (REPO / "configs" / "simulated.toml").read_text(encoding="utf-8")
    text = text.replace('file = "simulated.cal.toml"', 'file = "vehicle.cal.toml"')
    config = directory / "vehicle.toml"
    config.write_text(text, encoding="utf-8")
    Calibration.load(REPO / "configs" / "simulated.cal.toml").save(directory / "vehicle.cal.toml")
    return config


def _json(stdout: str) -> dict:  # type: ignore[type-arg]
    return json.loads(stdout[stdout.index("{") :])


@pytest.fixture(scope="module")
def recorded(tmp_path_factory, cli_module) -> dict[str, tuple[Path, list[Path]]]:  # type: ignore[no-untyped-def]
    """The mounting-error drive recorded by `run --simulate`, with its GNSS receiver and without (--gnss 0)."""
    out = {}
    for name, extra in (("gnss", []), ("no_gnss", ["--gnss", "0"])):
        base = tmp_path_factory.mktemp(name)
        config = _vehicle(base / "vehicle")
        done = cli_module(
            "run", "--simulate", "--scenario", "mounting-error", "--vehicle", str(config),
            "--log-dir", str(base / "logs"), "--quiet", *extra,
        )  # fmt: skip
        assert done.returncode == 0, done.stderr
        out[name] = (config, sorted((base / "logs").rglob("*.mcap")))
    return out


def test_recalibrate_and_replay_fix_the_mounting_error(recorded, cli_module, tmp_path) -> None:  # type: ignore[no-untyped-def]
    config0, logs = recorded["gnss"]
    vehicle = tmp_path / "vehicle"
    shutil.copytree(config0.parent, vehicle)
    config = vehicle / "vehicle.toml"
    before = cli_module("replay", *map(str, logs), "--vehicle", str(config), "--out", str(tmp_path / "before.mcap"),
                        "--json")  # fmt: skip
    assert before.returncode == 0, before.stderr
    rmse_before = _json(before.stdout)["heading"]["new_vs_truth"]["rms_deg"]

    fitted = cli_module("recalibrate", *map(str, logs), "--vehicle", str(config), "--fit-mounting", "--write", "--json")
    assert fitted.returncode == 0, fitted.stderr
    res = _json(fitted.stdout)
    assert res["yaw_reference"].startswith("GNSS course") and res["yaw_observable"]
    assert res["mounting_fitted"] and res["mounting_written"]
    mounting_error = res["mounting_yaw_deg"] - MOUNTING_ERROR_DEG
    assert abs(mounting_error) <= MOUNTING_BOUND_DEG, res
    assert 0.0 < res["mounting_yaw_sigma_deg"] < MOUNTING_BOUND_DEG
    # the vehicle config now says what the simulator did: mounted 3° off
    assert load_config(config).mounting.yaw_deg == pytest.approx(res["mounting_yaw_deg"], abs=1e-3)
    assert "NMEA 2000 PGN 127250" in config.read_text(encoding="utf-8")  # comments of the user's file kept
    assert list(vehicle.glob("vehicle.*.toml"))  # the old config kept beside it

    after = cli_module("replay", *map(str, logs), "--vehicle", str(config), "--out", str(tmp_path / "after.mcap"),
                       "--json")  # fmt: skip
    assert after.returncode == 0, after.stderr
    rmse_after = _json(after.stdout)["heading"]["new_vs_truth"]["rms_deg"]
    print(
        f"mounting-error: heading RMSE vs truth {rmse_before:.3f}° → {rmse_after:.3f}° after recalibrate + replay; "
        f"mounting yaw {res['mounting_yaw_deg']:.3f}° ± {res['mounting_yaw_sigma_deg']:.3f}° (true "
        f"{MOUNTING_ERROR_DEG}°); course − heading {res['course_offset']}"
    )
    assert rmse_after <= HEADING_RMSE_BOUND_DEG
    assert rmse_after < rmse_before


def test_the_yaw_does_not_come_from_truth(recorded) -> None:  # type: ignore[no-untyped-def]
    """The same fit with /truth/pose removed from the drive (as on a real vehicle) gives the same calibration."""
    config_path, logs = recorded["gnss"]
    config = load_config(config_path)
    current = Calibration.load(config.calibration_path)
    drive = load_drive(logs, config)
    assert drive.truth is not None
    with_truth = recalibrate(drive, config, current, fit_mounting=True)
    blind = recalibrate(dataclasses.replace(drive, truth=None), config, current, fit_mounting=True)
    np.testing.assert_allclose(blind.calibration.matrix, with_truth.calibration.matrix, rtol=0, atol=1e-12)
    np.testing.assert_allclose(blind.calibration.hard_iron, with_truth.calibration.hard_iron, rtol=0, atol=1e-12)
    assert blind.mounting is not None and with_truth.mounting is not None
    assert blind.mounting.yaw_deg == with_truth.mounting.yaw_deg


def test_without_gnss_the_yaw_is_reported_unobservable(recorded, cli_module) -> None:  # type: ignore[no-untyped-def]
    config_path, logs = recorded["no_gnss"]
    config = load_config(config_path)
    current = Calibration.load(config.calibration_path)
    drive = load_drive(logs, config)
    assert drive.gnss is None
    vehicle_log = dataclasses.replace(drive, truth=None)  # a real vehicle's log: no reference attitude either
    res = recalibrate(vehicle_log, config, current)
    doc = res.to_dict()
    assert doc["yaw_observable"] is False and doc["yaw_reference"].startswith("none")
    assert doc["mounting_yaw_deg"] is None and doc["mounting_note"].startswith("unobservable")
    assert any("not observable" in w for w in res.warnings)
    with pytest.raises(CalibrationError, match="mounting yaw") as err:
        recalibrate(vehicle_log, config, current, fit_mounting=True)
    assert err.value.reason == "missing_reference"
    # the command refuses --fit-mounting and writes nothing (the mounting never comes from /truth/* either)
    text, cal = config_path.read_text(encoding="utf-8"), config.calibration_path.read_bytes()
    done = cli_module("recalibrate", *map(str, logs), "--vehicle", str(config_path), "--fit-mounting", "--write")
    assert done.returncode == 3 and "mounting yaw" in done.stderr
    assert config_path.read_text(encoding="utf-8") == text and config.calibration_path.read_bytes() == cal
