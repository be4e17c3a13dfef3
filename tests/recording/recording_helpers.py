"""Helpers shared by the recording tests."""

from __future__ import annotations

import math
from typing import Any

from headingkit.recording import get_topic, stamp

Expected = list[tuple[str, int, dict[str, Any]]]


class AnyNaN:
    """Equal to every NaN float (NaN never equals itself, but a NaN field read back is the value written)."""

    def __eq__(self, other: object) -> bool:
        return isinstance(other, float) and math.isnan(other)

    def __hash__(self) -> int:
        return 0

    def __repr__(self) -> str:
        return "nan"


def nan_equal(value: Any) -> Any:
    """``value`` with every NaN float replaced by :class:`AnyNaN`, for ``==`` against a decoded message."""
    if isinstance(value, float) and math.isnan(value):
        return AnyNaN()
    if isinstance(value, dict):
        return {k: nan_equal(v) for k, v in value.items()}
    if isinstance(value, tuple) and hasattr(value, "_fields"):  # a NamedTuple such as RecordedMessage
        return type(value)(*(nan_equal(v) for v in value))
    if isinstance(value, list | tuple):
        return type(value)(nan_equal(v) for v in value)
    return value


def with_timestamp(topic: str, t_ns: int, message: dict[str, Any]) -> dict[str, Any]:
    """What a message on ``topic`` reads back as.

    JSON topics: the message itself, with the ``timestamp`` the recorder adds when the caller left it out. Binary
    (per-sample) topics: every field of the layout — floats left out read as NaN, flags as False, ``channel`` of a
    CAN frame is not stored.
    """
    layout = get_topic(topic).layout
    if layout is not None:
        return nan_equal(layout.to_dict(layout.from_dict(t_ns, message)[0]))
    return message if "timestamp" in message else {"timestamp": stamp(t_ns), **message}
