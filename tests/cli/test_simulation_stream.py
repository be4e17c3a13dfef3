"""``run --simulate`` makes its drive piece by piece: the recorded truth is the whole drive's, across the pieces."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from headingkit.config import load_config
from headingkit.recording import read_messages
from headingkit.session import SessionPlan, run_plan
from headingkit.simulation import SimulatedDrive
from headingkit.sources import Simulation, TruthWindow, simulated_drive, simulated_stream, simulation_epoch
from headingkit.vehicle import default_sim_vehicle


def test_recorded_truth_is_the_whole_drive_across_the_pieces(tmp_path: Path) -> None:
    sim = Simulation(duration_s=50.0, seed=2, gnss_rate_hz=2.0)  # 10 001 samples: three pieces of ≤ 4096
    config = load_config(default_sim_vehicle())
    run_plan(SessionPlan(mode=sim, config=config, record=True, log_dir=tmp_path))
    t0 = simulation_epoch()
    whole = simulated_drive(sim, config, t0=t0)
    paths = sorted(tmp_path.rglob("*.mcap"))
    pose = list(read_messages(paths, topics=["/truth/pose"]))
    k = np.rint((np.array([m.t_ns for m in pose]) / 1e9 - t0) * whole.rate_hz).astype(np.int64)
    np.testing.assert_array_equal(k, np.arange(len(whole)))  # every sample, once
    np.testing.assert_array_equal(np.array([m.data["heading_deg"] for m in pose]), whole.heading_deg[k])
    np.testing.assert_array_equal(np.array([m.data["quat"] for m in pose]), whole.quat_nb[k])
    sensor = list(read_messages(paths, topics=["/truth/sensor"]))
    np.testing.assert_array_equal(np.array([m.data["gyro_bias"] for m in sensor]), whole.gyro_bias[k])
    fixes = list(read_messages(paths, topics=["/truth/gnss"]))
    assert whole.gnss is not None and len(fixes) >= len(whole.gnss) - 1
    by_time = {round(float(t) * 1e3): i for i, t in enumerate(whole.gnss.t)}
    for m in fixes:
        i = by_time[round((m.t_ns / 1e9 - t0) * 1e3)]
        assert m.data["latitude_deg"] == whole.gnss.true_latitude_deg[i]
        assert m.data["course_deg"] == whole.gnss.true_course_deg[i]


def test_truth_window_lets_old_pieces_go_and_clips_to_what_it_holds() -> None:
    config = load_config(default_sim_vehicle())
    stream = simulated_stream(Simulation(duration_s=60.0), config, t0=simulation_epoch(), rate_hz=50.0)
    window = TruthWindow(stream.rate_hz)
    pieces: list[SimulatedDrive] = list(window.tap(stream.chunks(500)))  # 10 s pieces
    whole = stream.whole()
    k = np.arange(990, 1010)  # across the seam of pieces 1 and 2
    np.testing.assert_array_equal(window.gather(k, ["hard_iron"])["hard_iron"], whole.hard_iron[k])
    # Asking for 40 s lets the pieces ending more than KEEP_S (10 s) before it go: samples before 1500 are gone.
    later = window.gather(np.array([2000]), ["t"])["t"]
    assert later[0] == pytest.approx(40.0)
    assert window.gather(np.array([0]), ["t"])["t"][0] == pytest.approx(1500 / 50.0)
    assert len(pieces) == 7
