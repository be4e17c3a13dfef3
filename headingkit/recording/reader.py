"""Reading recordings back: decoded messages in time order across files, and a per-file summary (``info``).

Finished files are read through their summary (chunk index); unfinished ones (a crash, a power cut) are salvaged
on the fly: every complete, CRC-valid chunk is used. Every chunk read is CRC-checked; a damaged chunk in a
*finished* file raises :class:`~headingkit.errors.RecordingError` (run ``headingkit logs repair``).
"""

from __future__ import annotations

import heapq
import os
import tomllib
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from operator import attrgetter, itemgetter
from pathlib import Path
from typing import Any, NamedTuple

import numpy as np
from mcap.well_known import MessageEncoding

from headingkit.errors import RecordingError
from headingkit.recording.cdr import Layout
from headingkit.recording.encoding import decode_message
from headingkit.recording.mcapfile import ChunkRef, McapContents, SalvageReport, read_chunk, read_chunk_columns, scan
from headingkit.recording.recorder import CALIBRATION_ATTACHMENT, CONFIG_METADATA
from headingkit.recording.topics import get_topic, layout_for_schema

__all__ = [
    "CalibrationInfo",
    "RecordedMessage",
    "RecordingInfo",
    "Table",
    "TopicInfo",
    "expand_paths",
    "info",
    "open_recording",
    "read_calibrations",
    "read_messages",
    "read_tables",
    "salvage",
]


class RecordedMessage(NamedTuple):
    """One decoded message: topic, MCAP log time (ns) and the JSON object."""

    topic: str
    t_ns: int
    data: dict[str, Any]


SalvageCallback = Callable[[SalvageReport], None]


def expand_paths(paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]]) -> list[Path]:
    """Files to read: a file, a directory (its ``*.mcap`` files, sorted) or an iterable of either."""
    items = [paths] if isinstance(paths, str | os.PathLike) else list(paths)
    out: list[Path] = []
    for item in items:
        p = Path(item)
        if p.is_dir():
            found = sorted(p.glob("*.mcap"))
            if not found:
                raise RecordingError(f"{p} holds no .mcap files")
            out.extend(found)
        else:
            out.append(p)
    if not out:
        raise RecordingError("no recording given")
    return out


def open_recording(path: str | os.PathLike[str], *, on_salvage: SalvageCallback | None = None) -> McapContents:
    """Index one file; when it had to be salvaged (no usable summary) ``on_salvage`` gets the report.

    The index of an unchanged file (same size and modification time) is reused: reading a long drive window by
    window would otherwise parse its summary — thousands of chunk indexes — again for every window.
    """
    p = Path(path)
    try:
        st = p.stat()
        key: tuple[str, int, int] | None = (str(p.resolve()), st.st_size, st.st_mtime_ns)
    except OSError:
        key = None  # scan() names the problem
    contents = _SCANNED.get(key) if key is not None else None
    if contents is None:
        contents = scan(p)
        if key is not None:
            _SCANNED[key] = contents
            while len(_SCANNED) > _SCANNED_MAX:
                _SCANNED.pop(next(iter(_SCANNED)))
    if contents.report is not None and on_salvage is not None:
        on_salvage(contents.report)
    return contents


_SCANNED: dict[tuple[str, int, int], McapContents] = {}
_SCANNED_MAX = 32


def salvage(path: str | os.PathLike[str]) -> McapContents:
    """Walk a file record by record and keep every complete, CRC-valid chunk (``report`` says what was found)."""
    return scan(path, salvage=True)


