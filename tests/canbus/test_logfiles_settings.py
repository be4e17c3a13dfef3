"""Log file edge cases and settings validation."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from headingkit.canbus import CanOutputSettings, CanSettings, SignalMapping, read_log, write_log
from headingkit.canbus.settings import DEFAULT_DBC_PATH
from headingkit.errors import ConfigError, OutputExistsError, SourceError


def test_write_refuses_to_overwrite_and_is_atomic(tmp_path: Path, dbc_frames) -> None:
    path = tmp_path / "a.asc"
    write_log(path, dbc_frames[:10])
    before = path.read_bytes()
    with pytest.raises(OutputExistsError, match="refusing to overwrite"):  # the one output policy (exit code 6)
        write_log(path, dbc_frames[:20])
    assert path.read_bytes() == before

    def exploding():
        yield from dbc_frames[:5]
        raise RuntimeError("producer failed")

    with pytest.raises(RuntimeError):
        write_log(tmp_path / "b.asc", exploding())
    assert not (tmp_path / "b.asc").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.asc"]  # no partial file left behind
    assert write_log(path, dbc_frames[:20], overwrite=True) == 20


def test_read_errors_name_the_file(tmp_path: Path) -> None:
    with pytest.raises(SourceError, match="not found"):
        read_log(tmp_path / "missing.asc")
    with pytest.raises(SourceError, match="unsupported CAN log format"):
        read_log(tmp_path / "x.mp3")
    with pytest.raises(SourceError, match="unsupported"):
        write_log(tmp_path / "x.mp3", [])
    bad = tmp_path / "bad.blf"
    bad.write_bytes(b"this is not a BLF file at all" * 10)
    with pytest.raises(SourceError, match=r"bad\.blf"):
        list(read_log(bad))


def test_candump_log_with_garbage_lines_is_a_source_error(tmp_path: Path) -> None:
    path = tmp_path / "dump.log"
    path.write_text("(0.000000) can0 100#0001020304050607\nnot a candump line\n", encoding="utf-8")
    with pytest.raises(SourceError, match=r"dump\.log"):
        list(read_log(path))


def test_shipped_dbc_exists() -> None:
    assert DEFAULT_DBC_PATH.is_file()
    assert CanSettings().dbc_file == DEFAULT_DBC_PATH


def test_messages_roundtrip_types(tmp_path: Path) -> None:
    msgs = [
        can.Message(timestamp=0.0, arbitration_id=0x1ABCDEF0, is_extended_id=True, data=b"\x01\x02"),
        can.Message(timestamp=0.001, arbitration_id=0x7FF, is_extended_id=False, data=b""),
    ]
    path = tmp_path / "t.asc"
    write_log(path, msgs)
    back = list(read_log(path))
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in back] == [
        (0x1ABCDEF0, True, b"\x01\x02"),
        (0x7FF, False, b""),
    ]


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"profile": "canopen"}, "profile"),
        ({"bitrate": 12}, "bitrate"),
        ({"interface": ""}, "interface"),
        ({"j1939_axes": "nwu"}, "j1939_axes"),
        ({"max_acc": -1.0}, "max_acc"),
        ({"gyro": SignalMapping(message="IMU_Gyro", signals=("a", "b", "c"), unit="uT")}, "gyro.unit"),
    ],
)
def test_can_settings_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        CanSettings(**kwargs)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"signals": ("a", "b")}, "signals"),
        ({"unit": "furlong/s"}, "unit"),
        ({"scale": (1.0, 0.0, 1.0)}, "scale"),
        ({"timeout_ms": 0.0}, "timeout_ms"),
        ({"message": ""}, "message"),
    ],
)
def test_signal_mapping_validation(kwargs: dict, match: str) -> None:
    base = {"message": "M", "signals": ("x", "y", "z"), "unit": "deg/s"}
    base.update(kwargs)
    with pytest.raises(ConfigError, match=match):
        SignalMapping(**base)


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"source_address": 254}, "source_address"),
        ({"rate_hz": 0.0}, "rate_hz"),
        ({"priority": 8}, "priority"),
        ({"reference": "compass"}, "reference"),
    ],
)
def test_output_settings_validation(kwargs: dict, match: str) -> None:
    with pytest.raises(ConfigError, match=match):
        CanOutputSettings(**kwargs)


def test_j1939_profile_defaults_to_the_j1939_magnetometer_frame() -> None:
    assert CanSettings(profile="j1939").mag_mapping.message == "IMU_Mag_J1939"
    assert CanSettings().mag_mapping.message == "IMU_Mag"
