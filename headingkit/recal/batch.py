"""A whole drive through fusion + online recalibration, with exactly the live semantics, fast.

Live, every sample k is: ``fusion.step(k)`` with the calibration and ``force_mag_rejected`` decided after sample
k − 1, then ``recal.step(k, dynamics_ok = not acc_rejected[k])``. Stepping the EKF one sample at a time costs
~0.5 ms, so :func:`run_with_recalibration` runs the filter over chunks with the current calibration and hint, feeds
the recalibrator sample by sample, and as soon as the recalibrator changes its output at sample k it restores the
filter state from the chunk start, re-runs the filter up to k only and continues from k + 1 with the new output.
The filter is split-invariant (its numbers do not depend on how the samples are chunked), so the result equals
the live loop sample by sample — proven in ``tests/recal``.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from numpy.typing import ArrayLike

from headingkit.fusion.filter import HeadingFilter
from headingkit.fusion.result import HeadingResult
from headingkit.fusion.settings import FusionSettings
from headingkit.fusion.wmm import EarthField
from headingkit.gnss import GnssCourse, GnssFixes, GnssSettings
from headingkit.recal.course import CourseFeed
from headingkit.recal.events import CalibrationEvent, RecalState
from headingkit.recal.recalibrator import STATES, Recalibrator
from headingkit.recal.refit import Fitter
from headingkit.recal.residual import CalibrationLike
from headingkit.recal.settings import RecalSettings

STATE_CODES: dict[RecalState, int] = {state: i for i, state in enumerate(STATES)}
"""Integer code of each live state in :attr:`RecalRun.state_code`."""

_STATE_NAMES = np.array(STATES, dtype=object)


@dataclass(frozen=True, slots=True)
class RecalRun:
    """Output of :func:`run_with_recalibration`.

    Attributes:
        heading: the fusion output for every sample (:class:`HeadingResult`).
        state_code: (N,) live recalibration state after each sample (index into :data:`STATES`).
        force_mag_rejected: (N,) the hint the EKF received *at* each sample.
        coverage: (N,) collection progress (nan outside collecting/candidate).
        events: every recalibration event, in order.
        swaps: ``(t, calibration)`` for every change of the live calibration (accepted or rolled back).
        calibration: the live calibration at the end.
        recalibrator: the recalibrator, state included (e.g. to continue).
        filter: the heading filter, state included.
        course: the block's GNSS fixes with their σ and whether each was a heading reference (empty without GNSS).
    """

    heading: HeadingResult
    state_code: np.ndarray
    force_mag_rejected: np.ndarray
    coverage: np.ndarray
    events: list[CalibrationEvent]
    swaps: list[tuple[float, CalibrationLike]] = field(default_factory=list)
    calibration: CalibrationLike | None = None
    recalibrator: Recalibrator | None = None
    filter: HeadingFilter | None = None
    course: GnssCourse = field(default_factory=GnssCourse.empty)

    def states(self) -> list[RecalState]:
        """Live states, one per sample."""
        return list(_STATE_NAMES[self.state_code].tolist())


def _swap(filt: HeadingFilter, calibration: CalibrationLike) -> None:
    """Give the filter the new calibration; keep its learned |B| reference when H is unchanged (within 1 %), as
    re-learning it would keep the field rejected for a while right when it has become trustworthy again."""
    old = filt.calibration
    same_h = old is not None and abs(float(calibration.field_strength) / float(old.field_strength) - 1.0) < 0.01
    filt.set_calibration(calibration, reset_reference=not same_h)


def run_with_recalibration(
    t: ArrayLike,
    gyr: ArrayLike,
    acc: ArrayLike,
    mag: ArrayLike,
    *,
    calibration: CalibrationLike,
    settings: RecalSettings | None = None,
    fusion_settings: FusionSettings | None = None,
    earth_field: EarthField | None = None,
    persist_path: str | Path | None = None,
    fitter: Fitter | None = None,
    recalibrator: Recalibrator | None = None,
    heading_filter: HeadingFilter | None = None,
    chunk: int = 512,
    speed_mps: ArrayLike | None = None,
    marks: Sequence[int] = (),
    on_mark: Callable[[int, Recalibrator], None] | None = None,
    gnss: GnssFixes | None = None,
    gnss_settings: GnssSettings | None = None,
    declination_rad: float = 0.0,
    previous_fix: tuple[float, float] | None = None,
) -> RecalRun:
    """Run fusion + recalibration over a drive; arrays (N,) / (N, 3) body FRD, ``mag`` raw (µT).

    Args:
        t, gyr, acc, mag: sample times (s), gyro (rad/s), specific force (m/s²), raw magnetometer (µT).
        calibration: the incumbent calibration (ignored when ``recalibrator`` is given).
        settings: :class:`RecalSettings`; ``enabled=False`` gives the same run with recalibration off.
        fusion_settings: :class:`FusionSettings` of the EKF.
        earth_field: WMM field at the location (or None).
        persist_path: the vehicle's calibration file (accepted calibrations are written there).
        fitter: refit function override (tests).
        recalibrator, heading_filter: continue from existing objects (their state carries on).
        chunk: samples per filter call between recalibrator decisions (performance only; results do not depend
            on it).
        speed_mps: (N,) forward (wheel) speed, m/s, NaN where unknown; None when the vehicle has no speed source.
        marks, on_mark: ``on_mark(k, recalibrator)`` is called for each sample index k in ``marks`` (increasing)
            just before the recalibrator sees sample k — its state is then exactly the live state after sample
            k − 1 (e.g. to record the monitor's statistics at whole seconds without splitting the run).
        gnss: GNSS fixes (true course) at or before the last sample, or None: each usable course reaches the
            recalibrator at the first sample at or after its time (:class:`headingkit.recal.course.CourseFeed`),
            and, with ``[fusion] gnss_course``, the EKF as a heading measurement (:mod:`headingkit.fusion.course`).
        gnss_settings: when a course is a heading reference (:class:`headingkit.gnss.GnssSettings`).
        declination_rad: true − magnetic north, rad (the EKF's attitude is magnetic).
        previous_fix: ``(t, course_rad)`` of the last fix before ``gnss`` (continuing a stream), or None.
    """
    t_arr = np.asarray(t, dtype=float)
    t_list = t_arr.tolist()  # the same times as Python floats (float(t_arr[k]) without numpy's scalar overhead)
    g, a, m = (np.asarray(v, dtype=float) for v in (gyr, acc, mag))
    v = None if speed_mps is None else np.asarray(speed_mps, dtype=float)
    n = t_arr.shape[0]
    recal = recalibrator or Recalibrator(
        calibration, settings, earth_field=earth_field, persist_path=persist_path, fitter=fitter
    )
    filt = heading_filter or HeadingFilter(fusion_settings, calibration=recal.calibration, gnss_settings=gnss_settings)
    if filt.calibration is not recal.calibration:
        filt.set_calibration(recal.calibration)
    state_code = np.zeros(n, dtype=np.int8)
    forced = np.zeros(n, dtype=bool)
    coverage = np.full(n, np.nan)
    events: list[CalibrationEvent] = []
    swaps: list[tuple[float, CalibrationLike]] = []
    pieces: list[HeadingResult] = []
    force = recal.forcing  # the hint for the first sample: whatever the recalibrator's state implies
    feed = None
    if gnss is not None and len(gnss):
        feed = CourseFeed(gnss, t_arr, g[:, 2], gnss_settings or GnssSettings(), declination_rad, previous_fix)
    # [fusion] gnss_course: the EKF gets every fix with its speed/steadiness/σ verdict on each call (it ignores
    # repeats and applies the yaw-rate test with its own bias-corrected rate).
    ekf_course = feed.first if feed is not None and filt.settings.gnss_course else None
    pending_marks = [int(k) for k in marks if 0 <= int(k) < n]
    mark_i = 0
    i = 0
    while i < n:
        j = min(n, i + max(1, chunk))
        snapshot = filt.state
        hint = np.full(j - i, force)
        res = filt.process(
            t_arr[i:j], g[i:j], a[i:j], m[i:j], mag_rejected_hint=hint, speed_mps=None if v is None else v[i:j],
            course=ekf_course,
        )  # fmt: skip
        stop = j
        new_cal: CalibrationLike | None = None
        new_force = force
        live_coverage = recal.coverage if recal.settings.enabled else None
        acc_rejected, quat = res.acc_rejected, res.quat
        k = i
        while k < j:
            while mark_i < len(pending_marks) and pending_marks[mark_i] <= k:
                if pending_marks[mark_i] == k and on_mark is not None:
                    on_mark(k, recal)
                mark_i += 1
            until = min(j, pending_marks[mark_i]) if mark_i < len(pending_marks) else j
            quiet = recal.quiet_samples(t_arr[k:until])
            if quiet:  # the decimated monitor ignores these samples: the live state holds over them
                state_code[k : k + quiet] = STATE_CODES[recal.state]
                if live_coverage is not None:
                    coverage[k : k + quiet] = live_coverage
                k += quiet
                if k >= until:
                    continue
            if feed is not None and feed.next_sample <= k:
                feed.feed_until(k, recal, res, i, m)
            ok = not acc_rejected[k - i]
            u = recal.step(t_list[k], m[k], a[k], dynamics_ok=ok, quat_nb=quat[k - i])
            state_code[k] = STATE_CODES[u.state]
            if u.coverage is not None:
                coverage[k] = u.coverage
            live_coverage = u.coverage
            events.extend(u.events)
            if u.changed or u.force_mag_rejected != force:
                stop = k + 1
                new_force = u.force_mag_rejected
                if u.changed:
                    new_cal = u.calibration
                    swaps.append((t_list[k], u.calibration))
                break
            k += 1
        if feed is not None:
            feed.feed_until(stop - 1, recal, res, i, m)
        forced[i:stop] = force  # every sample of [i, stop) ran with this hint
        if stop < j:  # the recalibrator changed its output at stop − 1: redo the filter up to there only
            filt.state = snapshot
            res = filt.process(
                t_arr[i:stop], g[i:stop], a[i:stop], m[i:stop],
                mag_rejected_hint=hint[: stop - i], speed_mps=None if v is None else v[i:stop], course=ekf_course,
            )  # fmt: skip
        pieces.append(res)
        if new_cal is not None:
            _swap(filt, new_cal)
        force = new_force
        i = stop
    heading = HeadingResult.concatenate(pieces)
    course = feed.result() if feed is not None else GnssCourse.empty()
    return RecalRun(heading, state_code, forced, coverage, events, swaps, recal.calibration, recal, filt, course)
