"""The fit of one vehicle: its pooled samples → the offline recalibration (:func:`headingkit.offline.recalibrate`).

Which samples (:func:`fit_start`): the vehicle's pool from the start of its latest drift episode (flagged,
suspected, or one that ended) or its latest calibration change, whichever is later — the data before saw another
iron —, else all of it: the most recent driving in every direction.

Which model (``model="auto"``): when the vehicle has a calibration, two fits compete —

* ``hard-iron``: the live calibration with only its hard iron refitted (3 parameters; well determined from a ring
  of headings; right when the iron near the sensor changed, the commonest drift);
* the offline ``auto`` fit (``ground`` for a van that only yaws: hard iron and soft iron, 9 parameters; ``earth``
  when a reference attitude was asked for) —

and the one with the lower Bayesian information criterion on the residual ``‖h‖ − H`` of the pooled samples
wins, ``n ln(RMS²) + k ln n``: the soft iron is refitted only when the data show that it changed. Any other model is
fitted as asked. A refusal (too little coverage, a fit that is not determined) names its reason.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from typing import Any

import numpy as np

from headingkit.calibration import Calibration
from headingkit.config import MountingSettings, VehicleConfig
from headingkit.errors import CalibrationError, ConfigError, InputError
from headingkit.offline.data import Attitude, DriveData
from headingkit.offline.fleet.audit import VehicleAudit
from headingkit.offline.fleet.pool import SamplePool
from headingkit.offline.fleet.read import stored_config
from headingkit.offline.fleet.settings import FleetSettings
from headingkit.offline.fleet.summary import VehicleSummary, utc
from headingkit.offline.workflow import RecalibrationResult, recalibrate

__all__ = ["MODEL_PARAMETERS", "VehicleFit", "fit_vehicle", "pooled_drive"]

MODEL_PARAMETERS: dict[str, int] = {
    "hard-iron": 3,
    "offset": 3,
    "diag": 6,
    "planar": 5,
    "ground": 9,
    "full": 9,
    "earth": 12,
}
"""Free parameters of each fitted model, for the information criterion."""


RESULT_KEYS: tuple[str, ...] = (
    "model", "reason", "gravity_source", "attitude_source", "residual_before", "residual_after",
    "expected_heading_error_deg", "coverage", "azimuth_coverage", "change", "heading_vs_reference", "warnings",
    "calibration",
)  # fmt: skip
"""What ``summary.json`` keeps of the offline recalibration's result, per vehicle."""


@dataclass(frozen=True, slots=True)
class VehicleFit:
    """A vehicle's new calibration (or the named refusal) and what a person needs to judge it."""

    vehicle: str
    calibration: Calibration | None
    result: dict[str, Any] | None
    refusal: dict[str, str] | None
    since_ns: int | None
    logs: int
    samples: int
    choice: str

    def to_dict(self) -> dict[str, Any]:
        out: dict[str, Any] = {
            "ok": self.calibration is not None,
            "since_utc": utc(self.since_ns),
            "logs": self.logs,
            "samples": self.samples,
            "choice": self.choice,
        }
        if self.refusal is not None:
            out["refusal"] = self.refusal
        if self.result is not None:
            out.update({k: self.result[k] for k in RESULT_KEYS})
        return out


def pooled_drive(pool: SamplePool, source: str) -> DriveData:
    """The pooled samples as a :class:`DriveData` of kind ``"pooled"`` (body frame, time order)."""
    rows = pool.rows
    att = Attitude(rows["roll_deg"], rows["pitch_deg"], rows["heading_deg"], rows["true_heading_deg"], source)
    speed = rows["speed_mps"]
    return DriveData(
        t=rows["t_ns"] / 1e9,
        gyr=rows["gyr"],
        acc=rows["acc"],
        mag=rows["mag"],
        attitude=att,
        truth=att if source == "/truth/pose" else None,
        speed_mps=speed if np.isfinite(speed).any() else None,
        kind="pooled",
    )


