"""Builders for the messages whose layout is fixed by a foreign convention (CAN frames, Foxglove types).

The pipeline fills the ``headingkit.*`` messages itself (plain dicts with the fields of
:mod:`headingkit.recording.topics`); these helpers cover the cases where a field name, an enum value or a frame
conversion is easy to get wrong.
"""

from __future__ import annotations

import base64
from collections.abc import Mapping, Sequence
from dataclasses import asdict, is_dataclass
from typing import Any

import numpy as np

from headingkit.recording.encoding import stamp
from headingkit.recording.topics import CALIBRATION_EVENT_KINDS

__all__ = [
    "LOG_LEVELS",
    "calibration_event",
    "calibration_parameters",
    "can_frame",
    "frame_transform",
    "location_fix",
    "log_level",
    "log_message",
]

#: foxglove.LogLevel values by name (plus Python logging aliases).
LOG_LEVELS: dict[str, int] = {
    "unknown": 0,
    "debug": 1,
    "info": 2,
    "warning": 3,
    "warn": 3,
    "error": 4,
    "fatal": 5,
    "critical": 5,
}


def log_level(level: int | str) -> int:
    """foxglove.LogLevel (0..5) of a level name, a foxglove level or a Python ``logging`` level (10..50)."""
    if isinstance(level, str):
        try:
            return LOG_LEVELS[level.lower()]
        except KeyError:
            raise ValueError(f"unknown log level {level!r}; use one of {', '.join(LOG_LEVELS)}") from None
    if 0 <= level <= 5:
        return int(level)
    # logging.DEBUG=10 … CRITICAL=50
    return max(0, min(5, int(level) // 10))


def log_message(level: int | str, text: str, t_ns: int, *, name: str = "headingkit") -> dict[str, Any]:
    """A ``/log`` message (foxglove.Log): ``level`` a name, a foxglove level 0..5 or a Python logging level."""
    return {"timestamp": stamp(t_ns), "level": log_level(level), "message": str(text), "name": name}


def can_frame(
    t_ns: int,
    arbitration_id: int,
    data: bytes | bytearray | Sequence[int],
    *,
    is_extended_id: bool = False,
    is_error_frame: bool = False,
    is_remote_frame: bool = False,
    is_fd: bool = False,
    dlc: int | None = None,
) -> dict[str, Any]:
    """A ``/can/rx`` message (payload base64-encoded)."""
    payload = bytes(data)
    msg: dict[str, Any] = {
        "timestamp": stamp(t_ns),
        "id": int(arbitration_id),
        "is_extended_id": bool(is_extended_id),
        "dlc": len(payload) if dlc is None else int(dlc),
        "data": base64.b64encode(payload).decode("ascii"),
        "is_error_frame": bool(is_error_frame),
    }
    if is_remote_frame:
        msg["is_remote_frame"] = True
    if is_fd:
        msg["is_fd"] = True
    return msg


def frame_transform(
    t_ns: int, quat_nb: Sequence[float], *, parent_frame_id: str = "world", child_frame_id: str = "base_link"
) -> dict[str, Any]:
    """A ``/tf`` foxglove.FrameTransform from an attitude ``q_nb`` = [w, x, y, z] (body FRD → world NED).

    Foxglove's 3-D panel is z-up (ROS REP 103), so the rotation is re-expressed as body FLU → world ENU:
    ``R_enu_flu = R_ENU_NED · R_nb · R_FRD_FLU``, i.e. ``q = q_enu_ned ⊗ q_nb ⊗ q_frd_flu`` with the fixed
    quaternions ``q_enu_ned = [0, √½, √½, 0]`` (180° about (1, 1, 0)/√2) and ``q_frd_flu = [0, 1, 0, 0]`` (180°
    about x), expanded by hand (no numpy on the 200 Hz path). Sign chosen with w ≥ 0.
    """
    w, x, y, z = (float(v) for v in quat_nb)
    # q_enu_ned (rotation taking NED vectors to ENU) = [0, √½, √½, 0]; q_frd_flu = [0, 1, 0, 0] (180° about x).
    # q = q_enu_ned ⊗ q_nb ⊗ q_frd_flu
    s = 0.7071067811865476
    # a = q_enu_ned ⊗ q_nb
    aw = s * (-x - y)
    ax = s * (w + z)
    ay = s * (w - z)
    az = s * (y - x)
    # q = a ⊗ [0, 1, 0, 0]
    qw, qx, qy, qz = -ax, aw, az, -ay
    if qw < 0.0:
        qw, qx, qy, qz = -qw, -qx, -qy, -qz
    return {
        "timestamp": stamp(t_ns),
        "parent_frame_id": parent_frame_id,
        "child_frame_id": child_frame_id,
        "translation": {"x": 0.0, "y": 0.0, "z": 0.0},
        "rotation": {"x": qx, "y": qy, "z": qz, "w": qw},
    }


def frame_transform_columns(quat_nb: np.ndarray) -> dict[str, np.ndarray]:
    """``/tf`` columns for ``Recorder.write_block`` from (N, 4) attitudes ``q_nb`` (as :func:`frame_transform`)."""
    q = np.asarray(quat_nb, dtype=float).reshape(-1, 4)
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    s = 0.7071067811865476
    # q_enu_flu = q_enu_ned ⊗ q_nb ⊗ q_frd_flu, expanded as in frame_transform
    qw, qx, qy, qz = -s * (w + z), s * (-x - y), s * (y - x), -s * (w - z)
    sign = np.where(qw < 0.0, -1.0, 1.0)
    zero = np.zeros(q.shape[0])
    return {
        "translation.x": zero,
        "translation.y": zero,
        "translation.z": zero,
        "rotation.x": sign * qx,
        "rotation.y": sign * qy,
        "rotation.z": sign * qz,
        "rotation.w": sign * qw,
    }


def location_fix(
    t_ns: int, latitude_deg: float, longitude_deg: float, altitude_m: float = 0.0, *, frame_id: str = "base_link"
) -> dict[str, Any]:
    """A ``/location`` foxglove.LocationFix (no covariance: type UNKNOWN)."""
    return {
        "timestamp": stamp(t_ns),
        "frame_id": frame_id,
        "latitude": float(latitude_deg),
        "longitude": float(longitude_deg),
        "altitude": float(altitude_m),
        "position_covariance": [0.0] * 9,
        "position_covariance_type": 0,
    }


def calibration_parameters(calibration: Any) -> dict[str, Any]:
    """Plain-JSON parameters of a ``Calibration`` (or a mapping with the same fields) for ``/calibration/events``.

    ``soft_iron`` and ``rotation`` become 9 numbers, row-major (``np.reshape(v, (3, 3))`` restores them).
    """
    to_dict = getattr(calibration, "to_dict", None)
    if callable(to_dict) and not isinstance(calibration, type):
        fields = dict(to_dict())
    elif is_dataclass(calibration) and not isinstance(calibration, type):
        fields = asdict(calibration)
    elif isinstance(calibration, Mapping):
        fields = dict(calibration.get("calibration", calibration))
    else:
        raise TypeError(f"cannot take calibration parameters from {type(calibration).__name__}")
    keys = (
        "model",
        "soft_iron",
        "hard_iron",
        "rotation",
        "field_strength",
        "residual_rms",
        "coverage",
        "expected_heading_error_deg",
        "n_samples",
    )
    out: dict[str, Any] = {}
    for key in keys:
        if key in fields and fields[key] is not None:
            value = fields[key]
            tolist = getattr(value, "tolist", None)
            value = tolist() if tolist is not None else value
            if key in ("soft_iron", "rotation"):
                value = _row_major(value, key)
            out[key] = value
    return out


def _row_major(matrix: Any, name: str) -> list[float]:
    """3×3 nested rows (or 9 numbers) → 9 floats, row-major."""
    flat = [float(v) for row in matrix for v in row] if matrix and isinstance(matrix[0], list | tuple) else matrix
    flat = [float(v) for v in flat]
    if len(flat) != 9:
        raise ValueError(f"calibration {name} must be 3×3, got {len(flat)} values")
    return flat


def calibration_event(
    t_ns: int,
    kind: str,
    reason: str,
    *,
    calibration: Any = None,
    previous: Any = None,
    detail: str | None = None,
    calibration_id: str | None = None,
    metrics: Mapping[str, float] | None = None,
) -> dict[str, Any]:
    """A ``/calibration/events`` message; ``kind`` ∈ :data:`~headingkit.recording.topics.CALIBRATION_EVENT_KINDS`."""
    if kind not in CALIBRATION_EVENT_KINDS:
        raise ValueError(f"calibration event kind {kind!r} must be one of {', '.join(CALIBRATION_EVENT_KINDS)}")
    msg: dict[str, Any] = {"timestamp": stamp(t_ns), "kind": kind, "reason": str(reason)}
    if detail is not None:
        msg["detail"] = str(detail)
    if calibration_id is not None:
        msg["calibration_id"] = str(calibration_id)
    if calibration is not None:
        msg["calibration"] = calibration_parameters(calibration)
    if previous is not None:
        msg["previous"] = calibration_parameters(previous)
    if metrics:
        msg["metrics"] = {str(k): float(v) for k, v in metrics.items()}
    return msg
