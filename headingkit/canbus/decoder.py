"""Frame decoding: one CAN frame in, one sensor reading (or a counted reject reason) out.

Every frame ends up in exactly one bucket of :class:`FrameCounters`: ``accepted`` or one of
:data:`REJECT_REASONS`, checked in this order:

``error_frame`` → ``remote_frame`` → ``unknown_id`` → ``wrong_dlc`` → ``decode_error`` → ``not_available`` /
``error_code`` (reserved raw codes, status bits, figures of merit) → ``nan`` → ``out_of_range`` →
``timestamp_backwards`` (per sensor; equal times are allowed).

DBC raw-code convention (the shipped DBC follows it, user DBCs should): for a signed n-bit axis signal the largest
raw value ``2ⁿ⁻¹−1`` means *not available* and the smallest ``−2ⁿ⁻¹`` means *error*; for an unsigned one the
largest means *not available* and the one below it *error*. A signal named ``…Counter`` in the same message is a
rolling sequence counter (gaps are counted, the frame is used); a signal named ``…Status`` is a bit field (bit 0
fault → ``error_code``, bit 1 saturated → ``out_of_range``).

The optional vehicle speed (``CanSettings.speed``) is a fourth, one-value sensor ``"speed"`` (m/s): a DBC signal
(same raw-code, counter and status conventions) or J1939 CCVS (PGN 65265) by PGN, whose raw codes follow J1939
(``0xFB00``… reserved → ``out_of_range``, ``0xFE00``… error → ``error_code``, ``0xFF00``… → ``not_available``).

The optional GNSS receiver (``CanSettings.gnss``) gives two more sensors: ``"gnss_course"`` — (course over ground
rad clockwise from north in [0, 2π), speed over ground m/s, 1.0 if the course is magnetic else 0.0) — and
``"gnss_position"`` — (latitude, longitude) in degrees; from NMEA 2000 PGN 129026/129025 or J1939 PGN 65256/65267
by PGN (:mod:`headingkit.canbus.gnss`: not-available and error codes, courses beyond 2π or 360°, latitudes beyond
±90° and longitudes beyond ±180° rejected by reason), or from DBC signals (the DBC conventions above).
"""

from __future__ import annotations

import functools
import math
from collections import Counter
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Literal, NamedTuple

import can
import cantools

from headingkit.canbus import gnss, j1939
from headingkit.canbus.settings import CanSettings, GnssMapping, SignalMapping, SpeedMapping
from headingkit.errors import ConfigError

Sensor = Literal["gyro", "accel", "mag", "speed", "gnss_course", "gnss_position"]
SENSORS: tuple[Sensor, ...] = ("gyro", "accel", "mag")
"""The three IMU sensors (always configured)."""
ALL_SENSORS: tuple[Sensor, ...] = (*SENSORS, "speed")
"""The IMU sensors plus the optional vehicle speed."""
GNSS_SENSORS: tuple[Sensor, ...] = ("gnss_course", "gnss_position")
"""The optional GNSS receiver's two readings: course and speed over ground, and position."""
COUNTED_SENSORS: tuple[Sensor, ...] = (*ALL_SENSORS, *GNSS_SENSORS)
"""Every sensor whose frames are counted."""

_TWO_PI = 2.0 * math.pi

REJECT_REASONS: tuple[str, ...] = (
    "error_frame",
    "remote_frame",
    "unknown_id",
    "wrong_dlc",
    "decode_error",
    "not_available",
    "error_code",
    "nan",
    "out_of_range",
    "timestamp_backwards",
)
"""Every reason a frame can be rejected for."""


class Reading(NamedTuple):
    """One decoded sensor frame.

    Attributes:
        sensor: ``"gyro"``, ``"accel"``, ``"mag"`` or ``"speed"``.
        t: frame timestamp, s.
        value: (x, y, z) in canonical units (rad/s, m/s², µT), sensor axes; ``(speed,)`` in m/s for ``"speed"``.
        arbitration_id: the frame's CAN id.
    """

    sensor: Sensor
    t: float
    value: tuple[float, ...]
    arbitration_id: int


