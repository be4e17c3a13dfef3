"""GNSS input: NMEA 2000 PGN 129026/129025, J1939 PGN 65256/65267 and DBC signals; counted rejects; fuzz."""

from __future__ import annotations

import math
import struct
from pathlib import Path

import can
import numpy as np
import pytest

from headingkit.canbus import REJECT_REASONS, CanSettings, ImuDecoder, drive_frames, j1939
from headingkit.canbus import gnss as codec
from headingkit.canbus.settings import GnssMapping
from headingkit.errors import ConfigError
from headingkit.simulation import simulate

SA = 0x1C


def _frame(pgn: int, data: bytes, t: float = 1.0) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=j1939.make_id(pgn, SA, 2), is_extended_id=True, data=data)


def _decoder(protocol: str, profile: str = "dbc") -> ImuDecoder:
    return ImuDecoder(CanSettings(interface="virtual", profile=profile, gnss=GnssMapping(protocol=protocol)))


# ------------------------------------------------------------------------------------------------ codecs
@pytest.mark.parametrize("course_deg", [0.0, 0.004, 90.0, 181.3, 359.99])
def test_cog_sog_round_trip(course_deg: float) -> None:
    status, (course, speed, magnetic) = codec.decode_cog_sog(codec.encode_cog_sog(math.radians(course_deg), 12.34))
    assert status == "ok" and magnetic == 0.0
    # resolution 1e-4 rad and 0.01 m/s: half a step
    assert abs(math.degrees(math.remainder(course - math.radians(course_deg), 2 * math.pi))) <= math.degrees(5e-5)
    assert abs(speed - 12.34) <= 0.005


def test_cog_sog_layout_matches_the_pgn() -> None:
    data = codec.encode_cog_sog(1.0, 2.5, sid=7, magnetic=True)
    sid, ref, cog, sog = struct.unpack_from("<BBHH", data)
    assert len(data) == 8 and sid == 7 and ref & 0x3 == 1 and cog == 10000 and sog == 250 and data[6:] == b"\xff\xff"
    assert codec.decode_cog_sog(data) == ("ok", (1.0, 2.5, 1.0))


def test_position_round_trips_both_protocols() -> None:
    for enc, dec in (
        (codec.encode_position_rapid, codec.decode_position_rapid),
        (codec.encode_vehicle_position, codec.decode_vehicle_position),
    ):
        status, (lat, lon) = dec(enc(52.5200123, -13.4049876))
        assert status == "ok"
        assert abs(lat - 52.5200123) < 1e-7 and abs(lon + 13.4049876) < 1e-7  # 1e-7 deg per bit


def test_vehicle_direction_speed_round_trip() -> None:
    status, (course, speed, magnetic) = codec.decode_vehicle_direction_speed(
        codec.encode_vehicle_direction_speed(math.radians(271.25), 15.0)
    )
    assert status == "ok" and magnetic == 0.0
    assert abs(math.degrees(course) - 271.25) <= 1 / 256 and abs(speed - 15.0) <= 1 / 256 / 3.6 / 2 + 1e-12
    # bytes 1-2 bearing 1/128 deg, 3-4 speed 1/256 km/h, pitch and altitude not available
    bearing, nav_speed, pitch, alt = struct.unpack("<HHHH", codec.encode_vehicle_direction_speed(math.radians(90), 10))
    assert bearing == 90 * 128 and nav_speed == 36 * 256 and pitch == alt == 0xFFFF


