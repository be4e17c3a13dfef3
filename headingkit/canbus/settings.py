"""Settings of the CAN input and output (the vehicle config's ``[can]`` and ``[can_output]`` sections).

Profiles:

* ``dbc`` — gyro, accelerometer and magnetometer frames described by a DBC file (default: the shipped
  ``configs/dbc/headingkit_imu.dbc``), each sensor's three axis signals named by a :class:`SignalMapping`.
* ``j1939`` — gyro from J1939 ARI (PGN 61482), accelerometer from ACCS (PGN 61485), matched by PGN whatever the
  source address; the magnetometer still comes from the DBC (default message ``IMU_Mag_J1939``).

Optional inputs, either profile: a GNSS receiver (:class:`GnssMapping`: NMEA 2000 PGN 129026/129025, J1939 PGN
65256/65267 or DBC signals) in ``CanSettings.gnss``; and the vehicle (wheel) speed, a :class:`SpeedMapping` in
``CanSettings.speed`` (``None`` = no speed source, the default). Its default source is J1939 CCVS (PGN 65265,
wheel-based vehicle speed, matched by PGN) for the ``j1939`` profile and the shipped DBC's ``VEH_WheelSpeed`` frame
for the ``dbc`` profile.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from pathlib import Path

from headingkit.errors import ConfigError
from headingkit.ranges import check_range

DEFAULT_DBC_PATH = Path(__file__).resolve().parents[1] / "configs" / "dbc" / "headingkit_imu.dbc"
"""The shipped DBC (``configs/dbc/``, installed with the package as ``headingkit/configs``)."""
"""The shipped 9-axis IMU DBC."""

UNIT_FACTORS: dict[str, float] = {
    "rad/s": 1.0,
    "deg/s": math.pi / 180.0,
    "m/s2": 1.0,
    "m/s^2": 1.0,
    "g": 9.80665,
    "mg": 9.80665e-3,
    "uT": 1.0,
    "µT": 1.0,
    "nT": 1e-3,
    "mT": 1e3,
    "G": 100.0,
    "mG": 0.1,
    "m/s": 1.0,
    "km/h": 1.0 / 3.6,
    "mph": 0.44704,
}
"""Factor from a decoded (DBC-scaled) value in that unit to headingkit's canonical unit (rad/s, m/s², µT, m/s)."""

SPEED_UNITS = ("km/h", "m/s", "mph")
CCVS_MESSAGE = "CCVS"
"""``SpeedMapping.message`` value meaning J1939 CCVS (PGN 65265), decoded natively by PGN (not looked up in the DBC)."""
DEFAULT_SPEED_MESSAGE = "VEH_WheelSpeed"
DEFAULT_SPEED_SIGNAL = "WheelSpeed"

_CANONICAL = {
    "gyro": ("rad/s", "deg/s"),
    "accel": ("m/s2", "m/s^2", "g", "mg"),
    "mag": ("uT", "µT", "nT", "mT", "G", "mG"),
}

PROFILES = ("dbc", "j1939")
J1939_AXES = ("flu", "frd")


