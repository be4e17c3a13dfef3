"""Topic names and their JSON Schemas — the single source of truth for what a recording contains.

Every message is a JSON object with a ``timestamp`` ``{sec, nsec}`` (the :class:`~headingkit.recording.Recorder`
fills it in from the MCAP log time when the caller leaves it out). Foxglove's well-known schemas are used where one
fits (``foxglove.FrameTransform`` on ``/tf``, ``foxglove.Log`` on ``/log``, ``foxglove.LocationFix`` on
``/location``; vendored under ``schemas/foxglove/``, MIT licence, see the LICENSE file there); everything else has a
``headingkit.*`` schema defined here.

Vectors are JSON arrays ``[x, y, z]``, quaternions ``[w, x, y, z]`` (``q_nb``, body FRD → world NED), 3×3
matrices 9 numbers in row-major order (Foxglove's JSON Schema support has no nested arrays; every object field
also declares ``properties`` and a single ``type`` for the same reason). Units are canonical (s, rad, rad/s, m/s²,
µT) unless the field name carries a suffix.

Encodings: the per-sample topics (``/can/rx``, ``/imu/raw``, ``/mag/calibrated``, ``/heading``, ``/ekf/state``,
``/tf``, ``/gnss``, ``/truth/*``) are recorded in a fixed binary layout (``ros2msg`` schema + CDR,
:mod:`headingkit.recording.cdr`, read natively by Foxglove) — written and read in whole blocks with numpy. Their
JSON Schema below describes the dict form readers return; a float that is not available is NaN there. The other
topics are JSON; JSON has no NaN, so a non-finite float is written as ``null`` (readers must expect ``None``
there).
"""

from __future__ import annotations

import base64
import json
from collections.abc import Mapping
from dataclasses import dataclass
from functools import cache
from importlib import resources
from typing import Any

import numpy as np
from mcap.well_known import MessageEncoding, SchemaEncoding

from headingkit.errors import RecordingError
from headingkit.recal.events import EventKind
from headingkit.recording.cdr import Field, Layout, Struct, time_field

__all__ = [
    "CALIBRATION_EVENT_KINDS",
    "TOPICS",
    "Topic",
    "get_topic",
    "layout_for_schema",
    "schema_bytes",
    "session_topics",
]

JSON_SCHEMA_DIALECT = "https://json-schema.org/draft/2020-12/schema"

#: Values of ``kind`` on ``/calibration/events``: those of :class:`headingkit.recal.events.EventKind`.
CALIBRATION_EVENT_KINDS: tuple[str, ...] = tuple(kind.value for kind in EventKind)


@dataclass(frozen=True, slots=True)
class Topic:
    """One recorded topic: its name, MCAP schema name, JSON Schema, description and binary layout.

    ``schema`` is the JSON Schema of the message's dict form — what readers return for every topic. Topics with a
    ``layout`` (the per-sample ones) are recorded in that fixed binary layout (``ros2msg`` + CDR, see
    :mod:`headingkit.recording.cdr`) under the layout's type name; the others as JSON under ``schema_name``.
    """

    name: str
    schema_name: str
    schema: dict[str, Any]
    description: str
    layout: Layout | None = None

    @property
    def binary(self) -> bool:
        """Recorded as CDR (True) or JSON (False)."""
        return self.layout is not None

    @property
    def mcap_schema_name(self) -> str:
        """The name of the MCAP Schema record: the ROS 2 type for binary topics, else ``schema_name``."""
        return self.layout.type_name if self.layout is not None else self.schema_name

    @property
    def schema_encoding(self) -> str:
        """The schema's encoding, in the file and on the live stream: ``ros2msg`` (binary) or ``jsonschema``."""
        return SchemaEncoding.ROS2 if self.binary else SchemaEncoding.JSONSchema

    @property
    def message_encoding(self) -> str:
        """The messages' encoding, in the file and on the live stream: ``cdr`` (binary) or ``json``."""
        return MessageEncoding.CDR if self.binary else MessageEncoding.JSON


# ------------------------------------------------------------------------------------------------ building blocks
def _time(description: str) -> dict[str, Any]:
    return {
        "type": "object",
        "title": "time",
        "description": description,
        "properties": {
            "sec": {"type": "integer", "minimum": 0},
            "nsec": {"type": "integer", "minimum": 0, "maximum": 999_999_999},
        },
        "required": ["sec", "nsec"],
    }