@dataclass(slots=True)
class FrameCounters:
    """Frame statistics: totals, per-reason rejects, per-sensor accepts and rejects, sequence gaps.

    ``rejected_per_sensor`` counts the rejects of frames that were identified as a sensor's (every reason from
    ``wrong_dlc`` on); ``unknown_id``, error and remote frames belong to no sensor.
    """

    frames: int = 0
    accepted: int = 0
    rejected: Counter[str] = field(default_factory=Counter)
    per_sensor: Counter[str] = field(default_factory=Counter)
    rejected_per_sensor: Counter[str] = field(default_factory=Counter)
    sequence_gaps: int = 0

    def reject(self, reason: str, sensor: str | None = None) -> None:
        """Count one rejected frame (of ``sensor``, when known)."""
        self.rejected[reason] += 1
        if sensor is not None:
            self.rejected_per_sensor[sensor] += 1

    @property
    def rejected_total(self) -> int:
        """Sum of all rejects."""
        return sum(self.rejected.values())

    def as_dict(self) -> dict[str, Any]:
        """Plain dict for status display and ``/log``: every reason present (0 if none)."""
        return {
            "frames": self.frames,
            "accepted": self.accepted,
            "rejected": {r: self.rejected.get(r, 0) for r in REJECT_REASONS},
            "per_sensor": {s: self.per_sensor.get(s, 0) for s in COUNTED_SENSORS},
            "rejected_per_sensor": {s: self.rejected_per_sensor.get(s, 0) for s in COUNTED_SENSORS},
            "sequence_gaps": self.sequence_gaps,
        }


def load_dbc(path: Any) -> cantools.database.can.Database:
    """Load a DBC file; a missing or malformed file raises :class:`ConfigError` naming it."""
    try:
        db = cantools.database.load_file(str(path), database_format="dbc")
    except FileNotFoundError as err:
        raise ConfigError(f"DBC file {path} not found") from err
    except Exception as err:  # cantools raises a variety of parse errors
        raise ConfigError(f"DBC file {path} cannot be parsed: {err}") from err
    if not isinstance(db, cantools.database.can.Database):
        raise ConfigError(f"{path} is not a CAN database")
    return db


@dataclass(slots=True)
class _DbcHandler:
    sensor: Sensor
    message: Any
    axes: tuple[Any, ...]
    factors: tuple[float, ...]
    na_raw: tuple[int, ...]
    err_raw: tuple[int, ...]
    limits: tuple[tuple[float, float], ...]
    counter: str | None
    status: str | None


def _raw_codes(signal: Any) -> tuple[int, int]:
    n = signal.length
    if signal.is_signed:
        return (1 << (n - 1)) - 1, -(1 << (n - 1))
    return (1 << n) - 1, (1 << n) - 2


@dataclass(frozen=True, slots=True)
class _Signals:
    """Signals of one DBC message with their factors to canonical units (the GNSS parts of a GnssMapping)."""

    message: str
    signals: tuple[str, ...]
    factors: tuple[float, ...]


def _gnss_signals(mapping: GnssMapping) -> list[tuple[Sensor, _Signals]]:
    """The DBC course (and position) signals of a ``protocol = "dbc"`` GNSS mapping."""
    out: list[tuple[Sensor, _Signals]] = [
        (
            "gnss_course",
            _Signals(
                mapping.course_message,
                (mapping.course_signal, mapping.speed_signal),
                (mapping.course_factor(), mapping.speed_factor()),
            ),
        )
    ]
    if mapping.position_message:
        pos = (mapping.latitude_signal, mapping.longitude_signal)
        out.append(("gnss_position", _Signals(mapping.position_message, pos, (1.0, 1.0))))
    return out


Mapping = SignalMapping | SpeedMapping | _Signals


def _mapping_layout(mapping: Mapping) -> tuple[tuple[str, ...], tuple[float, ...]]:
    """Signal names and per-signal factors to canonical units of a sensor, speed or GNSS mapping."""
    if isinstance(mapping, SpeedMapping):
        return (mapping.signal,), (mapping.factor(),)
    if isinstance(mapping, _Signals):
        return mapping.signals, mapping.factors
    return tuple(mapping.signals), mapping.factors()


