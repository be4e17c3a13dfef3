"""The recalibrator's live states and its events, as typed objects.

A :class:`CalibrationEvent` crosses the stages as it is (recalibrator → batch runner → pipeline → session
summary); it becomes a plain dict only at the recording edge (:meth:`CalibrationEvent.to_dict`, the shape of a
``/calibration/events`` message, see :func:`headingkit.recording.messages.calibration_event`).

Both enums are string enums: a member equals its value (``RecalState.OK == "ok"``), prints as it and is written to
JSON as it, so recorded files and printed summaries read exactly as plain names.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from enum import StrEnum
from typing import Any

import numpy as np

from headingkit.recal.residual import CalibrationLike


class RecalState(StrEnum):
    """Live state of the online recalibration.

    * ``ok`` — the residual is nominal;
    * ``drifting`` — the robust level is above threshold, the detector is accumulating (mag forced rejected);
    * ``collecting`` — triggered; raw samples go into the coverage-balanced buffer, heading rides on the gyro;
    * ``candidate`` — a fit is held back while fresh samples join its validation set;
    * ``accepted`` — the new calibration is live and on probation;
    * ``rolled_back`` — the new calibration did worse over probation and the previous one is live again.
    """

    OK = "ok"
    DRIFTING = "drifting"
    COLLECTING = "collecting"
    CANDIDATE = "candidate"
    ACCEPTED = "accepted"
    ROLLED_BACK = "rolled_back"


class EventKind(StrEnum):
    """What a :class:`CalibrationEvent` reports."""

    TRIGGERED = "triggered"
    CANDIDATE = "candidate"
    ACCEPTED = "accepted"
    REJECTED = "rejected"
    ROLLED_BACK = "rolled_back"


def calibration_params(cal: CalibrationLike) -> dict[str, Any]:
    """Plain-value parameters of a calibration (for events and logs): its ``to_dict()`` when it has one."""
    to_dict = getattr(cal, "to_dict", None)
    if callable(to_dict):
        return dict(to_dict())
    return {
        "soft_iron": np.asarray(cal.soft_iron).tolist(),
        "hard_iron": np.asarray(cal.hard_iron).tolist(),
        "rotation": np.asarray(cal.rotation).tolist(),
        "field_strength": float(cal.field_strength),
        "residual_rms": float(cal.residual_rms),
    }


@dataclass(frozen=True, slots=True, kw_only=True)
class CalibrationEvent:
    """One state change of the recalibrator.

    Attributes:
        t: time of the sample it happened at, s (the data's time base).
        kind: what happened.
        reason: a named reason (``persistent_residual_shift``, ``no_improvement``, ``fit_failed:planar_data``, …).
        detail: the non-numeric metrics as ``key=value; …`` (may be empty).
        state: the live state right after the event.
        model: the model of :attr:`calibration` (``full``, ``diag``, ``ground``, …; empty when unknown).
        calibration: the calibration concerned — the candidate for candidate/accepted/rejected, the restored one
            for rolled_back, the incumbent for triggered.
        metrics: the numeric metrics (finite floats), by name.
        previous: the calibration replaced (accepted) or given up (rolled_back); None otherwise.
    """

    t: float
    kind: EventKind
    reason: str
    detail: str = ""
    state: RecalState
    model: str = ""
    calibration: CalibrationLike
    metrics: Mapping[str, float] = field(default_factory=dict)
    previous: CalibrationLike | None = None

    def describe(self) -> str:
        """One line for a log: ``calibration accepted: better_fit detail``."""
        return f"calibration {self.kind}: {self.reason} {self.detail}".strip()

    def to_dict(self) -> dict[str, Any]:
        """Plain values (calibrations as parameter dicts): the recording edge's form."""
        out: dict[str, Any] = {
            "t": self.t,
            "kind": self.kind.value,
            "reason": self.reason,
            "detail": self.detail,
            "state": self.state.value,
            "model": self.model,
            "calibration": calibration_params(self.calibration),
            "metrics": dict(self.metrics),
        }
        if self.previous is not None:
            out["previous"] = calibration_params(self.previous)
        return out
