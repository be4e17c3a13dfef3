"""What a message of a topic is as bytes — the same in an MCAP file and on the live stream.

The recorder (:class:`~headingkit.recording.Recorder`) and the live stream
(:class:`~headingkit.recording.live.LiveStream`) both encode through these functions, so a message has one byte
form wherever it goes: the topic's fixed binary layout (CDR) when it has one, else JSON
(:mod:`headingkit.recording.encoding`). Schemas and encodings come from the :class:`~headingkit.recording.topics.Topic`
(``schema_encoding``, ``message_encoding``, :func:`~headingkit.recording.topics.schema_bytes`).
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np
from numpy.typing import ArrayLike

from headingkit.errors import RecordingError
from headingkit.recording.cdr import Layout
from headingkit.recording.encoding import encode_message
from headingkit.recording.topics import get_topic

__all__ = ["as_ns_array", "binary_layout", "encode_one", "encode_rows"]


def encode_one(topic: str, t_ns: int, message: Mapping[str, Any]) -> bytes:
    """One message's bytes: the topic's binary layout when it has one, else JSON (``timestamp`` added when
    missing).

    Raises:
        RecordingError: unknown topic, or a message the topic's encoding cannot represent.
    """
    layout = get_topic(topic).layout
    if layout is None:
        return encode_message(t_ns, message, topic)
    if not isinstance(message, Mapping):
        raise RecordingError(f"{topic}: a message must be a mapping, not {type(message).__name__}")
    return layout.from_dict(t_ns, message).tobytes()


def encode_rows(topic: str, times: np.ndarray, columns: Mapping[str, ArrayLike]) -> np.ndarray:
    """The messages of a block on a binary topic as an (N, size) uint8 array, one row per entry of ``times``
    ((N,) int64 ns, see :func:`as_ns_array`), from field columns (see :meth:`~headingkit.recording.cdr.Layout.encode`).

    Raises:
        RecordingError: not a binary topic, an unknown field or a bad shape.
    """
    return binary_layout(topic).encode(times, columns).view(np.uint8).reshape(times.size, -1)


def binary_layout(topic: str) -> Layout:
    """The fixed binary layout of ``topic``; :class:`RecordingError` for a JSON topic."""
    layout = get_topic(topic).layout
    if layout is None:
        raise RecordingError(f"{topic} is a JSON topic; write its messages one by one with Recorder.write")
    return layout


def as_ns_array(t_ns: ArrayLike, topic: str) -> np.ndarray:
    """Log times as a 1-D int64 array of ns ≥ 0; :class:`RecordingError` naming ``topic`` otherwise."""
    times = np.asarray(t_ns)
    if times.ndim != 1 or not (times.size == 0 or np.issubdtype(times.dtype, np.integer)):
        raise RecordingError(f"{topic}: t_ns must be a 1-D array of integer nanoseconds")
    times = times.astype(np.int64, copy=False)
    if times.size and int(times.min()) < 0:
        raise RecordingError(f"{topic}: MCAP log times must be ≥ 0 (got {int(times.min())})")
    return times