@dataclass(frozen=True, slots=True, kw_only=True)
class SignalMapping:
    """Where one sensor's three axes live in the DBC and how to convert them.

    Attributes:
        message: DBC message name (e.g. ``"IMU_Gyro"``).
        signals: the x, y, z signal names in that message.
        unit: unit of the DBC-scaled values, a key of :data:`UNIT_FACTORS` (e.g. ``"deg/s"``).
        scale: extra factor applied after the unit conversion, per axis (e.g. ``(1, -1, -1)`` for FLU → FRD),
            default ``(1, 1, 1)``.
        timeout_ms: the sensor is stale after this long without a valid frame, ms (1 – 10 000).
    """

    message: str
    signals: tuple[str, str, str]
    unit: str
    scale: tuple[float, float, float] = (1.0, 1.0, 1.0)
    timeout_ms: float = 100.0

    def __post_init__(self) -> None:
        if not self.message:
            raise ConfigError("SignalMapping.message must name a DBC message")
        if len(self.signals) != 3 or not all(isinstance(s, str) and s for s in self.signals):
            raise ConfigError(f"SignalMapping.signals (={self.signals!r}) must be three signal names (x, y, z)")
        if self.unit not in UNIT_FACTORS:
            raise ConfigError(f"SignalMapping.unit (={self.unit!r}) must be one of {', '.join(UNIT_FACTORS)}")
        if len(self.scale) != 3 or not all(math.isfinite(s) and s != 0.0 for s in self.scale):
            raise ConfigError(f"SignalMapping.scale (={self.scale!r}) must be three finite non-zero numbers")
        check_range("SignalMapping", "timeout_ms", self.timeout_ms, 1.0, 10_000.0)
        object.__setattr__(self, "signals", tuple(self.signals))
        object.__setattr__(self, "scale", tuple(float(s) for s in self.scale))

    def factors(self) -> tuple[float, float, float]:
        """Per-axis factor from DBC-scaled value to canonical unit."""
        u = UNIT_FACTORS[self.unit]
        return (u * self.scale[0], u * self.scale[1], u * self.scale[2])


@dataclass(frozen=True, slots=True, kw_only=True)
class SpeedMapping:
    """Where the vehicle's forward (wheel-based) speed comes from and how to convert it.

    Attributes:
        message: ``"CCVS"`` = J1939 Cruise Control/Vehicle Speed, PGN 65265, wheel-based vehicle speed (bytes 2–3,
            1/256 km/h per bit), matched by PGN whatever the source address, in either profile; or the name of a
            DBC message. Default ``""`` = the profile's default: ``"CCVS"`` for ``j1939``, ``"VEH_WheelSpeed"``
            (shipped DBC) for ``dbc``.
        signal: the speed signal in that DBC message, default ``"WheelSpeed"`` (ignored for CCVS).
        unit: unit of the DBC-scaled value, ``"km/h"``, ``"m/s"`` or ``"mph"``, default ``"km/h"`` (ignored for
            CCVS, which is always km/h).
        scale: extra factor applied after the unit conversion, default 1 (e.g. −1 if the signal counts reverse as
            positive).
        timeout_ms: the speed is stale after this long without a valid frame, ms (1 – 10 000), default 500
            (CCVS is sent every 100 ms; 5 missed frames).
    """

    message: str = ""
    signal: str = DEFAULT_SPEED_SIGNAL
    unit: str = "km/h"
    scale: float = 1.0
    timeout_ms: float = 500.0

    def __post_init__(self) -> None:
        if not isinstance(self.message, str):
            raise ConfigError(f"SpeedMapping.message (={self.message!r}) must be a DBC message name or 'CCVS'")
        if not isinstance(self.signal, str) or not self.signal:
            raise ConfigError(f"SpeedMapping.signal (={self.signal!r}) must name a DBC signal")
        if self.unit not in SPEED_UNITS:
            raise ConfigError(f"SpeedMapping.unit (={self.unit!r}) must be one of {', '.join(SPEED_UNITS)}")
        if not (isinstance(self.scale, int | float) and math.isfinite(self.scale) and self.scale != 0.0):
            raise ConfigError(f"SpeedMapping.scale (={self.scale!r}) must be a finite non-zero number")
        check_range("SpeedMapping", "timeout_ms", self.timeout_ms, 1.0, 10_000.0)
        object.__setattr__(self, "scale", float(self.scale))

    @property
    def is_ccvs(self) -> bool:
        """True when the speed is J1939 CCVS (decoded by PGN)."""
        return self.message == CCVS_MESSAGE

    def factor(self) -> float:
        """Factor from DBC-scaled value to m/s (CCVS: from km/h)."""
        unit = "km/h" if self.is_ccvs else self.unit
        return UNIT_FACTORS[unit] * self.scale


GNSS_PROTOCOLS = ("nmea2000", "j1939", "dbc")
COURSE_UNITS = ("deg", "rad")
GNSS_SPEED_UNITS = ("m/s", "km/h", "mph", "kn")
_GNSS_SPEED_FACTORS = {"m/s": 1.0, "km/h": 1.0 / 3.6, "mph": 0.44704, "kn": 1852.0 / 3600.0}


