"""One implementation: live step == batch, and a run split in two with the state carried over == one run."""

from __future__ import annotations

import dataclasses

import numpy as np

from headingkit.fusion import FusionSettings, HeadingFilter, HeadingResult, estimate
from headingkit.gnss import GnssFixes, course_references
from headingkit.simulation import SimulatedDrive, simulate

_COMPARED = (
    "quat",
    "heading_deg",
    "true_heading_deg",
    "heading_sigma_deg",
    "gyro_bias",
    "covariance_diag",
    "mag_offset",
    "field_direction",
    "field_state",
)
_FLAGS = ("mag_rejected", "acc_rejected", "at_rest", "skipped", "time_gap", "updated")


def _messy(drive: SimulatedDrive) -> tuple[np.ndarray, ...]:
    """The drive with a NaN gyro sample, a NaN field, a repeated time stamp and a 2 s gap."""
    t, g, a, m = drive.t.copy(), drive.gyr.copy(), drive.acc.copy(), drive.mag.copy()
    g[700] = np.nan
    m[900:905] = np.nan
    t[1200] = t[1199]
    t[3000:] += 2.0
    return t, g, a, m


def _assert_same(a: HeadingResult, b: HeadingResult, sl: slice = slice(None)) -> None:
    for name in _COMPARED + _FLAGS:
        # Exact equality: every operation is elementwise or summed in sample order, whatever the split.
        np.testing.assert_array_equal(getattr(a, name)[sl], getattr(b, name), err_msg=name)


def test_step_by_step_equals_batch(short_drive: SimulatedDrive) -> None:
    t, g, a, m = _messy(short_drive)
    n = 4000
    cal = short_drive.calibration_truth()
    batch = estimate(t[:n], g[:n], a[:n], m[:n], calibration=cal, settings=FusionSettings(declination_deg=3.0))
    live = HeadingFilter(FusionSettings(declination_deg=3.0), calibration=cal)
    samples = [live.step(t[i], g[i], a[i], m[i]) for i in range(n)]
    for name in _COMPARED + _FLAGS:
        stepped = np.array([getattr(s, name) for s in samples])
        np.testing.assert_array_equal(stepped, getattr(batch, name), err_msg=name)


def test_split_run_with_carried_state_equals_one_run(short_drive: SimulatedDrive) -> None:
    t, g, a, m = _messy(short_drive)
    cal = short_drive.calibration_truth()
    whole = estimate(t, g, a, m, calibration=cal)
    for cut in (1, 2501, 4096, 4097):
        first = estimate(t[:cut], g[:cut], a[:cut], m[:cut], calibration=cal)
        second = estimate(t[cut:], g[cut:], a[cut:], m[cut:], calibration=cal, state=first.final_state)
        _assert_same(whole, first, slice(None, cut))
        _assert_same(whole, second, slice(cut, None))


def test_step_by_step_equals_batch_with_wheel_speed(short_drive: SimulatedDrive) -> None:
    """The speed-compensated path (accelerometer bias learned, speed-dependent rest and low-pass) is the same too."""
    t, g, a, m = _messy(short_drive)
    n = 3000
    speed = short_drive.speed_mps.copy()
    speed[400:420] = np.nan  # a few CAN frames missing: those blocks are not compensated
    cal = short_drive.calibration_truth()
    batch = estimate(t[:n], g[:n], a[:n], m[:n], calibration=cal, speed_mps=speed[:n])
    live = HeadingFilter(calibration=cal)
    samples = [live.step(t[i], g[i], a[i], m[i], speed_mps=speed[i]) for i in range(n)]
    for name in _COMPARED + _FLAGS:
        stepped = np.array([getattr(s, name) for s in samples])
        np.testing.assert_array_equal(stepped, getattr(batch, name), err_msg=name)
    assert np.array_equal(live.state.acc_bias, batch.final_state.acc_bias)
    assert np.any(live.state.acc_bias != 0.0)  # the bias states were exercised


