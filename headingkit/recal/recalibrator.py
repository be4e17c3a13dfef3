"""The online recalibrator: monitor → trigger → collect → candidate → gates → swap → probation → (rollback).

States (``RecalUpdate.state``, a :class:`~headingkit.recal.events.RecalState`):

* ``ok`` — the residual is nominal;
* ``drifting`` — the robust level is above threshold, the detector is accumulating (mag forced rejected);
* ``collecting`` — triggered; raw samples go into the coverage-balanced buffer (``coverage`` reports progress
  towards the model the buffer is closest to supporting); mag forced rejected, heading rides on the gyro;
* ``candidate`` — a fit is held back ``candidate_eval_s`` while fresh samples join its validation set;
* ``accepted`` — the new calibration is live and on probation for ``probation_s``;
* ``rolled_back`` — the new calibration did worse over the probation window and the previous one is live again.

Events (``RecalUpdate.events``): one :class:`~headingkit.recal.events.CalibrationEvent` per state change, of a
kind in :class:`~headingkit.recal.events.EventKind` (triggered, candidate, accepted, rejected, rolled_back), with a
named reason, the calibration concerned (the candidate for candidate/accepted/rejected, the restored one for
rolled_back, the incumbent for triggered), numeric metrics and, on accepted/rolled_back, the previous calibration.

The calibration in an update is the one to use from the *next* sample on (the swap happens between samples); when
``force_mag_rejected`` is true the caller tells the EKF to treat the field as disturbed.
"""

from __future__ import annotations

import copy
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from numpy.typing import ArrayLike

from headingkit.conventions import quat_to_matrix
from headingkit.errors import CalibrationError
from headingkit.fusion.wmm import EarthField
from headingkit.recal.buffer import BufferData, CoverageBuffer
from headingkit.recal.course import CourseBook, CourseReference
from headingkit.recal.events import CalibrationEvent, EventKind, RecalState, calibration_params
from headingkit.recal.gates import GateContext, evaluate_candidate
from headingkit.recal.monitor import DriftMonitor, MonitorSample
from headingkit.recal.persist import persist_calibration
from headingkit.recal.refit import Fitter, choose_model, fit_candidate
from headingkit.recal.residual import CalibrationLike, score
from headingkit.recal.settings import RecalSettings

STATES: tuple[RecalState, ...] = tuple(RecalState)
"""Every live state, in :class:`RecalState` order (index = state code in a batch run)."""
EVENT_KINDS: tuple[EventKind, ...] = tuple(EventKind)
"""Every event kind."""

__all__ = ["EVENT_KINDS", "STATES", "RecalUpdate", "Recalibrator", "calibration_params"]


def _split_metrics(metrics: dict[str, Any]) -> tuple[dict[str, float], str]:
    """Numeric metrics (floats; non-finite dropped) and a ``key=value`` detail string of the rest."""
    numbers: dict[str, float] = {}
    words: list[str] = []
    for k, v in metrics.items():
        if isinstance(v, np.generic):
            v = v.item()
        if isinstance(v, bool | int | float):
            if math.isfinite(float(v)):
                numbers[k] = float(v)
        elif v is not None:
            words.append(f"{k}={v}")
    return numbers, "; ".join(words)


class RecalUpdate(NamedTuple):
    """Result of one :meth:`Recalibrator.step` (an immutable record; a named tuple, cheap to build per sample).

    Attributes:
        calibration: the calibration to use from the next sample on.
        changed: True when ``calibration`` differs from the one before this step (accept or rollback).
        events: state-change events of this step (see module docstring).
        state: live state, one of :data:`STATES`.
        force_mag_rejected: the EKF should treat the magnetometer as disturbed for the next sample.
        coverage: collection progress 0..1 towards the nearest model (None unless collecting/candidate).
        residual: the monitored sample of this step, or None when it was decimated away / dynamics rejected.
    """

    calibration: CalibrationLike
    changed: bool
    events: tuple[CalibrationEvent, ...]
    state: RecalState
    force_mag_rejected: bool
    coverage: float | None = None
    residual: MonitorSample | None = None

    def status(self) -> str:
        """Human-readable live status, e.g. ``collecting (63 %)``."""
        if self.coverage is not None and self.state in (RecalState.COLLECTING, RecalState.CANDIDATE):
            return f"{self.state} ({100.0 * self.coverage:.0f} %)"
        return self.state.value.replace("_", " ")