def _bic(res: RecalibrationResult) -> float:
    n = max(res.n_samples, 2)
    rms = max(float(res.residual_after.get("rms_ut", math.inf)), 1e-12)
    return n * math.log(rms**2) + MODEL_PARAMETERS.get(res.model, 12) * math.log(n)


def _fit(
    drive: DriveData, config: VehicleConfig, current: Calibration | None, model: str, selection: str
) -> tuple[RecalibrationResult, str]:
    """The recalibration and why its model (the information-criterion choice for ``auto``)."""
    if model != "auto" or current is None:
        res = recalibrate(drive, config, current, model=model, selection=selection)
        return res, f"{model} requested" if model != "auto" else "auto (no current calibration to update)"
    tried: dict[str, RecalibrationResult] = {}
    refused: list[CalibrationError] = []
    for candidate in ("hard-iron", "auto"):
        try:
            tried[candidate] = recalibrate(drive, config, current, model=candidate, selection=selection)
        except CalibrationError as err:
            refused.append(err)
    if not tried:
        raise refused[0]
    scores = {name: _bic(res) for name, res in tried.items()}
    best = min(scores, key=lambda k: (scores[k], MODEL_PARAMETERS.get(tried[k].model, 12)))
    text = ", ".join(f"{tried[k].model} {scores[k]:.1f}" for k in tried)
    why = f"auto: information criterion {text} → {tried[best].model}"
    if refused:
        why += "; " + "; ".join(f"refused: {e.reason}" for e in refused)
    return tried[best], why


def _vehicle_config(summary: VehicleSummary) -> VehicleConfig:
    newest = summary.newest
    if newest.config is None:
        raise ConfigError(f"{newest.source}: no stored vehicle config")
    config = stored_config(newest.config, newest.source)
    return dataclasses.replace(config, mounting=MountingSettings())  # pooled samples are in the body frame


def fit_start(audit: VehicleAudit) -> tuple[int | None, str]:
    """From when a vehicle's samples are pooled for its fit (UNIX ns; None: all) and why: the start of its latest
    drift episode (flagged, suspected or ended) or its latest calibration change, whichever is later — data from
    before either saw another iron, or were judged by another calibration for a reason."""
    episode = audit.drift.episodes[-1][0] if audit.drift.episodes else None
    change = audit.changes[-1].t_ns if audit.changes else None
    if episode is None and change is None:
        return None, "all logs"
    if change is None or (episode is not None and episode >= change):
        return episode, "since the latest drift episode began"
    return change, "since the latest calibration change"


def fit_vehicle(summary: VehicleSummary, audit: VehicleAudit, settings: FleetSettings | None = None) -> VehicleFit:
    """Fit a new calibration for one vehicle from its pool (module docstring); a refusal is returned, not raised."""
    s = settings if settings is not None else FleetSettings()
    since, since_why = fit_start(audit)
    pool = summary.pool.since(since)
    newest = summary.newest
    current = Calibration.from_toml(newest.calibrations[-1][1]) if newest.calibrations else None
    source = "/truth/pose" if s.attitude == "truth" else newest.attitude or "/heading"
    selection = f"{len(pool)} samples pooled from {pool.logs} logs" + (f", {since_why} ({utc(since)})" if since else "")
    outcome = VehicleFit(summary.vehicle, None, None, None, since, pool.logs, len(pool), "")
    try:
        if len(pool) == 0:
            raise InputError("no pooled samples" + (f" since the drift at {utc(since)}" if since else ""))
        res, why = _fit(pooled_drive(pool, source), _vehicle_config(summary), current, s.model, selection)
    except (CalibrationError, InputError, ConfigError) as err:
        if isinstance(err, CalibrationError):
            refusal = {"reason": err.reason, "message": err.detail}
        else:
            refusal = {"reason": "no_samples" if isinstance(err, InputError) else "vehicle_config", "message": str(err)}
        return dataclasses.replace(outcome, refusal=refusal)
    return dataclasses.replace(outcome, calibration=res.calibration, result=res.to_dict(), choice=why)
