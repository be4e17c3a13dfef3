"""Wires the stages for live and replay use: mounting → calibration → EKF → recalibration → recording / CAN out.

One implementation serves every mode. :class:`Pipeline` takes blocks of samples (whatever a bus read, a log replay
or a simulation delivers) and runs them through :func:`headingkit.recal.batch.run_with_recalibration`, whose
numbers do not depend on how the samples are split into blocks. So a live run, a replay of its CAN log and an
offline re-run of its MCAP all give the same headings.

Frames: samples arrive in the IMU sensor frame and are rotated into body FRD by the vehicle's mounting rotation
``R_bs`` before anything else. A calibration file is expressed in the body frame (for the default identity
mounting that is the sensor frame): ``h_cal = rotation @ soft_iron @ (R_bs h_sensor − hard_iron)``.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

from headingkit.calibration import Calibration
from headingkit.config import VehicleConfig
from headingkit.conventions import FloatArray
from headingkit.errors import InputError
from headingkit.fusion.filter import HeadingFilter
from headingkit.fusion.result import HeadingResult
from headingkit.fusion.settings import FusionSettings
from headingkit.fusion.wmm import EarthField
from headingkit.gnss import GnssCourse, GnssFixes
from headingkit.recal.batch import RecalRun, run_with_recalibration
from headingkit.recal.events import CalibrationEvent, EventKind, RecalState, calibration_params
from headingkit.recal.recalibrator import Recalibrator
from headingkit.recal.residual import CalibrationLike
from headingkit.recording.encoding import stamp
from headingkit.recording.messages import calibration_event, frame_transform_columns, location_fix
from headingkit.recording.sink import RecordSink
from headingkit.vehicle import BUS_UNITS, data_decimal_year, fusion_settings_for, vehicle_earth_field

if TYPE_CHECKING:
    from headingkit.canbus.assembler import ImuSample

#: Samples per filter call inside a block (performance only; results do not depend on it).
FILTER_CHUNK = 512

REACQUIRE_AFTER_S = 2.0
"""Samples this far apart, s: the IMU was gone, and the attitude is acquired afresh after the gap (the filter
itself already never integrates the gyro over a gap longer than its ``max_gap_s``)."""

RESIDUAL_WINDOW_S = 1.0
"""Period of the recorded ``/calibration/residual`` statistics, s of data."""


@dataclass(slots=True)
class BlockOutput:
    """What one block of samples produced (arrays of N samples, body frame)."""

    t: FloatArray
    heading: HeadingResult
    mag_calibrated: FloatArray
    states: list[RecalState]
    events: list[CalibrationEvent]
    swapped: bool
    gnss: GnssCourse = field(default_factory=GnssCourse.empty)

    @staticmethod
    def concatenate(parts: Sequence[BlockOutput]) -> BlockOutput:
        """Join consecutive blocks."""
        return BlockOutput(
            t=np.concatenate([p.t for p in parts]),
            heading=HeadingResult.concatenate([p.heading for p in parts]),
            mag_calibrated=np.concatenate([p.mag_calibrated for p in parts]),
            states=[s for p in parts for s in p.states],
            events=[e for p in parts for e in p.events],
            swapped=any(p.swapped for p in parts),
            gnss=GnssCourse.concatenate([p.gnss for p in parts]),
        )


MAG_REJECTED_ALARM = 0.9
"""A run whose magnetometer was rejected for at least this share of its samples gets a diagnosis."""
ACC_REJECTED_ALARM = 0.9
"""The same for the accelerometer."""


@dataclass(frozen=True, slots=True)
class Health:
    """How much of a run the filter could use: shares of samples (0..1) with the field / accelerometer rejected,
    and a named diagnosis when one of them is extreme (None otherwise)."""

    samples: int
    mag_rejected: float
    acc_rejected: float
    diagnosis: str | None

    def line(self) -> str:
        """``health: field rejected 3 % of samples, accelerometer 1 %`` (+ `` — diagnosis``)."""
        text = f"health: field rejected {self.mag_rejected:.0%} of samples, accelerometer {self.acc_rejected:.0%}"
        return text + (f" — {self.diagnosis}" if self.diagnosis else "")

    def to_dict(self) -> dict[str, Any]:
        """Plain values for JSON summaries."""
        return {
            "samples": self.samples,
            "mag_rejected_share": self.mag_rejected,
            "acc_rejected_share": self.acc_rejected,
            "diagnosis": self.diagnosis,
        }


@dataclass(slots=True)
class PipelineCounters:
    """Running totals for the status display and the closing summary."""

    samples: int = 0
    mag_rejected: int = 0
    acc_rejected: int = 0
    calibration_changes: int = 0
    reacquisitions: int = 0
    events: dict[str, int] = field(default_factory=dict)

    def health(self) -> Health:
        """Shares of rejected samples so far, with a diagnosis when the field or the accelerometer was (nearly)
        never usable — the run's heading then rode on the gyro alone (field) or on an unchecked tilt (accel)."""
        n = max(self.samples, 1)
        mag, acc = self.mag_rejected / n, self.acc_rejected / n
        diagnosis = None
        if self.samples and mag >= MAG_REJECTED_ALARM:
            diagnosis = (
                f"magnetometer rejected {mag:.0%} — the calibration does not fit this sensor (check the vehicle with "
                "`headingkit config check`, or fit a new one with `headingkit recalibrate`)"
            )
        elif self.samples and acc >= ACC_REJECTED_ALARM:
            diagnosis = (
                f"accelerometer rejected {acc:.0%} — check the mounting rotation and the accelerometer's unit and axes "
                "in the vehicle's [can] section"
            )
        return Health(self.samples, mag, acc, diagnosis)


