"""Background traffic on the IMU's bus: the J1939-like frames, their rate and period mix, and a run that loses no
IMU sample under it."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from headingkit.canbus import CanSettings, ImuDecoder, j1939
from headingkit.canbus.background import PERIOD_MIX, BackgroundTraffic, background_frames, with_background
from headingkit.errors import ConfigError


@pytest.mark.parametrize("rate", [200.0, 1000.0, 3200.0])
def test_the_traffic_has_the_rate_and_period_mix_asked_for(rate: float) -> None:
    traffic = BackgroundTraffic.make(rate, seed=3)
    assert traffic.frames_per_s == pytest.approx(rate, rel=0.03)
    frames = list(background_frames(traffic, 1000.0, 1010.0, seed=3))
    t = np.array([f.timestamp for f in frames])
    assert np.all(np.diff(t) >= 0) and t[0] >= 1000.0 and t[-1] < 1010.0
    assert len(frames) == pytest.approx(10 * rate, rel=0.03)
    # the share of frames of each period class (identifiers of a class all share its period)
    by_id = {int(i): float(p) for i, p in zip(traffic.ids, traffic.classes, strict=True)}
    counts = {p: 0 for p, _ in PERIOD_MIX}
    for f in frames:
        counts[by_id[f.arbitration_id]] += 1
    if rate >= 1000:  # below, a class has one or two whole messages and its share is coarse
        for period, share in PERIOD_MIX:
            assert counts[period] / len(frames) == pytest.approx(share, abs=0.03), period
    assert all(f.is_extended_id and f.dlc == 8 for f in frames)
    assert len({bytes(f.data) for f in frames[:500]}) > 490  # random payloads


def test_no_background_frame_is_taken_for_the_imu() -> None:
    """The background uses other PGNs and source addresses: the IMU decoder (both profiles) decodes none of it."""
    traffic = BackgroundTraffic.make(3200, seed=0)
    frames = list(background_frames(traffic, 0.0, 2.0))
    for profile in ("dbc", "j1939"):
        decoder = ImuDecoder(CanSettings(interface="virtual", channel="x", profile=profile))
        samples = [decoder.feed(f) for f in frames]
        assert all(s is None for s in samples)
        assert decoder.decoder.counters.rejected["unknown_id"] == len(frames), profile
    pgns = {j1939.pgn_from_id(int(i)) for i in traffic.ids}
    assert not pgns & {j1939.PGN_ARI, j1939.PGN_ACCS, j1939.PGN_CCVS}


def test_background_is_merged_in_time_order() -> None:
    traffic = BackgroundTraffic.make(500, seed=1)
    imu = list(background_frames(BackgroundTraffic.make(600, seed=9), 10.0, 12.0, seed=9))
    merged = list(with_background(imu, traffic, seed=1))
    t = [f.timestamp for f in merged]
    assert t == sorted(t)
    assert len(merged) == pytest.approx(len(imu) + 2 * 500, rel=0.05)
    assert [f for f in merged if f in imu] == imu  # every frame of the IMU, in its order


@pytest.mark.parametrize("rate", [-1.0, 0.0, float("nan"), 1e6])
def test_a_bad_rate_is_refused_with_the_value_named(rate: float) -> None:
    with pytest.raises(ConfigError, match="background load"):
        BackgroundTraffic.make(rate)


def test_a_run_under_a_full_bus_of_traffic_loses_no_imu_sample(tmp_path: Path, cli) -> None:
    """`run --simulate --background-load 3200`: /imu/raw holds every sample the simulator sent, /can/rx every
    frame (the IMU's and the background's)."""
    from headingkit.recording import read_tables

    res = cli("run", "--simulate", "--duration", "20", "--background-load", "3200", "--log-dir", str(tmp_path),
              "--json")  # fmt: skip
    assert res.returncode == 0, res.stderr
    summary = json.loads(res.stdout)
    assert summary["samples"] == 20 * 200 + 1
    assert summary["rejects"]["unknown_id"] == pytest.approx(20 * 3200, rel=0.03)
    tables = read_tables(summary["recordings"], ["/imu/raw", "/can/rx"])
    assert len(tables["/imu/raw"]) == 20 * 200 + 1
    assert len(tables["/can/rx"]) == summary["frames"]


def test_the_option_is_checked(cli) -> None:
    res = cli("run", "--simulate", "--background-load", "-5", "--no-record")
    assert res.returncode != 0 and "--background-load (=-5)" in res.stderr
    res = cli("run", "--can", "vcan0", "--vehicle", "configs/simulated.toml", "--background-load", "100")
    assert res.returncode != 0 and "needs --simulate" in res.stderr
