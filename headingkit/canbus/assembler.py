"""Sample assembly: sensor readings that arrive separately and at different rates → one IMU sample per gyro frame.

Sample-and-hold: the newest accelerometer and magnetometer readings are kept and attached to each gyro reading,
which emits a sample at the gyro's timestamp. A sensor silent for longer than its timeout (``timeout_ms`` of its
:class:`~headingkit.canbus.settings.SignalMapping`) is *stale*: its values in the sample are NaN (excluded) and the
matching flag is set; every transition to stale is counted and reported. The gyro itself is judged stale against
the newest timestamp of any sensor, so a silent gyro shows in :meth:`SampleAssembler.stale_sensors` while the
other sensors keep talking.

GNSS readings (``CanSettings.gnss``) are not part of an IMU sample: :class:`GnssAssembler` turns each course reading
into a fix (:class:`headingkit.gnss.GnssFixes`) with the newest position attached, at the receiver's own rate.

The optional vehicle speed (``CanSettings.speed``) is held the same way and attached as ``ImuSample.speed_mps``
(NaN and :attr:`SampleFlags.SPEED_STALE` when stale). Without a speed source every sample carries
``speed_mps = NaN`` and no speed flag, exactly like before speed existed.
"""

from __future__ import annotations

import enum
import math
from collections import Counter
from dataclasses import dataclass, field

import numpy as np

from headingkit.canbus.decoder import ALL_SENSORS, SENSORS, Reading
from headingkit.canbus.settings import CanSettings, GnssMapping
from headingkit.conventions import FloatArray
from headingkit.gnss import GnssFixes

FROZEN_AFTER_S = 0.5
"""A sensor whose new frames carry exactly the same three values for this long is *frozen* (a stuck sensor or a
repeated frame: real readings always carry noise in their last bits), s."""

_NAN3 = np.full(3, np.nan)
_NAN1 = np.full(1, np.nan)


class SampleFlags(enum.IntFlag):
    """Per-sample flags (bit mask)."""

    NONE = 0
    ACC_STALE = 1  #: accelerometer silent longer than its timeout: ``acc`` is NaN
    MAG_STALE = 2  #: magnetometer silent longer than its timeout: ``mag`` is NaN
    ACC_HELD = 4  #: no new accelerometer frame since the previous sample (value repeated)
    MAG_HELD = 8  #: no new magnetometer frame since the previous sample (value repeated)
    GYRO_GAP = 16  #: the gap since the previous gyro frame exceeded the gyro timeout
    SPEED_STALE = 32  #: a speed source is configured but silent longer than its timeout: ``speed_mps`` is NaN
    SPEED_HELD = 64  #: no new speed frame since the previous sample (value repeated)
    ACC_FROZEN = 128  #: the accelerometer's frames repeat one value exactly: ``acc`` is NaN
    MAG_FROZEN = 256  #: the magnetometer's frames repeat one value exactly: ``mag`` is NaN


_FROZEN_FLAGS = {"accel": SampleFlags.ACC_FROZEN, "mag": SampleFlags.MAG_FROZEN}
"""The sensors checked for frozen values (the gyro is not: a rate that stays put at rest can repeat), and their
flags."""


@dataclass(frozen=True, slots=True)
class ImuSample:
    """One assembled IMU sample (sensor axes, canonical units).

    Attributes:
        t: gyro frame timestamp, s.
        gyr: (3,) angular rate, rad/s.
        acc: (3,) specific force, m/s² (NaN when stale).
        mag: (3,) raw magnetic field, µT (NaN when stale).
        flags: :class:`SampleFlags`.
        acc_age: age of the held accelerometer value, s (inf if never received).
        mag_age: age of the held magnetometer value, s (inf if never received).
        speed_mps: vehicle (wheel) forward speed, m/s; NaN without a speed source or when stale.
        speed_age: age of the held speed value, s (inf if never received or no speed source).
    """

    t: float
    gyr: FloatArray
    acc: FloatArray
    mag: FloatArray
    flags: SampleFlags
    acc_age: float = 0.0
    mag_age: float = 0.0
    speed_mps: float = math.nan
    speed_age: float = math.inf

    @property
    def t_ns(self) -> int:
        """Timestamp in integer nanoseconds (MCAP log time)."""
        return round(self.t * 1e9)


