"""GNSS course over ground as a heading measurement in the EKF (``[fusion] gnss_course``)."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest

from headingkit.errors import ConfigError
from headingkit.fusion import FusionSettings, HeadingFilter, HeadingResult, estimate
from headingkit.gnss import GnssCourse, GnssFixes, GnssSettings, course_sigma_rad
from headingkit.recal.batch import run_with_recalibration
from headingkit.recal.settings import RecalSettings
from headingkit.simulation import MagEvent, SimulatedDrive, simulate

DISTURBANCE_START_S, DISTURBANCE_S = 90.0, 120.0


def _fixes(drive: SimulatedDrive) -> GnssFixes:
    g = drive.gnss
    assert g is not None
    return GnssFixes(g.t, np.radians(g.course_deg), g.speed_mps)


def _settings(drive: SimulatedDrive, **kw: object) -> FusionSettings:
    return FusionSettings(declination_deg=math.degrees(drive.field.declination_rad), **kw)  # type: ignore[arg-type]


def _error_deg(res: HeadingResult, drive: SimulatedDrive, start: int = 0) -> np.ndarray:
    """Heading error (deg) of ``res``, whose first sample is the drive's sample ``start``."""
    truth = drive.true_heading_deg[start : start + len(res)]
    return (res.true_heading_deg - truth + 180.0) % 360.0 - 180.0


def _rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x))))


@pytest.fixture(scope="module")
def long_disturbance() -> SimulatedDrive:
    """300 s of ``drive`` with a 120 s world-fixed disturbance that turns the horizontal field (0.1·H across it,
    ramped over 5 s): |B| and dip barely change, so the field looks trustworthy while pointing ~13° off."""
    probe = simulate("drive", duration_s=1.0, seed=1)
    h, d = probe.field.field_strength_ut, probe.field.declination_rad
    event = MagEvent(kind="disturbance", t_start_s=DISTURBANCE_START_S, duration_s=DISTURBANCE_S, ramp_s=5.0,
                     vector_ut=(-0.1 * h * math.sin(d), 0.1 * h * math.cos(d), 0.0))  # fmt: skip
    return simulate("drive", duration_s=300.0, seed=1, events=[event], gnss_rate_hz=5.0)


def test_gnss_course_bounds_heading_through_a_long_disturbance(long_disturbance: SimulatedDrive) -> None:
    drive = long_disturbance
    cal = drive.calibration_truth()
    during = (drive.t >= DISTURBANCE_START_S) & (drive.t < DISTURBANCE_START_S + DISTURBANCE_S)
    without = estimate(drive.t, drive.gyr, drive.acc, drive.mag, calibration=cal, settings=_settings(drive))
    with_gnss = estimate(drive.t, drive.gyr, drive.acc, drive.mag, calibration=cal,
                         settings=_settings(drive, gnss_course=True), gnss=_fixes(drive))  # fmt: skip
    e_without, e_with = _error_deg(without, drive), _error_deg(with_gnss, drive)
    # The disturbance fools the magnetometer alone (measured 6.9° RMS while it lasts): the test has teeth.
    assert _rms(e_without[during]) > 3.0
    # The must-show figure: heading RMSE ≤ 1° with GNSS (measured 0.15° during, 0.14° over the whole drive).
    assert _rms(e_with[during]) <= 1.0
    assert _rms(e_with) <= 1.0
    # Most fixes at speed on straights are used; the reported σ is of the size of the error (honest to 2×).
    assert with_gnss.course_used.sum() > 0.3 * len(drive.gnss.t)  # type: ignore[union-attr]
    sigma = float(np.sqrt(np.mean(np.square(with_gnss.heading_sigma_deg[during]))))
    assert 0.5 < sigma / _rms(e_with[during]) < 2.0
    assert not with_gnss.course_used[~with_gnss.updated].any()


def test_low_speed_fixes_are_ignored(long_disturbance: SimulatedDrive) -> None:
    """σ grows as the speed falls: below ``min_speed_mps`` a course is no reference and the EKF is unchanged by it,
    however wrong it is."""
    drive = long_disturbance
    n = 60 * 200  # the first minute
    fixes = _fixes(drive)
    keep = fixes.t <= drive.t[n - 1]
    wrong = GnssFixes(fixes.t[keep], (fixes.course_rad[keep] + 1.5) % (2 * math.pi), np.full(keep.sum(), 2.0))
    cal = drive.calibration_truth()
    on = _settings(drive, gnss_course=True)
    args = (drive.t[:n], drive.gyr[:n], drive.acc[:n], drive.mag[:n])
    without = estimate(*args, calibration=cal, settings=on)
    slow = estimate(*args, calibration=cal, settings=on, gnss=wrong)
    for f in dataclasses.fields(HeadingResult):
        if f.name != "final_state":
            np.testing.assert_array_equal(getattr(slow, f.name), getattr(without, f.name), err_msg=f.name)
    assert not slow.course_used.any() and np.isnan(slow.course_innovation).all()
    # The same wrong courses at speed do move the heading (the comparison above can fail).
    fast = estimate(
        *args, calibration=cal, settings=on, gnss=dataclasses.replace(wrong, speed_mps=np.full(keep.sum(), 15.0))
    )
    assert fast.course_used.any() and not np.array_equal(fast.quat, without.quat)