# ------------------------------------------------------------------------------------------------ rejects
N2K_CASES = [
    # (PGN, payload, reason)
    (codec.PGN_COG_SOG_RAPID, struct.pack("<BBHH2s", 0, 0xFC, 0xFFFF, 100, b"\xff\xff"), "not_available"),
    (codec.PGN_COG_SOG_RAPID, struct.pack("<BBHH2s", 0, 0xFC, 100, 0xFFFF, b"\xff\xff"), "not_available"),
    (codec.PGN_COG_SOG_RAPID, struct.pack("<BBHH2s", 0, 0xFC, 0xFFFE, 100, b"\xff\xff"), "out_of_range"),
    (codec.PGN_COG_SOG_RAPID, struct.pack("<BBHH2s", 0, 0xFC, 0xFFFD, 100, b"\xff\xff"), "error_code"),
    (codec.PGN_COG_SOG_RAPID, struct.pack("<BBHH2s", 0, 0xFC, 62833, 100, b"\xff\xff"), "out_of_range"),  # > 2π
    (codec.PGN_COG_SOG_RAPID, struct.pack("<BBHH2s", 0, 0xFE, 100, 100, b"\xff\xff"), "error_code"),  # ref error
    (codec.PGN_COG_SOG_RAPID, struct.pack("<BBHH2s", 0, 0xFF, 100, 100, b"\xff\xff"), "not_available"),  # null
    (codec.PGN_COG_SOG_RAPID, struct.pack("<BBHH2s", 0, 0xFC, 100, 15000, b"\xff\xff"), "out_of_range"),  # 150 m/s
    (codec.PGN_POSITION_RAPID, struct.pack("<ii", 0x7FFFFFFF, 0), "not_available"),
    (codec.PGN_POSITION_RAPID, struct.pack("<ii", 0, 0x7FFFFFFE), "out_of_range"),
    (codec.PGN_POSITION_RAPID, struct.pack("<ii", 0, 0x7FFFFFFD), "error_code"),
    (codec.PGN_POSITION_RAPID, struct.pack("<ii", 910_000_000, 0), "out_of_range"),  # 91° N
    (codec.PGN_POSITION_RAPID, struct.pack("<ii", 0, -1_810_000_000), "out_of_range"),  # 181° W
    (codec.PGN_POSITION_RAPID, struct.pack("<ii", 1, 2)[:7], "wrong_dlc"),
]
J1939_CASES = [
    (codec.PGN_VEHICLE_DIRECTION_SPEED, struct.pack("<HHHH", 0xFF00, 100, 0xFFFF, 0xFFFF), "not_available"),
    (codec.PGN_VEHICLE_DIRECTION_SPEED, struct.pack("<HHHH", 100, 0xFE00, 0xFFFF, 0xFFFF), "error_code"),
    (codec.PGN_VEHICLE_DIRECTION_SPEED, struct.pack("<HHHH", 0xFB00, 100, 0xFFFF, 0xFFFF), "out_of_range"),
    (codec.PGN_VEHICLE_DIRECTION_SPEED, struct.pack("<HHHH", 361 * 128, 100, 0xFFFF, 0xFFFF), "out_of_range"),
    (codec.PGN_VEHICLE_POSITION, struct.pack("<II", 0xFFFFFFFF, 0), "not_available"),
    (codec.PGN_VEHICLE_POSITION, struct.pack("<II", 0, 0xFE000001), "error_code"),
    (codec.PGN_VEHICLE_POSITION, struct.pack("<II", 0xFB000000, 0), "out_of_range"),
    (codec.PGN_VEHICLE_POSITION, struct.pack("<II", 0, 0), "out_of_range"),  # −210°: beyond ±90 / ±180
    (codec.PGN_VEHICLE_POSITION, struct.pack("<II", 0, 0)[:4], "wrong_dlc"),
]


@pytest.mark.parametrize(
    ("protocol", "case"), [("nmea2000", c) for c in N2K_CASES] + [("j1939", c) for c in J1939_CASES]
)
def test_bad_values_are_rejected_and_counted_by_reason(protocol: str, case: tuple[int, bytes, str]) -> None:
    pgn, data, reason = case
    imu = _decoder(protocol)
    assert imu.feed(_frame(pgn, data)) is None
    c = imu.decoder.counters
    assert c.rejected[reason] == 1 and c.rejected_total == 1 and c.accepted == 0
    sensor = "gnss_position" if pgn in (codec.PGN_POSITION_RAPID, codec.PGN_VEHICLE_POSITION) else "gnss_course"
    assert c.rejected_per_sensor[sensor] == 1
    assert len(imu.take_gnss()) == 0


