"""Data selection: a time range and a small, safe expression language over per-sample fields.

``--from``/``--to`` take seconds from the start of the drive (``90``, ``-30`` = 30 s before the end) or an ISO-8601
time (``2026-07-02T12:00:30Z``). ``--where`` takes an expression such as::

    speed_mps > 2 and gyro_norm_dps < 30 and abs(roll_deg) < 4
    not at_rest

Grammar (Python syntax, parsed with :mod:`ast` and evaluated on numpy arrays — never ``eval``): numbers, ``true`` /
``false``, the field names of :data:`FIELDS`, ``+ - * /``, comparisons (chains allowed), ``and``/``or``/``not``,
parentheses and the functions ``abs``, ``min``, ``max``. Anything else is refused with the offending text named.
"""

from __future__ import annotations

import ast
import datetime as _dt
import math
from collections.abc import Callable
from typing import TYPE_CHECKING, Any

import numpy as np

from headingkit.conventions import STANDARD_GRAVITY
from headingkit.errors import InputError
from headingkit.offline.models import FIELDS

if TYPE_CHECKING:
    from headingkit.offline.data import DriveData

__all__ = ["FIELDS", "evaluate", "field_values", "parse_time", "select_samples", "time_mask"]


_FUNCS: dict[str, Callable[..., np.ndarray]] = {"abs": np.abs, "min": np.minimum, "max": np.maximum}
_BINOPS: dict[type[ast.operator], Callable[[Any, Any], np.ndarray]] = {
    ast.Add: np.add,
    ast.Sub: np.subtract,
    ast.Mult: np.multiply,
    ast.Div: np.divide,
}
_CMPS: dict[type[ast.cmpop], Callable[[Any, Any], np.ndarray]] = {
    ast.Lt: np.less,
    ast.LtE: np.less_equal,
    ast.Gt: np.greater,
    ast.GtE: np.greater_equal,
    ast.Eq: np.equal,
    ast.NotEq: np.not_equal,
}


def parse_time(text: str, t0: float, t_end: float) -> float:
    """A ``--from``/``--to`` value as an absolute sample time, s: seconds from the start (negative: from the end)
    or an ISO-8601 date-time (UTC when no zone is given)."""
    value = text.strip()
    try:
        offset = float(value)
    except ValueError:
        pass
    else:
        if not math.isfinite(offset):
            raise InputError(f"time {text!r} is not finite")
        return (t_end + offset) if offset < 0 else (t0 + offset)
    try:
        return utc_timestamp(value)
    except ValueError as err:
        raise InputError(
            f"time {text!r} is neither seconds from the start (e.g. 90) nor an ISO time (e.g. 2026-07-02T12:00:30Z)"
        ) from err


def utc_timestamp(text: str) -> float:
    """UNIX time (s) of an ISO 8601 date or time (``Z`` or an offset; none means UTC).

    Raises:
        ValueError: not ISO 8601.
    """
    when = _dt.datetime.fromisoformat(text.strip().replace("Z", "+00:00"))
    if when.tzinfo is None:
        when = when.replace(tzinfo=_dt.UTC)
    return when.timestamp()


def time_mask(drive: DriveData, start: str | None, end: str | None) -> np.ndarray:
    """Samples inside ``[start, end]`` (see :func:`parse_time`)."""
    t = drive.t
    mask = np.ones(t.size, dtype=bool)
    if start is not None:
        mask &= t >= parse_time(start, float(t[0]), float(t[-1])) - 1e-9
    if end is not None:
        mask &= t <= parse_time(end, float(t[0]), float(t[-1])) + 1e-9
    return mask


def field_values(drive: DriveData, name: str) -> np.ndarray:
    """The per-sample values of field ``name`` (N,)."""
    if name not in FIELDS:
        raise InputError(f"--where: unknown field {name!r}; fields: {', '.join(FIELDS)}")
    att = drive.attitude if drive.attitude is not None else drive.truth
    if name == "t":
        return drive.t - drive.t[0]
    if name == "speed_mps":
        if drive.speed_mps is None:
            raise InputError("--where: speed_mps is not in this log (no wheel speed on /imu/raw, no /truth/pose)")
        return drive.speed_mps
    if name in ("gyro_norm", "gyro_norm_dps"):
        g = np.linalg.norm(drive.gyr, axis=1)
        return np.degrees(g) if name.endswith("_dps") else g
    if name == "yaw_rate_dps":
        return np.degrees(drive.gyr[:, 2])
    if name in ("acc_norm", "acc_dev"):
        a = np.linalg.norm(drive.acc, axis=1)
        return a if name == "acc_norm" else a - STANDARD_GRAVITY
    if name == "mag_norm":
        return np.linalg.norm(drive.mag, axis=1)
    if name in ("at_rest", "moving"):
        if drive.at_rest is None:
            raise InputError(f"--where: {name} needs the logged EKF flags (/heading), not in this log")
        return drive.at_rest if name == "at_rest" else ~drive.at_rest
    if name == "tilt_deg":
        if att is not None:
            return np.degrees(np.arccos(np.cos(np.radians(att.roll_deg)) * np.cos(np.radians(att.pitch_deg))))
        a = drive.acc
        return np.degrees(np.arctan2(np.hypot(a[:, 0], a[:, 1]), -a[:, 2]))
    if att is None:
        raise InputError(f"--where: {name} needs a logged attitude (/heading or /truth/pose), not in this log")
    return {"roll_deg": att.roll_deg, "pitch_deg": att.pitch_deg, "heading_deg": att.heading_deg}[name]