# ---------------------------------------------------------------------------------------------------- reading
def read_messages(
    paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
    topics: str | Iterable[str] | None = None,
    start_ns: int | None = None,
    end_ns: int | None = None,
    *,
    on_salvage: SalvageCallback | None = None,
) -> Iterator[RecordedMessage]:
    """Decoded messages of ``topics`` (all when ``None``) with ``start_ns ≤ t_ns < end_ns``, in log-time order.

    ``paths``: one file, a directory of ``.mcap`` files or several of them, in any order (e.g. the rotated files
    of one drive, the last one unfinished after a crash). Messages with equal times keep their recorded order.

    Raises:
        RecordingError: a file is missing, not MCAP, or a chunk of a finished file is damaged; a requested topic
            is not JSON-encoded.
    """
    wanted_topics = None if topics is None else ({topics} if isinstance(topics, str) else set(topics))
    files = [open_recording(p, on_salvage=on_salvage) for p in expand_paths(paths)]
    files = [c for c in files if c.start_ns is not None]
    files.sort(key=lambda c: (c.start_ns, c.end_ns))
    iterators = [_iter_file(c, _wanted_channels(c, wanted_topics), start_ns, end_ns) for c in files]
    overlapping = any(files[i].start_ns < files[i - 1].end_ns for i in range(1, len(files)))  # type: ignore[operator]
    if overlapping:
        return heapq.merge(*iterators, key=attrgetter("t_ns"))
    return _chain(iterators)


def _chain(iterators: list[Iterator[RecordedMessage]]) -> Iterator[RecordedMessage]:
    for it in iterators:
        yield from it


def _channel_layout(contents: McapContents, cid: int) -> Layout | None:
    """The headingkit binary layout of a CDR channel (None when the channel is not one of ours)."""
    channel = contents.channels[cid]
    schema = contents.schemas.get(channel.schema_id)
    if channel.message_encoding != MessageEncoding.CDR or schema is None:
        return None
    layout = layout_for_schema(schema.name)
    if layout is None or schema.data != layout.definition.encode("utf-8"):
        return None  # another program's type, or another version of ours: not decodable here
    return layout


def _wanted_channels(contents: McapContents, topics: set[str] | None) -> dict[int, tuple[str, Layout | None]]:
    wanted: dict[int, tuple[str, Layout | None]] = {}
    for cid, channel in contents.channels.items():
        if topics is not None and channel.topic not in topics:
            continue
        layout = None
        if channel.message_encoding != MessageEncoding.JSON:
            layout = _channel_layout(contents, cid)
            if layout is None:
                if topics is not None:
                    raise RecordingError(
                        f"{contents.path}: topic {channel.topic} is {channel.message_encoding!r}-encoded with a "
                        "schema headingkit does not know"
                    )
                continue
        wanted[cid] = (channel.topic, layout)
    return wanted


def _iter_file(
    contents: McapContents, wanted: dict[int, tuple[str, Layout | None]], start_ns: int | None, end_ns: int | None
) -> Iterator[RecordedMessage]:
    if not wanted:
        return
    lo = -1 if start_ns is None else start_ns
    hi = 1 << 64 if end_ns is None else end_ns
    refs = sorted(
        (r for r in contents.chunks if r.end_ns >= lo and r.start_ns < hi), key=lambda r: (r.start_ns, r.order)
    )
    path = contents.path

    def select(messages: list[tuple[int, int, int, int, bytes]], order: int) -> list[tuple[int, int, int, int, bytes]]:
        out = [(m[0], order, i, m[1], m[4]) for i, m in enumerate(messages) if m[1] in wanted and lo <= m[0] < hi]
        out.sort(key=itemgetter(0))  # stable: equal times keep stored order
        return out

    def decode(t_ns: int, cid: int, data: bytes) -> RecordedMessage:
        topic, layout = wanted[cid]
        if layout is not None:
            if len(data) != layout.size:
                raise RecordingError(
                    f"{path}: a message on {topic} at t_ns={t_ns} has {len(data)} bytes, not {layout.size}"
                )
            return RecordedMessage(topic, t_ns, layout.to_dict(layout.decode(data)[0]))
        try:
            return RecordedMessage(topic, t_ns, decode_message(data))
        except ValueError as err:
            raise RecordingError(f"{path}: a message on {topic} at t_ns={t_ns} is not valid JSON") from err

    try:
        f = open(path, "rb")  # closed in the finally of this generator
    except OSError as err:
        raise RecordingError(f"cannot open {path}: {err}") from err
    try:
        sequential = not contents.loose_messages
        latest_end = -1
        for ref in refs:
            sequential = sequential and ref.start_ns >= latest_end
            latest_end = max(latest_end, ref.end_ns)
        if sequential:
            for ref in refs:
                for t_ns, _, _, cid, data in select(read_chunk(f, ref, path), ref.order):
                    yield decode(t_ns, cid, data)
            return
        heap = select(contents.loose_messages, -1)
        heapq.heapify(heap)
        i = 0
        while heap or i < len(refs):
            while i < len(refs) and (not heap or refs[i].start_ns <= heap[0][0]):
                for item in select(read_chunk(f, refs[i], path), refs[i].order):
                    heapq.heappush(heap, item)
                i += 1
            if heap:
                t_ns, _, _, cid, data = heapq.heappop(heap)
                yield decode(t_ns, cid, data)
    finally:
        f.close()


