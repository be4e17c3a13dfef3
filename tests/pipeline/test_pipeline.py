"""The pipeline core: block boundaries never change a number, mounting is applied once, recording is complete."""

from __future__ import annotations

import dataclasses
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from headingkit.config import load_config
from headingkit.conventions import matrix_from_euler_deg
from headingkit.gnss import GnssFixes
from headingkit.pipeline import Pipeline
from headingkit.recording import get_topic
from headingkit.simulation import simulate
from headingkit.vehicle import load_vehicle_calibration

ROOT = Path(__file__).resolve().parents[2]
EPOCH = 1_782_993_600.0  # 2026-07-02, inside WMM2025's validity


class ListRecorder:
    """Stands in for the MCAP recorder: keeps every message in order."""

    def __init__(self) -> None:
        self.messages: list[tuple[str, int, dict[str, Any]]] = []
        self.calibrations: list[int] = []

    def write(self, topic: str, t_ns: int, message: dict[str, Any]) -> None:
        self.messages.append((topic, t_ns, message))

    def write_many(self, t_ns: int, messages: dict[str, dict[str, Any]]) -> None:
        for topic, message in messages.items():
            self.write(topic, t_ns, message)

    def write_block(self, topic: str, t_ns: Any, columns: dict[str, Any]) -> None:
        # one entry per sample, as the exact bytes the recorder would write (NaN compares equal as bytes)
        rows = get_topic(topic).layout.encode(t_ns, columns)
        for tn, row in zip(np.asarray(t_ns).tolist(), rows, strict=True):
            self.messages.append((topic, tn, {"bytes": row.tobytes()}))

    def log(self, level: str, text: str, t_ns: int) -> None:
        self.write("/log", t_ns, {"level": level, "message": text})

    def attach_calibration(self, calibration: Any, t_ns: int) -> bool:
        self.calibrations.append(t_ns)
        return True


@pytest.fixture(scope="module")
def vehicle() -> Any:
    return load_config(ROOT / "configs" / "simulated.toml")


@pytest.fixture(scope="module")
def drive() -> Any:
    return simulate("drive", duration_s=40.0, seed=4, errors_seed=0)


def _run(vehicle: Any, drive: Any, cuts: list[int], recorder: Any = None, mounting: Any = None) -> Any:
    pipe = Pipeline(vehicle, load_vehicle_calibration(vehicle), recorder=recorder, persist=False)
    parts = []
    for i, j in zip([0, *cuts], [*cuts, len(drive.t)], strict=True):
        parts.append(pipe.process(EPOCH + drive.t[i:j], drive.gyr[i:j], drive.acc[i:j], drive.mag[i:j]))
    return pipe, parts


def test_block_boundaries_do_not_change_any_output(vehicle: Any, drive: Any) -> None:
    rng = np.random.default_rng(11)
    one_rec, many_rec = ListRecorder(), ListRecorder()
    _, whole = _run(vehicle, drive, [], one_rec)
    cuts = sorted(rng.choice(np.arange(1, len(drive.t)), size=150, replace=False).tolist())
    _, pieces = _run(vehicle, drive, cuts, many_rec)
    heading = np.concatenate([p.heading.heading_deg for p in pieces])
    assert np.array_equal(heading, whole[0].heading.heading_deg)  # bit-identical, not just close

    # every recorded message, including the 1 Hz residuals; blocks are written topic by topic, so the order of
    # different topics within a block depends on the cuts, not the messages
    def by_time(messages: list[tuple[str, int, dict[str, Any]]]) -> list[tuple[str, int, dict[str, Any]]]:
        return sorted(messages, key=lambda m: (m[1], m[0]))

    assert by_time(one_rec.messages) == by_time(many_rec.messages)


def test_every_derived_topic_is_recorded_per_sample(vehicle: Any, drive: Any) -> None:
    rec = ListRecorder()
    _run(vehicle, drive, [3000], rec)
    counts: dict[str, int] = {}
    for topic, _, _ in rec.messages:
        counts[topic] = counts.get(topic, 0) + 1
    n = len(drive.t)
    for topic in ("/imu/raw", "/mag/calibrated", "/heading", "/ekf/state", "/tf"):
        assert counts[topic] == n
    assert counts["/calibration/residual"] == pytest.approx(40, abs=1)  # once per second of data
    assert rec.calibrations == [round(EPOCH * 1e9)]  # attached at the start of the data


def test_mounting_rotation_is_applied_before_every_stage(vehicle: Any, drive: Any) -> None:
    """An IMU mounted yawed by 90° (sensor x along body y) gives the same heading once the mounting is configured."""
    r_bs = matrix_from_euler_deg(0.0, 0.0, 90.0)
    mounted = dataclasses.replace(drive, gyr=drive.gyr @ r_bs, acc=drive.acc @ r_bs, mag=drive.mag @ r_bs)
    cal = load_vehicle_calibration(vehicle)
    # The calibration is in the body frame; rotating the raw field into the sensor frame leaves it valid there.
    config = dataclasses.replace(vehicle, mounting=dataclasses.replace(vehicle.mounting, yaw_deg=90.0))
    plain = Pipeline(vehicle, cal, persist=False).process(EPOCH + drive.t, drive.gyr, drive.acc, drive.mag)
    rotated = Pipeline(config, cal, persist=False).process(EPOCH + mounted.t, mounted.gyr, mounted.acc, mounted.mag)
    assert np.allclose(rotated.heading.heading_deg, plain.heading.heading_deg, atol=1e-6)


def test_gnss_course_in_the_ekf_whatever_the_blocks(vehicle: Any) -> None:
    """[fusion] gnss_course: the pipeline hands each block's fixes to the EKF; block boundaries (fixes split with
    them, some arriving a block early) change no number."""
    config = dataclasses.replace(vehicle, fusion=dataclasses.replace(vehicle.fusion, gnss_course=True))
    sim = simulate("drive", duration_s=40.0, seed=4, errors_seed=0, gnss_rate_hz=5.0)
    assert sim.gnss is not None
    fixes = GnssFixes(EPOCH + sim.gnss.t, np.radians(sim.gnss.course_deg), sim.gnss.speed_mps)
    t = EPOCH + sim.t

    def run(cuts: list[int]) -> np.ndarray:
        pipe = Pipeline(config, load_vehicle_calibration(config), persist=False)
        out = []
        for i, j in zip([0, *cuts], [*cuts, len(t)], strict=True):
            block = fixes.between(-np.inf if i == 0 else t[i - 1], t[j - 1] + 0.3)  # some fixes ahead of time
            block = block.select(block.t > (t[i - 1] + 0.3 if i else -np.inf))
            out.append(pipe.process(t[i:j], sim.gyr[i:j], sim.acc[i:j], sim.mag[i:j], gnss=block).heading)
        return np.concatenate([np.column_stack([h.heading_deg, h.course_used]) for h in out])

    whole = run([])
    rng = np.random.default_rng(5)
    pieces = run(sorted(rng.choice(np.arange(1, len(t)), size=60, replace=False).tolist()))
    np.testing.assert_array_equal(pieces, whole)
    assert whole[:, 1].sum() > 20  # fixes were applied
    plain = Pipeline(vehicle, load_vehicle_calibration(vehicle), persist=False)
    off = plain.process(t, sim.gyr, sim.acc, sim.mag, gnss=fixes).heading
    assert not off.course_used.any() and not np.array_equal(off.heading_deg, whole[:, 0])