@dataclass(slots=True)
class AssemblerCounters:
    """Samples emitted, stale transitions per sensor, gyro gaps."""

    samples: int = 0
    stale_events: Counter[str] = field(default_factory=Counter)
    frozen_events: Counter[str] = field(default_factory=Counter)
    gyro_gaps: int = 0

    def as_dict(self) -> dict[str, object]:
        """Plain dict for status and ``/log``."""
        return {
            "samples": self.samples,
            "stale_events": {s: self.stale_events.get(s, 0) for s in ALL_SENSORS},
            "frozen_events": {s: self.frozen_events.get(s, 0) for s in _FROZEN_FLAGS},
            "gyro_gaps": self.gyro_gaps,
        }


class SampleAssembler:
    """Stateful sample-and-hold assembler; feed :class:`Reading` objects with :meth:`push`."""

    def __init__(self, settings: CanSettings) -> None:
        self._timeout = {
            "gyro": settings.gyro.timeout_ms / 1000.0,
            "accel": settings.accel.timeout_ms / 1000.0,
            "mag": settings.mag_mapping.timeout_ms / 1000.0,
        }
        self.has_speed = settings.speed is not None
        if settings.speed is not None:
            self._timeout["speed"] = settings.speed.timeout_ms / 1000.0
        self.sensors: tuple[str, ...] = ALL_SENSORS if self.has_speed else SENSORS
        """The sensors this assembler expects (the three IMU sensors, plus ``"speed"`` when configured)."""
        self.counters = AssemblerCounters()
        self._value: dict[str, FloatArray] = {}
        self._t: dict[str, float] = {}
        self._fresh = {"accel": False, "mag": False, "speed": False}
        self._stale: dict[str, bool] = dict.fromkeys(ALL_SENSORS, False)
        self._latest = -math.inf
        self._same_since: dict[str, float] = {}  # sensor → time its current exactly repeated value began
        self._frozen: dict[str, bool] = dict.fromkeys(_FROZEN_FLAGS, False)

    def push(self, reading: Reading) -> ImuSample | None:
        """Take one reading; returns a sample when it is a gyro reading."""
        sensor, t = reading.sensor, reading.t
        if sensor == "speed" and not self.has_speed:
            return None  # not configured (a decoder built from other settings): ignore
        self._latest = max(self._latest, t)
        if sensor != "gyro":
            value = np.asarray(reading.value, dtype=float)
            if sensor in self._frozen:
                self._check_frozen(sensor, value, t)
            self._value[sensor] = value
            self._t[sensor] = t
            self._fresh[sensor] = True
            self._set_stale(sensor, False)
            self._set_stale("gyro", t - self._t.get("gyro", t) > self._timeout["gyro"])
            return None

        flags = SampleFlags.NONE
        last_gyro = self._t.get("gyro")
        if last_gyro is not None and t - last_gyro > self._timeout["gyro"]:
            flags |= SampleFlags.GYRO_GAP
            self.counters.gyro_gaps += 1
        self._t["gyro"] = t
        self._set_stale("gyro", False)
        acc, acc_age, acc_flags = self._held("accel", t, SampleFlags.ACC_STALE, SampleFlags.ACC_HELD)
        mag, mag_age, mag_flags = self._held("mag", t, SampleFlags.MAG_STALE, SampleFlags.MAG_HELD)
        speed, speed_age = math.nan, math.inf
        if self.has_speed:
            held, speed_age, speed_flags = self._held("speed", t, SampleFlags.SPEED_STALE, SampleFlags.SPEED_HELD)
            speed = float(held[0])
            flags |= speed_flags
        self.counters.samples += 1
        return ImuSample(
            t=t,
            gyr=np.asarray(reading.value, dtype=float),
            acc=acc,
            mag=mag,
            flags=flags | acc_flags | mag_flags,
            acc_age=acc_age,
            mag_age=mag_age,
            speed_mps=speed,
            speed_age=speed_age,
        )

    def _check_frozen(self, sensor: str, value: FloatArray, t: float) -> None:
        """Note whether ``sensor``'s new value repeats the previous one exactly, for how long (frozen after
        :data:`FROZEN_AFTER_S`), and count each time it freezes."""
        previous = self._value.get(sensor)
        if previous is None or not np.array_equal(previous, value):
            self._same_since[sensor] = t
            self._frozen[sensor] = False
            return
        frozen = t - self._same_since.get(sensor, t) >= FROZEN_AFTER_S
        if frozen and not self._frozen[sensor]:
            self.counters.frozen_events[sensor] += 1
        self._frozen[sensor] = frozen

    def _held(
        self, sensor: str, t: float, stale_flag: SampleFlags, held_flag: SampleFlags
    ) -> tuple[FloatArray, float, SampleFlags]:
        last = self._t.get(sensor)
        age = math.inf if last is None else max(t - last, 0.0)
        stale = age > self._timeout[sensor]
        self._set_stale(sensor, stale)
        if stale:
            return (_NAN3.copy() if sensor != "speed" else _NAN1), age, stale_flag
        if self._frozen.get(sensor, False):
            return _NAN3.copy(), age, _FROZEN_FLAGS[sensor]
        flags = SampleFlags.NONE if self._fresh[sensor] else held_flag
        self._fresh[sensor] = False
        return self._value[sensor].copy(), age, flags

    def _set_stale(self, sensor: str, stale: bool) -> None:
        if stale and not self._stale[sensor]:
            self.counters.stale_events[sensor] += 1
        self._stale[sensor] = stale

    def frozen_sensors(self) -> tuple[str, ...]:
        """Sensors whose frames repeat one value exactly (:data:`FROZEN_AFTER_S`): their values are not used."""
        return tuple(s for s, frozen in self._frozen.items() if frozen)

    @property
    def last_gyro_t(self) -> float:
        """Timestamp of the newest gyro reading, s (−inf before the first)."""
        return self._t.get("gyro", -math.inf)

    def stale_sensors(self, now: float | None = None) -> tuple[str, ...]:
        """Sensors silent longer than their timeout at ``now`` (default: the newest timestamp seen), s."""
        ref = self._latest if now is None else now
        out = []
        for sensor in self.sensors:
            last = self._t.get(sensor)
            if last is None or ref - last > self._timeout[sensor]:
                out.append(sensor)
        return tuple(out)


