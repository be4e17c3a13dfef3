"""headingkit's MCAP writer: a whole chunk at a time, its messages merged into log-time order.

mcap's :class:`~mcap.writer.Writer` takes messages one at a time (a dataclass and nine small writes each, ~10 µs)
and compresses every chunk at zstd level 3. A 200 Hz recording has ~1600 messages per second and a replay writes
hundreds of thousands per second, so this module owns the writing of a file instead (the issue's rule: use
mcap's public API where it offers the piece, own the whole piece where it does not). The non-message records are
mcap's own :mod:`mcap.records`, written through :class:`mcap.data_stream.RecordBuilder`; the Message records of
a chunk and their MessageIndex entries are built here, for the whole chunk at once, with numpy.

File layout (MCAP spec), in the order written::

    magic, Header,
    Schema and Channel records (each once, outside chunks, before any message on them), Metadata, Attachments,
    Chunk records, each followed by one MessageIndex record per channel in it,
    DataEnd (CRC of the data section),
    summary: Schema, Channel, Statistics, ChunkIndex, AttachmentIndex, MetadataIndex groups, SummaryOffsets,
    Footer (summary CRC), magic.

Message order: within a chunk, messages are sorted by log time, equal times by channel id (the order topics were
registered), then in the order they were given. A message older than the latest log time already written (a
statistic computed after later samples were written) is written at that latest log time: log times never decrease
through the file, which is what the MCAP tools' ``doctor`` checks. Its publish time, and the ``timestamp`` field
inside the message, keep its own time.
"""

from __future__ import annotations

import struct
import zlib
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import IO, Any

import numpy as np
from mcap.data_stream import RecordBuilder
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    Chunk,
    ChunkIndex,
    DataEnd,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from headingkit.errors import RecordingError
from headingkit.recording.mcapfile import MAGIC

__all__ = ["COMPRESSIONS", "McapWriter", "Messages", "chunk_records", "chunk_records_plain"]

COMPRESSIONS = ("zstd", "lz4", "none")
"""Chunk compressions (``none`` is the empty compression string in the file)."""

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_HEAD_SIZE = _MESSAGE_HEAD.size  # 31
_BODY_FIXED = _HEAD_SIZE - 9  # channel id, sequence, log time, publish time
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, record length, channel id, entries length (bytes)


@dataclass(frozen=True, slots=True)
class Messages:
    """Messages of one channel to write: ``log_times`` (N,) int ns, ``payloads`` either (N, size) uint8 rows (a
    fixed-size, e.g. CDR, topic) or a sequence of N ``bytes`` (JSON), ``sequences`` (N,) publisher counters and
    ``publish_times`` (N,) int ns (None: the log times)."""

    channel_id: int
    log_times: np.ndarray
    payloads: np.ndarray | Sequence[bytes]
    sequences: np.ndarray
    publish_times: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.log_times.shape[0])

    @property
    def fixed_size(self) -> int | None:
        """Payload size when every payload has the same size as rows of an array, else None."""
        p = self.payloads
        return int(p.shape[1]) if isinstance(p, np.ndarray) else None

    def payload(self, i: int) -> bytes:
        p = self.payloads
        return p[i].tobytes() if isinstance(p, np.ndarray) else bytes(p[i])


@dataclass(frozen=True, slots=True)
class ChunkContent:
    """A chunk's uncompressed records and what its index needs: message count, log-time span (of the written,
    possibly raised, log times) and per channel the (N, 2) ``[log time, offset]`` MessageIndex entries."""

    records: bytes | bytearray | memoryview
    count: int
    start_ns: int
    end_ns: int
    index: dict[int, np.ndarray]


