"""The audit's rules on hand-made records: drifted vs suspect vs an episode that ended, the threshold raised by a
noisy calibration, calibration changes online and between logs, the trend and the calibration's age."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from headingkit.calibration import Calibration
from headingkit.offline.fleet.audit import audit_vehicle, drift_verdict, trend
from headingkit.offline.fleet.pool import SamplePool
from headingkit.offline.fleet.settings import FleetSettings
from headingkit.offline.fleet.summary import LogRecord, ResidualSeries, VehicleSummary

DAY_NS = 86_400 * 10**9
T0 = 1_783_000_000 * 10**9
CAL = Calibration.identity(50.0)
CAL_TEXT = dataclasses.replace(CAL, created_utc="2026-06-22T00:00:00Z", residual_rms=0.2).to_toml()


def _record(k: int, level: float, *, calibrations: tuple[tuple[int, str], ...] | None = None) -> LogRecord:
    start = T0 + k * DAY_NS
    residual = ResidualSeries(np.array([start]), np.array([1000]), np.array([0.0]), np.array([level]))
    return LogRecord(
        f"van/{k}.mcap",
        "ok",
        vehicle="van",
        start_ns=start,
        end_ns=start + 600 * 10**9,
        n_samples=120_000,
        residual=residual,
        calibrations=calibrations or ((start, CAL_TEXT),),
    )


def _audit(levels: list[float], settings: FleetSettings | None = None):  # type: ignore[no-untyped-def]
    logs = tuple(_record(k, lv) for k, lv in enumerate(levels))
    return audit_vehicle(VehicleSummary("van", logs, SamplePool.empty(8)), settings or FleetSettings())


@pytest.mark.parametrize(
    ("levels", "state", "since"),
    [
        ([0.004] * 6, "ok", None),
        ([0.004, 0.004, 0.004, 0.05, 0.04, 0.06], "drifted", 3),
        ([0.004] * 5 + [0.05], "suspect", 5),  # one log above: not yet confirmed
        ([0.004, 0.05, 0.05, 0.004, 0.004], "ok", None),  # an episode that ended (e.g. a load taken out again)
        ([0.05, 0.004, 0.05, 0.06], "drifted", 2),
    ],
)
def test_drift_states(levels: list[float], state: str, since: int | None) -> None:
    audit = _audit(levels)
    assert audit.drift.state == state
    assert audit.drift.since_source == (None if since is None else f"van/{since}.mcap")
    runs = sum(1 for i, lv in enumerate(levels) if lv > 0.02 and (i == 0 or levels[i - 1] <= 0.02))
    assert len(audit.drift.episodes) == runs


def test_threshold_follows_a_noisy_calibration() -> None:
    # a calibration whose own fit residual is 1 % of H: 4 × that = 4 % is the threshold, 3 % logs are fine
    noisy = dataclasses.replace(CAL, residual_rms=0.5).to_toml()
    logs = tuple(dataclasses.replace(_record(k, 0.03), calibrations=((T0 + k * DAY_NS, noisy),)) for k in range(4))
    audit = audit_vehicle(VehicleSummary("van", logs, SamplePool.empty(8)), FleetSettings())
    assert all(v.threshold == pytest.approx(0.04) for v in audit.levels)
    assert audit.drift.state == "ok"
    assert _audit([0.03] * 4).drift.state == "drifted"  # with the good calibration they are not


def test_calibration_changes_and_age() -> None:
    other = dataclasses.replace(CAL, hard_iron=np.array([1.0, 2.0, 3.0]), created_utc="2026-07-03T12:00:00Z").to_toml()
    third = dataclasses.replace(CAL, hard_iron=np.array([1.5, 2.0, 3.0]), created_utc="2026-07-04T12:00:00Z").to_toml()
    logs = (
        _record(0, 0.004),
        _record(1, 0.004, calibrations=((T0 + DAY_NS, CAL_TEXT), (T0 + DAY_NS + 300 * 10**9, other))),  # online
        _record(2, 0.004, calibrations=((T0 + 2 * DAY_NS, third),)),  # a new file between logs
    )
    audit = audit_vehicle(VehicleSummary("van", logs, SamplePool.empty(8)), FleetSettings())
    assert [c.kind for c in audit.changes] == ["online", "between logs"]
    assert [c.created_utc for c in audit.changes] == ["2026-07-03T12:00:00Z", "2026-07-04T12:00:00Z"]
    end = (T0 + 2 * DAY_NS + 600 * 10**9) / 1e9
    created = 1_783_166_400.0  # 2026-07-04T12:00:00Z
    assert audit.current["age_days"] == pytest.approx((end - created) / 86_400.0)
    assert audit.to_dict()["calibration"]["changes"][0]["kind"] == "online"


def test_trend_is_robust_and_needs_three_logs() -> None:
    levels = _audit([0.004, 0.005, 0.006, 0.5, 0.008, 0.009]).levels  # one outlier log
    t = trend(levels)
    assert t["slope_per_day"] == pytest.approx(0.001, rel=0.05)  # the outlier log does not tilt it
    assert t["low_per_day"] <= t["slope_per_day"] <= t["high_per_day"]
    assert trend(levels[:2]) == {}
    assert drift_verdict((), FleetSettings()).state == "ok"


def test_residual_plot_marks_changes_and_drift(tmp_path) -> None:  # type: ignore[no-untyped-def]
    import io

    from headingkit.offline.fleet.engine import VehicleReport
    from headingkit.offline.fleet.output import plot_residual

    other = dataclasses.replace(CAL, hard_iron=np.array([1.0, 2.0, 3.0]), created_utc="2026-07-03T12:00:00Z").to_toml()
    logs = [_record(k, lv) for k, lv in enumerate([0.004, 0.005, 0.05, 0.06])]
    logs[1] = dataclasses.replace(
        logs[1], calibrations=((logs[1].start_ns, CAL_TEXT), (logs[1].start_ns + 10**11, other))
    )
    logs[2] = dataclasses.replace(logs[2], calibrations=((logs[2].start_ns, other),))
    logs[3] = dataclasses.replace(
        logs[3], status="truncated", reason="unfinished recording", calibrations=((logs[3].start_ns, other),)
    )
    summary = VehicleSummary("van", tuple(logs), SamplePool.empty(8))
    audit = audit_vehicle(summary, FleetSettings())
    assert audit.drift.state == "drifted" and len(audit.changes) == 1
    png = io.BytesIO()
    plot_residual(VehicleReport(summary, audit, None), FleetSettings(), png)
    data = png.getvalue()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 20_000
    (tmp_path / "residual.png").write_bytes(data)


def test_fit_pools_from_the_latest_episode_or_calibration_change() -> None:
    from headingkit.offline.fleet.fit import fit_start

    assert fit_start(_audit([0.004] * 5)) == (None, "all logs")
    ended = _audit([0.004, 0.05, 0.05, 0.004, 0.004])  # an episode that ended: its iron may still be there
    assert fit_start(ended) == (T0 + DAY_NS, "since the latest drift episode began")
    other = dataclasses.replace(CAL, hard_iron=np.array([1.0, 2.0, 3.0])).to_toml()
    logs = [_record(k, lv) for k, lv in enumerate([0.004, 0.05, 0.05, 0.004, 0.004])]
    logs[3] = dataclasses.replace(logs[3], calibrations=((logs[3].start_ns, other),))  # a new calibration file
    logs[4] = dataclasses.replace(logs[4], calibrations=((logs[4].start_ns, other),))
    changed = audit_vehicle(VehicleSummary("van", tuple(logs), SamplePool.empty(8)), FleetSettings())
    assert fit_start(changed) == (T0 + 3 * DAY_NS, "since the latest calibration change")