class Pipeline:
    """Stateful heading pipeline of one vehicle.

    Args:
        config: the validated vehicle config.
        calibration: the starting calibration (body frame, in any field unit: it is converted to the bus's µT).
        recorder: where to record (a :class:`~headingkit.recording.sink.RecordSink`: an open
            :class:`headingkit.recording.Recorder`, a replay's call queue, a live stream), or None to record nothing.
        recalibration: override ``[recalibration].enabled`` (None: as configured).
        persist: write accepted calibrations to the vehicle's calibration file (live runs); off for replays.
        decimal_year: date for WMM (None: the date of the data's first timestamp when it is a UNIX time inside
            WMM2025's validity, otherwise today).
    """

    def __init__(
        self,
        config: VehicleConfig,
        calibration: Calibration,
        *,
        recorder: RecordSink | None = None,
        recalibration: bool | None = None,
        persist: bool = True,
        decimal_year: float | None = None,
    ) -> None:
        self.config = config
        self.mounting = np.asarray(config.mounting.rotation, dtype=float)
        self._identity_mount = bool(np.allclose(self.mounting, np.eye(3)))
        # the edge between the bus (µT) and the calibration's own unit: convert once, everything after is µT
        self._initial_calibration = calibration.in_units(BUS_UNITS)
        self._recal_settings = config.recalibration
        if recalibration is not None:
            self._recal_settings = dataclasses.replace(self._recal_settings, enabled=recalibration)
        self._persist = persist
        self._decimal_year = decimal_year
        self.recorder = recorder
        self.counters = PipelineCounters()
        self.last: dict[str, Any] = {}
        self._residual_window: float | None = None
        self._t_last: float | None = None
        self.earth: EarthField | None = None
        self.fusion_settings: FusionSettings | None = None
        self._filter: HeadingFilter | None = None
        self._recalibrator: Recalibrator | None = None
        self._pending_gnss = GnssFixes.empty()  # fixes newer than the last sample processed
        self._last_fix: tuple[float, float] | None = None  # (t, course_rad) of the last fix processed

    def start(self, t0: float) -> None:
        """Build the stages for data starting at ``t0`` (s; a UNIX time dates WMM, otherwise today is used).

        Called by the first :meth:`process`; the date comes from the data so that a replay next year, or of a
        simulation, sees the same declination and field as the run that recorded it.
        """
        year = self._decimal_year if self._decimal_year is not None else data_decimal_year(t0)
        self.earth = vehicle_earth_field(self.config, decimal_year=year)
        self.fusion_settings = fusion_settings_for(self.config, decimal_year=year)
        self._recalibrator = Recalibrator(
            self._initial_calibration,
            self._recal_settings,
            earth_field=self.earth,
            persist_path=self.config.calibration_path if self._persist else None,
        )
        # The same object on both sides: run_with_recalibration re-seeds the filter whenever they differ.
        self._filter = HeadingFilter(
            self.fusion_settings, calibration=self._recalibrator.calibration, gnss_settings=self.config.gnss
        )
        if self.recorder is not None:
            self.recorder.attach_calibration(self._initial_calibration, max(0, round(t0 * 1e9)))

    @property
    def filter(self) -> HeadingFilter:
        """The heading EKF (exists once data has started)."""
        if self._filter is None:
            raise RuntimeError("Pipeline.filter is available after the first block")
        return self._filter

    @property
    def recalibrator(self) -> Recalibrator:
        """The online recalibrator (exists once data has started)."""
        if self._recalibrator is None:
            raise RuntimeError("Pipeline.recalibrator is available after the first block")
        return self._recalibrator

    @property
    def calibration(self) -> Calibration:
        """The live calibration."""
        if self._recalibrator is None:
            return self._initial_calibration
        return self._recalibrator.calibration  # type: ignore[return-value]

    @property
    def state(self) -> RecalState:
        """Live recalibration state (ok / drifting / collecting / candidate / accepted / rolled_back)."""
        return RecalState.OK if self._recalibrator is None else self._recalibrator.state

    def to_body(self, vectors: FloatArray) -> FloatArray:
        """Sensor-frame (N, 3) vectors into body FRD."""
        return vectors if self._identity_mount else vectors @ self.mounting.T

    # ------------------------------------------------------------------------------------------------ blocks
    def process(
        self,
        t: Sequence[float] | FloatArray,
        gyr: FloatArray,
        acc: FloatArray,
        mag: FloatArray,
        speed_mps: FloatArray | None = None,
        gnss: GnssFixes | None = None,
    ) -> BlockOutput:
        """Run N samples through every stage, in order.

        Args are sensor frame: t (N,) s, gyr (N, 3) rad/s, acc (N, 3) m/s², mag (N, 3) raw µT; ``speed_mps`` (N,)
        forward wheel speed, m/s, NaN where unknown, or None when the vehicle has no speed source; ``gnss`` the GNSS
        fixes received with these samples (same clock), or None. Fixes after the last sample wait for the next block:
        each fix belongs to the first sample at or after its time, however the samples are split into blocks.
        """
        t_arr = np.asarray(t, dtype=float)
        if t_arr.size == 0:
            raise InputError("Pipeline.process needs at least one sample")
        if self._filter is None:
            self.start(float(t_arr[0]))
        gyr, acc, mag = (np.asarray(v, dtype=float).reshape(-1, 3) for v in (gyr, acc, mag))
        speed = None if speed_mps is None else np.asarray(speed_mps, dtype=float)
        cuts = (np.flatnonzero(np.diff(t_arr) > REACQUIRE_AFTER_S) + 1).tolist()
        if cuts:  # the IMU was gone inside the block: each part on its own, re-acquired after the gap
            parts = np.split(np.arange(t_arr.size), cuts)
            return BlockOutput.concatenate(
                [
                    self.process(t_arr[p], gyr[p], acc[p], mag[p], None if speed is None else speed[p],
                                 gnss if k == 0 else None)  # later fixes wait for their samples (pending)
                    for k, p in enumerate(parts)
                ]
            )  # fmt: skip
        if self._t_last is not None and t_arr[0] - self._t_last > REACQUIRE_AFTER_S:
            self._reacquire()
        # The residual statistics are recorded at each whole RESIDUAL_WINDOW_S of data time, from the monitor's
        # state at that instant, whatever the block size (results do not depend on the split).
        window = np.floor(t_arr / RESIDUAL_WINDOW_S)
        if self._residual_window is not None and window[0] != self._residual_window:
            self._record_residual(self._t_last)
        marks = (np.flatnonzero(np.diff(window) != 0) + 1).tolist()
        self._residual_window = float(window[-1])
        self._t_last = float(t_arr[-1])
        return self._process_block(t_arr, gyr, acc, mag, speed, marks, self._ready_fixes(gnss, float(t_arr[-1])))

    def _ready_fixes(self, gnss: GnssFixes | None, t_last: float) -> GnssFixes:
        """The fixes up to ``t_last`` (s; true courses), keeping later ones for the next block."""
        pending = self._pending_gnss
        fixes = pending if gnss is None or not len(gnss) else GnssFixes.concatenate([pending, gnss])
        if not len(fixes):
            return fixes
        later = fixes.t > t_last
        self._pending_gnss = fixes.select(later)
        return fixes.select(~later).to_true(self.filter.declination_rad)

    def _process_block(
        self,
        t: FloatArray,
        gyr: FloatArray,
        acc: FloatArray,
        mag: FloatArray,
        speed: FloatArray | None,
        marks: list[int],
        fixes: GnssFixes,
    ) -> BlockOutput:
        g, a, m = self.to_body(gyr), self.to_body(acc), self.to_body(mag)
        cal_before = self.calibration
        run = run_with_recalibration(
            t, g, a, m,
            calibration=cal_before,
            recalibrator=self.recalibrator,
            heading_filter=self.filter,
            chunk=FILTER_CHUNK,
            speed_mps=speed,
            marks=marks,
            on_mark=lambda k, _: self._record_residual(float(t[k - 1])),
            gnss=fixes,
            gnss_settings=self.config.gnss,
            declination_rad=self.filter.declination_rad,
            previous_fix=self._last_fix,
        )  # fmt: skip
        if len(fixes):
            self._last_fix = (float(fixes.t[-1]), float(fixes.course_rad[-1]))
        out = BlockOutput(
            t=t,
            heading=run.heading,
            mag_calibrated=self._calibrated(t, m, cal_before, run),
            states=run.states(),
            events=run.events,
            swapped=bool(run.swaps),
            gnss=run.course,
        )
        self._count(out, run)
        if self.recorder is not None:
            self._record(self.recorder, t, gyr, acc, mag, speed, out, run)
            _record_gnss(self.recorder, fixes, run.course)
        return out

    def _reacquire(self) -> None:
        """After the IMU was gone for longer than :data:`REACQUIRE_AFTER_S` the attitude is unknown (the vehicle
        moved meanwhile): the filter starts its attitude afresh from the next samples (tilt from the accelerometer,
        heading from the magnetometer), keeping what it learned of the sensors (gyro and accelerometer bias, the
        field reference)."""
        self.filter.restart_attitude()
        self.counters.reacquisitions += 1

    def process_samples(self, samples: Sequence[ImuSample], gnss: GnssFixes | None = None) -> BlockOutput | None:
        """Run a list of :class:`headingkit.canbus.ImuSample` (None for an empty list; ``gnss`` fixes then wait)."""
        if not samples:
            if gnss is not None and len(gnss):
                self._pending_gnss = GnssFixes.concatenate([self._pending_gnss, gnss])
            return None
        t = np.fromiter((s.t for s in samples), float, len(samples))
        gyr = np.array([s.gyr for s in samples], dtype=float)
        acc = np.array([s.acc for s in samples], dtype=float)
        mag = np.array([s.mag for s in samples], dtype=float)
        speed = np.fromiter((s.speed_mps for s in samples), float, len(samples))
        return self.process(t, gyr, acc, mag, None if np.isnan(speed).all() else speed, gnss)

    # ------------------------------------------------------------------------------------------------ helpers
    @staticmethod
    def _calibrated(t: FloatArray, mag_body: FloatArray, first: CalibrationLike, run: RecalRun) -> FloatArray:
        """Calibrated field per sample with the calibration live at each sample."""
        out = np.asarray(first.apply(mag_body), dtype=float).reshape(-1, 3)
        for t_swap, cal in run.swaps:  # a swap at t_swap is used from the next sample on
            later = t > t_swap
            if later.any():
                out[later] = np.asarray(cal.apply(mag_body[later]), dtype=float).reshape(-1, 3)
        return out

    def _count(self, out: BlockOutput, run: RecalRun) -> None:
        c = self.counters
        h = out.heading
        c.samples += len(out.t)
        c.mag_rejected += int(np.count_nonzero(h.mag_rejected))
        c.acc_rejected += int(np.count_nonzero(h.acc_rejected))
        c.calibration_changes += len(run.swaps)
        for ev in out.events:
            c.events[ev.kind] = c.events.get(ev.kind, 0) + 1
        if len(out.t):
            i = len(out.t) - 1
            self.last = {
                "t": float(out.t[i]),
                "heading_deg": float(h.heading_deg[i]),
                "true_heading_deg": float(h.true_heading_deg[i]),
                "heading_sigma_deg": float(h.heading_sigma_deg[i]),
                "roll_deg": float(h.roll_deg[i]),
                "pitch_deg": float(h.pitch_deg[i]),
                "mag_rejected": bool(h.mag_rejected[i]),
                "residual": float(np.linalg.norm(out.mag_calibrated[i]) / self.calibration.field_strength - 1.0),
                "state": out.states[i],
                "coverage": float(run.coverage[i]),
            }

    def _record(
        self,
        rec: RecordSink,
        t: FloatArray,
        gyr: FloatArray,
        acc: FloatArray,
        mag: FloatArray,
        speed_mps: FloatArray | None,
        out: BlockOutput,
        run: RecalRun,
    ) -> None:
        h = out.heading
        t_ns = np.rint(t * 1e9).astype(np.int64)
        imu = {"acc": acc, "gyr": gyr, "mag": mag}
        if speed_mps is not None:
            imu["speed_mps"] = speed_mps
        rec.write_block("/imu/raw", t_ns, imu)
        mc = out.mag_calibrated
        rec.write_block("/mag/calibrated", t_ns, {"mag": mc, "norm": np.sqrt(np.einsum("ij,ij->i", mc, mc))})
        rec.write_block(
            "/heading",
            t_ns,
            {
                "heading_deg": h.heading_deg,
                "true_heading_deg": h.true_heading_deg,
                "heading_sigma_deg": h.heading_sigma_deg,
                "roll_deg": h.roll_deg,
                "pitch_deg": h.pitch_deg,
                "flags.mag_rejected": h.mag_rejected,
                "flags.acc_rejected": h.acc_rejected,
                "flags.at_rest": h.at_rest,
            },
        )
        rec.write_block(
            "/ekf/state",
            t_ns,
            {
                "quat": h.quat,
                "gyro_bias": h.gyro_bias,
                "covariance_diag": h.covariance_diag,
                "innovations.acc": h.acc_innovation,
                "innovations.mag_heading": h.mag_innovation,
            },
        )
        rec.write_block("/tf", t_ns, frame_transform_columns(h.quat))
        self._record_recal(rec, out, run)

    def _record_recal(self, rec: RecordSink, out: BlockOutput, run: RecalRun) -> None:
        for ev in out.events:
            tn = round(ev.t * 1e9)
            rec.write("/calibration/events", tn, _event_message(tn, ev))
            if ev.kind in (EventKind.ACCEPTED, EventKind.ROLLED_BACK):
                rec.log("warning" if ev.kind == EventKind.ROLLED_BACK else "info", ev.describe(), tn)
        for t_swap, cal in run.swaps:
            rec.attach_calibration(cal, round(t_swap * 1e9))

    def _record_residual(self, t_last: float | None) -> None:
        """``/calibration/residual`` at the last sample ``t_last`` (s) of a window: the recalibration monitor's
        residual statistics over its level window."""
        if self.recorder is None or self._recalibrator is None or t_last is None:
            return
        tn = round(t_last * 1e9)
        stats = self._recalibrator.monitor.window_stats()
        msg: dict[str, Any] = {"timestamp": stamp(tn), "state": self._recalibrator.state}
        msg.update({k: v for k, v in stats.items() if not (isinstance(v, float) and math.isnan(v))})
        self.recorder.write("/calibration/residual", tn, msg)