@dataclass(frozen=True, slots=True, kw_only=True)
class GnssMapping:
    """Where the GNSS receiver's course, speed and position come from (``[can.gnss]``).

    Attributes:
        protocol: ``"nmea2000"`` — PGN 129026 (COG & SOG, rapid) and 129025 (position, rapid), matched by PGN
            whatever the source address; ``"j1939"`` — PGN 65256 (vehicle direction/speed: compass bearing and
            navigation-based speed) and 65267 (vehicle position); ``"dbc"`` — the DBC signals named below.
            Default ``""`` = the profile's: ``"j1939"`` for the ``j1939`` profile, ``"nmea2000"`` for ``dbc``.
        course_message: DBC message with the course and speed signals (``dbc`` only).
        course_signal: course over ground signal, clockwise from true north (``dbc`` only), default ``"Course"``.
        course_unit: ``"deg"`` or ``"rad"`` (default ``"deg"``).
        speed_signal: speed over ground signal in ``course_message``, default ``"Speed"``.
        speed_unit: ``"m/s"``, ``"km/h"``, ``"mph"`` or ``"kn"`` (default ``"m/s"``).
        position_message: DBC message with latitude and longitude in degrees (``dbc`` only; ``""``: no position).
        latitude_signal, longitude_signal: their signal names, default ``"Latitude"`` / ``"Longitude"``.
        position_timeout_ms: a position older than this is not attached to a course fix, ms (1 – 600 000), default
            6000 (J1939 sends its position every 5 s; NMEA 2000's rapid update at 10 Hz).
    """

    protocol: str = ""
    course_message: str = ""
    course_signal: str = "Course"
    course_unit: str = "deg"
    speed_signal: str = "Speed"
    speed_unit: str = "m/s"
    position_message: str = ""
    latitude_signal: str = "Latitude"
    longitude_signal: str = "Longitude"
    position_timeout_ms: float = 6000.0

    def __post_init__(self) -> None:
        if self.protocol not in ("", *GNSS_PROTOCOLS):
            raise ConfigError(f"GnssMapping.protocol (={self.protocol!r}) must be one of {', '.join(GNSS_PROTOCOLS)}")
        if self.course_unit not in COURSE_UNITS:
            raise ConfigError(
                f"GnssMapping.course_unit (={self.course_unit!r}) must be one of {', '.join(COURSE_UNITS)}"
            )
        if self.speed_unit not in GNSS_SPEED_UNITS:
            raise ConfigError(
                f"GnssMapping.speed_unit (={self.speed_unit!r}) must be one of {', '.join(GNSS_SPEED_UNITS)}"
            )
        if self.protocol == "dbc" and not self.course_message:
            raise ConfigError("GnssMapping.course_message must name the DBC message of the course (protocol 'dbc')")
        check_range("GnssMapping", "position_timeout_ms", self.position_timeout_ms, 1.0, 600_000.0)

    def course_factor(self) -> float:
        """Factor from the DBC-scaled course to rad."""
        return math.pi / 180.0 if self.course_unit == "deg" else 1.0

    def speed_factor(self) -> float:
        """Factor from the DBC-scaled speed to m/s."""
        return _GNSS_SPEED_FACTORS[self.speed_unit]


def default_speed(profile: str = "dbc") -> SpeedMapping:
    """CCVS for the j1939 profile, the shipped DBC's ``VEH_WheelSpeed.WheelSpeed`` (km/h) for dbc; timeout 500 ms."""
    return SpeedMapping(message=CCVS_MESSAGE if profile == "j1939" else DEFAULT_SPEED_MESSAGE)


def default_gyro() -> SignalMapping:
    """``IMU_Gyro`` GyroX/Y/Z in deg/s, timeout 50 ms."""
    return SignalMapping(message="IMU_Gyro", signals=("GyroX", "GyroY", "GyroZ"), unit="deg/s", timeout_ms=50.0)