def _dbc_handler(db: Any, mapping: Mapping, sensor: Sensor, path: Any) -> _DbcHandler:
    try:
        message = db.get_message_by_name(mapping.message)
    except KeyError as err:
        names = ", ".join(m.name for m in db.messages)
        raise ConfigError(f"{sensor}: message {mapping.message!r} is not in DBC {path} (it has: {names})") from err
    signals, factors = _mapping_layout(mapping)
    axes = []
    for name in signals:
        try:
            axes.append(message.get_signal_by_name(name))
        except KeyError as err:
            have = ", ".join(s.name for s in message.signals)
            raise ConfigError(
                f"{sensor}: signal {name!r} is not in message {mapping.message!r} of DBC {path} (it has: {have})"
            ) from err
    codes = [_raw_codes(s) for s in axes]
    limits = tuple(
        (-math.inf if s.minimum is None else float(s.minimum), math.inf if s.maximum is None else float(s.maximum))
        for s in axes
    )
    others = [s.name for s in message.signals if s.name not in signals]
    return _DbcHandler(
        sensor=sensor,
        message=message,
        axes=tuple(axes),
        factors=factors,
        na_raw=tuple(c[0] for c in codes),
        err_raw=tuple(c[1] for c in codes),
        limits=limits,
        counter=next((n for n in others if n.endswith("Counter")), None),
        status=next((n for n in others if n.endswith("Status")), None),
    )


