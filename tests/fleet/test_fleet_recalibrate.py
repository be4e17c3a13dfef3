"""Must-show: on a generated fleet, Dask gives exactly the results of the plain run; the drifted van is flagged from
the log where it drifted and the others are not; its new calibration brings the heading of its later logs (replayed)
within 0.5° of the truth."""

from __future__ import annotations

import copy
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fleet_helpers import LOGS_PER_VEHICLE, Fleet, read_summary

from headingkit.calibration import Calibration
from headingkit.config import load_config
from headingkit.conventions import wrap_180
from headingkit.offline import replay
from headingkit.offline.fleet.demo import ideal_calibration
from headingkit.recording import read_tables

ISSUE_BOUND_DEG = 0.5  # heading RMSE vs truth on the drifted van's later logs, replayed with the new calibration
# Per log, after the EKF's initial convergence (the first 10 s, as the README's simulated-van figures): the EKF alone
# with the ideal calibration gets 0.30–0.38° on these two-minute drives (0.31–0.48° including the start), so the
# new calibration may add at most 0.1° to it; over all samples of the three logs the bound holds with the start in.
CONVERGENCE_S = 10.0
CALIBRATION_MARGIN_DEG = 0.1
STALE_HARD_IRON = 0.15  # of H: the stale calibration really is stale on those logs (the demo moves it by 20 % of H)


def _without_times(summary: dict[str, Any]) -> dict[str, Any]:
    """The per-vehicle results, without what legitimately differs between two runs (creation times)."""
    vehicles = copy.deepcopy(summary["vehicles"])
    for entry in vehicles.values():
        fit = entry.get("fit", {})
        fit.get("calibration", {}).pop("created_utc", None)
    return vehicles


def test_local_cluster_gives_exactly_the_plain_results(recalibrated_none: Path, recalibrated_local: Path) -> None:
    none, local = read_summary(recalibrated_none), read_summary(recalibrated_local)
    assert local["run"]["scheduler"] == "local" and local["run"]["workers"] == 2
    assert none["run"]["scheduler"] == "none"
    assert _without_times(local) == _without_times(none)  # every number, exactly (JSON floats round-trip)
    assert local["logs"] == none["logs"]
    for vehicle in ("van-a", "van-b", "van-c"):
        a = Calibration.load(recalibrated_none / vehicle / "calibration.toml")
        b = Calibration.load(recalibrated_local / vehicle / "calibration.toml")
        for name in ("soft_iron", "hard_iron", "rotation"):
            assert np.array_equal(getattr(a, name), getattr(b, name))


def test_drift_flagged_from_the_log_where_it_drifted(fleet: Fleet, recalibrated_none: Path) -> None:
    vehicles = read_summary(recalibrated_none)["vehicles"]
    b = vehicles["van-b"]
    assert b["drift"]["flagged"] and b["drift"]["state"] == "drifted"
    assert b["drift"]["since_log"] == str(fleet.demo.logs["van-b"][3])  # the fourth log: the first after the change
    flags = [log["drifted"] for log in b["residual"]["per_log"]]
    assert flags == [False, False, False, True, True, True]
    for other in ("van-a", "van-c"):
        assert not vehicles[other]["drift"]["flagged"] and vehicles[other]["drift"]["state"] == "ok"
        assert not any(log["drifted"] for log in vehicles[other]["residual"]["per_log"])
    # the fit pools only the logs after the drift began, and says so
    assert b["fit"]["ok"] and b["fit"]["logs"] == 3 and b["fit"]["since_utc"] == b["drift"]["since_utc"]
    assert b["fit"]["residual_after"]["relative"] < 0.2 * b["fit"]["residual_before"]["relative"]


def test_truncated_and_unreadable_logs_are_listed_not_fatal(fleet: Fleet, recalibrated_none: Path) -> None:
    summary = read_summary(recalibrated_none)
    assert summary["sources"] == 3 * LOGS_PER_VEHICLE + 1
    assert summary["logs"]["read"] == 3 * LOGS_PER_VEHICLE and summary["logs"]["truncated"] == 1
    (unreadable,) = summary["logs"]["unreadable"]
    assert unreadable["source"] == str(fleet.broken) and "MCAP" in unreadable["reason"]
    (cut,) = summary["vehicles"]["van-c"]["truncated"]
    assert cut["source"] == str(fleet.truncated) and "unfinished recording" in cut["reason"]
    assert summary["vehicles"]["van-c"]["logs"] == LOGS_PER_VEHICLE  # its complete chunks were used


