"""Raw CAN frames ↔ ``/can/rx`` records (the ``headingkit.CanFrame`` schema of :mod:`headingkit.recording.topics`).

``frame_to_record`` gives the message dict and its log time ``t_ns``; ``frame_from_record`` rebuilds the
``can.Message`` so an MCAP recording can be replayed through :func:`headingkit.canbus.open_replay` (``frames=``)
and decode to exactly the same samples as the live run. ``frames_to_columns`` / ``frames_from_rows`` do the same
for a whole block of frames in the binary layout the recorder writes (``Recorder.write_block``, ``read_tables``).
"""

from __future__ import annotations

import base64
from collections.abc import Iterable, Iterator, Sequence
from typing import Any

import can
import numpy as np

CAN_DATA_BYTES = 64
"""Payload bytes of a recorded frame (CAN FD's maximum; shorter payloads are zero-padded, ``dlc`` says how many)."""


def frame_to_record(msg: can.Message) -> tuple[int, dict[str, Any]]:
    """``(t_ns, record)`` of one frame (timestamp rounded to integer nanoseconds)."""
    record: dict[str, Any] = {
        "id": int(msg.arbitration_id),
        "is_extended_id": bool(msg.is_extended_id),
        "dlc": int(msg.dlc),
        "data": base64.b64encode(bytes(msg.data)).decode("ascii"),
        "is_error_frame": bool(msg.is_error_frame),
        "is_remote_frame": bool(msg.is_remote_frame),
        "is_fd": bool(msg.is_fd),
    }
    return round(float(msg.timestamp) * 1e9), record


def frame_from_record(t_ns: int, record: dict[str, Any]) -> can.Message:
    """The ``can.Message`` of a ``/can/rx`` record logged at ``t_ns``."""
    data = base64.b64decode(record.get("data", ""))
    return can.Message(
        timestamp=t_ns / 1e9,
        arbitration_id=int(record["id"]),
        is_extended_id=bool(record["is_extended_id"]),
        is_error_frame=bool(record.get("is_error_frame", False)),
        is_remote_frame=bool(record.get("is_remote_frame", False)),
        is_fd=bool(record.get("is_fd", False)),
        dlc=int(record.get("dlc", len(data))),
        data=data,
        channel=record.get("channel"),
        check=False,
    )


def frames_from_records(records: Iterable[tuple[int, dict[str, Any]]]) -> Iterator[can.Message]:
    """Frames of ``(t_ns, record)`` pairs, e.g. from ``read_messages(paths, topics=["/can/rx"])``."""
    for t_ns, record in records:
        yield frame_from_record(t_ns, record)


def frames_to_columns(frames: Sequence[can.Message]) -> tuple[np.ndarray, dict[str, np.ndarray]]:
    """``(t_ns (N,) int64, columns)`` of a block of frames for ``Recorder.write_block("/can/rx", ...)``.

    Raises:
        ValueError: a payload longer than 64 bytes (no CAN frame has one).
    """
    n = len(frames)
    t_ns = np.rint(np.fromiter((float(m.timestamp) for m in frames), np.float64, n) * 1e9).astype(np.int64)
    payloads = [bytes(m.data) for m in frames]
    if any(len(p) > CAN_DATA_BYTES for p in payloads):
        raise ValueError(f"a CAN frame carries more than {CAN_DATA_BYTES} data bytes")
    data = np.frombuffer(b"".join(p.ljust(CAN_DATA_BYTES, b"\0") for p in payloads), dtype=np.uint8)
    columns = {
        "id": np.fromiter((m.arbitration_id for m in frames), np.uint32, n),
        "is_extended_id": np.fromiter((m.is_extended_id for m in frames), bool, n),
        "is_error_frame": np.fromiter((m.is_error_frame for m in frames), bool, n),
        "is_remote_frame": np.fromiter((m.is_remote_frame for m in frames), bool, n),
        "is_fd": np.fromiter((m.is_fd for m in frames), bool, n),
        "dlc": np.fromiter((m.dlc for m in frames), np.uint8, n),
        "data": data.reshape(n, CAN_DATA_BYTES),
    }
    return np.maximum(t_ns, 0), columns


def frames_from_rows(t_ns: np.ndarray, rows: np.ndarray) -> Iterator[can.Message]:
    """The frames of binary ``/can/rx`` rows (a ``read_tables`` table's ``t_ns`` and ``rows``)."""
    ids = rows["id"].tolist()
    ext = rows["is_extended_id"].astype(bool).tolist()
    err = rows["is_error_frame"].astype(bool).tolist()
    rtr = rows["is_remote_frame"].astype(bool).tolist()
    fd = rows["is_fd"].astype(bool).tolist()
    dlc = rows["dlc"].tolist()
    data = rows["data"]
    for i, t in enumerate(t_ns.tolist()):
        n = min(dlc[i], CAN_DATA_BYTES)
        yield can.Message(
            timestamp=t / 1e9,
            arbitration_id=ids[i],
            is_extended_id=ext[i],
            is_error_frame=err[i],
            is_remote_frame=rtr[i],
            is_fd=fd[i],
            dlc=dlc[i],
            data=data[i, :n].tobytes(),
            check=False,
        )
