"""The online recalibration's GNSS course gate: a candidate must agree with the course where there is one."""

from __future__ import annotations

import math

import numpy as np
import pytest
from recal_helpers import truth_calibration

from headingkit.gnss import GnssFixes, heading_offset
from headingkit.recal import RecalSettings
from headingkit.recal.batch import run_with_recalibration
from headingkit.recal.course import CourseCheck, CourseReference
from headingkit.simulation import simulate

GNSS_HZ = 5.0


@pytest.fixture(scope="module")
def change_drive():  # type: ignore[no-untyped-def]
    """400 s at 50 Hz: a hard-iron step of 20 % H at 120 s, a GNSS receiver at 5 Hz."""
    return simulate("hard-iron-change", duration_s=400.0, rate_hz=50.0, seed=0, gnss_rate_hz=GNSS_HZ)


def _fixes(drive) -> GnssFixes:  # type: ignore[no-untyped-def]
    g = drive.gnss
    return GnssFixes(g.t, np.radians(g.course_deg), g.speed_mps, g.latitude_deg, g.longitude_deg)


def _references(drive, t_from: float) -> list[CourseReference]:  # type: ignore[no-untyped-def]
    """Course references at the straight, fast fixes after ``t_from`` (truth attitude for the tilt)."""
    g = drive.gnss
    decl = math.radians(drive.field.declination_deg)
    out = []
    for j in range(len(g)):
        k = round(g.t[j] * drive.rate_hz)
        if g.t[j] < t_from or g.true_speed_mps[j] < 3.0 or abs(drive.omega_body[k, 2]) > math.radians(2.0):
            continue
        course = math.radians(g.course_deg[j]) - decl
        out.append(CourseReference(float(g.t[j]), drive.mag[k], drive.quat_nb[k], course, math.radians(0.5)))
    return out


def test_judge_rejects_a_yaw_error_and_keeps_a_good_calibration(change_drive) -> None:  # type: ignore[no-untyped-def]
    good = truth_calibration(change_drive, 300.0)
    refs = tuple(_references(change_drive, 150.0))
    assert len(refs) > 100
    check = CourseCheck(refs, baseline=None)
    ok, metrics = check.judge(good, 2.0, 20)
    assert ok and abs(metrics["course_offset_deg"]) < 0.5, metrics
    bad_ok, bad = check.judge(good.turned(math.radians(5.0)), 2.0, 20)
    # turning the output by +5° adds 5° to every heading: course − heading drops by 5°
    assert not bad_ok and bad["course_offset_deg"] == pytest.approx(-5.0, abs=0.5), bad
    # too few references: nothing to judge
    assert CourseCheck(refs[:5], None).judge(good.turned(math.radians(5.0)), 2.0, 20)[0]


def test_baseline_removes_the_vehicles_own_offset(change_drive) -> None:  # type: ignore[no-untyped-def]
    """A vehicle whose trusted calibration is 3° off the course (e.g. a mounting error) is not held against a
    candidate that is off by the same 3°; one off by a further 4° is rejected."""
    refs = _references(change_drive, 150.0)
    mounted = truth_calibration(change_drive, 300.0).turned(math.radians(3.0))
    diffs = [r.course_rad for r in refs]
    base = heading_offset([r.t for r in refs], np.array(diffs) - np.array([0.0] * len(refs)))
    assert base.n == len(refs)
    from headingkit.recal.course import calibration_heading_rad

    h = calibration_heading_rad(mounted, np.array([r.mag for r in refs]), np.array([r.quat_nb for r in refs]))
    baseline = heading_offset([r.t for r in refs], np.array(diffs) - h)
    check = CourseCheck(tuple(refs), baseline)
    assert check.judge(mounted, 2.0, 20)[0]
    assert not check.judge(mounted.turned(math.radians(4.0)), 2.0, 20)[0]