def default_accel() -> SignalMapping:
    """``IMU_Accel`` AccX/Y/Z in m/s², timeout 100 ms."""
    return SignalMapping(message="IMU_Accel", signals=("AccX", "AccY", "AccZ"), unit="m/s2", timeout_ms=100.0)


def default_mag(profile: str = "dbc") -> SignalMapping:
    """``IMU_Mag`` (or ``IMU_Mag_J1939`` for the j1939 profile) MagX/Y/Z in µT, timeout 250 ms."""
    message = "IMU_Mag_J1939" if profile == "j1939" else "IMU_Mag"
    return SignalMapping(message=message, signals=("MagX", "MagY", "MagZ"), unit="uT", timeout_ms=250.0)


@dataclass(frozen=True, slots=True, kw_only=True)
class CanSettings:
    """CAN input.

    Attributes:
        interface: python-can interface name, default ``"socketcan"`` (``"virtual"`` for tests/simulation).
        channel: channel, default ``"can0"``.
        bitrate: bus bit rate, bit/s, default 500 000 (passed to interfaces that set it; for socketcan it is set
            with ``ip link`` and only quoted in error messages).
        profile: ``"dbc"`` or ``"j1939"``, default ``"dbc"``.
        dbc_path: DBC file, default ``""`` = the shipped ``configs/dbc/headingkit_imu.dbc``.
        gyro, accel, mag: :class:`SignalMapping` per sensor (gyro/accel ignored by the j1939 profile except their
            ``timeout_ms``).
        speed: :class:`SpeedMapping` of the vehicle (wheel) speed, or ``None`` (default) for a vehicle without a
            speed source (samples then carry ``speed_mps = NaN`` and no speed flag). An empty ``message`` is
            replaced by the profile's default (``"CCVS"`` / ``"VEH_WheelSpeed"``).
        gnss: :class:`GnssMapping` of a GNSS receiver (course, speed and position over ground), or ``None``
            (default: none). An empty ``protocol`` is replaced by the profile's (``"j1939"`` / ``"nmea2000"``).
        j1939_axes: axes of the J1939 ARI/ACCS values, ``"flu"`` (x forward, y left, z up: the right-handed,
            z-up system of J1939 IMUs, converted to FRD) or ``"frd"``; default ``"flu"``.
        max_gyro_rad_s: decoded rates beyond this are out of range, rad/s, default 35 (≈ 2000 °/s).
        max_acc: decoded accelerations beyond this are out of range, m/s², default 160 (≈ 16 g).
        max_mag_ut: decoded field components beyond this are out of range, µT, default 5000.
        max_speed_mps: decoded speeds with a larger magnitude are out of range, m/s, default 100 (360 km/h).
        reconnect_max_s: longest back-off between reconnection attempts after the bus is lost, s, default 10.
        queue_size: samples buffered between the receive thread and the consumer (as 4 frames each), default
            10 000.
        receive_batch_ms: the receive thread takes frames off the bus in bursts this often, ms, default 20 (one
            wake-up per burst instead of one per frame — at 600 frames/s most of python-can's receive cost; the
            driver buffers the frames meanwhile, adding at most this latency). 0: wake per frame.
    """

    interface: str = "socketcan"
    channel: str = "can0"
    bitrate: int = 500_000
    profile: str = "dbc"
    dbc_path: str = ""
    gyro: SignalMapping = field(default_factory=default_gyro)
    accel: SignalMapping = field(default_factory=default_accel)
    mag: SignalMapping | None = None
    speed: SpeedMapping | None = None
    gnss: GnssMapping | None = None
    j1939_axes: str = "flu"
    max_gyro_rad_s: float = 35.0
    max_acc: float = 160.0
    max_mag_ut: float = 5000.0
    max_speed_mps: float = 100.0
    reconnect_max_s: float = 10.0
    queue_size: int = 10_000
    receive_batch_ms: float = 20.0

    def __post_init__(self) -> None:
        if not self.interface:
            raise ConfigError("CanSettings.interface must be a python-can interface name (e.g. 'socketcan')")
        if self.profile not in PROFILES:
            raise ConfigError(f"CanSettings.profile (={self.profile!r}) must be one of {', '.join(PROFILES)}")
        if self.j1939_axes not in J1939_AXES:
            raise ConfigError(f"CanSettings.j1939_axes (={self.j1939_axes!r}) must be one of {', '.join(J1939_AXES)}")
        check_range("can", "bitrate", self.bitrate, 10_000, 8_000_000, integer=True)
        check_range("can", "max_gyro_rad_s", self.max_gyro_rad_s, 0.1, 1000.0)
        check_range("can", "max_acc", self.max_acc, 1.0, 10_000.0)
        check_range("can", "max_mag_ut", self.max_mag_ut, 1.0, 1e6)
        check_range("can", "max_speed_mps", self.max_speed_mps, 1.0, 1000.0)
        check_range("can", "reconnect_max_s", self.reconnect_max_s, 0.01, 600.0)
        check_range("can", "queue_size", self.queue_size, 10, 10_000_000, integer=True)
        check_range("can", "receive_batch_ms", self.receive_batch_ms, 0.0, 1000.0)
        if self.mag is None:
            object.__setattr__(self, "mag", default_mag(self.profile))
        for name in ("gyro", "accel", "mag"):
            if not isinstance(getattr(self, name), SignalMapping):
                raise ConfigError(f"CanSettings.{name} must be a SignalMapping")
        for name, units in _CANONICAL.items():
            unit = getattr(self, name).unit
            if unit not in units:
                raise ConfigError(f"CanSettings.{name}.unit (={unit!r}) is not a {name} unit; use one of {units}")
        if self.speed is not None:
            if not isinstance(self.speed, SpeedMapping):
                raise ConfigError("CanSettings.speed must be a SpeedMapping (or absent for no speed source)")
            if not self.speed.message:
                default = default_speed(self.profile).message
                object.__setattr__(self, "speed", dataclasses.replace(self.speed, message=default))
        if self.gnss is not None:
            if not isinstance(self.gnss, GnssMapping):
                raise ConfigError("CanSettings.gnss must be a GnssMapping (or absent for no GNSS receiver)")
            if not self.gnss.protocol:
                protocol = "j1939" if self.profile == "j1939" else "nmea2000"
                object.__setattr__(self, "gnss", dataclasses.replace(self.gnss, protocol=protocol))

    @property
    def dbc_file(self) -> Path:
        """The DBC file to load (``dbc_path`` or the shipped default)."""
        return Path(self.dbc_path) if self.dbc_path else DEFAULT_DBC_PATH

    @property
    def mag_mapping(self) -> SignalMapping:
        """The magnetometer mapping (never ``None`` after validation)."""
        if self.mag is None:  # pragma: no cover - filled in __post_init__
            return default_mag(self.profile)
        return self.mag