# ------------------------------------------------------------------------------------------- building a chunk
def chunk_records_plain(pieces: Sequence[Messages], latest_ns: int) -> ChunkContent:
    """The chunk's Message records, one message at a time: the method written out (see the module docstring).

    :func:`chunk_records` is the same with numpy (tested equal); this one documents what it does.
    """
    items = []
    for k, m in enumerate(pieces):
        publish = m.log_times if m.publish_times is None else m.publish_times
        for i in range(len(m)):
            t = int(m.log_times[i])
            items.append((t, m.channel_id, k, i, int(m.sequences[i]), int(publish[i]), m.payload(i)))
    items.sort(key=lambda item: item[:4])  # log time, then channel, then the order given
    out = bytearray()
    entries: dict[int, list[tuple[int, int]]] = {}
    for t, channel_id, _, _, sequence, publish_time, payload in items:
        log_time = max(t, latest_ns)  # never before what was written already
        entries.setdefault(channel_id, []).append((log_time, len(out)))
        out += _MESSAGE_HEAD.pack(
            Opcode.MESSAGE, _BODY_FIXED + len(payload), channel_id, sequence, log_time, publish_time
        )
        out += payload
    index = {c: np.array(e, dtype=np.uint64).reshape(-1, 2) for c, e in entries.items()}
    times = [max(item[0], latest_ns) for item in items]
    return ChunkContent(out, len(items), min(times, default=0), max(times, default=0), index)


def chunk_records(pieces: Sequence[Messages], latest_ns: int) -> ChunkContent:
    """The chunk's Message records in log-time order, built with numpy (same bytes as :func:`chunk_records_plain`).

    1. Sort every message by (log time, channel, order given) — one stable ``lexsort``.
    2. Each message's record size gives its offset in the chunk (a cumulative sum in sorted order).
    3. Each piece's records are built as one array (head + payload rows) and put at their offsets: fixed-size
       records with one fancy-index assignment into a sliding-window view of the chunk, JSON ones one by one.
    """
    pieces = _by_channel([m for m in pieces if len(m)])
    if not pieces:
        return ChunkContent(b"", 0, 0, 0, {})
    counts = [len(m) for m in pieces]
    times = np.concatenate([np.asarray(m.log_times, dtype=np.int64) for m in pieces])
    channels = np.concatenate([np.full(n, m.channel_id, dtype=np.int64) for m, n in zip(pieces, counts, strict=True)])
    sizes = np.concatenate([_record_sizes(m) for m in pieces])
    order = np.lexsort((channels, times))  # stable: equal (time, channel) keep the order given
    written = np.maximum(times[order], latest_ns)  # log times as written, sorted
    offsets_sorted = np.zeros(order.shape[0], dtype=np.int64)
    np.cumsum(sizes[order][:-1], out=offsets_sorted[1:])
    total = int(offsets_sorted[-1] + sizes[order][-1])
    rank = np.empty_like(order)
    rank[order] = np.arange(order.shape[0])
    offsets = offsets_sorted[rank]  # offset of each message, in the order given
    log_times = written[rank]
    out = np.empty(total, dtype=np.uint8)
    start = 0
    for m, n in zip(pieces, counts, strict=True):
        _place(out, m, offsets[start : start + n], log_times[start : start + n])
        start += n
    sorted_channels = channels[order]
    index = {}
    by_channel = np.argsort(sorted_channels, kind="stable")
    bounds = np.flatnonzero(np.diff(sorted_channels[by_channel])) + 1
    for sel in np.split(by_channel, bounds):
        entries = np.empty((sel.shape[0], 2), dtype=np.uint64)
        entries[:, 0] = written[sel]
        entries[:, 1] = offsets_sorted[sel]
        index[int(sorted_channels[sel[0]])] = entries
    return ChunkContent(out.data, int(order.shape[0]), int(written[0]), int(written[-1]), index)


def _by_channel(pieces: list[Messages]) -> list[Messages]:
    """The pieces of each channel joined into one, in the order given (a live chunk has ten blocks of each topic):
    the same records in the same order, since the sort keeps the given order only among equal channels."""
    grouped: dict[int, list[Messages]] = {}
    for m in pieces:
        grouped.setdefault(m.channel_id, []).append(m)
    out = []
    for channel_id, group in grouped.items():
        if len(group) == 1:
            out.append(group[0])
            continue
        sizes = {m.fixed_size for m in group}
        if len(sizes) == 1 and None not in sizes:
            payloads: np.ndarray | list[bytes] = np.concatenate([np.asarray(m.payloads) for m in group])
        else:
            payloads = [m.payload(i) for m in group for i in range(len(m))]
        publish = None
        if any(m.publish_times is not None for m in group):
            publish = np.concatenate([m.log_times if m.publish_times is None else m.publish_times for m in group])
        out.append(
            Messages(channel_id, np.concatenate([m.log_times for m in group]), payloads,
                     np.concatenate([m.sequences for m in group]), publish)
        )  # fmt: skip
    return out