def _num(description: str) -> dict[str, Any]:
    return {"type": "number", "description": description}


def _vec(n: int, description: str) -> dict[str, Any]:
    return {"type": "array", "items": {"type": "number"}, "minItems": n, "maxItems": n, "description": description}


def _matrix3(description: str) -> dict[str, Any]:
    # Row-major 9 numbers, not a list of rows: Foxglove's JSON Schema reader has no arrays of arrays.
    return _vec(9, f"{description}, row-major [m00, m01, m02, m10, …, m22]")


def _object(
    name: str, description: str, properties: dict[str, Any], required: list[str], *, open_: bool = False
) -> dict[str, Any]:
    schema: dict[str, Any] = {
        "$schema": JSON_SCHEMA_DIALECT,
        "title": name,
        "description": description,
        "type": "object",
        "properties": {"timestamp": _time("Time of the sample (same instant as the MCAP log time)"), **properties},
        "required": ["timestamp", *required],
    }
    if not open_:
        schema["additionalProperties"] = False
    return schema


_CALIBRATION_PARAMETERS: dict[str, Any] = {
    "type": "object",
    "description": "Calibration parameters: calibrated = rotation @ soft_iron @ (raw - hard_iron)",
    "properties": {
        "model": {"type": "string", "description": "Calibration model name"},
        "soft_iron": _matrix3("Soft-iron correction matrix (3×3, unitless)"),
        "hard_iron": _vec(3, "Hard-iron offset, sensor field unit (µT)"),
        "rotation": _matrix3("Alignment rotation (3×3), identity when not estimated"),
        "field_strength": _num("Calibrated field strength H, µT"),
        "residual_rms": _num("RMS residual of the fit, µT"),
        "coverage": _num("Orientation coverage of the fit data, 0..1"),
        "expected_heading_error_deg": _num("Expected heading error from the fit, deg"),
        "n_samples": {"type": "integer", "minimum": 0, "description": "Samples used by the fit"},
    },
}

