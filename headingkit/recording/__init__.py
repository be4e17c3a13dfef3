"""headingkit.recording — everything a run produces goes to MCAP, crash-safe and Foxglove-viewable.

Write with :class:`Recorder` (topics and schemas in :mod:`headingkit.recording.topics`), read back with
:func:`read_messages`, inspect with :func:`info`, recover an unfinished file with :func:`salvage` / :func:`repair`.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

from headingkit._lazy import lazy_exports

__all__ = [
    "CALIBRATION_EVENT_KINDS",
    "TOPICS",
    "CalibrationInfo",
    "McapContents",
    "RecordSink",
    "RecordedMessage",
    "Recorder",
    "RecordingInfo",
    "RecordingLogHandler",
    "RecordingSettings",
    "RepairResult",
    "SalvageReport",
    "Table",
    "Topic",
    "TopicInfo",
    "decode_message",
    "default_repair_path",
    "encode_message",
    "expand_paths",
    "get_topic",
    "info",
    "open_recording",
    "read_calibrations",
    "read_messages",
    "read_tables",
    "repair",
    "salvage",
    "schema_bytes",
    "stamp",
]

if TYPE_CHECKING:
    from headingkit.recording.encoding import decode_message, encode_message, stamp
    from headingkit.recording.loghandler import RecordingLogHandler
    from headingkit.recording.mcapfile import McapContents, SalvageReport
    from headingkit.recording.reader import (
        CalibrationInfo,
        RecordedMessage,
        RecordingInfo,
        Table,
        TopicInfo,
        expand_paths,
        info,
        open_recording,
        read_calibrations,
        read_messages,
        read_tables,
        salvage,
    )
    from headingkit.recording.recorder import Recorder
    from headingkit.recording.repair import RepairResult, default_repair_path, repair
    from headingkit.recording.settings import RecordingSettings
    from headingkit.recording.sink import RecordSink
    from headingkit.recording.topics import CALIBRATION_EVENT_KINDS, TOPICS, Topic, get_topic, schema_bytes

__getattr__ = lazy_exports(
    __name__,
    {
        "decode_message": "encoding",
        "encode_message": "encoding",
        "stamp": "encoding",
        "RecordingLogHandler": "loghandler",
        "McapContents": "mcapfile",
        "SalvageReport": "mcapfile",
        "CalibrationInfo": "reader",
        "RecordedMessage": "reader",
        "RecordingInfo": "reader",
        "Table": "reader",
        "TopicInfo": "reader",
        "expand_paths": "reader",
        "info": "reader",
        "open_recording": "reader",
        "read_calibrations": "reader",
        "read_messages": "reader",
        "read_tables": "reader",
        "salvage": "reader",
        "Recorder": "recorder",
        "RepairResult": "repair",
        "default_repair_path": "repair",
        "repair": "repair",
        "RecordingSettings": "settings",
        "RecordSink": "sink",
        "CALIBRATION_EVENT_KINDS": "topics",
        "TOPICS": "topics",
        "Topic": "topics",
        "get_topic": "topics",
        "schema_bytes": "topics",
    },
)