# ------------------------------------------------------------------------------------------------ bulk tables
@dataclass(frozen=True, slots=True)
class Table:
    """Every message of one per-sample topic as columns: log times and the binary rows, in time order.

    ``rows`` is a numpy structured array of the topic's :class:`~headingkit.recording.cdr.Layout` (field names
    dotted along nesting, e.g. ``rows["flags.at_rest"]``); ``rows.view(np.uint8)`` are the message bytes, which
    :meth:`headingkit.recording.Recorder.write_rows` writes back unchanged.
    """

    topic: str
    t_ns: np.ndarray
    rows: np.ndarray

    def __len__(self) -> int:
        return int(self.t_ns.shape[0])

    def __getitem__(self, name: str) -> np.ndarray:
        return self.rows[name]

    @property
    def t(self) -> np.ndarray:
        """Log times, s (float)."""
        return self.t_ns.astype(np.float64) / 1e9

    def raw(self) -> np.ndarray:
        """(N, size) uint8: the message bytes."""
        return self.rows.view(np.uint8).reshape(len(self), -1)

    def at(self, name: str, t_ns: np.ndarray) -> np.ndarray:
        """Field ``name`` (as float) at exactly the log times ``t_ns``; NaN where the table has no message then."""
        out = np.full(t_ns.shape[0], np.nan)
        if len(self) == 0:
            return out
        i = np.clip(np.searchsorted(self.t_ns, t_ns), 0, len(self) - 1)
        hit = self.t_ns[i] == t_ns
        out[hit] = self.rows[name][i[hit]]
        return out