_SCHEMAS: dict[str, dict[str, Any]] = {
    "headingkit.CanFrame": _object(
        "headingkit.CanFrame",
        "One raw CAN frame as received",
        {
            "id": {"type": "integer", "minimum": 0, "description": "Arbitration id (11 or 29 bit)"},
            "is_extended_id": {"type": "boolean", "description": "True for a 29-bit identifier"},
            "dlc": {"type": "integer", "minimum": 0, "maximum": 64, "description": "Data length (bytes)"},
            "data": {"type": "string", "contentEncoding": "base64", "description": "Payload, base64"},
            "is_error_frame": {"type": "boolean", "description": "True for an error frame"},
            "is_remote_frame": {"type": "boolean", "description": "True for a remote transmission request"},
            "is_fd": {"type": "boolean", "description": "True for a CAN FD frame"},
        },
        ["id", "is_extended_id", "dlc", "data", "is_error_frame"],
    ),
    "headingkit.ImuSample": _object(
        "headingkit.ImuSample",
        "Decoded IMU + magnetometer sample in the sensor frame (before the mounting rotation)",
        {
            "acc": _vec(3, "Specific force, m/s² (level at rest ≈ [0, 0, -9.81] in FRD)"),
            "gyr": _vec(3, "Angular rate, rad/s"),
            "mag": _vec(3, "Raw magnetic field, µT"),
            "speed_mps": _num("Forward wheel speed, m/s (NaN when the vehicle has no speed source)"),
            "temperature": _num("Sensor temperature, °C (NaN when not measured)"),
        },
        ["acc", "gyr", "mag"],
    ),
    "headingkit.CalibratedMag": _object(
        "headingkit.CalibratedMag",
        "Calibrated magnetic field in the body frame",
        {
            "mag": _vec(3, "Calibrated field, body FRD, µT"),
            "norm": _num("|mag|, µT"),
        },
        ["mag", "norm"],
    ),
    "headingkit.Heading": _object(
        "headingkit.Heading",
        "Heading and attitude estimate",
        {
            "heading_deg": _num("Magnetic heading, clockwise from magnetic north, [0, 360) deg"),
            "true_heading_deg": _num("True heading (magnetic + declination), [0, 360) deg"),
            "heading_sigma_deg": _num("1-σ heading uncertainty, deg"),
            "roll_deg": _num("Roll, deg"),
            "pitch_deg": _num("Pitch, deg"),
            "flags": {
                "type": "object",
                "description": "Per-sample flags",
                "properties": {
                    "mag_rejected": {"type": "boolean", "description": "Magnetometer update rejected (disturbed)"},
                    "acc_rejected": {"type": "boolean", "description": "Accelerometer update rejected"},
                    "at_rest": {"type": "boolean", "description": "Vehicle detected at rest"},
                },
                "additionalProperties": {"type": "boolean"},
            },
        },
        ["heading_deg", "true_heading_deg", "heading_sigma_deg", "roll_deg", "pitch_deg", "flags"],
    ),
    "headingkit.EkfState": _object(
        "headingkit.EkfState",
        "Heading EKF state",
        {
            "quat": _vec(4, "Attitude q_nb [w, x, y, z], body FRD → NED"),
            "gyro_bias": _vec(3, "Gyroscope bias, rad/s"),
            "covariance_diag": _vec(6, "Diagonal of P: attitude N, E, D (rad²), gyro bias x, y, z ((rad/s)²)"),
            "innovations": {
                "type": "object",
                "description": "Innovations of the updates at this sample (NaN: no update)",
                "properties": {
                    "acc": _vec(2, "Inclination innovation [δθ_N, δθ_E], rad"),
                    "mag_heading": _num("Magnetic heading innovation, rad"),
                },
            },
        },
        ["quat", "gyro_bias", "covariance_diag"],
    ),
    "headingkit.CalibrationResidual": _object(
        "headingkit.CalibrationResidual",
        "Residual sphere-deviation statistics used by the recalibration monitor",
        {
            "field_strength": _num("Expected field strength H, µT"),
            "mean_norm": _num("Mean |calibrated field| over the window, µT"),
            "std_norm": _num("Standard deviation of |calibrated field| over the window, µT"),
            "rms_residual": _num("RMS of (|field| − H) over the window, µT"),
            "relative_rms": _num("rms_residual / H"),
            "n_samples": {"type": "integer", "minimum": 0, "description": "Samples in the window"},
            "window_s": _num("Window length, s"),
            "coverage": _num("Orientation coverage of the window, 0..1"),
            "drift_detected": {"type": "boolean", "description": "Drift detector decision"},
        },
        [],
        open_=True,
    ),
    "headingkit.CalibrationEvent": _object(
        "headingkit.CalibrationEvent",
        "A calibration change: trigger, candidate, accepted/rejected with reason, rollback",
        {
            "kind": {"type": "string", "enum": list(CALIBRATION_EVENT_KINDS), "description": "Event kind"},
            "reason": {"type": "string", "description": "Machine-readable reason (why triggered/rejected/...)"},
            "detail": {"type": "string", "description": "Human-readable explanation"},
            "calibration_id": {"type": "string", "description": "Identifier of the calibration concerned"},
            "calibration": _CALIBRATION_PARAMETERS,
            "previous": _CALIBRATION_PARAMETERS,
            "metrics": {
                "type": "object",
                "description": "Numbers behind the decision",
                "properties": {},
                "additionalProperties": {"type": "number"},
            },
        },
        ["kind", "reason"],
    ),
    "headingkit.TruthPose": _object(
        "headingkit.TruthPose",
        "Simulator ground truth: attitude and motion",
        {
            "quat": _vec(4, "True attitude q_nb [w, x, y, z]"),
            "heading_deg": _num("True magnetic heading, deg"),
            "true_heading_deg": _num("True geographic heading, deg"),
            "roll_deg": _num("Roll, deg"),
            "pitch_deg": _num("Pitch, deg"),
            "speed_mps": _num("Speed, m/s"),
        },
        ["quat", "heading_deg", "true_heading_deg", "roll_deg", "pitch_deg"],
        open_=True,
    ),
    "headingkit.Gnss": _object(
        "headingkit.Gnss",
        "A GNSS fix: course and speed over ground as received, the newest position, and whether the course is a "
        "heading reference",
        {
            "course_deg": _num("Course over ground, clockwise from true north, [0, 360) deg (NaN: not available)"),
            "speed_mps": _num("Speed over ground, m/s (NaN: not available)"),
            "latitude_deg": _num("Latitude of the newest position, WGS 84 deg (NaN: none)"),
            "longitude_deg": _num("Longitude of the newest position, WGS 84 deg (NaN: none)"),
            "course_sigma_deg": _num("1-σ of the course as a true-heading measurement, deg (inf: not usable)"),
            "valid": {
                "type": "boolean",
                "description": "Fix quality: the course is a heading reference (speed, yaw rate, steady course)",
            },
        },
        ["course_deg", "speed_mps", "course_sigma_deg", "valid"],
    ),
    "headingkit.TruthGnss": _object(
        "headingkit.TruthGnss",
        "Simulator ground truth at each GNSS fix",
        {
            "latitude_deg": _num("True latitude, deg"),
            "longitude_deg": _num("True longitude, deg"),
            "course_deg": _num("True course over ground (direction of the velocity), deg"),
            "speed_mps": _num("True speed over ground, m/s"),
        },
        ["latitude_deg", "longitude_deg", "course_deg", "speed_mps"],
        open_=True,
    ),
    "headingkit.TruthSensor": _object(
        "headingkit.TruthSensor",
        "Simulator ground truth: sensor errors",
        {
            "gyro_bias": _vec(3, "True gyroscope bias, rad/s"),
            "hard_iron": _vec(3, "True hard-iron offset, µT"),
            "mag_disturbed": {"type": "boolean", "description": "External magnetic disturbance active"},
        },
        ["gyro_bias", "hard_iron", "mag_disturbed"],
        open_=True,
    ),
}


