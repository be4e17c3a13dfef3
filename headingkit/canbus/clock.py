"""Host clock steps in frame timestamps: detected, counted and bridged.

Frame timestamps come from the host's clock, which can step (NTP, GNSS time, a user setting the date) by seconds
while the vehicle's data goes on. :class:`ClockBridge` keeps one offset that it adds to every frame's timestamp:

* a frame more than :data:`BACKWARD_S` older than the previous one (frames arrive in order on a bus) is a step
  back: the offset grows by the step, so the frame continues the time line where it was;
* a frame more than :data:`FORWARD_S` newer than the previous one is a step forward when the frame's rolling
  counter is the one after its sensor's last (the IMU missed nothing, so no time passed for it); otherwise it is
  a real gap (an IMU that was silent, or restarted with its counters), kept as it is. Frames without a counter
  (J1939 ARI/ACCS) cannot tell the two apart: a forward step there stays a gap (the filter does not integrate over
  a gap either).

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
        step = t < last - BACKWARD_S or (t > last + FORWARD_S and math.isfinite(last) and self._continues(msg))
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
