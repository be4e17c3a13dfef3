"""Simulation with truth: heading accuracy with the true calibration, a 20 s disturbance, gyro bias convergence."""

from __future__ import annotations

import numpy as np
import pytest

from headingkit.conventions import wrap_180
from headingkit.fusion import FusionSettings, HeadingFilter, HeadingResult, estimate
from headingkit.fusion.field_trust import FieldState
from headingkit.simulation import SimulatedDrive, simulate

_SETTLE_S = 10.0  # initial convergence (rest at the start) excluded from the error statistics


def _run(drive: SimulatedDrive, *, with_speed: bool = True) -> HeadingResult:
    """The filter on the drive with the true calibration and, by default, a wheel-speed signal.

    Wheel speed as a CAN vehicle reports it: the true speed plus 0.05 m/s white noise (seeded).
    """
    speed = None
    if with_speed:
        speed = drive.speed_mps + np.random.default_rng(7).normal(0.0, 0.05, drive.t.shape)
    return estimate(drive.t, drive.gyr, drive.acc, drive.mag, calibration=drive.calibration_truth(), speed_mps=speed)


def _heading_error(drive: SimulatedDrive, res: HeadingResult) -> np.ndarray:
    return wrap_180(res.heading_deg - drive.heading_deg)


def _rmse(drive: SimulatedDrive, res: HeadingResult) -> float:
    err = _heading_error(drive, res)[drive.t > _SETTLE_S]
    return float(np.sqrt(np.mean(err**2)))


_SEEDS = (0, 1, 2, 3, 4)  # five drives, each with its own trajectory and its own random sensor errors


@pytest.fixture(scope="module")
def drives(drive: SimulatedDrive) -> dict[int, SimulatedDrive]:
    return {seed: drive if seed == 0 else simulate("drive", seed=seed) for seed in _SEEDS}


def test_drive_heading_rmse_meets_issue_target_with_wheel_speed(drives: dict[int, SimulatedDrive]) -> None:
    """The issue's target: heading RMSE ≤ 0.5° with the true calibration, on every one of five drives.

    The simulated accelerometer bias (N(0, 0.05 m/s²) per axis, up to 0.07 m/s² horizontal on seed 4) would tilt
    the level reference by up to 0.4° (× tan(dip 68°) ≈ 1° in heading): it is estimated as two error states, which
    yaw rotation makes observable once the vehicle's own acceleration is removed with the wheel speed.
    """
    figures = {}
    for seed, d in drives.items():
        res = _run(d)
        figures[seed] = _rmse(d, res)
        # No declination configured: true heading equals magnetic heading.
        np.testing.assert_allclose(res.true_heading_deg, res.heading_deg)
    print("\nsimulated drives, heading RMSE with wheel speed:", {k: round(v, 2) for k, v in figures.items()})
    assert max(figures.values()) <= 0.5  # measured 0.22–0.31°


def test_accelerometer_bias_is_learned_with_wheel_speed(drives: dict[int, SimulatedDrive]) -> None:
    """Seed 4 has the largest horizontal accelerometer bias (≈ [0.05, 0.05] m/s²): the estimate must find it."""
    d = drives[4]
    filt = HeadingFilter(calibration=d.calibration_truth())
    speed = d.speed_mps + np.random.default_rng(7).normal(0.0, 0.05, d.t.shape)
    filt.process(d.t, d.gyr, d.acc, d.mag, speed_mps=speed)
    err = np.array(filt.state.acc_bias) - d.errors.acc_bias[:2]
    sigma = np.sqrt(np.diag(filt.state.covariance)[6:8])
    print(f"\naccelerometer bias error {err.round(4)} m/s², filter σ {sigma.round(4)}")
    # Most of the 0.073 m/s² is found after 120 s with a few turns (measured: 0.022 m/s² left, 30 %; the forward
    # axis is the slower one, it shares its signature with errors of the wheel-speed derivative): at most half left.
    assert np.hypot(*err) <= 0.5 * np.hypot(*d.errors.acc_bias[:2])
    # Honest covariance: each axis within 3σ (measured ≤ 1.5σ on seeds 0–4, 120 s and 300 s).
    assert np.all(np.abs(err) <= 3.0 * sigma)