@cache
def _foxglove_schema(name: str) -> dict[str, Any]:
    text = resources.files("headingkit.recording").joinpath("schemas", "foxglove", f"{name}.json").read_text("utf-8")
    return json.loads(text)


# ------------------------------------------------------------------------------------------- binary layouts
def _f64(name: str, count: int = 0, comment: str = "") -> Field:
    return Field(name, "float64", count, comment=comment)


def _bool(name: str, comment: str = "") -> Field:
    return Field(name, "bool", comment=comment)


CAN_DATA_BYTES = 64
"""Bytes of ``data`` in a binary ``/can/rx`` message (CAN FD's maximum; ``dlc`` says how many are used)."""


class CanFrameLayout(Layout):
    """``/can/rx`` in binary: ``data`` is a zero-padded ``uint8[64]``; the dict form keeps JSON's base64 string."""

    def from_dict(self, t_ns: int, message: Mapping[str, Any]) -> np.ndarray:
        msg = {k: v for k, v in message.items() if k != "channel"}  # the bus name is not stored per frame
        payload = base64.b64decode(msg.pop("data", ""))
        if len(payload) > CAN_DATA_BYTES:
            raise RecordingError(f"/can/rx: {len(payload)} data bytes, at most {CAN_DATA_BYTES}")
        row = super().from_dict(t_ns, msg)
        row["data"][0, : len(payload)] = np.frombuffer(payload, dtype=np.uint8)
        return row

    def to_dict(self, row: np.void) -> dict[str, Any]:
        out = super().to_dict(row)
        n = min(int(row["dlc"]), CAN_DATA_BYTES)
        out["data"] = base64.b64encode(row["data"][:n].tobytes()).decode("ascii")
        return out


