"""GNSS parameter groups: NMEA 2000 PGN 129026 / 129025 and J1939 PGN 65256 / 65267 (payload codecs).

All four are single-frame broadcasts (PDU2) with 8-byte little-endian payloads:

* **PGN 129026, COG & SOG, Rapid Update** (NMEA 2000): byte 0 SID; byte 1 bits 0–1 COG reference (0 true,
  1 magnetic, 2 error, 3 null), bits 2–7 reserved; bytes 2–3 COG (uint16, 1e-4 rad, 0 … 2π); bytes 4–5 SOG
  (uint16, 0.01 m/s); bytes 6–7 reserved (0xFF).
* **PGN 129025, Position, Rapid Update** (NMEA 2000): bytes 0–3 latitude, bytes 4–7 longitude (int32, 1e-7 deg,
  north and east positive).
* **PGN 65256, Vehicle Direction/Speed** (J1939-71 "VDS"): bytes 1–2 compass bearing (SPN 165, 1/128 deg per
  bit, 0 … 501.99 deg; the navigation device's bearing of travel, clockwise from true north), bytes 3–4
  navigation-based vehicle speed (SPN 517, 1/256 km/h per bit), bytes 5–6 pitch (SPN 583, 1/128 deg, offset
  −200 deg) and bytes 7–8 altitude (SPN 580, 0.125 m, offset −2500 m) — pitch and altitude are not used.
* **PGN 65267, Vehicle Position** (J1939-71 "VP"): bytes 1–4 latitude (SPN 584), bytes 5–8 longitude (SPN 585),
  each uint32, 1e-7 deg per bit, offset −210 deg.

Raw codes that are not values: NMEA 2000 uint16 0xFFFF / int32 0x7FFFFFFF *not available*, 0xFFFE / 0x7FFFFFFE *out
of range*, 0xFFFD / 0x7FFFFFFD reserved (an *error*); J1939 as in :mod:`headingkit.canbus.j1939` (2-byte
parameters) and for 4-byte parameters 0xFB000000… reserved, 0xFE000000… error, 0xFF000000… not available. Values
outside their physical range (a course beyond 2π or 360°, a latitude beyond ±90°, a longitude beyond ±180°) are
*out of range*. Every decoder returns ``(status, values)`` with status ``"ok"`` or one of the decoder's reject
reasons (``not_available``, ``error_code``, ``out_of_range``), so each rejected frame is counted by reason.
"""

from __future__ import annotations

import math
import struct

from headingkit.canbus import j1939

PGN_COG_SOG_RAPID = 129026
PGN_POSITION_RAPID = 129025
PGN_VEHICLE_DIRECTION_SPEED = 65256
PGN_VEHICLE_POSITION = 65267

COG_RESOLUTION_RAD = 1e-4
SOG_RESOLUTION_MPS = 0.01
LATLON_RESOLUTION_DEG = 1e-7
BEARING_RESOLUTION_DEG = 1.0 / 128.0
NAV_SPEED_RESOLUTION_KMH = 1.0 / 256.0
J1939_LATLON_OFFSET_DEG = -210.0

COG_REFERENCE_TRUE, COG_REFERENCE_MAGNETIC, COG_REFERENCE_ERROR, COG_REFERENCE_NULL = 0, 1, 2, 3

_U16_NA, _U16_OUT, _U16_RESERVED = 0xFFFF, 0xFFFE, 0xFFFD
_I32_NA, _I32_OUT, _I32_RESERVED = 0x7FFFFFFF, 0x7FFFFFFE, 0x7FFFFFFD
_U32_VALID_MAX, _U32_ERROR_MIN, _U32_NA_MIN = 0xFAFFFFFF, 0xFE000000, 0xFF000000
_TWO_PI_RAW = round(2.0 * math.pi / COG_RESOLUTION_RAD)  # 62832: 2π, the largest valid COG

_COG_SOG = struct.Struct("<BBHH2s")
_LATLON_N2K = struct.Struct("<ii")
_VDS = struct.Struct("<HHHH")
_VP = struct.Struct("<II")

Decoded = tuple[str, tuple[float, ...]]
"""``(status, values)``: ``"ok"`` with the values, or a reject reason with ``()``."""


def _n2k_u16(raw: int) -> str:
    if raw == _U16_NA:
        return "not_available"
    if raw == _U16_OUT:
        return "out_of_range"
    if raw == _U16_RESERVED:
        return "error_code"
    return "ok"


def _n2k_i32(raw: int) -> str:
    if raw == _I32_NA:
        return "not_available"
    if raw == _I32_OUT:
        return "out_of_range"
    if raw == _I32_RESERVED:
        return "error_code"
    return "ok"


def _j1939_u32(raw: int) -> str:
    if raw <= _U32_VALID_MAX:
        return "ok"
    if raw >= _U32_NA_MIN:
        return "not_available"
    if raw >= _U32_ERROR_MIN:
        return "error_code"
    return "out_of_range"


_J1939_U16_REASON = {"not_available": "not_available", "error": "error_code", "reserved": "out_of_range"}


def _j1939_u16(raw: int) -> str:
    status = j1939.raw_status(raw)
    return "ok" if status == "ok" else _J1939_U16_REASON[status]


def check_position(lat_deg: float, lon_deg: float) -> str:
    """``"ok"``, or ``"out_of_range"`` for a latitude beyond ±90° or a longitude beyond ±180°."""
    return "ok" if abs(lat_deg) <= 90.0 and abs(lon_deg) <= 180.0 else "out_of_range"