def _record_sizes(m: Messages) -> np.ndarray:
    size = m.fixed_size
    if size is not None:
        return np.full(len(m), _HEAD_SIZE + size, dtype=np.int64)
    return np.fromiter((_HEAD_SIZE + len(p) for p in m.payloads), dtype=np.int64, count=len(m))


def _place(out: np.ndarray, m: Messages, offsets: np.ndarray, log_times: np.ndarray) -> None:
    """Write the records of ``m`` at ``offsets`` of ``out`` with the (possibly raised) ``log_times``."""
    publish = m.log_times if m.publish_times is None else m.publish_times
    size = m.fixed_size
    if size is None:
        for i, p in enumerate(m.payloads):
            head = _MESSAGE_HEAD.pack(
                Opcode.MESSAGE, _BODY_FIXED + len(p), m.channel_id, int(m.sequences[i]), int(log_times[i]),
                int(publish[i]),
            )  # fmt: skip
            o = int(offsets[i])
            out[o : o + _HEAD_SIZE] = np.frombuffer(head, dtype=np.uint8)
            out[o + _HEAD_SIZE : o + _HEAD_SIZE + len(p)] = np.frombuffer(bytes(p), dtype=np.uint8)
        return
    dtype = _record_dtype(size)
    records = np.empty(len(m), dtype=dtype)
    records["op"] = Opcode.MESSAGE
    records["len"] = _BODY_FIXED + size
    records["ch"] = m.channel_id
    records["seq"] = m.sequences
    records["lt"] = log_times
    records["pt"] = publish
    records["data"] = m.payloads
    # one window per byte of the chunk: window[o] is the record-sized slice starting at offset o
    windows = np.lib.stride_tricks.as_strided(out, shape=(out.shape[0] - dtype.itemsize + 1, dtype.itemsize),
                                              strides=(1, 1), writeable=True)  # fmt: skip
    windows[offsets] = records.view(np.uint8).reshape(len(m), dtype.itemsize)


_RECORD_DTYPES: dict[int, np.dtype[Any]] = {}


def _record_dtype(size: int) -> np.dtype[Any]:
    """The packed dtype of a Message record with a ``size``-byte payload."""
    dtype = _RECORD_DTYPES.get(size)
    if dtype is None:
        dtype = _RECORD_DTYPES[size] = np.dtype(
            [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("lt", "<u8"), ("pt", "<u8"),
             ("data", "u1", (size,))]
        )  # fmt: skip
    return dtype


# ------------------------------------------------------------------------------------------------ the writer
@dataclass(slots=True)
class _Summary:
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    attachment_indexes: list[AttachmentIndex] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    message_counts: dict[int, int] = field(default_factory=dict)
    message_count: int = 0
    start_ns: int = 0
    end_ns: int = 0
    attachment_count: int = 0
    metadata_count: int = 0


