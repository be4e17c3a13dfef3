"""The recalibrator's state machine on simulated drives with truth (fusion replaced by a simple dynamics flag)."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
from recal_helpers import make_drive, simple_dynamics_ok, truth_calibration

from headingkit.calibration import Calibration
from headingkit.recal import EVENT_KINDS, STATES, CalibrationEvent, Recalibrator, RecalSettings
from headingkit.recal.persist import load_or_default, previous_versions
from headingkit.simulation.events import MagEvent


def _run(recal: Recalibrator, drive, ok=None):
    ok = simple_dynamics_ok(drive) if ok is None else ok
    events, states, forced = [], [], np.zeros(len(drive), dtype=bool)
    for k in range(len(drive)):
        u = recal.step(float(drive.t[k]), drive.mag[k], drive.acc[k], dynamics_ok=bool(ok[k]))
        events.extend(u.events)
        states.append(u.state)
        forced[k] = u.force_mag_rejected
    return events, states, forced


def _first(events: list[CalibrationEvent], kind: str) -> CalibrationEvent | None:
    return next((e for e in events if e.kind == kind), None)


def test_hard_iron_change_is_detected_refitted_and_persisted(hard_iron_drive, tmp_path: Path) -> None:
    drive = hard_iron_drive
    cal0 = truth_calibration(drive, 0.0)
    path = tmp_path / "vehicle.calibration.toml"
    cal0.save(path)
    recal = Recalibrator(cal0, RecalSettings(), earth_field=drive.field, persist_path=path)
    events, states, forced = _run(recal, drive)
    t_change = drive.events[0].t_start_s
    trig, acc = _first(events, "triggered"), _first(events, "accepted")
    assert trig is not None and acc is not None, [(e.kind, e.reason) for e in events]
    assert t_change < trig.t <= t_change + 60.0  # issue 6: trigger within 60 s of vehicle time
    assert acc.t <= t_change + 300.0  # issue 6: accepted within 5 min
    assert not any(e.kind == "rolled_back" for e in events)
    # The accepted hard iron matches the truth to 0.5 µT: with H_h ≈ 19 µT at Berlin's 68° dip that is ≤ 1.5°
    # worst-case heading error, most of it along the vertical where it costs nothing.
    b_true = drive.hard_iron[-1]
    assert np.linalg.norm(recal.calibration.hard_iron - b_true) < 0.5
    # every event carries kind, reason and the calibration parameters
    for e in events:
        assert e.kind in EVENT_KINDS and e.reason and e.calibration.hard_iron.shape == (3,)
    assert set(states) <= set(STATES) and {"ok", "collecting", "candidate", "accepted"} <= set(states)
    # mag forced rejected from the trigger to the accept
    k_trig, k_acc = np.searchsorted(drive.t, [trig.t, acc.t])
    assert forced[k_trig + 1 : k_acc].all()
    # restart: the persisted file is the accepted calibration; the original is kept as a timestamped version
    loaded = load_or_default(path, cal0)
    np.testing.assert_allclose(loaded.hard_iron, recal.calibration.hard_iron, atol=1e-9)
    versions = previous_versions(path)
    assert len(versions) == 1
    np.testing.assert_allclose(Calibration.load(versions[0]).hard_iron, cal0.hard_iron)


def test_no_trigger_on_transients_and_step_state_split(tmp_path: Path) -> None:
    drive = make_drive("transient-disturbances", seed=3, duration_s=900.0, rate_hz=20.0)
    recal = Recalibrator(truth_calibration(drive), RecalSettings(), earth_field=drive.field)
    half = len(drive) // 2
    first, second = drive.slice(0, half), drive.slice(half, len(drive))
    ev1, _, _ = _run(recal, first, simple_dynamics_ok(drive)[:half])
    clone = recal.copy()
    ev2, st2, _ = _run(recal, second, simple_dynamics_ok(drive)[half:])
    _ev2b, st2b, _ = _run(clone, second, simple_dynamics_ok(drive)[half:])
    assert ev1 == [] and ev2 == [] and st2 == st2b  # a copied state continues identically
    assert recal.state in ("ok", "drifting")


def test_bad_candidate_is_rejected_with_its_reason() -> None:
    drive = make_drive("hard-iron-change", seed=1, duration_s=420.0)

    def bad_fitter(data, incumbent, model, earth):
        # A fit "on bad data": hard iron 30 % of H off in x.
        return dataclasses.replace(incumbent, hard_iron=np.asarray(incumbent.hard_iron) + np.array([15.0, 0.0, 0.0]))

    recal = Recalibrator(truth_calibration(drive), RecalSettings(), earth_field=drive.field, fitter=bad_fitter)
    events, _, _ = _run(recal, drive)
    rejected = [e for e in events if e.kind == "rejected"]
    assert rejected and not any(e.kind == "accepted" for e in events)
    assert {e.reason for e in rejected} <= {"no_improvement", "field_strength_implausible", "dip_implausible"}
    assert all(e.metrics.get("validation_score", 1.0) > 0 for e in rejected)


def test_disturbance_during_collection_never_ends_worse() -> None:
    """A world-fixed 0.5 H disturbance for 60 s right after the trigger contaminates the buffer."""
    base = make_drive("hard-iron-change", seed=2, duration_s=600.0)
    t0 = base.events[0].t_start_s
    events_in = [
        base.events[0],
        MagEvent(kind="disturbance", t_start_s=t0 + 35.0, duration_s=60.0, vector_ut=(20.0, -15.0, 0.0)),
    ]
    drive = make_drive("hard-iron-change", seed=2, duration_s=600.0, events=events_in)
    recal = Recalibrator(truth_calibration(drive), RecalSettings(), earth_field=drive.field)
    events, _, _ = _run(recal, drive)
    kinds = [e.kind for e in events]
    assert "triggered" in kinds
    # Whatever was accepted on contaminated data must have been rejected or rolled back; what is live at the end
    # is within 1 µT of the true hard iron (or the process is still collecting, i.e. never swapped in garbage).
    err = float(np.linalg.norm(recal.calibration.hard_iron - drive.hard_iron[-1]))
    assert err < 1.0 or recal.state == "collecting", (kinds, err)
    for e in events:
        if e.kind in ("rejected", "rolled_back"):
            assert isinstance(e.reason, str) and e.reason


def test_disabled_never_triggers(hard_iron_drive) -> None:
    drive = hard_iron_drive.slice(0, 400 * 50)
    recal = Recalibrator(truth_calibration(drive), RecalSettings(enabled=False), earth_field=drive.field)
    events, states, forced = _run(recal, drive)
    assert events == [] and not forced.any() and "drifting" in states
    assert math.isfinite(recal.monitor.cusum)


def test_ekf_heading_drift_alone_is_confirmed_not_recalibrated() -> None:
    """The heading channel fires when the EKF heading leaves the mag heading; if a refit then shows the calibration
    explains the field (the EKF drifted, not the iron), collection ends with ``calibration_confirmed``."""
    from headingkit.conventions import quat_from_euler, quat_multiply

    drive = make_drive("ground-calibration", seed=2, duration_s=400.0, rate_hz=25.0)
    cal = truth_calibration(drive)
    recal = Recalibrator(cal, RecalSettings(), earth_field=drive.field)
    # The "EKF" attitude: truth, turned 15° in yaw from 60 s on (as if it had adopted a disturbed field).
    offset = quat_from_euler(0.0, 0.0, np.radians(15.0))
    ok = simple_dynamics_ok(drive)
    events, states = [], []
    for k in range(len(drive)):
        q = drive.quat_nb[k] if drive.t[k] < 60.0 else quat_multiply(offset, drive.quat_nb[k])
        u = recal.step(float(drive.t[k]), drive.mag[k], drive.acc[k], dynamics_ok=bool(ok[k]), quat_nb=q)
        events.extend(u.events)
        states.append(u.state)
    kinds = [(e.kind, e.reason) for e in events]
    assert ("triggered", "persistent_residual_shift") in kinds
    assert ("rejected", "calibration_confirmed") in kinds, kinds
    assert not any(k == "accepted" for k, _ in kinds)
    assert states[-1] == "ok"