# ------------------------------------------------------------------------------------------------ NMEA 2000
def decode_cog_sog(data: bytes | bytearray) -> Decoded:
    """PGN 129026 → ``(status, (course_rad, speed_mps, magnetic))``; ``magnetic`` is 1.0 for a magnetic COG."""
    _, ref_byte, cog, sog, _ = _COG_SOG.unpack_from(bytes(data), 0)
    ref = ref_byte & 0x3
    for status in (_n2k_u16(cog), _n2k_u16(sog)):
        if status != "ok":
            return status, ()
    if ref == COG_REFERENCE_NULL:
        return "not_available", ()
    if ref == COG_REFERENCE_ERROR:
        return "error_code", ()
    if cog > _TWO_PI_RAW:
        return "out_of_range", ()
    course = (cog % _TWO_PI_RAW) * COG_RESOLUTION_RAD
    return "ok", (course, sog * SOG_RESOLUTION_MPS, float(ref == COG_REFERENCE_MAGNETIC))


def encode_cog_sog(course_rad: float, speed_mps: float, *, sid: int = 0xFF, magnetic: bool = False) -> bytes:
    """PGN 129026 payload; course wrapped to [0, 2π), speed clipped to the valid range; NaN → not available."""
    cog = _U16_NA if not math.isfinite(course_rad) else round((course_rad % (2.0 * math.pi)) / COG_RESOLUTION_RAD)
    if cog == _TWO_PI_RAW:
        cog = 0
    sog = _U16_NA if not math.isfinite(speed_mps) else min(max(round(speed_mps / SOG_RESOLUTION_MPS), 0), 0xFFFC)
    ref = COG_REFERENCE_MAGNETIC if magnetic else COG_REFERENCE_TRUE
    return _COG_SOG.pack(sid & 0xFF, 0xFC | ref, cog, sog, b"\xff\xff")


def decode_position_rapid(data: bytes | bytearray) -> Decoded:
    """PGN 129025 → ``(status, (latitude_deg, longitude_deg))``."""
    lat, lon = _LATLON_N2K.unpack_from(bytes(data), 0)
    for status in (_n2k_i32(lat), _n2k_i32(lon)):
        if status != "ok":
            return status, ()
    lat_deg, lon_deg = lat * LATLON_RESOLUTION_DEG, lon * LATLON_RESOLUTION_DEG
    status = check_position(lat_deg, lon_deg)
    return (status, (lat_deg, lon_deg)) if status == "ok" else (status, ())


def encode_position_rapid(lat_deg: float, lon_deg: float) -> bytes:
    """PGN 129025 payload; NaN → not available."""

    def raw(v: float) -> int:
        return _I32_NA if not math.isfinite(v) else round(v / LATLON_RESOLUTION_DEG)

    return _LATLON_N2K.pack(raw(lat_deg), raw(lon_deg))


# ------------------------------------------------------------------------------------------------ J1939
def decode_vehicle_direction_speed(data: bytes | bytearray) -> Decoded:
    """PGN 65256 → ``(status, (course_rad, speed_mps, 0.0))`` from the compass bearing and navigation speed."""
    bearing, speed, _, _ = _VDS.unpack_from(bytes(data), 0)
    for status in (_j1939_u16(bearing), _j1939_u16(speed)):
        if status != "ok":
            return status, ()
    bearing_deg = bearing * BEARING_RESOLUTION_DEG
    if bearing_deg > 360.0:
        return "out_of_range", ()
    course = math.radians(bearing_deg % 360.0)
    return "ok", (course, speed * NAV_SPEED_RESOLUTION_KMH / 3.6, 0.0)


def encode_vehicle_direction_speed(course_rad: float, speed_mps: float) -> bytes:
    """PGN 65256 payload (pitch and altitude "not available"); NaN → not available."""
    bearing = 0xFFFF
    if math.isfinite(course_rad):
        bearing = round(math.degrees(course_rad % (2.0 * math.pi)) / BEARING_RESOLUTION_DEG) % round(
            360.0 / BEARING_RESOLUTION_DEG
        )
    speed = 0xFFFF
    if math.isfinite(speed_mps):
        speed = min(max(round(speed_mps * 3.6 / NAV_SPEED_RESOLUTION_KMH), 0), j1939.RAW_VALID_MAX)
    return _VDS.pack(bearing, speed, 0xFFFF, 0xFFFF)


def decode_vehicle_position(data: bytes | bytearray) -> Decoded:
    """PGN 65267 → ``(status, (latitude_deg, longitude_deg))``."""
    lat, lon = _VP.unpack_from(bytes(data), 0)
    for status in (_j1939_u32(lat), _j1939_u32(lon)):
        if status != "ok":
            return status, ()
    lat_deg = lat * LATLON_RESOLUTION_DEG + J1939_LATLON_OFFSET_DEG
    lon_deg = lon * LATLON_RESOLUTION_DEG + J1939_LATLON_OFFSET_DEG
    status = check_position(lat_deg, lon_deg)
    return (status, (lat_deg, lon_deg)) if status == "ok" else (status, ())


def encode_vehicle_position(lat_deg: float, lon_deg: float) -> bytes:
    """PGN 65267 payload; NaN → not available."""

    def raw(v: float) -> int:
        if not math.isfinite(v):
            return 0xFFFFFFFF
        return min(max(round((v - J1939_LATLON_OFFSET_DEG) / LATLON_RESOLUTION_DEG), 0), _U32_VALID_MAX)

    return _VP.pack(raw(lat_deg), raw(lon_deg))