def test_heading_sigma_is_honest_with_wheel_speed(drives: dict[int, SimulatedDrive]) -> None:
    """σ must cover the error, including the phase before the first turn where the accelerometer bias still looks
    like a tilt (≈ 1.5° of heading on seeds 6 and 10 of a wider sweep, with σ ≈ 1.45° there)."""
    for seed, d in drives.items():
        res = _run(d)
        keep = d.t > _SETTLE_S
        z = _heading_error(d, res)[keep] / res.heading_sigma_deg[keep]
        # Normalised error: RMS ≤ 1.5 (measured 0.5–0.6: σ is a little conservative) and never beyond 3σ.
        assert np.sqrt(np.mean(z**2)) <= 1.5, seed
        assert np.abs(z).max() <= 3.0, seed


def test_accelerometer_bias_carried_to_the_next_drive(drives: dict[int, SimulatedDrive]) -> None:
    """A vehicle's second drive, started with the bias its first drive learned, is right before its first turn."""
    from headingkit.fusion import FusionSettings

    first = drives[4]
    filt = HeadingFilter(calibration=first.calibration_truth())
    filt.process(first.t, first.gyr, first.acc, first.mag, speed_mps=first.speed_mps)
    bx, by = filt.state.acc_bias
    second = simulate("drive", duration_s=60.0, seed=14, errors=first.errors)  # same IMU, another drive
    fresh = _rmse(second, _run(second))
    settings = FusionSettings(acc_bias_x_mps2=bx, acc_bias_y_mps2=by)
    speed = second.speed_mps + np.random.default_rng(7).normal(0.0, 0.05, second.t.shape)
    carried = estimate(
        second.t, second.gyr, second.acc, second.mag, calibration=second.calibration_truth(), settings=settings,
        speed_mps=speed,
    )  # fmt: skip
    print(f"\nsecond drive, 60 s: heading RMSE {fresh:.2f}° fresh, {_rmse(second, carried):.2f}° with the bias carried")
    assert _rmse(second, carried) < fresh


def test_drive_without_wheel_speed_degrades_but_stays_bounded(drives: dict[int, SimulatedDrive]) -> None:
    """Without speed the vehicle's own acceleration tilts the accelerometer reference (≈ a/g, times tan(dip) ≈ 2.5
    in heading) and the accelerometer bias cannot be told from it (both body-fixed), so it is not learned.

    Measured 1.33–2.19° with the cross-validated defaults (mean 1.79°; the earlier, BROAD-tuned filter: 0.45–3.16°,
    mean 1.2°): the inclination noise that real handheld data want is looser than a road vehicle without speed
    would like. Bounds: 3.5° on the worst drive, 2.0° on the mean (regression bounds).
    """
    figures = {seed: _rmse(d, _run(d, with_speed=False)) for seed, d in drives.items()}
    print("\nsimulated drives, heading RMSE without wheel speed:", {k: round(v, 2) for k, v in figures.items()})
    assert max(figures.values()) < 3.5
    assert float(np.mean(list(figures.values()))) < 2.0


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_attached_magnet_is_ridden_through_without_recalibration(seed: int) -> None:
    """A magnet stuck to the sensor for 60 s (0.6 H, sensor axes), the EKF alone: the field is not trusted while it
    is there, the offset is fitted from the van's turns and removed (sensor-fixed state), and the heading RMSE over
    the drive stays ≤ 1.0° (measured 0.54–0.67°)."""
    d = simulate("attached-magnet", seed=seed)
    res = _run(d)
    rmse = _rmse(d, res)
    on = d.mag_disturbed
    states = np.bincount(res.field_state[on], minlength=5)
    print(f"\nattached-magnet seed {seed}: heading RMSE {rmse:.2f}°, states while on {states.tolist()}")
    assert rmse <= 1.0
    assert states[FieldState.TRUSTED] < 0.05 * on.sum()  # the raw field with the magnet is never trusted
    fixed = on & (res.field_state == FieldState.SENSOR_FIXED)
    assert fixed.sum() > 0.2 * on.sum()
    magnet = d.hard_iron[fixed] - d.errors.hard_iron
    # The van only yaws: the horizontal (body x, y) part of the magnet's field is what the fit sees.
    error = np.linalg.norm(res.mag_offset[fixed, :2] - magnet[:, :2], axis=1)
    assert np.median(error) < 0.1 * d.field.field_strength_ut
    assert not res.field_state[d.t > d.events[0].t_end_s + 5.0].tolist().count(FieldState.SENSOR_FIXED)


