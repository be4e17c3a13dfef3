"""Must show (issue 16): `calibrate` on an ordinary drive — yaw only, no tumble.

* `auto` on a simulated yaw-only drive CSV with gyro columns succeeds with `ground` and the z hard iron within 2 %
  of H given lat/lon (where the raw accelerometer made it refuse, and `auto` asked for "more orientations");
* on fast laps (up to ~1 g lateral: the accelerometer is no tilt reference) the fit succeeds, its heading error is
  no worse than a plain 2-D circle fit's, and its expected heading error is within 2× of the measured one;
* every unit works with --lat-deg/--lon-deg (tesla too), the field-strength gate follows the model, refusals give
  advice that fits the data.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from headingkit.calibration import Calibration, fit
from headingkit.calibration.sampling import tilt_heading_deg
from headingkit.conventions import quat_from_euler, quat_to_matrix, wrap_180
from headingkit.errors import CalibrationError
from headingkit.simulation import simulate
from headingkit.simulation.drive import SimulatedDrive

BERLIN = ("--lat-deg", "52.52", "--lon-deg", "13.40")  # the simulator's default location
Z_HARD_IRON_BOUND = 0.02  # of H: the bound


def _csv(cli, tmp: Path, scenario: str, *extra: str) -> Path:  # type: ignore[no-untyped-def]
    out = tmp / f"{scenario}.csv"
    done = cli("simulate", "--scenario", scenario, "--out", str(out), "--errors-seed", "0", *extra)
    assert done.returncode == 0, done.stderr
    return out


def _json(stdout: str) -> dict:  # type: ignore[type-arg]
    return json.loads(stdout[stdout.index("{") :])


def _drive(scenario: str) -> SimulatedDrive:
    return simulate(scenario, errors_seed=0, seed=0)


def _reference_grid(tilt_deg: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """36 headings × {level, ±tilt roll, ±tilt pitch} (the expected heading error's reference attitudes)."""
    yaw = np.radians(np.arange(0.0, 360.0, 10.0))
    tilts = [(0.0, 0.0)] + ([(tilt_deg, 0.0), (-tilt_deg, 0.0), (0.0, tilt_deg), (0.0, -tilt_deg)] if tilt_deg else [])
    roll = np.concatenate([np.full(yaw.size, np.radians(r)) for r, _ in tilts])
    pitch = np.concatenate([np.full(yaw.size, np.radians(p)) for _, p in tilts])
    return roll, pitch, np.tile(yaw, len(tilts))


def measured_heading_error_deg(drive: SimulatedDrive, heading_of, tilt_deg: float) -> float:  # type: ignore[no-untyped-def]
    """RMS heading error (deg) of a calibration on the true sensor's noise-free readings at the reference attitudes
    (level only for the 2-D fits, which cannot compensate tilt) — the quantity the expected error predicts."""
    roll, pitch, yaw = _reference_grid(tilt_deg)
    r_bn = np.swapaxes(quat_to_matrix(quat_from_euler(roll, pitch, yaw)), -1, -2)
    h_body = r_bn @ drive.field.ned_ut(magnetic=True)
    e = drive.errors
    raw = (h_body @ drive.mounting) @ (e.soft_iron @ e.misalignment).T + drive.hard_iron[0]
    err = wrap_180(heading_of(raw, roll, pitch) - np.degrees(yaw))
    return float(np.sqrt(np.mean(err**2)))


def tilt_heading(cal: Calibration):  # type: ignore[no-untyped-def]
    return lambda raw, roll, pitch: tilt_heading_deg(cal.apply(raw), roll, pitch)


def level_heading(cal: Calibration):  # type: ignore[no-untyped-def]
    def heading(raw, roll, pitch):  # type: ignore[no-untyped-def]
        c = cal.apply(raw)
        return np.degrees(np.arctan2(-c[:, 1], c[:, 0])) % 360.0

    return heading


def circle_fit_heading(mag: np.ndarray):  # type: ignore[no-untyped-def]
    """A plain 2-D circle fit (Kåsa: centre and radius by linear least squares) of the horizontal raw field."""
    x, y = mag[:, 0], mag[:, 1]
    sol, *_ = np.linalg.lstsq(np.column_stack([x, y, np.ones_like(x)]), x * x + y * y, rcond=None)
    cx, cy = sol[0] / 2.0, sol[1] / 2.0

    def heading(raw, roll, pitch):  # type: ignore[no-untyped-def]
        return np.degrees(np.arctan2(-(raw[:, 1] - cy), raw[:, 0] - cx)) % 360.0

    return heading


def test_auto_on_a_yaw_only_drive_csv_is_ground(cli, tmp_path) -> None:  # type: ignore[no-untyped-def]
    drive = _drive("ground-calibration")
    csv_path = _csv(cli, tmp_path, "ground-calibration")
    done = cli("calibrate", str(csv_path), *BERLIN, "--json", "--out", str(tmp_path / "cal.toml"))
    assert done.returncode == 0, done.stderr
    doc = _json(done.stdout)
    cal = Calibration.load(tmp_path / "cal.toml")
    assert cal.model == "ground" and "gyro-aided gravity" in doc["calibration"]["model"] + cal.reason
    h = cal.field_strength
    z_error = abs(cal.hard_iron[2] - drive.hard_iron[0, 2]) / h
    measured = measured_heading_error_deg(drive, tilt_heading(cal), 10.0)
    print(f"ground-calibration CSV: auto → {cal.model}; z hard iron off by {z_error:.2%} of H; heading error "
          f"{measured:.3f}° (expected {cal.expected_heading_error_deg:.3f}°); {cal.reason}")  # fmt: skip
    assert z_error <= Z_HARD_IRON_BOUND


def test_the_raw_accelerometer_alone_is_not_enough(tmp_path) -> None:  # type: ignore[no-untyped-def]
    """Without the gyro the ground model sees a tilt corrupted by every turn: it refuses (auto falls back to planar
    and says what to add)."""
    drive = _drive("ground-calibration")
    h, dip = drive.field.field_strength_ut, drive.field.dip_deg
    with pytest.raises(CalibrationError) as err:
        fit(drive.mag, accel=drive.acc, model="ground", field_strength=h, dip_deg=dip)
    assert err.value.reason == "poorly_determined" and "gyro" in str(err.value)
    cal = fit(drive.mag, accel=drive.acc, field_strength=h, dip_deg=dip)
    assert cal.model == "planar" and "ground fit was refused" in cal.reason
    assert any("gx,gy,gz" in w for w in cal.warnings)
    aided = fit(drive.mag, accel=drive.acc, gyro=drive.gyr, t=drive.t, field_strength=h, dip_deg=dip)
    assert aided.model == "ground"


def test_fast_laps(cli, tmp_path) -> None:  # type: ignore[no-untyped-def]
    drive = _drive("fast-laps")
    csv_path = _csv(cli, tmp_path, "fast-laps")
    done = cli("calibrate", str(csv_path), *BERLIN, "--json", "--out", str(tmp_path / "laps.toml"))
    assert done.returncode == 0, done.stderr
    cal = Calibration.load(tmp_path / "laps.toml")
    assert cal.model in ("ground", "planar")
    if cal.model == "ground":
        measured = measured_heading_error_deg(drive, tilt_heading(cal), 10.0)
        circle = measured_heading_error_deg(drive, circle_fit_heading(drive.mag), 0.0)  # level: the best it can do
    else:
        measured = measured_heading_error_deg(drive, level_heading(cal), 0.0)
        circle = measured_heading_error_deg(drive, circle_fit_heading(drive.mag), 0.0)
    expected = cal.expected_heading_error_deg
    print(f"fast laps: auto → {cal.model}; heading error {measured:.3f}° vs 2-D circle fit {circle:.3f}°; expected "
          f"{expected:.3f}°; {cal.reason}")  # fmt: skip
    assert measured <= circle
    assert 0.5 * measured <= expected <= 2.0 * measured


@pytest.fixture(scope="module")
def yaw_only_drive() -> SimulatedDrive:
    return _drive("ground-calibration")


@pytest.mark.parametrize(("units", "scale"), [("nT", 1e3), ("G", 1e-2), ("T", 1e-6), ("raw", 37.0)])
def test_every_unit_works_with_lat_lon(cli, tmp_path, yaw_only_drive, units: str, scale: float) -> None:  # type: ignore[no-untyped-def]
    """The WMM field is converted to the input's unit (tesla too); raw counts (here 37 per µT) take the dip only."""
    drive = yaw_only_drive
    path = tmp_path / f"{units}.csv"
    cols = np.column_stack([drive.mag * scale, drive.acc, drive.gyr, drive.t])
    np.savetxt(path, cols, delimiter=",", header="mx,my,mz,ax,ay,az,gx,gy,gz,t", comments="", fmt="%.10g")
    done = cli("calibrate", str(path), *BERLIN, "--units", units, "--json")
    assert done.returncode == 0, done.stderr
    doc = _json(done.stdout)
    cal = doc["calibration"]
    assert cal["model"] == "ground" and cal["units"] == units
    h_input = drive.field.field_strength_ut * scale
    # a known unit gets WMM's H converted (1 %: the WMM date); raw counts get H from the horizontal radius and the
    # dip, which carries the horizontal soft iron's scale (5 %)
    assert cal["field_strength"] == pytest.approx(h_input, rel=0.05 if units == "raw" else 0.01)
    assert abs(cal["hard_iron"][2] - drive.hard_iron[0, 2] * scale) <= Z_HARD_IRON_BOUND * h_input
    assert ("dip only" in doc["wmm"]) == (units == "raw")


def test_the_field_strength_gate_follows_the_model() -> None:
    """A planar fit measures the horizontal field: near the magnetic pole it is far below 10 µT, and that is not a
    reason to refuse; a total field out of range still is."""
    from headingkit.calibration import FitSettings
    from headingkit.calibration.sampling import sample_static

    steep = sample_static(2000, field_strength=58.0, dip_deg=86.0, attitudes="planar", max_tilt_deg=2.0, noise=0.05)
    settings = FitSettings(field_range=(10.0, 100.0))
    cal = fit(steep.mag, dip_deg=86.0, settings=settings)  # horizontal 4 µT, total 58 µT: plausible
    # the measured horizontal field (≈ 4 µT times the soft iron's scale) is below 10 µT: judged as a total field
    assert cal.model == "planar" and cal.field_strength < 10.0
    wrong_unit = sample_static(2000, field_strength=5800.0, dip_deg=60.0, attitudes="planar", max_tilt_deg=2.0)
    with pytest.raises(CalibrationError, match="plausible range") as err:
        fit(wrong_unit.mag, dip_deg=60.0, settings=settings)
    assert err.value.reason == "field_strength_implausible"


def test_refusals_on_a_yaw_only_drive_give_advice_that_fits(tmp_path) -> None:  # type: ignore[no-untyped-def]
    drive = simulate("ground-calibration", duration_s=150.0, errors_seed=0, seed=1)
    # a sphere model on yaw-only data: refused, pointing at auto and the location
    with pytest.raises(CalibrationError, match="only yaws") as err:
        fit(drive.mag, accel=drive.acc, model="full")
    assert err.value.reason == "planar_data"
    # auto without H and dip: planar, and the warning says what would give the ground model
    cal = fit(drive.mag, accel=drive.acc, gyro=drive.gyr, t=drive.t)
    assert cal.model == "planar" and any("--lat-deg/--lon-deg" in w for w in cal.warnings)
    # half a circle: drive full circles both ways
    half = drive.slice(0, 5000)
    with pytest.raises(CalibrationError, match="full circles both ways") as err:
        fit(half.mag, accel=half.acc, gyro=half.gyr, t=half.t, field_strength=drive.field.field_strength_ut,
            dip_deg=drive.field.dip_deg)  # fmt: skip
    assert err.value.reason in ("ill_conditioned", "insufficient_coverage")
