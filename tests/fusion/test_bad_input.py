"""Bad input: NaN samples, broken time, dead or saturated field, wrong shapes."""

from __future__ import annotations

import numpy as np
import pytest

from headingkit.errors import InputError
from headingkit.fusion import FusionSettings, HeadingFilter, estimate, tilt_heading
from headingkit.simulation import SimulatedDrive


def _arrays(d: SimulatedDrive, n: int = 3000) -> tuple[np.ndarray, ...]:
    cal = d.calibration_truth()
    return d.t[:n].copy(), d.gyr[:n].copy(), d.acc[:n].copy(), cal.apply(d.mag[:n])


def test_nan_sample_is_skipped_and_leaves_the_state_untouched(short_drive: SimulatedDrive) -> None:
    t, g, a, m = _arrays(short_drive)
    f = HeadingFilter()
    f.process(t[:1500], g[:1500], a[:1500], m[:1500])
    before = f.state
    s = f.step(t[1500], [np.nan, 0.0, 0.0], a[1500], m[1500])
    assert s.skipped and s.mag_rejected and s.acc_rejected
    after = f.state
    assert np.array_equal(after.nav.quat, before.nav.quat) and np.array_equal(after.bias, before.bias)
    np.testing.assert_array_equal(after.covariance, before.covariance)
    np.testing.assert_array_equal(after.carry.sums, before.carry.sums)
    # The held output is the last good estimate.
    assert np.isfinite(s.heading_deg)


def test_nan_field_only_rejects_the_field(short_drive: SimulatedDrive) -> None:
    t, g, a, m = _arrays(short_drive)
    m[1000:1100] = np.nan
    res = estimate(t, g, a, m)
    assert res.mag_rejected[1000:1100].all() and not res.skipped[1000:1100].any()
    assert np.isfinite(res.quat).all()


def test_time_going_backwards_or_repeating_is_flagged_not_integrated(short_drive: SimulatedDrive) -> None:
    t, g, a, m = _arrays(short_drive)
    t[1000] = t[999]
    t[2000] = t[1990]
    res = estimate(t, g, a, m)
    assert res.time_gap[1000] and res.time_gap[2000]
    assert np.isfinite(res.quat).all() and np.all(np.diff(res.heading_sigma_deg[5:]) < 5.0)


def test_long_gap_grows_covariance_without_blowing_up(short_drive: SimulatedDrive) -> None:
    t, g, a, m = _arrays(short_drive)
    t[1500:] += 5.0  # 5 s with no data
    res = estimate(t, g, a, m)
    assert res.time_gap[1500]
    # σ jumps by about gap_rate_sigma·gap = 30°/s · 5 s, capped at 180°; it must grow, and stay finite.
    assert res.heading_sigma_deg[1500] > res.heading_sigma_deg[1499] + 20.0
    assert np.isfinite(res.covariance_diag).all() and (res.covariance_diag[:, :3] <= np.pi**2 + 1e-9).all()
    # ... and the field brings it back down within 20 s.
    assert res.heading_sigma_deg[-1] < 5.0


def test_zero_and_saturated_field_are_rejected(short_drive: SimulatedDrive) -> None:
    t, g, a, m = _arrays(short_drive)
    m[1000:1200] = 0.0
    m[2000:2200] = [900.0, 900.0, 900.0]
    res = estimate(t, g, a, m, settings=FusionSettings(mag_range=900.0))
    assert res.mag_rejected[1000:1200].all()
    assert res.mag_rejected[2000:2200].all()
    assert np.isfinite(res.quat).all()


@pytest.mark.parametrize(
    ("shape_g", "shape_a", "shape_m", "match"),
    [((10, 2), (10, 3), (10, 3), "gyr"), ((10, 3), (9, 3), (10, 3), "acc"), ((10, 3), (10, 3), (10,), "mag")],
)
def test_wrong_shapes_are_input_errors(
    shape_g: tuple[int, ...], shape_a: tuple[int, ...], shape_m: tuple[int, ...], match: str
) -> None:
    with pytest.raises(InputError, match=match):
        estimate(np.arange(10) * 0.01, np.zeros(shape_g), np.zeros(shape_a), np.zeros(shape_m))


def test_step_wrong_shape_is_an_input_error() -> None:
    with pytest.raises(InputError, match="acc"):
        HeadingFilter().step(0.0, [0.0, 0.0, 0.0], [0.0, 9.8], [20.0, 0.0, 40.0])
    with pytest.raises(InputError, match="t must"):
        estimate(np.zeros((3, 1)), np.zeros((3, 3)), np.zeros((3, 3)), np.zeros((3, 3)))


def test_no_usable_sample_leaves_filter_uninitialised() -> None:
    res = estimate(np.arange(5.0), np.zeros((5, 3)), np.zeros((5, 3)), np.zeros((5, 3)))
    assert res.skipped.all() and np.isnan(res.quat).all()


def test_restart_attitude_keeps_what_was_learned_of_the_sensors(short_drive: SimulatedDrive) -> None:
    """After a long IMU gap the attitude is acquired afresh from the next sample; the gyro bias (and β, the field
    reference) carry on, and the heading is right again from the first samples."""
    t, g, a, m = _arrays(short_drive, n=5000)
    f = HeadingFilter()
    f.process(t[:3000], g[:3000], a[:3000], m[:3000])
    learned = f.state
    f.restart_attitude()
    s = f.step(t[4000], g[4000], a[4000], m[4000])
    after = f.state
    np.testing.assert_array_equal(after.bias, learned.bias)
    assert after.nav.field_direction == learned.nav.field_direction
    assert after.magnetic.norm == learned.magnetic.norm
    assert not after.keep_learned  # used once
    # the attitude is the new sample's own tilt-compensated one (not the old one integrated on)
    expected = tilt_heading(a[4000], m[4000])
    np.testing.assert_allclose(s.quat, expected.quat, atol=1e-12)