class McapWriter:
    """Write one MCAP file to ``stream`` (a binary file opened for writing; not closed here).

    Args:
        compression: chunk compression, ``zstd``, ``lz4`` (needs the lz4 package) or ``none``.
        zstd_level: zstd level (1 fastest … 19; mcap's own tools use 3).
        library: the Header's ``library`` (which software wrote the file).
        profile: the Header's ``profile`` (empty: none).

    Use: :meth:`start`, then any of :meth:`add_schema`, :meth:`add_channel`, :meth:`add_metadata`,
    :meth:`add_attachment`, :meth:`write_chunk`, then :meth:`finish`.
    """

    def __init__(
        self, stream: IO[bytes], *, compression: str = "zstd", zstd_level: int = 1, library: str, profile: str = ""
    ) -> None:
        if compression not in COMPRESSIONS:
            raise RecordingError(f"chunk compression {compression!r} must be one of {', '.join(COMPRESSIONS)}")
        self._stream = stream
        self._compression = compression
        self._compress = _compressor(compression, zstd_level)
        self._library = library
        self._profile = profile
        self._crc = 0
        self._pos = 0
        self._summary = _Summary()
        self._started = False
        self._finished = False

    @property
    def latest_ns(self) -> int:
        """The latest log time written so far (0 before the first message)."""
        return self._summary.end_ns

    @property
    def message_count(self) -> int:
        return self._summary.message_count

    def tell(self) -> int:
        """Bytes written so far."""
        return self._pos

    def _write(self, data: bytes | bytearray | memoryview) -> None:
        self._stream.write(data)
        self._crc = zlib.crc32(data, self._crc)
        self._pos += len(data)

    def _write_record(self, record: Any) -> int:
        """Write one mcap record; returns its offset."""
        builder = RecordBuilder()
        record.write(builder)
        offset = self._pos
        self._write(builder.end())
        return offset

    def _check_open(self) -> None:
        if not self._started or self._finished:
            raise RecordingError("MCAP writer: start() the file first; nothing can be added once it is finished")

    # ------------------------------------------------------------------------------------------------ records
    def start(self) -> None:
        """Write the magic and the Header."""
        if self._started:
            raise RecordingError("MCAP writer: already started")
        self._started = True
        self._write(MAGIC)
        self._write_record(Header(profile=self._profile, library=self._library))

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        """Write a Schema record; returns its id (from 1)."""
        self._check_open()
        schema = Schema(id=len(self._summary.schemas) + 1, name=name, encoding=encoding, data=data)
        self._write_record(schema)
        self._summary.schemas[schema.id] = schema
        return schema.id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: Mapping[str, str] | None = None
                    ) -> int:  # fmt: skip
        """Write a Channel record; returns its id (from 1)."""
        self._check_open()
        if schema_id and schema_id not in self._summary.schemas:
            raise RecordingError(f"MCAP writer: channel {topic} refers to schema {schema_id}, which was not added")
        channel = Channel(id=len(self._summary.channels) + 1, topic=topic, message_encoding=message_encoding,
                          schema_id=schema_id, metadata=dict(metadata or {}))  # fmt: skip
        self._write_record(channel)
        self._summary.channels[channel.id] = channel
        self._summary.message_counts.setdefault(channel.id, 0)
        return channel.id

    def add_metadata(self, name: str, data: Mapping[str, str]) -> None:
        self._check_open()
        builder = RecordBuilder()
        Metadata(name=name, metadata=dict(data)).write(builder)
        record = builder.end()
        self._summary.metadata_indexes.append(MetadataIndex(offset=self._pos, length=len(record), name=name))
        self._summary.metadata_count += 1
        self._write(record)

    def add_attachment(self, create_time: int, log_time: int, name: str, media_type: str, data: bytes) -> None:
        self._check_open()
        builder = RecordBuilder()
        Attachment(create_time=create_time, log_time=log_time, name=name, media_type=media_type, data=data).write(
            builder
        )
        record = builder.end()
        self._summary.attachment_indexes.append(
            AttachmentIndex(offset=self._pos, length=len(record), create_time=create_time, log_time=log_time,
                            data_size=len(data), name=name, media_type=media_type)
        )  # fmt: skip
        self._summary.attachment_count += 1
        self._write(record)

    def write_chunk(self, pieces: Sequence[Messages]) -> int:
        """Write ``pieces`` as one chunk (in log-time order, see the module docstring) with its message indexes.

        Returns the number of messages written (0: nothing given, no chunk written).
        """
        self._check_open()
        s = self._summary
        for m in pieces:
            if m.channel_id not in s.channels:
                raise RecordingError(f"MCAP writer: messages on channel {m.channel_id}, which was not added")
        content = chunk_records(pieces, s.end_ns if s.message_count else 0)
        if content.count == 0:
            return 0
        records = content.records
        crc = zlib.crc32(records)
        compressed = self._compress(records)
        chunk = Chunk(compression="" if self._compression == "none" else self._compression, data=compressed,
                      message_start_time=content.start_ns, message_end_time=content.end_ns,
                      uncompressed_crc=crc, uncompressed_size=len(records))  # fmt: skip
        chunk_start = self._pos
        self._write_record(chunk)
        chunk_length = self._pos - chunk_start
        index_offsets = {}
        index_start = self._pos
        parts: list[bytes] = []
        offset = index_start
        for channel_id in sorted(content.index):
            entries = content.index[channel_id].astype("<u8", copy=False).tobytes()
            index_offsets[channel_id] = offset
            head = _INDEX_HEAD.pack(Opcode.MESSAGE_INDEX, 2 + 4 + len(entries), channel_id, len(entries))
            parts += (head, entries)
            offset += len(head) + len(entries)
            s.message_counts[channel_id] = s.message_counts.get(channel_id, 0) + int(content.index[channel_id].shape[0])
        self._write(b"".join(parts))
        s.chunk_indexes.append(
            ChunkIndex(message_start_time=content.start_ns, message_end_time=content.end_ns,
                       chunk_start_offset=chunk_start, chunk_length=chunk_length,
                       message_index_offsets=index_offsets, message_index_length=self._pos - index_start,
                       compression=chunk.compression, compressed_size=len(compressed),
                       uncompressed_size=len(records))
        )  # fmt: skip
        if s.message_count == 0:
            s.start_ns = content.start_ns
        s.start_ns = min(s.start_ns, content.start_ns)
        s.end_ns = max(s.end_ns, content.end_ns)
        s.message_count += content.count
        return content.count

    def finish(self) -> None:
        """Write DataEnd, the summary, the Footer and the closing magic (the stream is flushed, not closed)."""
        self._check_open()
        self._finished = True
        self._write_record(DataEnd(data_section_crc=self._crc))
        s = self._summary
        summary_start = self._pos
        builder = RecordBuilder()
        offsets: list[SummaryOffset] = []

        def group(opcode: Opcode, records: Sequence[Any]) -> None:
            if not records:
                return
            start = builder.count
            for r in records:
                r.write(builder)
            offsets.append(SummaryOffset(group_opcode=opcode, group_start=summary_start + start,
                                         group_length=builder.count - start))  # fmt: skip

        stats = Statistics(
            message_count=s.message_count, schema_count=len(s.schemas), channel_count=len(s.channels),
            attachment_count=s.attachment_count, metadata_count=s.metadata_count, chunk_count=len(s.chunk_indexes),
            message_start_time=s.start_ns, message_end_time=s.end_ns, channel_message_counts=dict(s.message_counts),
        )  # fmt: skip
        group(Opcode.SCHEMA, list(s.schemas.values()))
        group(Opcode.CHANNEL, list(s.channels.values()))
        group(Opcode.STATISTICS, [stats])
        group(Opcode.CHUNK_INDEX, s.chunk_indexes)
        group(Opcode.ATTACHMENT_INDEX, s.attachment_indexes)
        group(Opcode.METADATA_INDEX, s.metadata_indexes)
        summary_offset_start = summary_start + builder.count
        for o in offsets:
            o.write(builder)
        summary = builder.end()
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", Opcode.FOOTER, 8 + 8 + 4, summary_start, summary_offset_start), crc)
        self._write(summary)
        self._write_record(Footer(summary_start=summary_start, summary_offset_start=summary_offset_start,
                                  summary_crc=crc))  # fmt: skip
        self._write(MAGIC)
        self._stream.flush()


def _compressor(compression: str, zstd_level: int) -> Any:
    if compression == "zstd":
        import zstandard

        return zstandard.ZstdCompressor(level=zstd_level).compress
    if compression == "lz4":
        try:
            import lz4.frame
        except ImportError as err:
            raise RecordingError("chunk compression 'lz4' needs the lz4 package (pip install lz4)") from err
        return lz4.frame.compress
    return bytes
