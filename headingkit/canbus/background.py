"""Background traffic: the other controllers on a vehicle's J1939 bus (engine, transmission, brakes, body).

The IMU shares its bus with everything else on a truck: a J1939 bus at 250 or 500 kbit/s runs at 30–70 % load.
:func:`background_frames` makes such traffic for a simulation, to be sent on the same bus as the IMU: a fixed set of
periodic messages with 29-bit J1939 identifiers (priority, PGN, source address) on PGNs that none of headingkit's
profiles decode, each with a random 8-byte payload per frame, at a typical period mix:

======  ===============================================  ==============
period  what sends at that rate (examples)                share of frames
======  ===============================================  ==============
10 ms   engine and transmission controllers (EEC1, ETC1)  50 %
20 ms   retarder, engine torque (ERC1, EEC2)              20 %
50 ms   brakes, axle loads                                 15 %
100 ms  body controllers, cruise control                   10 %
1 s     temperatures, fuel, hours, diagnostics             5 %
======  ===============================================  ==============

The number of messages in each class follows from the rate asked for (``frames_per_s``); each message starts at a
random phase and jitters by ±2 % of its period, as real controllers do. The virtual bus has no bit rate, so this is
a frame rate, not a bus-load model: with 8-byte frames (≈ 125–135 bits each) 3200 frames/s plus the IMU's ≈ 600
fill a 500 kbit/s bus.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from dataclasses import dataclass

import can
import numpy as np

from headingkit.canbus import j1939
from headingkit.errors import ConfigError

__all__ = ["PERIOD_MIX", "BackgroundTraffic", "background_frames", "with_background"]

PERIOD_MIX: tuple[tuple[float, float], ...] = ((0.010, 0.50), (0.020, 0.20), (0.050, 0.15), (0.100, 0.10), (1.0, 0.05))
"""(period s, share of the frames) of the background traffic."""

MAX_FRAMES_PER_S = 20_000.0
"""Above what a CAN FD bus could carry; a larger rate is refused."""

# PGNs sent in the background: common J1939 broadcast PGNs none of headingkit's profiles decode (not ARI 61482,
# ACCS 61485, CCVS 65265 or the GNSS PGNs), then proprietary-B PGNs (0xFF00-0xFFFF but the IMU's) for the rest.
_KNOWN_PGNS = (61444, 61442, 61441, 61440, 61443, 61445, 65247, 65262, 65266, 65269, 65270, 65271, 65276, 65253,
               65248, 65263, 65132, 65215, 65217, 65226, 65257, 65264, 65272, 65279)  # fmt: skip
_IMU_MAG_PGN = 0xFF6A
"""The shipped DBC's J1939 magnetometer (proprietary B, matched by PGN whatever the sender): not sent."""
_SOURCE_ADDRESSES = (0x00, 0x01, 0x03, 0x0B, 0x0F, 0x10, 0x17, 0x21, 0x27, 0x31, 0x33, 0x47)
"""Engines, transmission, brakes, retarder, cluster, body and cab controllers (not the IMU's 0x80 or GNSS's 0x1C)."""

_CHUNK_S = 1.0
"""Traffic generated a second at a time (a day at 3200 frames/s would not fit in memory at once)."""


@dataclass(frozen=True, slots=True)
class BackgroundTraffic:
    """The periodic messages of the background: identifiers, periods (s), phases (s), and the period class each
    belongs to (s, :data:`PERIOD_MIX`; the periods are those scaled by a common factor that makes the rate exact)."""

    ids: np.ndarray
    periods: np.ndarray
    phases: np.ndarray
    classes: np.ndarray

    @property
    def frames_per_s(self) -> float:
        """The mean frame rate, frames/s."""
        return float(np.sum(1.0 / self.periods))

    @staticmethod
    def make(frames_per_s: float, seed: int = 0) -> BackgroundTraffic:
        """Messages for about ``frames_per_s`` frames per second (> 0), at the :data:`PERIOD_MIX`."""
        if not (isinstance(frames_per_s, int | float) and math.isfinite(frames_per_s)) or not (
            0.0 < frames_per_s <= MAX_FRAMES_PER_S
        ):
            raise ConfigError(
                f"background load (={frames_per_s!r}) must be a rate in (0, {MAX_FRAMES_PER_S:.0f}] frames/s"
            )
        rng = np.random.default_rng(seed)
        periods = []
        for period, share in PERIOD_MIX:
            n = max(1, round(share * frames_per_s * period)) if share * frames_per_s * period >= 0.5 else 0
            periods += [period] * n
        if not periods:  # a very low rate: one slow message
            periods = [1.0 / frames_per_s]
        pgns = list(_KNOWN_PGNS) + [0xFF00 + k for k in range(256) if 0xFF00 + k != _IMU_MAG_PGN]
        ids = [
            j1939.make_id(pgns[k % len(pgns)], _SOURCE_ADDRESSES[k % len(_SOURCE_ADDRESSES)], 3 if p < 0.05 else 6)
            for k, p in enumerate(periods)
        ]
        classes = np.array(periods)
        period_arr = classes * (float(np.sum(1.0 / classes)) / frames_per_s)  # whole messages per class: scaled
        return BackgroundTraffic(np.array(ids, dtype=np.int64), period_arr, rng.uniform(0.0, period_arr), classes)


def background_frames(
    traffic: BackgroundTraffic, t_start: float, t_end: float, *, seed: int = 0
) -> Iterator[can.Message]:
    """The traffic's frames with timestamps in ``[t_start, t_end)`` (s), in time order, generated a second at a time."""
    rng = np.random.default_rng(seed + 1)
    periods, phases, ids = traffic.periods, traffic.phases, traffic.ids
    w = t_start
    while w < t_end:
        hi = min(w + _CHUNK_S, t_end)
        # the k-th frame of message m is due at t_start + phase_m + k period_m (± jitter)
        first = np.ceil((w - t_start - phases) / periods).astype(np.int64)
        last = np.ceil((hi - t_start - phases) / periods).astype(np.int64)
        counts = np.maximum(last - first, 0)
        which = np.repeat(np.arange(ids.shape[0]), counts)
        k = np.repeat(first, counts) + (np.arange(which.shape[0]) - np.repeat(np.cumsum(counts) - counts, counts))
        t = t_start + phases[which] + k * periods[which]
        t = np.clip(t + rng.uniform(-0.02, 0.02, which.shape[0]) * periods[which], w, np.nextafter(hi, w))
        order = np.argsort(t, kind="stable")
        payloads = rng.integers(0, 256, size=(which.shape[0], 8), dtype=np.uint8)
        for i in order.tolist():
            yield can.Message(
                timestamp=float(t[i]), arbitration_id=int(ids[which[i]]), is_extended_id=True,
                data=payloads[i].tobytes(), dlc=8,
            )  # fmt: skip
        w = hi


def with_background(frames: Iterable[can.Message], traffic: BackgroundTraffic, *, seed: int = 0
                    ) -> Iterator[can.Message]:  # fmt: skip
    """``frames`` (in time order) with the background traffic of their time span merged in by timestamp."""
    it = iter(frames)
    current = next(it, None)
    if current is None:
        return
    background = background_frames(traffic, current.timestamp, math.inf, seed=seed)
    pending = next(background)
    while current is not None:
        while pending.timestamp < current.timestamp:
            yield pending
            pending = next(background)
        yield current
        current = next(it, None)