@dataclass(frozen=True, slots=True, kw_only=True)
class CanOutputSettings:
    """Heading output on CAN as NMEA 2000 PGN 127250 (Vessel Heading) and 127251 (Rate of Turn).

    Attributes:
        enabled: publish at all, default ``False``.
        source_address: our J1939/NMEA 2000 source address, 0 – 253, default 0x80 (128).
        rate_hz: publication rate, Hz (0.1 – 100), default 10.
        priority: CAN priority 0 – 7, default 2 (the NMEA 2000 default for both PGNs).
        reference: heading reference sent in 127250, ``"true"`` or ``"magnetic"``, default ``"true"``.
        rate_of_turn: also send PGN 127251, default ``True``.
    """

    enabled: bool = False
    source_address: int = 0x80
    rate_hz: float = 10.0
    priority: int = 2
    reference: str = "true"
    rate_of_turn: bool = True

    def __post_init__(self) -> None:
        check_range("can_output", "source_address", self.source_address, 0, 253, integer=True)
        check_range("can_output", "rate_hz", self.rate_hz, 0.1, 100.0)
        check_range("can_output", "priority", self.priority, 0, 7, integer=True)
        if self.reference not in ("true", "magnetic"):
            raise ConfigError(f"CanOutputSettings.reference (={self.reference!r}) must be 'true' or 'magnetic'")
