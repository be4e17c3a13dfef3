"""Topic registry: every schema is valid JSON Schema and the messages the pipeline writes validate against it."""

from __future__ import annotations

import json

import jsonschema
import numpy as np
import pytest
from jsonschema import Draft202012Validator

from headingkit.errors import RecordingError
from headingkit.recording import TOPICS, get_topic, schema_bytes, stamp
from headingkit.recording.messages import (
    calibration_event,
    can_frame,
    frame_transform,
    location_fix,
    log_level,
)
from headingkit.recording.synthetic import sample_messages
from headingkit.recording.topics import CALIBRATION_EVENT_KINDS

T_NS = 1_767_225_600_123_456_789

CONTRACT_TOPICS = {
    "/can/rx",
    "/imu/raw",
    "/mag/calibrated",
    "/heading",
    "/ekf/state",
    "/calibration/residual",
    "/calibration/events",
    "/tf",
    "/log",
    "/truth/pose",
    "/truth/sensor",
}


def _extra_samples() -> list[tuple[str, dict]]:
    calibration = {
        "model": "full",
        "soft_iron": [[1.0, 0.01, 0.0], [0.01, 0.98, 0.0], [0.0, 0.0, 1.02]],
        "hard_iron": [10.0, -4.0, 2.5],
        "rotation": [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]],
        "field_strength": 48.5,
        "residual_rms": 0.4,
        "coverage": 0.8,
        "expected_heading_error_deg": 0.7,
        "n_samples": 3000,
    }
    events = [
        ("/calibration/events", calibration_event(T_NS, kind, "drift", calibration=calibration, metrics={"z": 4.2}))
        for kind in CALIBRATION_EVENT_KINDS
    ]
    return [
        *events,
        ("/calibration/events", calibration_event(T_NS, "triggered", "residual_drift", detail="rms 2.1 µT")),
        ("/log", {"timestamp": stamp(T_NS), "level": log_level("warning"), "message": "mag disturbed", "name": "hk"}),
        ("/location", location_fix(T_NS, 52.1, 4.3, 12.0)),
        (
            "/gnss",
            {
                "timestamp": stamp(T_NS),
                "course_deg": 271.5,
                "speed_mps": 8.2,
                "latitude_deg": 52.1,
                "longitude_deg": 4.3,
                "course_sigma_deg": 0.8,
                "valid": True,
            },
        ),
        (
            "/truth/gnss",
            {
                "timestamp": stamp(T_NS),
                "latitude_deg": 52.1,
                "longitude_deg": 4.3,
                "course_deg": 271.0,
                "speed_mps": 8.1,
            },
        ),
        (
            "/truth/sensor",
            {"timestamp": stamp(T_NS), "gyro_bias": [0.0, 1e-4, 0.0], "hard_iron": [1, 2, 3], "mag_disturbed": False},
        ),
        ("/can/rx", can_frame(T_NS, 0x123, b"\x01\x02", is_remote_frame=True, is_fd=True)),
        ("/tf", frame_transform(T_NS, [1.0, 0.0, 0.0, 0.0])),
    ]


def test_contract_topics_are_all_registered() -> None:
    assert CONTRACT_TOPICS <= set(TOPICS)


@pytest.mark.parametrize("name", sorted(TOPICS))
def test_every_schema_is_valid_json_schema(name: str) -> None:
    topic = get_topic(name)
    Draft202012Validator.check_schema(topic.schema)
    if topic.layout is None:
        assert json.loads(schema_bytes(name)) == topic.schema
    else:
        assert schema_bytes(name) == topic.layout.definition.encode("utf-8")
    assert topic.schema.get("title") == topic.schema_name
    assert topic.schema["properties"]["timestamp"]["properties"].keys() == {"sec", "nsec"}


def test_foxglove_schemas_carry_their_well_known_names_and_fields() -> None:
    ft = get_topic("/tf").schema["properties"]
    assert get_topic("/tf").schema_name == "foxglove.FrameTransform"
    assert set(ft) == {"timestamp", "parent_frame_id", "child_frame_id", "translation", "rotation"}
    assert set(ft["rotation"]["properties"]) == {"x", "y", "z", "w"}
    log = get_topic("/log").schema["properties"]
    assert set(log) == {"timestamp", "level", "message", "name", "file", "line"}
    assert [c["const"] for c in log["level"]["oneOf"]] == [0, 1, 2, 3, 4, 5]
    fix = get_topic("/location").schema["properties"]
    assert {"latitude", "longitude", "altitude", "position_covariance", "position_covariance_type"} <= set(fix)


def test_pipeline_messages_validate_against_their_schemas() -> None:
    samples = [
        (topic, {"timestamp": stamp(t_ns), **msg}) for i in (0, 7, 999) for topic, t_ns, msg in sample_messages(i)
    ]
    samples += _extra_samples()
    seen = set()
    for topic, message in samples:
        # validate the JSON as written (tuples become lists etc.)
        jsonschema.validate(json.loads(json.dumps(message)), get_topic(topic).schema, cls=Draft202012Validator)
        seen.add(topic)
    assert seen == set(TOPICS)