_LAYOUTS: dict[str, Layout] = {
    "/can/rx": CanFrameLayout(
        "headingkit/msg/CanFrame",
        (
            time_field(comment="reception time"),
            Field("id", "uint32", comment="arbitration id (11 or 29 bit)"),
            _bool("is_extended_id"),
            _bool("is_error_frame"),
            _bool("is_remote_frame"),
            _bool("is_fd"),
            Field("dlc", "uint8", comment="data length, bytes"),
            Field("data", "uint8", CAN_DATA_BYTES, comment="payload, zero-padded to 64 bytes"),
        ),
    ),
    "/imu/raw": Layout(
        "headingkit/msg/ImuSample",
        (
            time_field(),
            _f64("acc", 3, "specific force, sensor frame, m/s^2"),
            _f64("gyr", 3, "angular rate, sensor frame, rad/s"),
            _f64("mag", 3, "raw magnetic field, sensor frame, uT"),
            _f64("speed_mps", comment="forward wheel speed, m/s (NaN: no speed source)"),
            _f64("temperature", comment="sensor temperature, degC (NaN: not measured)"),
        ),
    ),
    "/mag/calibrated": Layout(
        "headingkit/msg/CalibratedMag",
        (time_field(), _f64("mag", 3, "calibrated field, body FRD, uT"), _f64("norm", comment="|mag|, uT")),
    ),
    "/heading": Layout(
        "headingkit/msg/Heading",
        (
            time_field(),
            _f64("heading_deg", comment="magnetic heading, clockwise from magnetic north, [0, 360)"),
            _f64("true_heading_deg", comment="true heading (magnetic + declination), [0, 360)"),
            _f64("heading_sigma_deg", comment="1-sigma heading uncertainty"),
            _f64("roll_deg"),
            _f64("pitch_deg"),
            Struct(
                "flags",
                "headingkit/msg/HeadingFlags",
                (_bool("mag_rejected"), _bool("acc_rejected"), _bool("at_rest")),
            ),
        ),
    ),
    "/ekf/state": Layout(
        "headingkit/msg/EkfState",
        (
            time_field(),
            _f64("quat", 4, "attitude q_nb [w, x, y, z], body FRD -> NED"),
            _f64("gyro_bias", 3, "gyroscope bias, rad/s"),
            _f64("covariance_diag", 6, "diagonal of P: attitude N, E, D (rad^2), gyro bias x, y, z ((rad/s)^2)"),
            Struct(
                "innovations",
                "headingkit/msg/EkfInnovations",
                (_f64("acc", 2, "inclination innovation N, E, rad"), _f64("mag_heading", comment="rad")),
            ),
        ),
    ),
    "/tf": Layout(
        "foxglove_msgs/msg/FrameTransform",
        (
            time_field(),
            Field("parent_frame_id", "string", const="world"),
            Field("child_frame_id", "string", const="base_link"),
            Struct("translation", "geometry_msgs/msg/Vector3", (_f64("x"), _f64("y"), _f64("z"))),
            Struct("rotation", "geometry_msgs/msg/Quaternion", (_f64("x"), _f64("y"), _f64("z"), _f64("w"))),
        ),
    ),
    "/truth/pose": Layout(
        "headingkit/msg/TruthPose",
        (
            time_field(),
            _f64("quat", 4, "true attitude q_nb [w, x, y, z]"),
            _f64("heading_deg", comment="true magnetic heading"),
            _f64("true_heading_deg", comment="true geographic heading"),
            _f64("roll_deg"),
            _f64("pitch_deg"),
            _f64("speed_mps"),
        ),
    ),
    "/gnss": Layout(
        "headingkit/msg/Gnss",
        (
            time_field(comment="fix time"),
            _f64("course_deg", comment="course over ground, clockwise from true north, [0, 360) (NaN: n/a)"),
            _f64("speed_mps", comment="speed over ground, m/s (NaN: n/a)"),
            _f64("latitude_deg", comment="newest position, WGS 84 (NaN: none)"),
            _f64("longitude_deg", comment="newest position, WGS 84 (NaN: none)"),
            _f64("course_sigma_deg", comment="1-sigma of the course as a true-heading measurement (inf: not usable)"),
            _bool("valid", "fix quality: the course is a heading reference"),
        ),
    ),
    "/truth/gnss": Layout(
        "headingkit/msg/TruthGnss",
        (
            time_field(),
            _f64("latitude_deg"),
            _f64("longitude_deg"),
            _f64("course_deg", comment="true course over ground"),
            _f64("speed_mps", comment="true speed over ground"),
        ),
    ),
    "/truth/sensor": Layout(
        "headingkit/msg/TruthSensor",
        (
            time_field(),
            _f64("gyro_bias", 3, "true gyroscope bias, rad/s"),
            _f64("hard_iron", 3, "true hard-iron offset, uT"),
            _bool("mag_disturbed", "external magnetic disturbance active"),
        ),
    ),
}