def read_tables(
    paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
    topics: Iterable[str],
    start_ns: int | None = None,
    end_ns: int | None = None,
    *,
    on_salvage: SalvageCallback | None = None,
) -> dict[str, Table]:
    """The per-sample ``topics`` of one or more recordings as :class:`Table` s (``start_ns ≤ t < end_ns``).

    The fast way to read a drive: binary messages are located through the chunks' message indexes and cut out
    with numpy (no Python loop per message). JSON messages of these topics (older recordings) are converted row by
    row. Files may be given in any order and overlap; a topic absent from all of them has an
    empty table. Equal log times keep their recorded order.

    Raises:
        RecordingError: a topic without a binary layout, an unreadable or damaged file (as :func:`read_messages`).
    """
    wanted_topics = list(dict.fromkeys(topics))
    layouts = {}
    for name in wanted_topics:
        layout = get_topic(name).layout
        if layout is None:
            raise RecordingError(f"{name} is not a per-sample (binary) topic; read it with read_messages")
        layouts[name] = layout
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {name: [] for name in wanted_topics}
    lo = -1 if start_ns is None else start_ns
    hi = 1 << 64 if end_ns is None else end_ns
    for path in expand_paths(paths):
        contents = open_recording(path, on_salvage=on_salvage)
        binary: dict[int, int] = {}
        json_topics: set[str] = set()
        topic_of: dict[int, str] = {}
        for cid, channel in contents.channels.items():
            if channel.topic not in layouts:
                continue
            topic_of[cid] = channel.topic
            if channel.message_encoding == MessageEncoding.JSON:
                json_topics.add(channel.topic)
            elif _channel_layout(contents, cid) is layouts[channel.topic]:
                binary[cid] = layouts[channel.topic].size
            else:
                raise RecordingError(
                    f"{path}: topic {channel.topic} is {channel.message_encoding!r}-encoded with a schema "
                    "headingkit does not know"
                )
        if binary:
            _read_binary(contents, binary, topic_of, lo, hi, parts)
        if json_topics:
            for msg in read_messages([path], json_topics, start_ns, end_ns):
                row = layouts[msg.topic].from_dict(msg.t_ns, msg.data)
                parts[msg.topic].append((np.array([msg.t_ns], dtype=np.uint64), row.view(np.uint8).reshape(1, -1)))
    out = {}
    for name in wanted_topics:
        layout = layouts[name]
        pieces = parts[name]
        if not pieces:
            out[name] = Table(name, np.empty(0, dtype=np.int64), layout.empty(0))
            continue
        times = np.concatenate([p[0] for p in pieces]).astype(np.int64)
        raw = np.concatenate([p[1] for p in pieces])
        if times.size > 1 and np.any(np.diff(times) < 0):
            order = np.argsort(times, kind="stable")
            times, raw = times[order], raw[order]
        out[name] = Table(name, times, layout.decode(raw))
    return out


def _read_binary(
    contents: McapContents,
    wanted: dict[int, int],
    topic_of: dict[int, str],
    lo: int,
    hi: int,
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]],
) -> None:
    path = contents.path
    refs = sorted((r for r in contents.chunks if r.end_ns >= lo and r.start_ns < hi), key=attrgetter("start_ns"))
    try:
        f = open(path, "rb")
    except OSError as err:
        raise RecordingError(f"cannot open {path}: {err}") from err
    with f:
        for ref in refs:
            for cid, (times, payloads) in read_chunk_columns(f, ref, path, wanted).items():
                if ref.start_ns < lo or ref.end_ns >= hi:
                    keep = (times >= max(lo, 0)) & (times < hi)
                    times, payloads = times[keep], payloads[keep]
                parts[topic_of[cid]].append((times, payloads))
    for log_time, cid, _, _, data in contents.loose_messages:
        if cid in wanted and lo <= log_time < hi and len(data) == wanted[cid]:
            row = np.frombuffer(data, dtype=np.uint8).reshape(1, -1)
            parts[topic_of[cid]].append((np.array([log_time], dtype=np.uint64), row))


# ------------------------------------------------------------------------------------------------------- info
@dataclass(frozen=True, slots=True)
class TopicInfo:
    """A topic in a file: schema, encoding and message count."""

    topic: str
    schema_name: str
    message_encoding: str
    message_count: int


@dataclass(frozen=True, slots=True)
class CalibrationInfo:
    """A calibration attached to a file."""

    log_time_ns: int
    name: str
    media_type: str
    size: int
    model: str | None
    field_strength: float | None