def test_valid_frames_make_fixes_with_the_newest_position() -> None:
    imu = _decoder("nmea2000")
    imu.feed(_frame(codec.PGN_POSITION_RAPID, codec.encode_position_rapid(52.5, 13.4), t=1.0))
    imu.feed(_frame(codec.PGN_COG_SOG_RAPID, codec.encode_cog_sog(0.5, 8.0), t=1.1))
    imu.feed(_frame(codec.PGN_COG_SOG_RAPID, codec.encode_cog_sog(0.6, 8.1), t=9.0))  # position 8 s old: stale
    fixes = imu.take_gnss()
    assert len(fixes) == 2 and fixes.t.tolist() == [1.1, 9.0]
    assert fixes.latitude_deg[0] == pytest.approx(52.5) and math.isnan(fixes.latitude_deg[1])
    assert fixes.course_rad.tolist() == pytest.approx([0.5, 0.6]) and not fixes.magnetic.any()
    assert len(imu.take_gnss()) == 0  # taken once
    c = imu.decoder.counters.as_dict()
    assert c["per_sensor"]["gnss_course"] == 2 and c["per_sensor"]["gnss_position"] == 1


def test_magnetic_course_is_flagged_and_converted_to_true() -> None:
    imu = _decoder("nmea2000")
    imu.feed(_frame(codec.PGN_COG_SOG_RAPID, codec.encode_cog_sog(1.0, 8.0, magnetic=True)))
    fixes = imu.take_gnss()
    assert fixes.magnetic.tolist() == [True]
    true = fixes.to_true(math.radians(4.0))
    assert true.course_rad[0] == pytest.approx(1.0 + math.radians(4.0)) and not true.magnetic.any()


def test_without_a_gnss_mapping_its_frames_are_unknown() -> None:
    imu = ImuDecoder(CanSettings(interface="virtual"))
    imu.feed(_frame(codec.PGN_COG_SOG_RAPID, codec.encode_cog_sog(1.0, 8.0)))
    assert imu.decoder.counters.rejected["unknown_id"] == 1 and len(imu.take_gnss()) == 0


def test_profile_default_protocols() -> None:
    assert CanSettings(gnss=GnssMapping()).gnss.protocol == "nmea2000"  # type: ignore[union-attr]
    assert CanSettings(profile="j1939", gnss=GnssMapping()).gnss.protocol == "j1939"  # type: ignore[union-attr]
    with pytest.raises(ConfigError, match="course_message"):
        GnssMapping(protocol="dbc")
    with pytest.raises(ConfigError, match="speed_unit"):
        GnssMapping(speed_unit="furlong/fortnight")


# ------------------------------------------------------------------------------------------------ DBC mapping
_GNSS_DBC = """VERSION ""

BU_: GNSS

BO_ 1552 GPS_Course: 8 GNSS
 SG_ CourseDeg : 0|16@1- (0.01,0) [-180|180] "deg" Vector__XXX
 SG_ SpeedKmh : 16|16@1+ (0.01,0) [0|400] "km/h" Vector__XXX

BO_ 1553 GPS_Position: 8 GNSS
 SG_ Lat : 0|32@1- (1E-07,0) [-90|90] "deg" Vector__XXX
 SG_ Lon : 32|32@1- (1E-07,0) [-180|180] "deg" Vector__XXX
"""


def test_dbc_mapping_decodes_a_signed_course_and_km_h(tmp_path: Path) -> None:
    dbc = tmp_path / "gnss.dbc"
    dbc.write_text(_GNSS_DBC)
    mapping = GnssMapping(
        protocol="dbc",
        course_message="GPS_Course",
        course_signal="CourseDeg",
        speed_signal="SpeedKmh",
        speed_unit="km/h",
        position_message="GPS_Position",
        latitude_signal="Lat",
        longitude_signal="Lon",
    )
    # The IMU messages are not in this DBC: use the j1939 profile, whose IMU is decoded by PGN, with a DBC that
    # carries a magnetometer message too.
    imu_dbc = (Path(__file__).parents[2] / "configs" / "dbc" / "headingkit_imu.dbc").read_text()
    dbc.write_text(imu_dbc + "\n" + _GNSS_DBC.split("BU_: GNSS", 1)[1])
    settings = CanSettings(interface="virtual", dbc_path=str(dbc), gnss=mapping)
    imu = ImuDecoder(settings)
    db = imu.decoder.database
    pos = db.get_message_by_name("GPS_Position")
    course = db.get_message_by_name("GPS_Course")
    imu.feed(can.Message(timestamp=1.0, arbitration_id=pos.frame_id, is_extended_id=False,
                         data=pos.encode({"Lat": 48.1, "Lon": 11.5})))  # fmt: skip
    imu.feed(can.Message(timestamp=1.0, arbitration_id=course.frame_id, is_extended_id=False,
                         data=course.encode({"CourseDeg": -90.0, "SpeedKmh": 36.0})))  # fmt: skip
    fixes = imu.take_gnss()
    assert len(fixes) == 1
    assert math.degrees(fixes.course_rad[0]) == pytest.approx(270.0)  # −90° → 270°
    assert fixes.speed_mps[0] == pytest.approx(10.0) and fixes.latitude_deg[0] == pytest.approx(48.1)
    # the DBC's own not-available code (largest raw of the signed 16-bit signal) is rejected like the IMU's
    raw = course.encode({"CourseDeg": 0.0, "SpeedKmh": 1.0}, scaling=False)
    bad = bytearray(raw)
    bad[0:2] = struct.pack("<h", 0x7FFF)
    imu.feed(can.Message(timestamp=2.0, arbitration_id=course.frame_id, is_extended_id=False, data=bytes(bad)))
    assert imu.decoder.counters.rejected["not_available"] == 1