@pytest.mark.parametrize("seed", [0, 1])
def test_magnetic_landmark_is_rejected(seed: int) -> None:
    """Driving past two fixed magnetic sources beside the road: the field near them is rejected (or caught by the
    innovation gate), the gyro carries the heading, RMSE ≤ 1.0° (measured 0.35 / 0.49°)."""
    d = simulate("magnetic-landmark", seed=seed)
    res = _run(d)
    rmse = _rmse(d, res)
    near = d.mag_disturbed
    print(f"\nmagnetic-landmark seed {seed}: heading RMSE {rmse:.2f}°, rejected near the sources "
          f"{res.mag_rejected[near].mean():.0%}")  # fmt: skip
    assert rmse <= 1.0
    assert res.mag_rejected[near].mean() > 0.5


def test_gyro_bias_converges(drive: SimulatedDrive) -> None:
    res = _run(drive)
    err_dps = np.degrees(np.abs(res.gyro_bias - drive.gyro_bias))
    print(f"\ngyro bias error at the end: {err_dps[-1].round(3)} °/s")
    # The issue's target: within 0.05 °/s (per axis, at the end of the drive).
    assert (err_dps[-1] <= 0.05).all()


def test_disturbance_is_rejected_and_sigma_grows(disturbance_drive: SimulatedDrive) -> None:
    d = disturbance_drive
    res = _run(d)
    dist = d.mag_disturbed
    assert dist.sum() > 15 * 200  # the scenario's 20 s at 200 Hz (ramps included)
    err = _heading_error(d, res)
    before = np.abs(err[(d.t > _SETTLE_S) & (d.t < d.t[dist][0])])
    print(
        f"\ndisturbance: max error during {np.abs(err[dist]).max():.2f}° (before it {before.max():.2f}°), "
        f"rejected {res.mag_rejected[dist].mean():.0%}"
    )
    # Most of the disturbed field is rejected (the ramps' first second may pass the gates) ...
    assert res.mag_rejected[dist].mean() > 0.8
    # ... the heading error stays within the issue's 2° during it ...
    assert np.abs(err[dist]).max() <= 2.0
    # ... and σ grows honestly while the gyro carries the heading.
    inside = np.flatnonzero(dist & res.mag_rejected)
    assert res.heading_sigma_deg[inside[-1]] > res.heading_sigma_deg[inside[0]]


def test_true_heading_uses_wmm_declination_at_the_location(short_drive: SimulatedDrive) -> None:
    from headingkit.fusion import FusionSettings
    from headingkit.simulation import DEFAULT_DECIMAL_YEAR, DEFAULT_LOCATION

    lat, lon, alt = DEFAULT_LOCATION
    settings = FusionSettings(latitude_deg=lat, longitude_deg=lon, altitude_m=alt, decimal_year=DEFAULT_DECIMAL_YEAR)
    d = short_drive
    speed = d.speed_mps
    res = estimate(d.t, d.gyr, d.acc, d.mag, calibration=d.calibration_truth(), settings=settings, speed_mps=speed)
    offset = wrap_180(res.true_heading_deg - res.heading_deg)
    np.testing.assert_allclose(offset, d.field.declination_deg, atol=1e-9)
    err = wrap_180(res.true_heading_deg - d.true_heading_deg)[d.t > _SETTLE_S]
    assert np.sqrt(np.mean(err**2)) < 1.0  # true heading as good as magnetic (same error budget as above)


def test_long_drive_does_not_drift() -> None:
    """A 15-minute drive with wheel speed: the heading stays within the short drives' accuracy all along, and the
    estimated field direction β stays inside its prior (its Gauss–Markov mean decays between measurements; were it
    a random walk, a slow gyro-bias error would pull β and the heading with it, ≈ 1.8° after 20 minutes)."""
    d = simulate("drive", duration_s=900.0, seed=0)
    res = _run(d)
    err = _heading_error(d, res)[d.t > _SETTLE_S]
    rmse = float(np.sqrt(np.mean(err**2)))
    beta = np.degrees(np.abs(res.field_direction))
    print(f"\n900 s drive: heading RMSE {rmse:.2f}° (max {np.abs(err).max():.2f}°), |β| max {beta.max():.2f}°")
    assert rmse <= 0.5
    assert beta.max() <= 3.0 * FusionSettings().mag_direction_sigma_deg