def _topic(name: str, schema_name: str, description: str) -> Topic:
    if schema_name.startswith("foxglove."):
        schema = _foxglove_schema(schema_name.removeprefix("foxglove."))
    else:
        schema = _SCHEMAS[schema_name]
    return Topic(name, schema_name, schema, description, _LAYOUTS.get(name))


#: Every topic a headingkit recording may contain, by name.
TOPICS: dict[str, Topic] = {
    t.name: t
    for t in (
        _topic("/can/rx", "headingkit.CanFrame", "every raw CAN frame"),
        _topic("/imu/raw", "headingkit.ImuSample", "decoded IMU samples (acc m/s², gyr rad/s, mag µT)"),
        _topic("/mag/calibrated", "headingkit.CalibratedMag", "calibrated field vector and its norm"),
        _topic("/heading", "headingkit.Heading", "heading, uncertainty, roll, pitch, flags"),
        _topic("/ekf/state", "headingkit.EkfState", "quaternion, gyro bias, covariance diagonal, innovations"),
        _topic("/calibration/residual", "headingkit.CalibrationResidual", "residual statistics of the monitor"),
        _topic("/calibration/events", "headingkit.CalibrationEvent", "every calibration change"),
        _topic("/tf", "foxglove.FrameTransform", "attitude for Foxglove's 3-D panel (world ENU → base_link FLU)"),
        _topic("/log", "foxglove.Log", "warnings and errors the program reports"),
        _topic("/location", "foxglove.LocationFix", "position used for declination (configured or GNSS)"),
        _topic("/gnss", "headingkit.Gnss", "GNSS course, speed, position and fix quality, per fix"),
        _topic("/truth/pose", "headingkit.TruthPose", "simulator ground truth attitude"),
        _topic("/truth/sensor", "headingkit.TruthSensor", "simulator ground truth sensor errors"),
        _topic("/truth/gnss", "headingkit.TruthGnss", "simulator ground truth at each GNSS fix"),
    )
}


RAW_TOPICS: tuple[str, ...] = ("/can/rx", "/imu/raw")
"""What the bus delivered: the frames and the samples decoded from them."""

TRUTH_TOPICS: tuple[str, ...] = ("/truth/pose", "/truth/sensor")
"""The simulator's ground truth (simulated runs only)."""

DERIVED_TOPICS: tuple[str, ...] = (
    "/mag/calibrated", "/heading", "/ekf/state", "/tf", "/calibration/residual", "/calibration/events", "/log",
)  # fmt: skip
"""What the pipeline writes (``/calibration/events`` and ``/log`` may stay empty, but are always listed)."""


def session_topics(*, truth: bool = False, raw: bool = True, gnss: bool = False) -> tuple[str, ...]:
    """The topics of one run, in the order a recording registers them (raw data first; this is also the order of
    messages with equal log times): ``truth`` adds the simulator's, ``gnss`` the receiver's fixes (and their truth),
    ``raw=False`` leaves out ``/can/rx`` and ``/imu/raw``."""
    raw_topics = (*(RAW_TOPICS if raw else ()), *(("/gnss",) if gnss else ()))
    truth_topics = (*TRUTH_TOPICS, *(("/truth/gnss",) if gnss else ())) if truth else ()
    return (*raw_topics, *truth_topics, *DERIVED_TOPICS)


def get_topic(name: str) -> Topic:
    """The :class:`Topic` called ``name``; :class:`RecordingError` naming the known topics otherwise."""
    try:
        return TOPICS[name]
    except KeyError:
        known = ", ".join(TOPICS)
        raise RecordingError(f"unknown topic {name!r}; known topics: {known}") from None


@cache
def schema_bytes(name: str) -> bytes:
    """What goes into topic ``name``'s MCAP Schema record: the ``ros2msg`` definition of a binary topic, else its
    JSON Schema as compact UTF-8."""
    topic = get_topic(name)
    if topic.layout is not None:
        return topic.layout.definition.encode("utf-8")
    return json.dumps(topic.schema, separators=(",", ":"), ensure_ascii=False).encode("utf-8")


def layout_for_schema(schema_name: str) -> Layout | None:
    """The binary layout whose type is ``schema_name`` (None when headingkit has none by that name)."""
    for layout in _LAYOUTS.values():
        if layout.type_name == schema_name:
            return layout
    return None
