"""Host clock steps: a step back or forward is bridged (one ordinary interval), a real gap is kept."""

from __future__ import annotations

import can
import pytest

from headingkit.canbus.clock import ClockBridge


def _frames(times: list[float]) -> list[can.Message]:
    return [can.Message(timestamp=t, arbitration_id=0x100, data=bytes(8)) for t in times]


@pytest.mark.parametrize("step", [5.0, -5.0])
def test_a_step_is_bridged_with_one_ordinary_interval(step: float) -> None:
    bridge = ClockBridge(lambda msg: True)  # counters continue: the IMU missed nothing
    raw = [0.0, 0.005, 0.010, 0.015 + step, 0.020 + step, 0.025 + step]
    frames = _frames(raw)
    for f in frames:
        bridge.bridge(f)
    assert [round(f.timestamp, 9) for f in frames] == [0.0, 0.005, 0.010, 0.015, 0.020, 0.025]
    assert bridge.steps == 1


def test_a_real_gap_is_kept_when_the_counter_does_not_continue() -> None:
    bridge = ClockBridge(lambda msg: False)  # restarted or missed frames: a gap, not a clock step
    frames = _frames([0.0, 0.005, 5.005, 5.010])
    for f in frames:
        bridge.bridge(f)
    assert [f.timestamp for f in frames] == [0.0, 0.005, 5.005, 5.010]
    assert bridge.steps == 0


def test_a_forward_jump_without_a_counter_stays_a_gap() -> None:
    bridge = ClockBridge(lambda msg: None)
    frames = _frames([0.0, 0.005, 5.005])
    for f in frames:
        bridge.bridge(f)
    assert frames[-1].timestamp == 5.005 and bridge.steps == 0


def test_one_frame_with_a_bad_timestamp_is_no_clock_step() -> None:
    """A frame 1 s in the past whose counter does not continue (a bad frame) leaves the time line alone."""
    bridge = ClockBridge(lambda msg: msg.timestamp >= 0.0)  # the bad frame's counter does not continue
    frames = _frames([0.0, 0.005, -1.0, 0.010, 0.015])
    for f in frames:
        bridge.bridge(f)
    assert [f.timestamp for f in frames] == [0.0, 0.005, -1.0, 0.010, 0.015]
    assert bridge.steps == 0