def _run(drive, fitter, gnss: bool):  # type: ignore[no-untyped-def]
    before = truth_calibration(drive, 0.0)
    return run_with_recalibration(
        drive.t, drive.gyr, drive.acc, drive.mag,
        calibration=before,
        settings=RecalSettings(),
        earth_field=drive.field,
        fitter=fitter,
        gnss=_fixes(drive) if gnss else None,
        declination_rad=math.radians(drive.field.declination_deg),
        speed_mps=drive.speed_mps,  # the van's wheel speed: without it the EKF's tilt in turns is ≈ v ω / g off
    )  # fmt: skip


def test_a_candidate_off_in_yaw_is_rejected_online_only_with_gnss(change_drive) -> None:  # type: ignore[no-untyped-def]
    after = truth_calibration(change_drive, 300.0)

    def turned_fitter(data, incumbent, model, earth):  # type: ignore[no-untyped-def]
        return after.turned(math.radians(6.0))

    def right_fitter(data, incumbent, model, earth):  # type: ignore[no-untyped-def]
        return after

    with_gnss = _run(change_drive, turned_fitter, gnss=True)
    reasons = [e.reason for e in with_gnss.events if e.kind == "rejected"]
    assert "course_disagrees" in reasons and not with_gnss.swaps, reasons
    judged = next(e for e in with_gnss.events if e.reason == "course_disagrees")
    m = judged.metrics
    # −6° within 3σ of the two offsets' standard errors plus what the EKF's tilt errors add (not in σ: on a 68°
    # dip a 0.4° roll error is 1° of tilt-compensated heading; measured −5.40 ± 0.12°)
    assert abs(m["course_offset_deg"] + 6.0) <= 3.0 * m["course_offset_sigma_deg"] + 1.0, m
    assert m["course_refs"] >= RecalSettings().min_course_refs
    # the yaw-true candidate passes the same gate and is accepted
    right = _run(change_drive, right_fitter, gnss=True)
    accepted = next(e for e in right.events if e.kind == "accepted")
    # (the same tilt allowance; measured 0.67 ± 0.10°)
    offset, sigma = accepted.metrics["course_offset_deg"], accepted.metrics["course_offset_sigma_deg"]
    assert right.swaps and abs(offset) <= 3.0 * sigma + 1.0
    # without GNSS nothing can tell the turned candidate from the right one
    blind = _run(change_drive, turned_fitter, gnss=False)
    assert blind.swaps and "course_disagrees" not in [e.reason for e in blind.events]
    # every fix was judged and recorded, the usable ones with a finite σ
    assert len(with_gnss.course) == len(change_drive.gnss)
    assert 0.2 < with_gnss.course.valid.mean() < 0.9
    assert np.isfinite(with_gnss.course.sigma_rad[with_gnss.course.valid]).all()


def test_course_feed_does_not_depend_on_the_block_split(change_drive) -> None:  # type: ignore[no-untyped-def]
    """The pipeline hands fixes over block by block: the verdicts and the recalibrator's references are the same."""
    from headingkit.calibration import Calibration
    from headingkit.config import load_config
    from headingkit.pipeline import Pipeline

    config = load_config("configs/simulated.toml")
    d = change_drive.slice(0, 50 * 150)
    fixes = _fixes(d)
    cal: Calibration = truth_calibration(d, 0.0)

    def run(block: int) -> tuple[np.ndarray, int]:
        pipe = Pipeline(config, cal, persist=False)
        valid = []
        handed = -1.0
        for a in range(0, len(d), block):
            b = min(len(d), a + block)
            # hand over the fixes "received" up to 0.3 s after the block's last sample: the early ones must wait
            upto = float(d.t[b - 1]) + 0.3
            got = pipe.process(d.t[a:b], d.gyr[a:b], d.acc[a:b], d.mag[a:b], gnss=fixes.between(handed, upto))
            handed = upto
            valid.append(got.gnss.valid)
        return np.concatenate(valid), pipe.recalibrator.course.added

    whole, n_whole = run(len(d))
    split, n_split = run(137)
    assert whole.size == len(fixes) and split.tolist() == whole.tolist() and n_split == n_whole > 0