# ------------------------------------------------------------------------------------------------ simulator path
@pytest.mark.parametrize("profile", ["dbc", "j1939"])
def test_simulated_receiver_over_the_bus(profile: str) -> None:
    drive = simulate("drive", duration_s=20.0, seed=4, gnss_rate_hz=10.0)
    assert drive.gnss is not None
    settings = CanSettings(interface="virtual", profile=profile, gnss=GnssMapping())
    imu = ImuDecoder(settings)
    samples = imu.feed_many(drive_frames(drive, settings))
    fixes = imu.take_gnss()
    assert len(samples) == len(drive) and len(fixes) == len(drive.gnss) == 201
    assert imu.decoder.counters.rejected_total == 0
    np.testing.assert_allclose(fixes.t, drive.gnss.t)
    err = (np.degrees(fixes.course_rad) - drive.gnss.course_deg + 180.0) % 360.0 - 180.0
    step = math.degrees(1e-4) if profile == "dbc" else 1 / 128
    assert np.abs(err).max() <= step / 2 + 1e-9  # quantisation only
    np.testing.assert_allclose(fixes.latitude_deg, drive.gnss.latitude_deg, atol=1e-7)


# ------------------------------------------------------------------------------------------------ fuzz
@pytest.mark.parametrize("protocol", ["nmea2000", "j1939"])
def test_fuzz_random_gnss_payloads(protocol: str) -> None:
    """10⁴ random payloads on the four PGNs: decoding never raises, every frame is accepted or counted."""
    rng = np.random.default_rng(16)
    pgns = (
        (codec.PGN_COG_SOG_RAPID, codec.PGN_POSITION_RAPID)
        if protocol == "nmea2000"
        else (codec.PGN_VEHICLE_DIRECTION_SPEED, codec.PGN_VEHICLE_POSITION)
    )
    imu = _decoder(protocol, profile="j1939" if protocol == "j1939" else "dbc")
    n = 10_000
    for i in range(n):
        pgn = pgns[i % 2]
        dlc = 8 if rng.uniform() < 0.9 else int(rng.integers(0, 9))
        data = rng.integers(0, 256, size=dlc, dtype=np.uint8).tobytes()
        imu.feed(_frame(pgn, data, t=i * 0.01 - (1.0 if rng.uniform() < 0.01 else 0.0)))
    c = imu.decoder.counters
    assert c.frames == n and c.accepted + c.rejected_total == n
    assert set(c.rejected) <= set(REJECT_REASONS)
    for reason in ("wrong_dlc", "not_available", "out_of_range", "timestamp_backwards"):
        assert c.rejected[reason] > 0, reason
    assert c.accepted > 0
    fixes = imu.take_gnss()
    assert len(fixes) == c.per_sensor["gnss_course"]
    assert np.all((fixes.course_rad >= 0) & (fixes.course_rad < 2 * math.pi))
    assert np.all(fixes.speed_mps <= CanSettings().max_speed_mps)
    print(protocol, {k: c.rejected[k] for k in REJECT_REASONS}, "accepted", c.accepted)