def test_schemas_reject_wrong_messages() -> None:
    bad = [
        ("/heading", {"timestamp": stamp(T_NS), "heading_deg": "north"}),
        ("/calibration/events", {"timestamp": stamp(T_NS), "kind": "exploded", "reason": "x"}),
        ("/imu/raw", {"timestamp": stamp(T_NS), "acc": [1, 2], "gyr": [0, 0, 0], "mag": [0, 0, 0]}),
    ]
    for topic, message in bad:
        with pytest.raises(jsonschema.ValidationError):
            jsonschema.validate(message, get_topic(topic).schema, cls=Draft202012Validator)


def test_unknown_topic_names_the_known_ones() -> None:
    with pytest.raises(RecordingError, match="known topics: /can/rx"):
        get_topic("/headng")


def test_calibration_event_kind_is_checked() -> None:
    with pytest.raises(ValueError, match="must be one of triggered"):
        calibration_event(0, "exploded", "x")


@pytest.mark.parametrize(("level", "expected"), [("debug", 1), ("WARNING", 3), (4, 4), (30, 3), (50, 5)])
def test_log_levels_map_to_foxglove(level: int | str, expected: int) -> None:
    assert log_level(level) == expected


def _foxglove_readable(schema: dict, path: str = "") -> list[str]:
    """Problems Foxglove's JSON Schema reader would stop at (its rules, restated): every object lists its
    ``properties``; every field has one ``type`` (or a ``oneOf`` of numeric constants); array items are scalars or
    objects, never arrays; ``contentEncoding`` only on plain string fields, and only base64."""
    problems: list[str] = []
    if schema.get("type") != "object" or not isinstance(schema.get("properties"), dict):
        return [f"{path or '<root>'}: object without properties"]
    for name, field in schema["properties"].items():
        where = f"{path}.{name}" if path else name
        if "oneOf" in field:
            if not all(isinstance(alt.get("const"), int) for alt in field["oneOf"]):
                problems.append(f"{where}: oneOf must be numeric constants")
            continue
        kind = field.get("type")
        if kind in ("boolean", "number", "integer"):
            continue
        if kind == "string":
            if field.get("contentEncoding") not in (None, "base64"):
                problems.append(f"{where}: contentEncoding")
        elif kind == "object":
            problems += _foxglove_readable(field, where)
        elif kind == "array":
            items = field.get("items", {})
            if items.get("type") == "object":
                problems += _foxglove_readable(items, where)
            elif items.get("type") not in ("boolean", "number", "integer", "string") or "contentEncoding" in items:
                problems.append(f"{where}: array items of type {items.get('type')!r}")
        else:
            problems.append(f"{where}: unsupported type {kind!r}")
    return problems


@pytest.mark.parametrize("name", sorted(TOPICS))
def test_schemas_are_readable_by_foxglove(name: str) -> None:
    assert _foxglove_readable(get_topic(name).schema) == []


def test_calibration_matrices_are_row_major_nine_numbers() -> None:
    import numpy as np

    soft = np.arange(9.0).reshape(3, 3)
    event = calibration_event(T_NS, "candidate", "drift", calibration={"soft_iron": soft, "rotation": np.eye(3)})
    assert event["calibration"]["soft_iron"] == [0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0]
    assert np.array_equal(np.reshape(event["calibration"]["rotation"], (3, 3)), np.eye(3))
    jsonschema.validate(event, get_topic("/calibration/events").schema, cls=Draft202012Validator)
    with pytest.raises(ValueError, match="must be 3×3"):
        calibration_event(T_NS, "candidate", "x", calibration={"soft_iron": [[1.0, 0.0], [0.0, 1.0]]})


def _leaves(schema: dict, prefix: str = "") -> set[str]:
    """Dotted names of the leaf properties of a JSON Schema object (``timestamp`` counts as one leaf)."""
    out = set()
    for key, sub in schema.get("properties", {}).items():
        if key != "timestamp" and sub.get("type") == "object":
            out |= _leaves(sub, f"{prefix}{key}.")
        else:
            out.add(prefix + key)
    return out


@pytest.mark.parametrize("name", sorted(n for n, t in TOPICS.items() if t.layout is not None))
def test_binary_layout_and_json_schema_describe_the_same_message(name: str) -> None:
    """The binary layout is the wire form of the JSON Schema's message: same fields, and its dict form validates."""
    topic = get_topic(name)
    layout = topic.layout
    fields = {n.removesuffix(".sec").removesuffix(".nanosec") for n in layout.field_names}
    assert fields == _leaves(topic.schema)
    rows = layout.encode(np.array([T_NS]), {})
    message = layout.to_dict(rows[0])
    Draft202012Validator(topic.schema).validate(message)  # NaN (a float left out) is a JSON Schema "number"
    assert message["timestamp"] == stamp(T_NS)
