"""CAN input and output: frame decoding (DBC, J1939, NMEA 2000), sample assembly, bus/replay/simulation sources.

The only package (with recording/commands) that imports python-can and cantools. Typical use::

    from headingkit.canbus import CanSettings, open_source, open_replay, open_simulation

    with open_source(CanSettings(interface="socketcan", channel="can0")) as source:
        for sample in source:            # ImuSample: t (s), gyr (rad/s), acc (m/s²), mag (µT), flags,
            ...                          #   speed_mps (m/s; NaN without [can.speed] or when stale)
        print(source.status())           # frame counts, rejects per reason, stale sensors, bus state
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from headingkit._lazy import lazy_exports

__all__ = [
    "DEFAULT_DBC_PATH",
    "LOG_SUFFIXES",
    "REJECT_REASONS",
    "BusEmitter",
    "CanOutputSettings",
    "CanSettings",
    "CanSource",
    "FrameCounters",
    "FrameDecoder",
    "HeadingPublisher",
    "ImuDecoder",
    "ImuListener",
    "ImuSample",
    "Reading",
    "SampleAssembler",
    "SampleFlags",
    "SensorSeries",
    "SignalMapping",
    "SpeedMapping",
    "decode_rate_of_turn",
    "decode_vessel_heading",
    "drive_frames",
    "encode_rate_of_turn",
    "encode_vessel_heading",
    "frame_from_record",
    "frame_to_record",
    "frames_from_records",
    "frames_from_rows",
    "frames_to_columns",
    "load_dbc",
    "open_bus",
    "open_replay",
    "open_simulation",
    "open_source",
    "open_virtual_sender",
    "read_log",
    "write_log",
]

if TYPE_CHECKING:
    from headingkit.canbus.assembler import ImuSample, SampleAssembler, SampleFlags
    from headingkit.canbus.decoder import REJECT_REASONS, FrameCounters, FrameDecoder, Reading, load_dbc
    from headingkit.canbus.emitter import BusEmitter, SensorSeries, drive_frames, open_virtual_sender
    from headingkit.canbus.logfiles import LOG_SUFFIXES, read_log, write_log
    from headingkit.canbus.nmea2000 import (
        HeadingPublisher,
        decode_rate_of_turn,
        decode_vessel_heading,
        encode_rate_of_turn,
        encode_vessel_heading,
    )
    from headingkit.canbus.records import (
        frame_from_record,
        frame_to_record,
        frames_from_records,
        frames_from_rows,
        frames_to_columns,
    )
    from headingkit.canbus.settings import DEFAULT_DBC_PATH, CanOutputSettings, CanSettings, SignalMapping, SpeedMapping
    from headingkit.canbus.source import (
        CanSource,
        ImuDecoder,
        ImuListener,
        open_bus,
        open_replay,
        open_simulation,
        open_source,
    )

__getattr__ = lazy_exports(
    __name__,
    {
        "ImuSample": "assembler",
        "SampleAssembler": "assembler",
        "SampleFlags": "assembler",
        "REJECT_REASONS": "decoder",
        "FrameCounters": "decoder",
        "FrameDecoder": "decoder",
        "Reading": "decoder",
        "load_dbc": "decoder",
        "BusEmitter": "emitter",
        "drive_frames": "emitter",
        "SensorSeries": "emitter",
        "open_virtual_sender": "emitter",
        "LOG_SUFFIXES": "logfiles",
        "read_log": "logfiles",
        "write_log": "logfiles",
        "HeadingPublisher": "nmea2000",
        "decode_rate_of_turn": "nmea2000",
        "decode_vessel_heading": "nmea2000",
        "encode_rate_of_turn": "nmea2000",
        "encode_vessel_heading": "nmea2000",
        "frame_from_record": "records",
        "frame_to_record": "records",
        "frames_from_rows": "records",
        "frames_to_columns": "records",
        "frames_from_records": "records",
        "DEFAULT_DBC_PATH": "settings",
        "CanOutputSettings": "settings",
        "CanSettings": "settings",
        "SignalMapping": "settings",
        "SpeedMapping": "settings",
        "CanSource": "source",
        "ImuDecoder": "source",
        "ImuListener": "source",
        "open_bus": "source",
        "open_replay": "source",
        "open_simulation": "source",
        "open_source": "source",
    },
)