def test_state_is_a_snapshot(short_drive: SimulatedDrive) -> None:
    d = short_drive
    f = HeadingFilter(calibration=d.calibration_truth())
    f.process(d.t[:1000], d.gyr[:1000], d.acc[:1000], d.mag[:1000])
    snap = f.state
    after = f.process(d.t[1000:1500], d.gyr[1000:1500], d.acc[1000:1500], d.mag[1000:1500])
    f.state = snap  # rewind
    again = f.process(d.t[1000:1500], d.gyr[1000:1500], d.acc[1000:1500], d.mag[1000:1500])
    _assert_same(after, again)


def test_calibration_swap_between_samples_with_forced_rejection(short_drive: SimulatedDrive) -> None:
    d = short_drive
    truth = d.calibration_truth()
    wrong = dataclasses.replace(truth, hard_iron=truth.hard_iron + np.array([15.0, 0.0, 0.0]))
    f = HeadingFilter(calibration=wrong)
    out = [f.step(d.t[i], d.gyr[i], d.acc[i], d.mag[i]) for i in range(2000)]
    f.set_calibration(truth)
    # While the caller says the field is not trusted (swap in progress) it is flagged rejected, σ keeps growing.
    forced = [f.step(d.t[i], d.gyr[i], d.acc[i], d.mag[i], force_mag_rejected=True) for i in range(2000, 2400)]
    assert all(s.mag_rejected for s in forced)
    assert forced[-1].heading_sigma_deg > forced[0].heading_sigma_deg
    tail = [f.step(d.t[i], d.gyr[i], d.acc[i], d.mag[i]) for i in range(2400, len(d.t))]
    err = np.array(
        [(s.heading_deg - h + 180.0) % 360.0 - 180.0 for s, h in zip(tail, d.heading_deg[2400:], strict=True)]
    )
    assert len(out) == 2000
    # After the swap to the true calibration the heading converges (last 10 s within 3°, the drive's own level).
    assert np.abs(err[-2000:]).max() < 3.0


def test_step_by_step_equals_batch_with_gnss_course() -> None:
    """The GNSS course update (fixes queued, attached to their sample, applied at its block) is split-invariant:
    fixes handed over early, one step at a time, equal the batch; a split run given all fixes twice equals one run
    (repeats are ignored)."""
    drive = simulate("drive", duration_s=30.0, seed=3, gnss_rate_hz=5.0)
    t, g, a, m = _messy(drive)
    gnss = drive.gnss
    assert gnss is not None
    fixes = GnssFixes(gnss.t + 0.0123, np.radians(gnss.course_deg), gnss.speed_mps)  # between samples
    fixes = fixes.select(fixes.t < t[-1])
    settings = FusionSettings(declination_deg=3.0, gnss_course=True)
    cal = drive.calibration_truth()
    n = 4000
    batch = estimate(t[:n], g[:n], a[:n], m[:n], calibration=cal, settings=settings, gnss=fixes)
    assert batch.course_used.sum() > 20
    course = course_references(fixes.to_true(0.0), np.full(len(fixes), np.nan))
    due = np.searchsorted(t[:n], fixes.t) - 7  # each fix passed 7 samples before the one it belongs to
    live = HeadingFilter(settings, calibration=cal)
    samples = [live.step(t[i], g[i], a[i], m[i], course=course.select(due == i)) for i in range(n)]
    for name in (*_COMPARED, *_FLAGS, "course_used", "course_innovation"):
        stepped = np.array([getattr(s, name) for s in samples])
        np.testing.assert_array_equal(stepped, getattr(batch, name), err_msg=name)
    whole = estimate(t, g, a, m, calibration=cal, settings=settings, gnss=fixes)
    for cut in (2501, 4097):
        first = estimate(t[:cut], g[:cut], a[:cut], m[:cut], calibration=cal, settings=settings, gnss=fixes)
        second = estimate(t[cut:], g[cut:], a[cut:], m[cut:], calibration=cal, settings=settings, gnss=fixes,
                          state=first.final_state)  # fmt: skip
        _assert_same(whole, first, slice(None, cut))
        _assert_same(whole, second, slice(cut, None))
        np.testing.assert_array_equal(whole.course_used, np.concatenate([first.course_used, second.course_used]))