class GnssAssembler:
    """GNSS readings → fixes: one per course/speed reading, with the newest position if it is fresh enough.

    Positions arrive in their own frames (and on J1939 only every 5 s); a position older than
    ``position_timeout_ms`` is not attached (NaN).
    """

    def __init__(self, mapping: GnssMapping) -> None:
        self._timeout_s = mapping.position_timeout_ms / 1000.0
        self._position: tuple[float, float, float] | None = None  # (t, lat, lon)
        self._fixes: list[tuple[float, float, float, float, float, bool]] = []
        self.fixes = 0
        self.last_t = -math.inf

    def push(self, reading: Reading) -> None:
        """Take one ``gnss_course`` or ``gnss_position`` reading."""
        if reading.sensor == "gnss_position":
            self._position = (reading.t, reading.value[0], reading.value[1])
            return
        course, speed, magnetic = reading.value
        lat = lon = math.nan
        pos = self._position
        if pos is not None and 0.0 <= reading.t - pos[0] <= self._timeout_s:
            lat, lon = pos[1], pos[2]
        self._fixes.append((reading.t, course, speed, lat, lon, bool(magnetic)))
        self.fixes += 1
        self.last_t = reading.t

    def take(self) -> GnssFixes:
        """The fixes assembled since the last call, in arrival order."""
        rows, self._fixes = self._fixes, []
        if not rows:
            return GnssFixes.empty()
        t, course, speed, lat, lon, magnetic = (np.array(col) for col in zip(*rows, strict=True))
        return GnssFixes(t, course, speed, lat, lon, magnetic.astype(bool))