def test_the_course_is_weighted_by_its_sigma(long_disturbance: SimulatedDrive) -> None:
    """One fix 3° off the filter's heading on a straight: the heading moves by the Kalman fraction P / (P + σ²),
    σ from the speed (the faster, the more); below ``min_speed_mps`` not at all."""
    drive = long_disturbance
    cal = drive.calibration_truth()
    settings = _settings(drive, gnss_course=True)
    # a straight stretch after the first minute (|yaw rate| < 0.5°/s for a second)
    rate = np.abs(drive.omega_body[:, 2])
    quiet = np.convolve(rate < math.radians(0.5), np.ones(200), mode="same") >= 200
    k = int(np.flatnonzero(quiet & (drive.t > 60.0) & (drive.speed_mps > 5.0))[0])
    lead = HeadingFilter(settings, calibration=cal)
    lead.process(drive.t[:k], drive.gyr[:k], drive.acc[:k], drive.mag[:k])
    start = lead.state
    seg = tuple(v[k : k + 40] for v in (drive.t, drive.gyr, drive.acc, drive.mag))  # 0.2 s: two updates
    base = HeadingFilter(settings, calibration=cal, state=start).process(*seg)
    p = math.radians(float(base.heading_sigma_deg[5])) ** 2
    offset_deg = 3.0
    moved = []
    for speed in (20.0, 6.0, 4.0, 2.0):
        sigma = course_sigma_rad(np.array([speed]), GnssSettings())
        valid = np.array([speed >= GnssSettings().min_speed_mps])
        course = GnssCourse(seg[0][5:6], np.radians(base.true_heading_deg[5:6] + offset_deg), np.array([speed]),
                            np.where(valid, sigma, np.inf), valid)  # fmt: skip
        res = HeadingFilter(settings, calibration=cal, state=start).process(*seg, course=course)
        delta = float((res.heading_deg[-1] - base.heading_deg[-1] + 180.0) % 360.0 - 180.0)
        moved.append(delta)
        if valid[0]:
            assert res.course_used.sum() == 1
            assert math.degrees(float(np.nanmax(res.course_innovation))) == pytest.approx(offset_deg, abs=0.05)
            # 10 %: P grows a little from sample k+5 to the block end; the magnetometer update shares the block
            assert delta == pytest.approx(offset_deg * p / (p + float(sigma[0]) ** 2), rel=0.1)
    assert moved[0] > moved[1] > moved[2] > 0.0 and moved[3] == 0.0


def test_a_course_needs_the_setting(long_disturbance: SimulatedDrive) -> None:
    drive = long_disturbance
    with pytest.raises(ConfigError, match="gnss_course"):
        estimate(drive.t[:100], drive.gyr[:100], drive.acc[:100], drive.mag[:100], gnss=_fixes(drive))
    with pytest.raises(ConfigError, match="gnss_course"):
        FusionSettings(gnss_course="yes")  # type: ignore[arg-type]
    with pytest.raises(ConfigError, match="gnss_chi2_gate"):
        FusionSettings(gnss_chi2_gate=0.0)


def test_recalibration_run_uses_the_course_whatever_the_chunking(long_disturbance: SimulatedDrive) -> None:
    """run_with_recalibration passes the fixes to the EKF with [fusion] gnss_course; its results do not depend on
    the chunk size (filter restored and re-run when the recalibrator changes its output)."""
    drive = long_disturbance
    n = 150 * 200
    fixes = _fixes(drive)
    fixes = fixes.select(fixes.t <= drive.t[n - 1])
    on = _settings(drive, gnss_course=True)
    args = (drive.t[:n], drive.gyr[:n], drive.acc[:n], drive.mag[:n])
    a, b = (
        run_with_recalibration(*args, calibration=drive.calibration_truth(), settings=RecalSettings(), gnss=fixes,
                               fusion_settings=on, declination_rad=drive.field.declination_rad, chunk=chunk)
        for chunk in (512, 97)
    )  # fmt: skip
    np.testing.assert_array_equal(a.heading.quat, b.heading.quat)
    np.testing.assert_array_equal(a.heading.course_used, b.heading.course_used)
    assert a.heading.course_used.sum() > 100
    during = (drive.t[:n] >= DISTURBANCE_START_S) & (drive.t[:n] < drive.t[n - 1])
    assert _rms(_error_deg(a.heading, drive)[during]) <= 1.0


def test_a_wrong_heading_is_reacquired_from_the_course() -> None:
    """A calibration 0.15 H off in hard iron starts the heading ~20° wrong: the χ² gate refuses the courses at first,
    and after ``gnss_max_rejection_s`` of refusals the heading is the suspect and taken from the course."""
    drive = simulate("drive", duration_s=120.0, seed=1, gnss_rate_hz=5.0)
    truth = drive.calibration_truth()
    wrong = dataclasses.replace(truth, hard_iron=truth.hard_iron + np.array([0.15 * truth.field_strength, 0.0, 0.0]))
    late = drive.t >= 30.0
    runs = {}
    for max_rejection in (10.0, 1e9):
        settings = _settings(drive, gnss_course=True, gnss_max_rejection_s=max_rejection)
        res = estimate(drive.t, drive.gyr, drive.acc, drive.mag, calibration=wrong, settings=settings,
                       gnss=_fixes(drive))  # fmt: skip
        runs[max_rejection] = res, _error_deg(res, drive)
    res, err = runs[10.0]
    first_evaluated = drive.t[np.flatnonzero(np.isfinite(res.course_innovation))[0]]
    first_used = drive.t[np.flatnonzero(res.course_used)[0]]
    assert np.abs(err[drive.t < 10.0]).min() > 10.0  # the wrong start (measured ~20°)
    assert 9.5 <= first_used - first_evaluated < 12.0  # refused for 10 s of usable courses, then re-acquired
    assert _rms(err[late]) < 0.5  # measured 0.12°
    # Without re-acquisition the magnetometer alone has to find its way (measured 16° RMS from 30 to 60 s).
    assert _rms(runs[1e9][1][late & (drive.t < 60.0)]) > 5.0
