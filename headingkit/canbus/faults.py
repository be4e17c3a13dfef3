"""Faults on the bus, for simulations: an IMU that goes silent and restarts, a frozen frame, a host clock step.

:func:`with_bus_faults` applies a :class:`FaultSchedule` (e.g. :class:`headingkit.simulation.faults.SensorFaults`)
to a stream of frames in the order they are sent:

* **silent** windows drop the IMU's frames (gyro, accelerometer, magnetometer; other traffic goes on);
* **resets** restart the IMU's rolling counters at 0 (the message's ``…Counter`` signal, when it has one);
* **frozen** windows repeat a sensor's last payload before the window (value and counter: a stuck sensor);
* **clock steps** shift every frame's timestamp from the step on, as a host clock step does.

Times are vehicle seconds; ``t0`` is the timestamp of vehicle time 0.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from typing import Any, Protocol

import can

from headingkit.canbus import j1939
from headingkit.canbus.settings import CanSettings

__all__ = ["FaultSchedule", "with_bus_faults"]


class FaultSchedule(Protocol):
    """What goes wrong, in vehicle time (s): see :class:`headingkit.simulation.faults.SensorFaults`."""

    @property
    def silent(self) -> tuple[tuple[float, float], ...]: ...
    @property
    def resets(self) -> tuple[float, ...]: ...
    @property
    def frozen(self) -> tuple[tuple[str, float, float], ...]: ...
    @property
    def clock_steps(self) -> tuple[tuple[float, float], ...]: ...


def _sensor_ids(settings: CanSettings, db: Any) -> dict[str, set[int]]:
    """Frame identifiers (DBC) or PGNs (J1939) of each IMU sensor."""
    out: dict[str, set[int]] = {}
    for sensor, mapping in (("gyro", settings.gyro), ("accel", settings.accel), ("mag", settings.mag_mapping)):
        message = db.get_message_by_name(mapping.message)
        key = j1939.pgn_from_id(message.frame_id) if settings.profile == "j1939" else message.frame_id
        out.setdefault(sensor, set()).add(key)
    if settings.profile == "j1939":
        out["gyro"].add(j1939.PGN_ARI)
        out["accel"].add(j1939.PGN_ACCS)
    return out


def with_bus_faults(
    frames: Iterable[can.Message], faults: FaultSchedule, *, t0: float, settings: CanSettings, database: Any
) -> Iterator[can.Message]:
    """``frames`` with ``faults`` applied (see the module docstring); ``database`` is the parsed DBC."""
    ids = _sensor_ids(settings, database)
    j1939_profile = settings.profile == "j1939"
    counters: dict[int, Any] = {}  # frame id → (message, counter signal) for the counter rewrite after a reset
    for name in ids:
        mapping = {"gyro": settings.gyro, "accel": settings.accel, "mag": settings.mag_mapping}[name]
        message = database.get_message_by_name(mapping.message)
        counter = next((s.name for s in message.signals if s.name.endswith("Counter")), None)
        if counter is not None:
            counters[message.frame_id] = (message, counter)
    steps = sorted(faults.clock_steps)
    last_payload: dict[str, bytearray] = {}
    reset_offset: dict[int, int] = {}  # frame id → counter value at the last reset
    resets = sorted(faults.resets)
    next_reset = 0
    for msg in frames:
        t = msg.timestamp - t0
        key = j1939.pgn_from_id(msg.arbitration_id) if j1939_profile else msg.arbitration_id
        sensor = next((s for s, keys in ids.items() if key in keys), None)
        if sensor is not None:
            if any(a <= t < b for a, b in faults.silent):
                continue
            while next_reset < len(resets) and t >= resets[next_reset]:
                reset_offset = {}  # each frame id's counter counts from its first frame after the reset
                next_reset += 1
            if next_reset and msg.arbitration_id in counters:
                msg = _counter_from_zero(msg, counters[msg.arbitration_id], reset_offset)
            if any(s == sensor and a <= t < b for s, a, b in faults.frozen):
                if sensor in last_payload:
                    msg = can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id,
                                      is_extended_id=msg.is_extended_id, data=bytes(last_payload[sensor]),
                                      dlc=msg.dlc)  # fmt: skip
            else:
                last_payload[sensor] = bytearray(msg.data)
        shift = sum(step for at, step in steps if t >= at)
        if shift:
            msg.timestamp += shift
        yield msg


def _counter_from_zero(msg: can.Message, message_and_counter: Any, offsets: dict[int, int]) -> can.Message:
    """The frame with its rolling counter counted from the last reset (the first frame after it carries 0)."""
    message, counter = message_and_counter
    values = message.decode(bytes(msg.data), decode_choices=False, scaling=False)
    raw = int(values[counter])
    base = offsets.setdefault(msg.arbitration_id, raw)
    size = 1 << message.get_signal_by_name(counter).length
    values[counter] = (raw - base) % size
    data = message.encode(values, scaling=False, strict=False)
    return can.Message(timestamp=msg.timestamp, arbitration_id=msg.arbitration_id, is_extended_id=msg.is_extended_id,
                       data=data, dlc=msg.dlc)  # fmt: skip
