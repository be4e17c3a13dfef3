"""Host clock steps in frame timestamps: detected, counted and bridged.

Frame timestamps come from the host's clock, which can step (NTP, GNSS time, a user setting the date) by seconds
while the vehicle's data goes on. :class:`ClockBridge` keeps one offset that it adds to every frame's timestamp. A
frame more than :data:`BACKWARD_S` older, or more than :data:`FORWARD_S` newer, than the previous frame is a clock
step when its rolling counter is the one after its sensor's last (the IMU sent every frame, so only the clock
jumped): the offset takes the jump out. Otherwise the jump is the frame's own: a single frame with a bad timestamp
(rejected by the decoder as ``timestamp_backwards``) or a real gap (an IMU that was silent, or restarted with its
counters at 0), kept as it is. Frames without a counter (J1939 ARI/ACCS) cannot tell a step from either, so a step
there is not bridged: backwards its frames are rejected until the clock has caught up, forwards it is a gap. A
corrupted frame whose counter happens to continue (1 in 256 for an 8-bit counter) would be taken for a step.

Either way the gyro is never integrated over a step: a bridged frame follows the previous one by the interval
before it (one ordinary sample interval for the gyro), a gap is a gap to the filter. ``steps`` counts the steps bridged.
"""

from __future__ import annotations

import math
from collections.abc import Callable

import can

__all__ = ["BACKWARD_S", "FORWARD_S", "ClockBridge"]

BACKWARD_S = 0.25
"""A frame this much older than the previous one is a host clock step back, s."""
FORWARD_S = 1.0
"""A frame this much newer than the previous one, with its counter continuing, is a host clock step forward, s."""


class ClockBridge:
    """Bridges host clock steps in a stream of frames (see the module docstring).

    ``counter_continues(msg)`` says whether the frame's rolling counter follows its sensor's last one (None: it
    has none), e.g. :meth:`headingkit.canbus.decoder.FrameDecoder.counter_continues`.
    """

    def __init__(self, counter_continues: Callable[[can.Message], bool | None]) -> None:
        self._continues = counter_continues
        self.offset_s = 0.0
        self.steps = 0
        self._last = -math.inf  # the previous frame's bridged timestamp
        self._interval = 0.0  # the interval before it (what a bridged step is given instead of its jump)

    def bridge(self, msg: can.Message) -> None:
        """Set ``msg.timestamp`` to the bridged time line (in place)."""
        t = msg.timestamp + self.offset_s
        last = self._last
        jumped = t < last - BACKWARD_S or (t > last + FORWARD_S and math.isfinite(last))
        step = jumped and self._continues(msg) is True
        if step:  # the frame follows the previous one by the usual interval
            bridged = last + self._interval
            self.offset_s += bridged - t
            self.steps += 1
            t = bridged
        msg.timestamp = t
        if t > last:
            if math.isfinite(last) and not step:
                self._interval = t - last
            self._last = t
