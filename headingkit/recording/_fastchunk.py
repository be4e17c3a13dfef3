"""A faster mcap ``Writer``: cheaper ``add_message`` (one ``struct.pack`` per message), whole blocks of messages
(``add_block``), and chunks compressed at a chosen zstd level.

mcap's :class:`~mcap.writer.Writer` builds a ``Message`` dataclass per call and writes its record through nine
small ``RecordBuilder`` calls plus a length back-patch; at ~1600 messages/s that is about a third of the recorder's
CPU; and it always compresses chunks at zstd level 3. :class:`FastWriter` keeps mcap's Writer for everything else
(schemas, channels, indexes, summary), does the message bookkeeping inline and finishes chunks itself with the
same records. At level 3 the output is tested byte-for-byte against the stock Writer. It relies on private
attributes of mcap's Writer (its statistics, chunk builder, stream and record builder); when a future mcap release
changes them, :class:`FastWriter` falls back to the stock methods.
"""

from __future__ import annotations

import functools
import struct
import zlib
from typing import Any

import numpy as np
import zstandard
from mcap.opcode import Opcode
from mcap.records import Chunk, ChunkIndex
from mcap.writer import CompressionType, IndexType, Writer

__all__ = ["FastWriter"]

_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, record length, channel id, sequence, log time, publish time
_MESSAGE_OPCODE = 0x05
_MESSAGE_FIXED = 2 + 4 + 8 + 8


class _MessageIndex:
    """A chunk's MessageIndex for one channel that also takes whole blocks of entries as numpy arrays.

    Same record as mcap's ``MessageIndex.write`` (entries in insertion order), written with one ``write`` of the
    packed entries instead of two calls per entry — the index of a one-hour 200 Hz drive has millions of them.
    """

    __slots__ = ("_parts", "channel_id", "records")

    def __init__(self, channel_id: int) -> None:
        self.channel_id = channel_id
        self.records: list[tuple[int, int]] = []  # single entries appended since the last block
        self._parts: list[np.ndarray] = []

    def add_block(self, log_times: np.ndarray, offsets: np.ndarray) -> None:
        if self.records:
            self._parts.append(np.array(self.records, dtype="<u8").reshape(-1, 2))
            self.records = []
        self._parts.append(np.column_stack((log_times, offsets)).astype("<u8"))

    def write(self, stream: Any) -> None:
        parts = self._parts
        if self.records:
            parts = [*parts, np.array(self.records, dtype="<u8").reshape(-1, 2)]
        entries = np.concatenate(parts).tobytes() if parts else b""
        stream.start_record(Opcode.MESSAGE_INDEX)
        stream.write2(self.channel_id)
        stream.write4(len(entries))
        stream.write(entries)
        stream.finish_record()


def _extend_spans(stats: Any, builder: Any, t_min: int, t_max: int) -> None:
    """Widen the file statistics' and the open chunk's log-time span to [t_min, t_max] (before counting them)."""
    if stats.message_count == 0 or t_min < stats.message_start_time:
        stats.message_start_time = t_min
    if t_max > stats.message_end_time:
        stats.message_end_time = t_max
    if builder.num_messages == 0:
        builder.message_start_time, builder.message_end_time = t_min, t_max
    else:
        builder.message_start_time = min(builder.message_start_time, t_min)
        builder.message_end_time = max(builder.message_end_time, t_max)


@functools.cache
def _record_template(channel_id: int, size: int) -> tuple[np.dtype[Any], np.ndarray]:
    """The packed dtype of a Message record with a ``size``-byte payload, and a record with its constant head."""
    record = np.dtype(
        [("op", "u1"), ("len", "<u8"), ("ch", "<u2"), ("seq", "<u4"), ("lt", "<u8"), ("pt", "<u8"),
         ("data", "u1", (size,))]
    )  # fmt: skip
    head = np.zeros(1, dtype=record)
    head["op"] = _MESSAGE_OPCODE
    head["len"] = _MESSAGE_FIXED + size
    head["ch"] = channel_id
    return record, head