@dataclass(slots=True)
class _Probation:
    t_start: float
    mag: list[np.ndarray] = field(default_factory=list)
    acc: list[np.ndarray] = field(default_factory=list)
    ok: list[bool] = field(default_factory=list)


class Recalibrator:
    """Online recalibration around one live calibration (see module docstring).

    Args:
        calibration: the incumbent calibration (a :class:`headingkit.calibration.Calibration`).
        settings: :class:`RecalSettings` (default ``RecalSettings()``).
        earth_field: WMM field at the vehicle's location (``headingkit.fusion.wmm.earth_field``), or None when the
            location is unknown (then the incumbent's field strength and dip are the references).
        persist_path: the vehicle's calibration file; accepted (and rolled-back-to) calibrations are written there
            atomically, previous versions kept beside it with UTC timestamps. None: nothing is written.
        fitter: the refit function (default :func:`headingkit.recal.refit.fit_candidate`); injectable for tests.
    """

    def __init__(
        self,
        calibration: CalibrationLike,
        settings: RecalSettings | None = None,
        *,
        earth_field: EarthField | None = None,
        persist_path: str | Path | None = None,
        fitter: Fitter | None = None,
    ) -> None:
        self.settings = settings or RecalSettings()
        self.earth_field = earth_field
        self.persist_path = Path(persist_path) if persist_path is not None else None
        self.fitter: Fitter = fitter or fit_candidate
        self.calibration = calibration
        self.previous: CalibrationLike | None = None
        self.state = RecalState.OK
        self.monitor = DriftMonitor(calibration, self.settings)
        self.buffer = CoverageBuffer(self.settings)
        self._t_state = -math.inf
        self._t_next_fit = -math.inf
        self._t_below: float | None = None
        self._candidate: CalibrationLike | None = None
        self._candidate_metrics: dict[str, Any] = {}
        self._fresh: list[tuple[np.ndarray, np.ndarray, bool, float]] = []
        self._probation: _Probation | None = None
        self._previous_monitor: DriftMonitor | None = None
        self.coverage: float | None = None
        self.persist_errors: list[str] = []
        self._heading_holdoff: float | None = None
        self.course = CourseBook(self.settings.course_capacity, self.settings.min_course_refs)

    def copy(self) -> Recalibrator:
        """Independent deep copy of the whole state."""
        return copy.deepcopy(self)

    # ------------------------------------------------------------------ helpers
    def _event(
        self,
        t: float,
        kind: EventKind,
        reason: str,
        cal: CalibrationLike,
        metrics: dict[str, Any],
        previous: CalibrationLike | None = None,
    ) -> CalibrationEvent:
        numbers, detail = _split_metrics(metrics)
        return CalibrationEvent(
            t=float(t),
            kind=kind,
            reason=reason,
            detail=detail,
            state=self.state,
            model=str(getattr(cal, "model", "")),
            calibration=cal,
            metrics=numbers,
            previous=previous,
        )

    def _persist(self, cal: CalibrationLike) -> None:
        if self.persist_path is None:
            return
        try:
            persist_calibration(cal, self.persist_path)  # type: ignore[arg-type]
        except OSError as err:  # a failed write never stops the heading; it is reported in the metrics
            self.persist_errors.append(f"{self.persist_path}: {err}")

    def _set_state(self, state: RecalState, t: float) -> None:
        if state != self.state:
            self.state = state
            self._t_state = t

    def _gate_context(self) -> GateContext:
        mon = self.monitor
        ef = self.earth_field
        return GateContext(
            sigma_norm=mon.sigma_norm,
            sigma_dip_rad=mon.sigma_dip_rad or math.radians(self.settings.dip_sigma_floor_deg),
            incumbent_dip_rad=mon.dip_ref_rad,
            wmm_field_strength=ef.field_strength_ut if ef is not None else None,
            wmm_dip_rad=ef.dip_rad if ef is not None else None,
            sphere_coverage=self.buffer.sphere_coverage(),
            ring_coverage=self.buffer.ring_coverage(),
            course=self.course.check(),
        )

    def _coverage_progress(self) -> float:
        s = self.settings
        sphere = self.buffer.sphere_coverage() / s.min_sphere_coverage
        ring = self.buffer.ring_coverage() / s.min_ring_coverage
        return float(min(1.0, max(sphere, ring)))

    # ------------------------------------------------------------------ step
    def step(
        self,
        t: float,
        mag_raw: ArrayLike,
        acc: ArrayLike | None,
        *,
        dynamics_ok: bool,
        quat_nb: ArrayLike | None = None,
    ) -> RecalUpdate:
        """Process one sample.

        Args:
            t: time, s (non-decreasing).
            mag_raw: (3,) raw magnetometer, body/sensor frame of the calibration, field unit (µT).
            acc: (3,) specific force, m/s², same frame (or None).
            dynamics_ok: the EKF did not reject the accelerometer for dynamics at this sample.
            quat_nb: (4,) the EKF attitude q_nb (magnetic NED) at this sample, optional; used only to bin the
                collected samples by the direction of the earth field they saw.
        """
        mag = np.asarray(mag_raw, dtype=float)
        q = None if quat_nb is None else np.asarray(quat_nb, dtype=float)
        a = None if acc is None else np.asarray(acc, dtype=float)
        if not all(map(math.isfinite, mag.ravel().tolist())):  # np.all(np.isfinite(mag)) without numpy's overhead
            return RecalUpdate(self.calibration, False, (), self.state, self.forcing, self.coverage, None)
        events: list[CalibrationEvent] = []
        before = self.calibration
        if self._heading_holdoff is not None and t >= self._heading_holdoff:
            # The EKF has had time to converge on the (new or confirmed) calibration: watch the heading again.
            self._heading_holdoff = None
            self.monitor.heading.relearn()
            self.monitor.heading_enabled = True
        sample = self.monitor.push(t, mag, a, dynamics_ok, q)
        if not self.settings.enabled:
            if sample is not None:  # between monitored samples the last verdict holds
                self._set_state(RecalState.DRIFTING if sample.drifting else RecalState.OK, t)
            return RecalUpdate(self.calibration, False, (), self.state, False, None, sample)

        if self.state in (RecalState.OK, RecalState.DRIFTING, RecalState.ROLLED_BACK):
            self._watch(t, sample, events)
        elif self.state == RecalState.COLLECTING:
            self._collect(t, mag, a, dynamics_ok, q, sample, events)
        elif self.state == RecalState.CANDIDATE:
            self._collect_only(t, mag, a, dynamics_ok, q)
            if sample is not None:
                self._fresh.append((mag, a if a is not None else np.full(3, np.nan), dynamics_ok, t))
            if t - self._t_state >= self.settings.candidate_eval_s:
                self._decide(t, events)
        elif self.state == RecalState.ACCEPTED:
            self._probe(t, mag, a, dynamics_ok, sample, events)
        changed = self.calibration is not before
        return RecalUpdate(self.calibration, changed, tuple(events), self.state, self.forcing, self.coverage, sample)

    def add_course_reference(self, ref: CourseReference) -> None:
        """A GNSS fix whose course is a heading reference (see :mod:`headingkit.recal.course`).

        Kept as a *trusted* reference while the incumbent is trusted (``ok`` with nothing forced, or on probation),
        as a reference *since the trigger* while collecting; ignored otherwise. Changes no output of :meth:`step`.
        """
        if not self.settings.enabled:
            return
        trusted = (self.state == RecalState.OK and not self.forcing) or self.state == RecalState.ACCEPTED
        collecting = self.state in (RecalState.COLLECTING, RecalState.CANDIDATE)
        self.course.add(ref, trusted=trusted, collecting=collecting)

    def quiet_samples(self, t: np.ndarray) -> int:
        """How many leading samples of ``t`` (s) :meth:`step` would pass over without any effect.

        While watching (``ok``, ``drifting``, ``rolled_back``) a sample the monitor's decimation skips changes
        nothing — no state, calibration, forcing or coverage change and no event — unless the heading hold-off
        ends at it. Callers may skip those samples (the live state holds over them); 0 in every other state.
        """
        if self.state not in (RecalState.OK, RecalState.DRIFTING, RecalState.ROLLED_BACK):
            return 0
        n = self.monitor.first_due(t)
        if self._heading_holdoff is not None and n:
            ends = t[:n] >= self._heading_holdoff
            if ends.any():
                n = int(ends.argmax())
        return n

    @property
    def forcing(self) -> bool:
        """Whether the EKF should treat the field as disturbed now (collecting, drifting, suspect residual)."""
        if self.state in (RecalState.DRIFTING, RecalState.COLLECTING, RecalState.CANDIDATE):
            return True
        level = self.monitor.short_level
        return math.isfinite(level) and level > 1.0

    # ------------------------------------------------------------------ ok / drifting
    def _watch(self, t: float, sample: MonitorSample | None, events: list[CalibrationEvent]) -> None:
        if sample is None:
            return
        if sample.triggered:
            self._trigger(t, sample, events)
        elif sample.drifting:
            self._set_state(RecalState.DRIFTING, t)
        elif self.state == RecalState.DRIFTING or (
            self.state == RecalState.ROLLED_BACK and t - self._t_state >= self.settings.level_window_s
        ):
            self._set_state(RecalState.OK, t)

    def _trigger(self, t: float, sample: MonitorSample, events: list[CalibrationEvent]) -> None:
        self._set_state(RecalState.COLLECTING, t)
        self.buffer.clear()
        self.course.trigger(self.calibration, t, self.settings.level_window_s + self.settings.persist_s)
        self._t_next_fit = t + self.settings.min_collect_s
        self._t_below = None
        self.coverage = 0.0
        metrics = {"level": sample.level, "cusum": sample.cusum, "norm_residual": sample.norm_residual}
        metrics["median_norm_residual"] = self.monitor.median_norm_residual
        metrics["dip_residual_deg"] = math.degrees(sample.dip_residual_rad)
        metrics["heading_residual_deg"] = math.degrees(sample.heading_residual_rad)
        events.append(self._event(t, EventKind.TRIGGERED, "persistent_residual_shift", self.calibration, metrics))

    # ------------------------------------------------------------------ collecting
    def _direction(self, mag: np.ndarray, quat_nb: np.ndarray | None) -> np.ndarray:
        """Field direction in the sensor frame used for binning.

        With the EKF attitude: the earth field's direction seen from the body, ``R_nbᵀ [cos I, 0, sin I]`` —
        independent of the unknown new offset (a magnet can shift the field by more than H, and the stale
        calibration's output then clusters). Without: the incumbent-calibrated field.
        """
        if quat_nb is not None and np.all(np.isfinite(quat_nb)):
            dip = self.monitor.dip_ref_rad
            if self.earth_field is not None:
                dip = self.earth_field.dip_rad
            dip = math.radians(60.0) if dip is None else dip
            return quat_to_matrix(quat_nb).T @ np.array([math.cos(dip), 0.0, math.sin(dip)])
        return np.asarray(self.calibration.apply(mag), dtype=float)

    def _collect_only(
        self, t: float, mag: np.ndarray, acc: np.ndarray | None, ok: bool, quat_nb: np.ndarray | None
    ) -> None:
        self.buffer.add(t, mag, acc, ok, self._direction(mag, quat_nb))
        self.coverage = self._coverage_progress()

    def _collect(
        self,
        t: float,
        mag: np.ndarray,
        acc: np.ndarray | None,
        ok: bool,
        quat_nb: np.ndarray | None,
        sample: MonitorSample | None,
        events: list[CalibrationEvent],
    ) -> None:
        s = self.settings
        self._collect_only(t, mag, acc, ok, quat_nb)
        if sample is not None and math.isfinite(sample.level):
            if sample.level < 1.0:
                self._t_below = t if self._t_below is None else self._t_below
                if t - self._t_below >= s.clear_s:
                    self._set_state(RecalState.OK, t)
                    self.monitor.reset_detector()
                    self.coverage = None
                    cleared: dict[str, Any] = {"level": sample.level}
                    events.append(self._event(t, EventKind.REJECTED, "drift_cleared", self.calibration, cleared))
                    return
            else:
                self._t_below = None
        if t < self._t_next_fit or self.buffer.admitted < s.min_fit_samples:
            return
        model = choose_model(self.buffer, s)
        if model is None:
            return
        data = self.buffer.fit_data()
        try:
            cand = self.fitter(data, self.calibration, model, self.earth_field)
        except CalibrationError as err:
            self._t_next_fit = t + s.retry_interval_s
            metrics = {"model": model, "detail": err.detail, "n_fit": len(data)}
            events.append(self._event(t, EventKind.REJECTED, f"fit_failed:{err.reason}", self.calibration, metrics))
            return
        self._candidate = cand
        self._fresh = []
        self._set_state(RecalState.CANDIDATE, t)
        self._candidate_metrics = {"model_requested": model, "n_fit": len(data), "fit": getattr(cand, "reason", "")}
        events.append(self._event(t, EventKind.CANDIDATE, f"coverage_reached:{model}", cand, self._candidate_metrics))

    def _decide(self, t: float, events: list[CalibrationEvent]) -> None:
        cand = self._candidate
        if cand is None:  # pragma: no cover - state machine invariant
            self._set_state(RecalState.COLLECTING, t)
            return
        fit_data = self.buffer.fit_data()
        parts = [self.buffer.holdout_data()]
        if self._fresh:
            parts.append(
                BufferData(
                    np.array([f[3] for f in self._fresh]),
                    np.vstack([f[0] for f in self._fresh]),
                    np.vstack([f[1] for f in self._fresh]),
                    np.array([f[2] for f in self._fresh], dtype=bool),
                )
            )
        validation = BufferData.concat(parts)
        verdict = evaluate_candidate(
            cand,
            self.calibration,
            fit_data,
            validation,
            self._gate_context(),
            self.settings,
            requested=self._candidate_metrics.get("model_requested"),
        )
        metrics = {**self._candidate_metrics, **verdict.metrics}
        self._candidate = None
        self._fresh = []
        confirmed = verdict.reason == "no_improvement" and metrics.get("incumbent_score", math.inf) <= (
            self.settings.confirm_score
        )
        if confirmed:
            # The incumbent explains the collected field: what drifted was not the calibration (e.g. the EKF's own
            # heading after a long gyro-only stretch). Stop forcing the mag out and let the EKF converge again.
            self._set_state(RecalState.OK, t)
            self.monitor.reset_detector()
            self._hold_heading(t)
            self.coverage = None
            events.append(self._event(t, EventKind.REJECTED, "calibration_confirmed", cand, metrics))
            return
        if not verdict.accepted:
            self._set_state(RecalState.COLLECTING, t)
            self._t_next_fit = t + self.settings.retry_interval_s
            if verdict.reason != "insufficient_coverage":
                floor = 3.0 * self.monitor.sigma_norm * float(cand.field_strength)
                metrics["dropped_outliers"] = self.buffer.drop_outliers(cand, floor=floor)
            events.append(self._event(t, EventKind.REJECTED, verdict.reason, cand, metrics))
            return
        self.previous = self.calibration
        self._previous_monitor = self.monitor
        self.calibration = cand
        dip_ref = verdict.dip_ref_rad if verdict.dip_ref_rad is not None else self.monitor.dip_ref_rad
        new_monitor = DriftMonitor(cand, self.settings, dip_ref_rad=dip_ref, sigma_dip_rad=self.monitor.sigma_dip_rad)
        new_monitor.inherit_dip_spread(self.monitor)
        self.monitor = new_monitor
        self.course.new_incumbent()
        self._hold_heading(t)
        self._set_state(RecalState.ACCEPTED, t)
        self._probation = _Probation(t_start=t)
        self.coverage = None
        self._persist(cand)
        events.append(self._event(t, EventKind.ACCEPTED, verdict.reason, cand, metrics, previous=self.previous))

    def _hold_heading(self, t: float) -> None:
        """Switch the heading channel off for ``probation_s`` (the EKF re-converges), then relearn its reference."""
        self.monitor.heading_enabled = False
        self._heading_holdoff = t + self.settings.probation_s

    # ------------------------------------------------------------------ probation
    def _probe(
        self,
        t: float,
        mag: np.ndarray,
        acc: np.ndarray | None,
        ok: bool,
        sample: MonitorSample | None,
        events: list[CalibrationEvent],
    ) -> None:
        prob = self._probation
        if prob is None:  # pragma: no cover - state machine invariant
            self._set_state(RecalState.OK, t)
            return
        if sample is not None:
            prob.mag.append(mag)
            prob.acc.append(acc if acc is not None else np.full(3, np.nan))
            prob.ok.append(ok and acc is not None)
        triggered = sample is not None and sample.triggered
        if not triggered and t - prob.t_start < self.settings.probation_s:
            return
        self._probation = None
        s_new, s_old = self._probation_scores(prob)
        metrics = {"probation_score": s_new, "previous_score": s_old}
        worse = math.isfinite(s_new) and math.isfinite(s_old) and s_new > (1.0 + self.settings.rollback_margin) * s_old
        if worse:
            reason = "drift_during_probation" if triggered else "worse_than_previous"
            self._rollback(t, reason, metrics, events)
        elif triggered and sample is not None:
            # Drifting again, but the previous calibration explains the probation data no better: refit.
            self._set_state(RecalState.OK, t)
            self._trigger(t, sample, events)
        else:
            self._set_state(RecalState.OK, t)

    def _probation_scores(self, prob: _Probation) -> tuple[float, float]:
        """Scores (lower is better) of the new and the previous calibration on the probation samples."""
        prev = self.previous
        if prev is None or len(prob.mag) < 3:
            return float("nan"), float("nan")
        mags, accs, oks = np.vstack(prob.mag), np.vstack(prob.acc), np.array(prob.ok, dtype=bool)
        prev_mon = self._previous_monitor
        sig_dip = self.monitor.sigma_dip_rad or math.radians(self.settings.dip_sigma_floor_deg)
        common = {"sigma_norm": self.monitor.sigma_norm, "sigma_dip_rad": sig_dip}
        s_new = score(self.calibration, mags, accs, oks, dip_ref_rad=self.monitor.dip_ref_rad, **common)
        prev_dip = prev_mon.dip_ref_rad if prev_mon is not None else None
        s_old = score(prev, mags, accs, oks, dip_ref_rad=prev_dip, **common)
        return s_new, s_old

    def _rollback(self, t: float, reason: str, metrics: dict[str, Any], events: list[CalibrationEvent]) -> None:
        prev = self.previous
        if prev is None:  # pragma: no cover - accepted always keeps the previous
            self._set_state(RecalState.OK, t)
            return
        rejected = self.calibration
        self.calibration = prev
        self.previous = rejected
        self.monitor = self._previous_monitor or DriftMonitor(prev, self.settings)
        self.monitor.reset_detector()
        self.course.new_incumbent()
        self._hold_heading(t)
        self._previous_monitor = None
        self._probation = None
        self._set_state(RecalState.ROLLED_BACK, t)
        self._persist(prev)
        events.append(self._event(t, EventKind.ROLLED_BACK, reason, prev, metrics, previous=rejected))