def _event_message(t_ns: int, event: CalibrationEvent) -> dict[str, Any]:
    """A ``/calibration/events`` message from a recalibrator event (typed objects become plain values here)."""
    return calibration_event(
        t_ns,
        event.kind.value,
        event.reason,
        calibration=calibration_params(event.calibration),
        previous=None if event.previous is None else calibration_params(event.previous),
        detail=event.detail,
        metrics=dict(event.metrics),
    )


def _record_gnss(recorder: RecordSink, fixes: GnssFixes, course: GnssCourse) -> None:
    """``/gnss`` for every fix, ``/location`` (Foxglove's map) for those with a position."""
    if not len(fixes):
        return
    t_ns = np.rint(fixes.t * 1e9).astype(np.int64)
    recorder.write_block(
        "/gnss",
        t_ns,
        {
            "course_deg": np.degrees(fixes.course_rad),
            "speed_mps": fixes.speed_mps,
            "latitude_deg": fixes.latitude_deg,
            "longitude_deg": fixes.longitude_deg,
            "course_sigma_deg": np.degrees(course.sigma_rad),
            "valid": course.valid,
        },
    )
    for k in np.flatnonzero(np.isfinite(fixes.latitude_deg) & np.isfinite(fixes.longitude_deg)).tolist():
        tn = int(t_ns[k])
        recorder.write("/location", tn, location_fix(tn, float(fixes.latitude_deg[k]), float(fixes.longitude_deg[k])))
