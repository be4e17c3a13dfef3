"""The simulated GNSS receiver and the new scenarios: noise as specified, truth recorded, nothing else changed."""

from __future__ import annotations

import numpy as np
import pytest

from headingkit.conventions import wrap_180
from headingkit.errors import ConfigError
from headingkit.simulation import simulate
from headingkit.simulation.gnss import radii_of_curvature
from headingkit.simulation.scenarios import MOUNTING_ERROR_DEG


def _position_error_m(gnss, lat0: float) -> np.ndarray:
    r_m, r_n = radii_of_curvature(lat0)
    dn = np.radians(gnss.latitude_deg - gnss.true_latitude_deg) * r_m
    de = np.radians(gnss.longitude_deg - gnss.true_longitude_deg) * r_n * np.cos(np.radians(lat0))
    return np.hypot(dn, de)


def test_receiver_noise_is_realistic_and_truth_consistent() -> None:
    drive = simulate("drive", duration_s=600.0, seed=2, gnss_rate_hz=5.0)
    g = drive.gnss
    assert g is not None and len(g) == 3001 and g.rate_hz == 5.0
    # fixes are IMU sample times; the truth is the drive's own speed and heading
    k = np.rint(g.t * drive.rate_hz).astype(int)
    np.testing.assert_allclose(g.t, drive.t[k])
    np.testing.assert_allclose(g.true_speed_mps, drive.speed_mps[k] * 1.0, rtol=0.05, atol=0.02)  # grade cos
    moving = g.true_speed_mps > 1.0
    assert np.abs(wrap_180(g.true_course_deg - drive.true_heading_deg[k]))[moving].max() < 1e-6
    # position error 0.5–2 m RMS (automotive receiver without corrections)
    rms = float(np.sqrt(np.mean(_position_error_m(g, drive.field.lat_deg) ** 2)))
    assert 0.5 <= rms <= 2.0, rms
    # course noise σ_v / v: about 0.05 / 10 rad = 0.3° at 10 m/s, and it grows as the vehicle slows
    err = np.radians(wrap_180(g.course_deg - g.true_course_deg))
    fast = g.true_speed_mps > 10.0
    slow = (g.true_speed_mps > 1.0) & (g.true_speed_mps < 3.0)
    assert fast.sum() > 100 and slow.sum() > 20
    ratio = np.std(err[fast] * g.true_speed_mps[fast]) / g.errors.velocity_sigma_mps
    assert 0.8 < ratio < 1.2, ratio
    assert np.std(err[slow]) > 2.0 * np.std(err[fast])


def test_gnss_leaves_the_imu_samples_unchanged() -> None:
    base = simulate("drive", duration_s=60.0, seed=5)
    with_gnss = simulate("drive", duration_s=60.0, seed=5, gnss_rate_hz=10.0)
    assert base.gnss is None and with_gnss.gnss is not None
    for name in ("gyr", "acc", "mag", "quat_nb", "speed_mps"):
        np.testing.assert_array_equal(getattr(base, name), getattr(with_gnss, name))


@pytest.mark.parametrize("rate", [0.5, 11.0])
def test_gnss_rate_is_checked(rate: float) -> None:
    with pytest.raises(ConfigError, match="gnss rate"):
        simulate("drive", duration_s=5.0, gnss_rate_hz=rate)


def test_mounting_error_scenario() -> None:
    drive = simulate("mounting-error", seed=0)
    assert drive.duration_s == 300.0 and drive.gnss is not None and drive.gnss.rate_hz == 5.0
    yaw = np.degrees(np.arctan2(drive.mounting[1, 0], drive.mounting[0, 0]))
    assert yaw == pytest.approx(MOUNTING_ERROR_DEG)
    # a yaw-only drive with straight stretches at speed for the GNSS course
    assert np.percentile(np.abs(drive.roll_deg), 99) < 6.0 and np.percentile(np.abs(drive.pitch_deg), 99) < 6.0
    straight = (np.abs(np.degrees(drive.omega_body[:, 2])) < 1.0) & (drive.speed_mps > 4.0)
    assert straight.mean() > 0.2
    turned = np.degrees(np.cumsum(drive.omega_body[:, 2]) / drive.rate_hz)
    assert turned.max() - turned.min() > 360.0
    # the given mounting is composed with the error
    tilted = simulate("mounting-error", duration_s=10.0, mounting=np.diag([1.0, -1.0, -1.0]))
    np.testing.assert_allclose(tilted.mounting @ np.diag([1.0, -1.0, -1.0]).T, drive.mounting, atol=1e-12)
    assert simulate("mounting-error", duration_s=10.0, gnss_rate_hz=0).gnss is None


def test_fast_laps_scenario() -> None:
    drive = simulate("fast-laps", seed=0)
    lateral = np.abs(drive.specific_force_body[:, 1])
    assert lateral.max() > 9.0  # about 1 g in the turns
    assert drive.speed_mps.max() > 11.0
    turn = drive.omega_body[:, 2]
    assert (np.degrees(turn) > 20).any() and (np.degrees(turn) < -20).any()  # both ways


def test_slice_keeps_the_fixes_inside() -> None:
    drive = simulate("drive", duration_s=30.0, seed=1, gnss_rate_hz=2.0)
    part = drive.slice(2000, 4001)
    assert part.gnss is not None
    assert part.gnss.t.min() >= part.t[0] and part.gnss.t.max() <= part.t[-1] and len(part.gnss) == 21