def _heading_rmse(replayed: Path, skip_s: float) -> tuple[float, int]:
    """Heading RMSE vs truth of a replayed log after its first ``skip_s`` seconds, and the sample count."""
    tables = read_tables([replayed], ["/heading", "/truth/pose"])
    heading, truth = tables["/heading"], tables["/truth/pose"]
    diff = wrap_180(heading["true_heading_deg"] - truth.at("true_heading_deg", heading.t_ns))
    used = (heading.t >= heading.t[0] + skip_s) & np.isfinite(diff)
    return float(np.sqrt(np.mean(diff[used] ** 2))), int(used.sum())


@pytest.mark.slow
def test_new_calibration_fixes_the_later_logs(fleet: Fleet, recalibrated_none: Path, tmp_path: Path) -> None:
    config = load_config(fleet.demo.configs["van-b"])
    new = Calibration.load(recalibrated_none / "van-b" / "calibration.toml")
    stale = Calibration.load(fleet.demo.calibrations["van-b"])
    squares, count = 0.0, 0
    for k in range(3, LOGS_PER_VEHICLE):
        log = fleet.demo.logs["van-b"][k]
        ideal = ideal_calibration(fleet.demo.errors["van-b"][k], stale.field_strength, created_utc=stale.created_utc)
        rmse: dict[str, float] = {}
        for name, cal in (("new", new), ("stale", stale), ("ideal", ideal)):
            out = tmp_path / f"{name}-{k}.mcap"
            replay([log], config, cal, out, parallel=False)
            rmse[name], _ = _heading_rmse(out, CONVERGENCE_S)
            if name == "new":
                whole, n_whole = _heading_rmse(out, 0.0)
                squares, count = squares + whole**2 * n_whole, count + n_whole
        print(
            f"van-b log {k + 1}: heading RMSE vs truth after {CONVERGENCE_S:g} s: stale {rmse['stale']:.2f}°, "
            f"new {rmse['new']:.3f}°, ideal calibration {rmse['ideal']:.3f}°"
        )
        assert rmse["new"] <= ISSUE_BOUND_DEG
        assert rmse["new"] <= rmse["ideal"] + CALIBRATION_MARGIN_DEG
        # (The EKF now rides much of a stale hard iron as a sensor-fixed offset, so the stale heading is no longer
        # what shows the staleness: the calibration itself does.)
        assert np.linalg.norm(stale.hard_iron - ideal.hard_iron) >= STALE_HARD_IRON * stale.field_strength
    overall = float(np.sqrt(squares / count))
    print(f"van-b logs 4-6 with the new calibration, every sample: heading RMSE vs truth {overall:.3f}°")
    assert overall <= ISSUE_BOUND_DEG


def test_truth_is_used_only_when_asked(fleet: Fleet) -> None:
    from headingkit.offline.fleet import FleetSettings, run_fleet

    logs = [str(p) for p in fleet.demo.logs["van-b"]]
    default = run_fleet(logs, FleetSettings(), fit=True).vehicles["van-b"]
    assert {r.attitude for r in default.summary.logs} == {"/heading"}  # the logged EKF, never /truth/pose
    assert default.fit is not None and default.fit.result is not None
    assert default.fit.result["heading_vs_reference"] == {}  # no reference was there to compare with
    asked = run_fleet(logs, FleetSettings(attitude="truth"), fit=True).vehicles["van-b"]
    assert {r.attitude for r in asked.summary.logs} == {"/truth/pose"}
    assert asked.fit is not None and asked.fit.result is not None
    assert "/truth/pose" in asked.fit.result["gravity_source"]
    # per-sample tilt heading vs the reference: the stale calibration's error is gone, sensor noise remains
    # (0.2 µT on an 18.7 µT horizontal field ≈ 0.6° per sample; measured 0.63° new against ≈ 20° stale)
    vs_reference = asked.fit.result["heading_vs_reference"]
    assert vs_reference["new_rmse_deg"] < 1.0 and vs_reference["old_rmse_deg"] > 10 * vs_reference["new_rmse_deg"]