ZSTD_LEVEL = 3
"""mcap's own zstd level (``zstandard.compress``' default); :class:`FastWriter` can use another."""


class FastWriter(Writer):
    """mcap Writer with a cheaper ``add_message`` (chunked mode) and a choice of zstd level; otherwise identical.

    ``zstd_level``: the chunk compression level when compressing with zstd (1 fastest … 22 smallest; mcap itself
    always uses 3). At the default 3 the file is byte-identical to mcap's Writer.
    """

    def __init__(self, *args: Any, zstd_level: int = ZSTD_LEVEL, **kwargs: Any) -> None:
        super().__init__(*args, **kwargs)
        self._zstd = zstandard.ZstdCompressor(level=zstd_level)
        stats = getattr(self, "_Writer__statistics", None)
        builder = getattr(self, "_Writer__chunk_builder", None)
        chunk_size = getattr(self, "_Writer__chunk_size", None)
        finalize = getattr(self, "_Writer__finalize_chunk", None)
        usable = (
            stats is not None
            and builder is not None
            and isinstance(chunk_size, int)
            and callable(finalize)
            and all(hasattr(stats, a) for a in ("message_count", "message_start_time", "channel_message_counts"))
            and all(hasattr(builder, a) for a in ("record_writer", "message_indices", "num_messages"))
        )
        # mcap's Writer keeps these private and untyped: held as Any, used only when all of them are there
        self._fast: tuple[Any, Any, Any, Any] | None = (stats, builder, chunk_size, finalize) if usable else None
        own = ("compression", "enable_crcs", "flush", "stream", "record_builder", "index_types", "chunk_indices")
        self._own_chunks = usable and all(hasattr(self, f"_Writer__{name}") for name in own)

    def add_message(self, channel_id: int, log_time: int, data: bytes, publish_time: int, sequence: int = 0) -> None:
        fast = self._fast
        if fast is None:
            super().add_message(channel_id, log_time, data, publish_time, sequence)
            return
        stats, builder, chunk_size, finalize = fast
        _extend_spans(stats, builder, log_time, log_time)
        stats.channel_message_counts[channel_id] += 1
        stats.message_count += 1
        index = builder.message_indices.get(channel_id)
        if index is None:
            index = builder.message_indices[channel_id] = _MessageIndex(channel_id)
        records = builder.record_writer
        index.records.append((log_time, records.count))
        builder.num_messages += 1
        records.write(
            _MESSAGE_HEAD.pack(
                _MESSAGE_OPCODE, _MESSAGE_FIXED + len(data), channel_id, sequence, log_time, publish_time
            )
        )
        records.write(data)
        if records.count > chunk_size:
            finalize()

    def add_batch(self, log_time: int, items: list[tuple[int, int, bytes]]) -> None:
        """Add ``(channel_id, sequence, data)`` messages that share one log (= publish) time, in order.

        Same records as calling :meth:`add_message` for each; the chunk-size check runs once after the batch.
        """
        fast = self._fast
        if fast is None:
            for channel_id, sequence, data in items:
                super().add_message(channel_id, log_time, data, log_time, sequence)
            return
        stats, builder, chunk_size, finalize = fast
        _extend_spans(stats, builder, log_time, log_time)
        stats.message_count += len(items)
        builder.num_messages += len(items)
        counts = stats.channel_message_counts
        indices = builder.message_indices
        records = builder.record_writer
        offset = records.count
        pack = _MESSAGE_HEAD.pack
        parts = []
        for channel_id, sequence, data in items:
            counts[channel_id] += 1
            index = indices.get(channel_id)
            if index is None:
                index = indices[channel_id] = _MessageIndex(channel_id)
            index.records.append((log_time, offset))
            size = _MESSAGE_FIXED + len(data)
            parts.append(pack(_MESSAGE_OPCODE, size, channel_id, sequence, log_time, log_time))
            parts.append(data)
            offset += 9 + size
        records.write(b"".join(parts))
        if records.count > chunk_size:
            finalize()

    def add_block(self, channel_id: int, log_times: np.ndarray, rows: np.ndarray, first_sequence: int) -> None:
        """Add ``len(log_times)`` messages of one channel at once; ``rows``: (N, size) uint8 payloads.

        Log time = publish time; sequences count up from ``first_sequence``. The records are built as one numpy
        structured array (the same bytes :meth:`add_message` writes); the chunk-size check runs once at the end.
        """
        n = int(log_times.shape[0])
        if n == 0:
            return
        size = int(rows.shape[1])
        fast = self._fast
        if fast is None:
            for i in range(n):
                t = int(log_times[i])
                super().add_message(channel_id, t, rows[i].tobytes(), t, first_sequence + i)
            return
        stats, builder, chunk_size, finalize = fast
        record, head = _record_template(channel_id, size)
        out = np.repeat(head, n)
        out["seq"] = np.arange(first_sequence, first_sequence + n, dtype=np.uint32)
        out["lt"] = log_times
        out["pt"] = log_times
        out["data"] = rows
        _extend_spans(stats, builder, int(log_times.min()), int(log_times.max()))
        stats.message_count += n
        stats.channel_message_counts[channel_id] += n
        builder.num_messages += n
        index = builder.message_indices.get(channel_id)
        if index is None:
            index = builder.message_indices[channel_id] = _MessageIndex(channel_id)
        records = builder.record_writer
        offsets = records.count + np.arange(n, dtype=np.int64) * record.itemsize
        index.add_block(log_times, offsets)
        records.write(out.data.cast("B"))  # the record bytes, without an intermediate bytes copy
        if records.count > chunk_size:
            finalize()

    def _Writer__finalize_chunk(self) -> None:  # overrides mcap's private method of that (mangled) name
        """mcap's ``__finalize_chunk`` (Chunk, then its MessageIndex records, then the ChunkIndex kept for the
        summary), compressing with this writer's zstd level."""
        own = getattr(self, "_own_chunks", False)
        if not own or self._Writer__compression != CompressionType.ZSTD:  # type: ignore[attr-defined]
            super()._Writer__finalize_chunk()  # type: ignore[misc]
            return
        builder = self._Writer__chunk_builder  # type: ignore[attr-defined]
        if not builder or builder.num_messages == 0:
            return
        self._Writer__statistics.chunk_count += 1  # type: ignore[attr-defined]
        chunk_data = builder.end()
        compressed = self._zstd.compress(chunk_data)
        chunk = Chunk(
            compression="zstd",
            data=compressed,
            message_start_time=builder.message_start_time,
            message_end_time=builder.message_end_time,
            uncompressed_crc=zlib.crc32(chunk_data) if self._Writer__enable_crcs else 0,  # type: ignore[attr-defined]
            uncompressed_size=len(chunk_data),
        )
        stream, records = self._Writer__stream, self._Writer__record_builder  # type: ignore[attr-defined]
        self._Writer__flush()  # type: ignore[attr-defined]
        chunk_start = stream.tell()
        chunk.write(records)
        index = ChunkIndex(
            message_start_time=chunk.message_start_time,
            message_end_time=chunk.message_end_time,
            chunk_start_offset=chunk_start,
            chunk_length=records.count,
            message_index_offsets={},
            message_index_length=0,
            compression=chunk.compression,
            compressed_size=len(compressed),
            uncompressed_size=chunk.uncompressed_size,
        )
        self._Writer__flush()  # type: ignore[attr-defined]
        index_start = stream.tell()
        if self._Writer__index_types & IndexType.MESSAGE:  # type: ignore[attr-defined]
            for channel_id, message_index in builder.message_indices.items():
                index.message_index_offsets[channel_id] = index_start + records.count
                message_index.write(records)
        index.message_index_length = records.count
        self._Writer__flush()  # type: ignore[attr-defined]
        self._Writer__chunk_indices.append(index)  # type: ignore[attr-defined]
        builder.reset()