class FrameDecoder:
    """Decode frames of one :class:`CanSettings` profile into :class:`Reading` objects, counting rejects.

    Not thread-safe: use one decoder per receiving thread.
    """

    def __init__(self, settings: CanSettings, *, database: Any = None) -> None:
        self.settings = settings
        self.counters = FrameCounters()
        self.database = database if database is not None else load_dbc(settings.dbc_file)
        path = settings.dbc_file
        self._by_id: dict[tuple[int, bool], _DbcHandler] = {}
        self._by_pgn: dict[int, _DbcHandler] = {}
        self._native: dict[int, Callable[[can.Message], Reading | None]] = {}  # parameter groups decoded here
        mappings: list[tuple[Sensor, Mapping]] = [("mag", settings.mag_mapping)]
        if settings.profile == "dbc":
            mappings = [("gyro", settings.gyro), ("accel", settings.accel), *mappings]
        else:
            self._native[j1939.PGN_ARI] = functools.partial(self._decode_j1939, "gyro")
            self._native[j1939.PGN_ACCS] = functools.partial(self._decode_j1939, "accel")
        speed = settings.speed
        if speed is not None:
            if speed.is_ccvs:
                self._native[j1939.PGN_CCVS] = self._decode_ccvs
            else:
                mappings.append(("speed", speed))
        self._speed_factor = 1.0 if speed is None else speed.factor()
        mappings.extend(self._gnss_decoders(settings.gnss))
        for sensor, mapping in mappings:
            handler = _dbc_handler(self.database, mapping, sensor, path)
            msg = handler.message
            if settings.profile == "j1939" and msg.is_extended_frame:
                self._by_pgn[j1939.pgn_from_id(msg.frame_id)] = handler
            else:
                self._by_id[(msg.frame_id, bool(msg.is_extended_frame))] = handler
        flip = settings.j1939_axes == "flu"
        g, a = settings.gyro.scale, settings.accel.scale
        deg = math.pi / 180.0
        # FLU → FRD: x stays, y and z change sign.
        self._ari_factors = (deg * g[0], (-deg if flip else deg) * g[1], (-deg if flip else deg) * g[2])
        self._accs_factors = (a[0], (-1.0 if flip else 1.0) * a[1], (-1.0 if flip else 1.0) * a[2])
        self._limits: dict[str, tuple[float, ...]] = {  # largest |value| per component
            "gyro": (settings.max_gyro_rad_s,) * 3,
            "accel": (settings.max_acc,) * 3,
            "mag": (settings.max_mag_ut,) * 3,
            "speed": (settings.max_speed_mps,),
            "gnss_course": (_TWO_PI, settings.max_speed_mps, 1.0),
            "gnss_position": (90.0, 180.0),
        }
        self._last_t: dict[str, float] = {}
        self._last_counter: dict[str, int] = {}

    def _gnss_decoders(self, mapping: GnssMapping | None) -> list[tuple[Sensor, Mapping]]:
        """Register the GNSS receiver's parameter groups; the DBC mappings of a ``dbc`` receiver to add."""
        if mapping is None:
            return []
        if mapping.protocol == "dbc":
            return list(_gnss_signals(mapping))
        if mapping.protocol == "j1939":
            course, position = gnss.PGN_VEHICLE_DIRECTION_SPEED, gnss.PGN_VEHICLE_POSITION
            decode_course, decode_position = gnss.decode_vehicle_direction_speed, gnss.decode_vehicle_position
        else:
            course, position = gnss.PGN_COG_SOG_RAPID, gnss.PGN_POSITION_RAPID
            decode_course, decode_position = gnss.decode_cog_sog, gnss.decode_position_rapid
        self._native[course] = functools.partial(self._decode_gnss, "gnss_course", decode_course)
        self._native[position] = functools.partial(self._decode_gnss, "gnss_position", decode_position)
        return []

    # ------------------------------------------------------------------------------------------------ decode
    def decode(self, msg: can.Message) -> Reading | None:
        """Decode one frame; ``None`` (and one reject counted) when it is unusable."""
        c = self.counters
        c.frames += 1
        if msg.is_error_frame:
            c.reject("error_frame")
            return None
        if msg.is_remote_frame:
            c.reject("remote_frame")
            return None
        handler = self._by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if handler is None and msg.is_extended_id:
            pgn = j1939.pgn_from_id(msg.arbitration_id)
            native = self._native.get(pgn)
            if native is not None:
                return native(msg)
            handler = self._by_pgn.get(pgn)
        if handler is None:
            c.reject("unknown_id")
            return None
        return self._decode_dbc(handler, msg)

    def counter_continues(self, msg: can.Message) -> bool | None:
        """Whether the frame's rolling counter is the one after its sensor's last (True: no frame of it was missed
        in between); None when the frame has no counter or is not a sensor's. Counts and changes nothing."""
        handler = self._by_id.get((msg.arbitration_id, bool(msg.is_extended_id)))
        if handler is None and msg.is_extended_id:
            handler = self._by_pgn.get(j1939.pgn_from_id(msg.arbitration_id))
        if handler is None or handler.counter is None or len(msg.data) != handler.message.length:
            return None
        last = self._last_counter.get(handler.sensor)
        if last is None:
            return None
        try:
            raw = handler.message.decode(bytes(msg.data), decode_choices=False, scaling=False)
        except Exception:  # an odd payload: decode() rejects it
            return None
        size = 1 << handler.message.get_signal_by_name(handler.counter).length
        return (int(raw[handler.counter]) - last) % size == 1

    def _finish(self, sensor: Sensor, msg: can.Message, value: tuple[float, ...]) -> Reading | None:
        c = self.counters
        if not all(math.isfinite(v) for v in value):
            c.reject("nan", sensor)
            return None
        if any(abs(v) > limit for v, limit in zip(value, self._limits[sensor], strict=False)):
            c.reject("out_of_range", sensor)
            return None
        t = float(msg.timestamp)
        if not math.isfinite(t):
            c.reject("timestamp_backwards", sensor)
            return None
        last = self._last_t.get(sensor)
        if last is not None and t < last:
            c.reject("timestamp_backwards", sensor)
            return None
        self._last_t[sensor] = t
        c.accepted += 1
        c.per_sensor[sensor] += 1
        return Reading(sensor, t, value, msg.arbitration_id)

    def _decode_dbc(self, h: _DbcHandler, msg: can.Message) -> Reading | None:
        c = self.counters
        sensor = h.sensor
        if len(msg.data) != h.message.length:
            c.reject("wrong_dlc", sensor)
            return None
        try:
            raw = h.message.decode(bytes(msg.data), decode_choices=False, scaling=False)
        except Exception:  # cantools raises DecodeError and struct errors on odd payloads
            c.reject("decode_error", sensor)
            return None
        values = []
        for i, sig in enumerate(h.axes):
            r = raw[sig.name]
            if not sig.is_float:
                if r == h.na_raw[i]:
                    c.reject("not_available", sensor)
                    return None
                if r == h.err_raw[i]:
                    c.reject("error_code", sensor)
                    return None
            values.append(r * sig.scale + sig.offset)
        if h.status is not None:
            status = int(raw[h.status])
            if status & 0x1:
                c.reject("error_code", sensor)
                return None
            if status & 0x2:
                c.reject("out_of_range", sensor)
                return None
        for i, v in enumerate(values):
            lo, hi = h.limits[i]
            if math.isfinite(v) and not lo <= v <= hi:
                c.reject("out_of_range", sensor)
                return None
        f = h.factors
        if len(values) == 3:  # the IMU sensors: spelled out, this is the hot path
            value: tuple[float, ...] = (values[0] * f[0], values[1] * f[1], values[2] * f[2])
        else:
            value = tuple(v * k for v, k in zip(values, f, strict=True))
        if sensor == "gnss_course":  # a signed course (−180 … 180°) is fine: normalise to [0, 2π)
            if not abs(value[0]) <= _TWO_PI:
                c.reject("out_of_range", sensor)
                return None
            value = (value[0] % _TWO_PI, value[1], 0.0)
        reading = self._finish(sensor, msg, value)
        if reading is not None and h.counter is not None:
            self._sequence(sensor, int(raw[h.counter]), 1 << h.message.get_signal_by_name(h.counter).length)
        return reading

    def _reject_j1939_raw(self, sensor: Sensor, raw: int) -> bool:
        """Count and report a J1939 raw code that is not a valid value (True = rejected)."""
        status = j1939.raw_status(raw)
        if status == "ok":
            return False
        reason = {"not_available": "not_available", "error": "error_code", "reserved": "out_of_range"}[status]
        self.counters.reject(reason, sensor)
        return True

    def _decode_j1939(self, sensor: Sensor, msg: can.Message) -> Reading | None:
        c = self.counters
        if len(msg.data) != 8:
            c.reject("wrong_dlc", sensor)
            return None
        raw = j1939.unpack_three(msg.data)
        if any(self._reject_j1939_raw(sensor, r) for r in raw):
            return None
        # A figure of merit "error" rejects; "not available" only means the device does not rate its data.
        if j1939.FOM_ERROR in j1939.figures_of_merit(msg.data[6]):
            c.reject("error_code", sensor)
            return None
        if sensor == "gyro":
            pitch, roll, yaw = j1939.ari_values_dps(raw)
            f = self._ari_factors
            return self._finish(sensor, msg, (roll * f[0], pitch * f[1], yaw * f[2]))
        lateral, longitudinal, vertical = j1939.accs_values(raw)
        f = self._accs_factors
        return self._finish(sensor, msg, (longitudinal * f[0], lateral * f[1], vertical * f[2]))

    def _decode_ccvs(self, msg: can.Message) -> Reading | None:
        """J1939 CCVS: wheel-based vehicle speed (bytes 2–3, 1/256 km/h per bit) → m/s."""
        if len(msg.data) != 8:
            self.counters.reject("wrong_dlc", "speed")
            return None
        raw = j1939.ccvs_speed_raw(msg.data)
        if self._reject_j1939_raw("speed", raw):
            return None
        return self._finish("speed", msg, (j1939.ccvs_speed_kmh(raw) * self._speed_factor,))

    def _decode_gnss(
        self, sensor: Sensor, decode: Callable[[bytes | bytearray], gnss.Decoded], msg: can.Message
    ) -> Reading | None:
        """NMEA 2000 / J1939 GNSS parameter groups (:mod:`headingkit.canbus.gnss`)."""
        if len(msg.data) != 8:
            self.counters.reject("wrong_dlc", sensor)
            return None
        status, value = decode(msg.data)
        if status != "ok":
            self.counters.reject(status, sensor)
            return None
        return self._finish(sensor, msg, value)

    def _sequence(self, sensor: str, counter: int, modulo: int) -> None:
        last = self._last_counter.get(sensor)
        if last is not None and (counter - last) % modulo != 1:
            self.counters.sequence_gaps += 1
        self._last_counter[sensor] = counter