@dataclass(slots=True)
class RecordingInfo:
    """What ``headingkit logs info`` prints."""

    path: Path
    file_size: int
    finished: bool
    start_ns: int | None
    end_ns: int | None
    message_count: int
    chunk_count: int
    compression: list[str]
    library: str
    vehicle: str | None
    topics: list[TopicInfo] = field(default_factory=list)
    calibrations: list[CalibrationInfo] = field(default_factory=list)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    salvage: SalvageReport | None = None

    @property
    def duration_s(self) -> float:
        """Time between the first and last message, s."""
        if self.start_ns is None or self.end_ns is None:
            return 0.0
        return (self.end_ns - self.start_ns) / 1e9

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "file_size": self.file_size,
            "finished": self.finished,
            "start_ns": self.start_ns,
            "end_ns": self.end_ns,
            "duration_s": self.duration_s,
            "message_count": self.message_count,
            "chunk_count": self.chunk_count,
            "compression": self.compression,
            "library": self.library,
            "vehicle": self.vehicle,
            "topics": {
                t.topic: {"schema": t.schema_name, "encoding": t.message_encoding, "count": t.message_count}
                for t in self.topics
            },
            "calibrations": [
                {
                    "log_time_ns": c.log_time_ns,
                    "name": c.name,
                    "media_type": c.media_type,
                    "size": c.size,
                    "model": c.model,
                    "field_strength": c.field_strength,
                }
                for c in self.calibrations
            ],
            "metadata": self.metadata,
            "salvage": None if self.salvage is None else self.salvage.to_dict(),
        }


def info(path: str | os.PathLike[str], *, verify: bool = False) -> RecordingInfo:
    """Summary of one file. ``verify=True`` walks and CRC-checks every chunk even when the file is finished."""
    contents = scan(path, salvage=verify)
    report = contents.report
    finished = contents.from_summary or (report is not None and report.finished)
    topics = []
    for cid, channel in sorted(contents.channels.items()):
        schema = contents.schemas.get(channel.schema_id)
        topics.append(
            TopicInfo(
                channel.topic,
                schema.name if schema is not None else "",
                channel.message_encoding,
                contents.message_counts.get(cid, 0),
            )
        )
    metadata = {m.name: dict(m.metadata) for m in contents.metadata}
    calibrations = [_calibration_info(a) for a in contents.attachments if a.name == CALIBRATION_ATTACHMENT]
    return RecordingInfo(
        path=contents.path,
        file_size=contents.file_size,
        finished=finished,
        start_ns=contents.start_ns,
        end_ns=contents.end_ns,
        message_count=contents.message_count,
        chunk_count=len(contents.chunks),
        compression=sorted(contents.compression),
        library=contents.header.library if contents.header is not None else "",
        vehicle=metadata.get(CONFIG_METADATA, {}).get("vehicle"),
        topics=topics,
        calibrations=calibrations,
        metadata=metadata,
        salvage=report,
    )


def _calibration_info(attachment: Any) -> CalibrationInfo:
    model: str | None = None
    strength: float | None = None
    try:
        table = tomllib.loads(attachment.data.decode("utf-8")).get("calibration", {})
        model = str(table["model"]) if "model" in table else None
        strength = float(table["field_strength"]) if "field_strength" in table else None
    except (UnicodeDecodeError, tomllib.TOMLDecodeError, TypeError, ValueError, AttributeError):
        pass
    return CalibrationInfo(
        attachment.log_time, attachment.name, attachment.media_type, len(attachment.data), model, strength
    )


def read_calibrations(
    paths: str | os.PathLike[str] | Iterable[str | os.PathLike[str]],
) -> list[tuple[int, str]]:
    """Every calibration attached to the recordings as ``(log_time_ns, TOML text)``, in time order.

    The calibration active at time ``t`` is the last entry with ``log_time_ns ≤ t``; repeats of the same calibration
    (each rotated file carries the active one again) are dropped.
    """
    found: list[tuple[int, str]] = []
    for path in expand_paths(paths):
        for a in open_recording(path).attachments:
            if a.name == CALIBRATION_ATTACHMENT:
                found.append((a.log_time, a.data.decode("utf-8", errors="replace")))
    found.sort(key=itemgetter(0))
    out: list[tuple[int, str]] = []
    for item in found:
        if not out or out[-1][1] != item[1]:
            out.append(item)
    return out


def chunk_refs(contents: McapContents) -> list[ChunkRef]:
    """The chunks of a scanned file in file order (used by repair)."""
    return sorted(contents.chunks, key=attrgetter("offset"))
