"""Sensor and clock faults through the whole command (`run --simulate`): a 5 s drop-out with an IMU reset, a
frozen magnetometer, host clock steps of ±5 s."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from headingkit.conventions import wrap_180
from headingkit.recording import read_messages, read_tables
from headingkit.simulation.faults import CLOCK_STEP_S, DROPOUT_S, FROZEN_S


def _run(cli, tmp_path: Path, scenario: str) -> tuple[dict, dict]:
    logs = tmp_path / scenario
    res = cli("run", "--simulate", "--scenario", scenario, "--seed", "0", "--log-dir", str(logs), "--json")
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    tables = read_tables(summary["recordings"], ["/imu/raw", "/heading", "/truth/pose"])
    return summary, tables


def _error_deg(tables: dict) -> tuple[np.ndarray, np.ndarray]:
    """Sample times (s) and true-heading error vs the truth (deg) at every /heading sample."""
    h, truth = tables["/heading"], tables["/truth/pose"]
    return h.t, wrap_180(h["true_heading_deg"] - truth.at("true_heading_deg", h.t_ns))


@pytest.fixture(scope="module")
def dropout(tmp_path_factory, cli_session) -> tuple[dict, dict, dict]:
    tmp = tmp_path_factory.mktemp("dropout")
    summary, tables = _run(cli_session, tmp, "sensor-dropout")
    _, clean = _run(cli_session, tmp, "drive")  # the same drive (same seed and length) without the faults
    return summary, tables, clean


def test_during_the_dropout_the_output_is_stale_not_extrapolated(dropout) -> None:
    summary, tables, _ = dropout
    (gap,) = summary["imu_gaps"]
    assert gap["s"] == pytest.approx(DROPOUT_S, abs=0.05)
    t0 = tables["/imu/raw"].t[0]
    start, end = gap["from"], gap["to"]
    assert start - t0 == pytest.approx(0.4 * 120, abs=0.05)
    heading_t = tables["/heading"].t
    assert not np.any((heading_t > start) & (heading_t < end)), "no heading made up while the IMU was gone"
    notes = [m.data["message"] for m in read_messages(summary["recordings"], "/log")]
    assert any("no IMU samples for 5.0" in n and "stale" in n for n in notes)
    assert summary["samples"] == 24_001 - round(DROPOUT_S * 200)


def test_the_filter_reacquires_within_2_s_and_the_heading_is_back_to_the_clean_run(dropout) -> None:
    summary, tables, clean = dropout
    t, err = _error_deg(tables)
    tc, err_clean = _error_deg(clean)
    restart = summary["imu_gaps"][0]["to"]
    assert summary["reacquisitions"] == 1
    # re-acquired: from 2 s after the restart on the heading stays within 1° of the truth (below the σ of ≈ 1.7°
    # the filter reports then), where without re-acquisition it was still 1.5° off
    soon = (t >= restart + 2.0) & (t < restart + 10.0)
    assert np.max(np.abs(err[soon])) <= 1.0
    # after re-acquisition the RMSE is within 0.2° of the clean run's over the same stretch
    after = t >= restart + 2.0
    after_clean = tc >= restart + 2.0
    rmse, rmse_clean = (float(np.sqrt(np.mean(e**2))) for e in (err[after], err_clean[after_clean]))
    print(f"heading RMSE after re-acquisition {rmse:.3f}° vs {rmse_clean:.3f}° without faults")
    assert abs(rmse - rmse_clean) <= 0.2


def test_a_frozen_magnetometer_is_detected_within_1_s(dropout) -> None:
    summary, tables, _ = dropout
    assert summary["frozen_events"]["mag"] == 1
    imu = tables["/imu/raw"]
    t = imu.t - imu.t[0]
    frozen_at = 0.7 * 120
    unused = np.isnan(imu["mag"][:, 0])  # a frozen magnetometer's values are not used (NaN in the sample)
    first = float(t[unused & (t >= frozen_at)][0])
    assert frozen_at < first <= frozen_at + 1.0
    last = float(t[unused & (t >= frozen_at)][-1])
    assert last < frozen_at + FROZEN_S + 0.05  # back in use once it moves again
    assert not np.any(unused & (t < frozen_at))


def test_clock_steps_are_counted_and_never_integrated(cli, tmp_path: Path) -> None:
    summary, tables = _run(cli, tmp_path, "clock-steps")
    assert summary["clock_steps"] == 2
    assert summary["samples"] == 24_001  # nothing lost to the steps
    imu = tables["/imu/raw"]
    dt = np.diff(imu.t)
    assert np.all(dt > 0) and np.max(dt) < 0.5, "the samples' time line is bridged across both steps"
    assert abs(imu.t[-1] - imu.t[0] - 120.0) < 0.5
    _, err = _error_deg(tables)
    assert float(np.max(np.abs(err[200 * 10 :]))) < 2.0, "no jump from integrating the gyro over a step"
    assert CLOCK_STEP_S == 5.0
