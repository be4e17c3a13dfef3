"""Must-show: coverage pools across logs. Three ordinary five-minute drives of one van, none of which turns through
enough of the compass to refit alone, together give a calibration.

The van's calibration is stale from the start (a hard-iron change of 20 % of H before its first log), so a refit is
needed and the old calibration cannot stand in for it. Drive seeds: fleet seed 16 gives drives whose true headings
cover 25, 22 and 16 of 36 ten-degree sectors (gyro-integrated turns 235°, 202°, 150°) and all 36 together.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from headingkit.calibration import Calibration
from headingkit.calibration.sampling import tilt_heading_deg
from headingkit.config import load_config
from headingkit.conventions import wrap_180
from headingkit.errors import CalibrationError
from headingkit.offline import load_drive, recalibrate
from headingkit.offline.fleet import FleetSettings, run_fleet
from headingkit.offline.fleet.demo import DemoFleet, DemoVehicle, ideal_calibration, make_demo_fleet

SEED = 16
DURATION_S = 300.0
HARD_IRON_BOUND = 0.01  # of H: the pooled fit's hard iron vs the truth (measured 0.09 %)
HEADING_BOUND_DEG = 0.5  # calibration-only heading error vs the ideal calibration on the drives' samples


@pytest.fixture(scope="module")
def drives(tmp_path_factory: pytest.TempPathFactory) -> DemoFleet:
    van = DemoVehicle(name="van-d", errors_seed=3, drift_from_log=0)
    return make_demo_fleet(
        tmp_path_factory.mktemp("coverage"), [van], logs_per_vehicle=3, duration_s=DURATION_S, seed=SEED
    )


def test_no_drive_alone_turns_enough(drives: DemoFleet) -> None:
    config = load_config(drives.configs["van-d"])
    stale = config.calibration_path
    for log in drives.logs["van-d"]:
        fit = run_fleet([str(log)], FleetSettings(), fit=True).vehicles["van-d"].fit
        assert fit is not None and fit.calibration is None
        assert fit.refusal is not None and fit.refusal["reason"] == "insufficient_coverage"
        # the single-vehicle offline recalibration refuses each drive too (from its gyro-integrated turn)
        with pytest.raises(CalibrationError) as refused:
            recalibrate(load_drive([log], config), config, Calibration.load(stale))
        assert refused.value.reason == "insufficient_coverage"


def test_the_drives_together_give_a_calibration(drives: DemoFleet) -> None:
    report = run_fleet([str(p) for p in drives.logs["van-d"]], FleetSettings(), fit=True).vehicles["van-d"]
    fit = report.fit
    assert fit is not None and fit.calibration is not None, fit
    assert fit.logs == 3
    errors = drives.errors["van-d"][0]
    h = fit.calibration.field_strength
    ideal = ideal_calibration(errors, h, created_utc="2026-01-01T00:00:00Z")
    error = np.abs(fit.calibration.hard_iron - ideal.hard_iron)
    print(f"pooled fit: {fit.choice}; hard iron error {error.round(3)} µT ({100 * error.max() / h:.2f} % of H)")
    assert error.max() <= HARD_IRON_BOUND * h
    config = load_config(drives.configs["van-d"])
    for log in drives.logs["van-d"]:
        drive = load_drive([log], config)
        truth, mag = drive.truth, drive.mag
        assert truth is not None
        roll, pitch = np.radians(truth.roll_deg), np.radians(truth.pitch_deg)
        diff = wrap_180(
            tilt_heading_deg(fit.calibration.apply(mag), roll, pitch) - tilt_heading_deg(ideal.apply(mag), roll, pitch)
        )
        rms = float(np.sqrt(np.mean(diff**2)))
        print(f"{Path(log).name}: calibration-only heading error {rms:.3f}° RMS")
        assert rms <= HEADING_BOUND_DEG


def test_hard_iron_model_needs_a_current_calibration(drives: DemoFleet) -> None:
    config = load_config(drives.configs["van-d"])
    drive = load_drive(drives.logs["van-d"][:1], config)
    with pytest.raises(CalibrationError) as refused:
        recalibrate(drive, config, None, model="hard-iron")
    assert refused.value.reason == "missing_reference"