def evaluate(expression: str, drive: DriveData) -> np.ndarray:
    """Boolean mask (N,) of ``expression`` over the drive's samples (see module docstring)."""
    try:
        tree = ast.parse(expression.strip(), mode="eval")
    except SyntaxError as err:
        raise InputError(f"--where {expression!r}: not a valid expression ({err.msg})") from err
    cache: dict[str, np.ndarray] = {}

    def bad(node: ast.AST) -> InputError:
        text = ast.get_source_segment(expression.strip(), node) or type(node).__name__
        return InputError(f"--where {expression!r}: {text!r} is not allowed (fields, numbers, + - * /, comparisons, "
                          "and/or/not, abs/min/max)")  # fmt: skip

    def boolean(value: object, node: ast.AST) -> np.ndarray:
        arr = np.asarray(value)
        if arr.dtype != bool:
            text = ast.get_source_segment(expression.strip(), node) or type(node).__name__
            raise InputError(
                f"--where {expression!r}: {text!r} is a number, not one true/false value per sample (compare it)"
            )
        return arr

    def ev(node: ast.AST) -> object:
        if isinstance(node, ast.Expression):
            return ev(node.body)
        if isinstance(node, ast.Constant) and isinstance(node.value, int | float) and not isinstance(node.value, bool):
            return float(node.value)
        if isinstance(node, ast.Constant) and isinstance(node.value, bool):
            return node.value
        if isinstance(node, ast.Name):
            if node.id in ("true", "True"):
                return True
            if node.id in ("false", "False"):
                return False
            if node.id not in cache:
                cache[node.id] = field_values(drive, node.id)
            return cache[node.id]
        if isinstance(node, ast.BoolOp):
            values = [boolean(ev(v), v) for v in node.values]
            out = values[0]
            for v in values[1:]:
                out = (out & v) if isinstance(node.op, ast.And) else (out | v)
            return out
        if isinstance(node, ast.UnaryOp):
            if isinstance(node.op, ast.Not):
                return ~boolean(ev(node.operand), node.operand)
            if isinstance(node.op, ast.USub):
                return np.negative(np.asarray(ev(node.operand)))
            if isinstance(node.op, ast.UAdd):
                return ev(node.operand)
            raise bad(node)
        if isinstance(node, ast.BinOp) and type(node.op) in _BINOPS:
            with np.errstate(divide="ignore", invalid="ignore"):
                return _BINOPS[type(node.op)](ev(node.left), ev(node.right))
        if isinstance(node, ast.Compare):
            left = ev(node.left)
            out = np.ones(len(drive), dtype=bool)
            for op, comp in zip(node.ops, node.comparators, strict=True):
                if type(op) not in _CMPS:
                    raise bad(node)
                right = ev(comp)
                out &= np.asarray(_CMPS[type(op)](left, right), dtype=np.bool_)
                left = right
            return out
        if (
            isinstance(node, ast.Call)
            and isinstance(node.func, ast.Name)
            and node.func.id in _FUNCS
            and not node.keywords
            and 1 <= len(node.args) <= 2
        ):
            args = [ev(a) for a in node.args]
            return _FUNCS[node.func.id](*args) if len(args) == 2 or node.func.id == "abs" else args[0]
        raise bad(node)

    result = boolean(ev(tree), tree.body)
    if result.shape == ():
        result = np.full(len(drive), bool(result))
    if result.shape != (len(drive),):
        raise InputError(f"--where {expression!r} does not give one true/false value per sample")
    return result


def select_samples(
    drive: DriveData, *, start: str | None = None, end: str | None = None, where: str | None = None
) -> tuple[DriveData, str]:
    """The selected samples and a one-line description of the selection."""
    mask = time_mask(drive, start, end)
    parts = []
    if start is not None or end is not None:
        parts.append(f"time {start or 'start'} … {end or 'end'}")
    if where:
        mask &= evaluate(where, drive)
        parts.append(f"where {where}")
    n = int(mask.sum())
    if n == 0:
        raise InputError(f"the selection ({'; '.join(parts)}) keeps no samples of {len(drive)}")
    text = f"{n} of {len(drive)} samples" + (f" ({'; '.join(parts)})" if parts else "")
    return drive.select(mask), text
