"""Fixed-layout binary messages: ROS 2 message definitions (``ros2msg``) encoded as CDR, in bulk with numpy.

The per-sample topics (200 Hz and more) are recorded in this encoding instead of JSON: JSON float formatting costs
~4 µs per message, while a message whose fields all have a fixed size has a fixed byte layout, so a whole block of
samples is one numpy structured array — encoded and decoded without a Python loop. Foxglove reads ``ros2msg`` +
``cdr`` channels natively (plots, 3-D panel), with or without ROS.

Encoding (OMG XCDR1, little endian, as ROS 2 writes it): a 4-byte encapsulation header ``00 01 00 00``, then the
fields in order, each primitive aligned to its own size (at most 8) counted from the byte after the header; fixed
arrays are their elements back to back; a nested message is its fields inline. Only fixed-size fields are allowed
(primitives, fixed arrays, nested messages, and strings whose value is a constant of the layout), so every message
of a layout has the same length.

A :class:`Layout` gives the message definition text for the MCAP schema, the numpy dtype (field names dotted along
nesting: ``timestamp.sec``, ``flags.at_rest``), :meth:`Layout.encode` (columns → rows) and :meth:`Layout.to_dict`
(one row → the same nested dict the JSON encoding would hold).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from headingkit.errors import RecordingError

__all__ = ["CDR_HEADER", "TIME", "Field", "Layout", "Struct"]

CDR_HEADER = b"\x00\x01\x00\x00"
"""Encapsulation header: CDR, little endian, no options."""

_PRIMITIVES: dict[str, np.dtype[Any]] = {
    "bool": np.dtype("u1"),
    "uint8": np.dtype("u1"),
    "int32": np.dtype("<i4"),
    "uint32": np.dtype("<u4"),
    "int64": np.dtype("<i8"),
    "uint64": np.dtype("<u8"),
    "float64": np.dtype("<f8"),
}


@dataclass(frozen=True, slots=True)
class Field:
    """A primitive field (``count`` > 0: a fixed array ``type[count]``; ``const``: a constant string's value)."""

    name: str
    type: str
    count: int = 0
    const: str | None = None
    comment: str = ""


@dataclass(frozen=True, slots=True)
class Struct:
    """A nested message type ``type_name`` (e.g. ``builtin_interfaces/Time``) holding ``fields``."""

    name: str
    type_name: str
    fields: tuple[Field | Struct, ...]
    comment: str = ""


TIME = ("builtin_interfaces/Time", (Field("sec", "int32"), Field("nanosec", "uint32")))
"""ROS 2's time type: whole seconds and nanoseconds."""


def time_field(name: str = "timestamp", comment: str = "") -> Struct:
    """A ``builtin_interfaces/Time`` field."""
    return Struct(name, TIME[0], TIME[1], comment)


def _ros_type(type_name: str) -> str:
    """``pkg/msg/Name`` → ``pkg/Name`` (how field types are written inside a definition)."""
    parts = type_name.split("/")
    return f"{parts[0]}/{parts[-1]}" if len(parts) == 3 else type_name


class Layout:
    """The fixed binary layout of one message type.

    Args:
        type_name: the ROS 2 type name, ``pkg/msg/Name`` (the MCAP schema name).
        fields: the top-level fields, in order.
    """

    def __init__(self, type_name: str, fields: tuple[Field | Struct, ...]) -> None:
        self.type_name = type_name
        self.fields = fields
        names: list[str] = []
        formats: list[Any] = []
        offsets: list[int] = []
        self._consts: dict[str, bytes] = {}
        self._bools: list[str] = []
        self._arrays: dict[str, int] = {}
        pos = 0  # offset counted from the byte after the encapsulation header (CDR alignment origin)

        def place(field: Field, prefix: str) -> None:
            nonlocal pos
            name = prefix + field.name
            if field.type == "string":
                if field.const is None:
                    raise ValueError(f"{type_name}.{name}: only constant strings have a fixed size")
                raw = field.const.encode("utf-8") + b"\x00"
                pos = -(-pos // 4) * 4
                value = len(raw).to_bytes(4, "little") + raw
                self._consts[name] = value
                names.append(name)
                formats.append(f"S{len(value)}")
                offsets.append(4 + pos)
                pos += len(value)
                return
            dtype = _PRIMITIVES[field.type]
            pos = -(-pos // min(8, dtype.itemsize)) * min(8, dtype.itemsize)
            names.append(name)
            formats.append((dtype, (field.count,)) if field.count else dtype)
            offsets.append(4 + pos)
            pos += dtype.itemsize * max(1, field.count)
            if field.type == "bool":
                self._bools.append(name)
            if field.count:
                self._arrays[name] = field.count

        def walk(items: tuple[Field | Struct, ...], prefix: str) -> None:
            for item in items:
                if isinstance(item, Struct):
                    walk(item.fields, f"{prefix}{item.name}.")
                else:
                    place(item, prefix)

        walk(fields, "")
        self.dtype = np.dtype(
            {"names": ["_cdr", *names], "formats": ["S4", *formats], "offsets": [0, *offsets], "itemsize": 4 + pos}
        )
        self.size = self.dtype.itemsize
        self.field_names = tuple(names)
        self.definition = self._definition()
        # the row every encoded message starts from: header, constants, NaN floats, zero integers
        template = np.zeros(1, dtype=self.dtype)
        template["_cdr"] = CDR_HEADER
        for name, value in self._consts.items():
            template[name] = value
        self._zero = template.copy()
        for name in names:
            if template.dtype[name].base.kind == "f":
                template[name] = np.nan
        self._template = template
        self._has_time = "timestamp.sec" in names

    # --------------------------------------------------------------------------------------------- schema text
    def _definition(self) -> str:
        """The ``ros2msg`` text: this type's fields, then each nested type once, ``MSG:``-separated."""

        def lines(items: tuple[Field | Struct, ...]) -> list[str]:
            out = []
            for item in items:
                comment = f"  # {item.comment}" if item.comment else ""
                if isinstance(item, Struct):
                    out.append(f"{_ros_type(item.type_name)} {item.name}{comment}")
                elif item.const is not None:
                    out.append(f"string {item.name}{comment or f'  # always {item.const!r}'}")
                else:
                    suffix = f"[{item.count}]" if item.count else ""
                    out.append(f"{item.type}{suffix} {item.name}{comment}")
            return out

        nested: dict[str, tuple[Field | Struct, ...]] = {}

        def collect(items: tuple[Field | Struct, ...]) -> None:
            for item in items:
                if isinstance(item, Struct):
                    nested.setdefault(_ros_type(item.type_name), item.fields)
                    collect(item.fields)

        collect(self.fields)
        text = lines(self.fields)
        for type_name, items in nested.items():
            text += ["=" * 80, f"MSG: {type_name}", *lines(items)]
        return "\n".join(text) + "\n"

    # ---------------------------------------------------------------------------------------------- encoding
    def empty(self, n: int) -> np.ndarray:
        """``n`` rows with the header and constants set, numbers zero."""
        return np.repeat(self._zero, n)

    def encode(self, t_ns: np.ndarray, columns: Mapping[str, Any]) -> np.ndarray:
        """Rows for log times ``t_ns`` (int ns) from ``columns`` (field name → (N,) or (N, count) array).

        ``timestamp`` is filled from ``t_ns`` unless given; float fields not given are NaN, others zero.

        Raises:
            RecordingError: an unknown field or a column of the wrong shape.
        """
        t = np.asarray(t_ns, dtype=np.int64)
        rows = np.repeat(self._template, t.shape[0])
        if self._has_time and "timestamp.sec" not in columns:
            sec, nsec = np.divmod(t, 1_000_000_000)
            rows["timestamp.sec"] = sec
            rows["timestamp.nanosec"] = nsec
        fields = self.dtype.fields
        if fields is None:  # pragma: no cover - a layout's dtype is always structured
            raise RecordingError(f"{self.type_name}: not a structured layout")
        n = t.shape[0]
        for name, values in columns.items():
            if name not in fields or name in self._consts or name == "_cdr":
                raise RecordingError(f"{self.type_name} has no field {name!r}; fields: {', '.join(self.field_names)}")
            shape = np.shape(values)
            expected = (n, *fields[name][0].shape)
            if shape and shape != expected:  # a scalar fills the column; anything else must match exactly
                raise RecordingError(f"{self.type_name}.{name}: shape {shape}, expected {expected}")
            try:
                rows[name] = values
            except (ValueError, TypeError) as err:
                raise RecordingError(f"{self.type_name}.{name}: {err}") from None
        return rows

    def from_dict(self, t_ns: int, message: Mapping[str, Any]) -> np.ndarray:
        """One row from a nested dict shaped like :meth:`to_dict`'s output (the JSON form of the message)."""
        flat: dict[str, Any] = {}

        def flatten(prefix: str, value: Mapping[str, Any]) -> None:
            for key, item in value.items():
                name = prefix + str(key)
                if isinstance(item, Mapping):
                    flatten(name + ".", item)
                elif item is not None:
                    flat[name] = item

        flatten("", message)
        if "timestamp.nsec" in flat:  # the JSON spelling of builtin_interfaces/Time's nanosec
            flat["timestamp.nanosec"] = flat.pop("timestamp.nsec")
        for name in [n for n in flat if n in self._consts]:
            if flat.pop(name) != self._consts_text(name):
                raise RecordingError(f"{self.type_name}.{name} is fixed to {self._consts_text(name)!r}")
        return self.encode(np.array([t_ns]), {k: [v] for k, v in flat.items()})

    def _consts_text(self, name: str) -> str:
        return self._consts[name][4:-1].decode("utf-8")

    def decode(self, rows: bytes | np.ndarray) -> np.ndarray:
        """Structured rows from raw message bytes (``size`` bytes each) or a (N, size) uint8 array."""
        buf = np.frombuffer(rows, dtype=np.uint8) if isinstance(rows, bytes | bytearray | memoryview) else rows
        buf = np.ascontiguousarray(buf).reshape(-1)
        if buf.size % self.size:
            raise RecordingError(f"{self.type_name}: {buf.size} bytes is not a whole number of {self.size}-byte rows")
        return buf.view(self.dtype)

    def to_dict(self, row: np.void) -> dict[str, Any]:
        """One row as the nested dict of the message (``timestamp`` as ``{sec, nsec}``, arrays as lists)."""
        out: dict[str, Any] = {}
        for name in self.field_names:
            node = out
            *parents, leaf = name.split(".")
            for parent in parents:
                node = node.setdefault(parent, {})
            if name in self._consts:
                node[leaf] = self._consts_text(name)
            elif name in self._bools:
                value = row[name]
                node[leaf] = value.astype(bool).tolist() if name in self._arrays else bool(value)
            else:
                node[leaf] = row[name].tolist()
        ts = out.get("timestamp")
        if isinstance(ts, dict) and "nanosec" in ts:
            out["timestamp"] = {"sec": ts["sec"], "nsec": ts["nanosec"]}
        return out
