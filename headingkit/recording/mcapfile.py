"""Low-level MCAP file access: the summary fast path, a record-walking salvage reader and CRC-checked chunks.

The Python ``mcap`` package cannot read an unfinished file (no footer, no summary) and has no recover function.
:func:`scan` reads a file either from its summary (finished files) or by walking the data section record by record
(``salvage=True``, or when there is no usable summary). The walk keeps every complete record: each chunk is
decompressed and its CRC and inner framing checked; a damaged chunk whose framing is intact is dropped and the walk
goes on; the walk stops at the first record that is cut off or unreadable (the crash point).

Record layout (MCAP spec): magic ``\\x89MCAP0\\r\\n``, then records ``opcode:u8 length:u64 body``, ending with a
Footer record and the magic again.
"""

from __future__ import annotations

import io
import os
import struct
import threading
import zlib
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, BinaryIO

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import (
    Attachment,
    AttachmentIndex,
    Channel,
    ChunkIndex,
    Footer,
    Header,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
)

from headingkit.errors import RecordingError

__all__ = ["MAGIC", "ChunkRef", "McapContents", "SalvageReport", "read_chunk", "read_chunk_columns", "scan"]

MAGIC = b"\x89MCAP0\r\n"
_FOOTER_RECORD = 1 + 8 + 20
_TAIL = _FOOTER_RECORD + len(MAGIC)
_KNOWN_OPCODES = frozenset(int(op) for op in Opcode)
_HDR = struct.Struct("<BQ")
_MSG = struct.Struct("<HIQQ")
_CHUNK_HEAD = struct.Struct("<QQQII")


class _Corrupt(Exception):
    """A record that cannot be used (internal: turned into a report entry or a RecordingError)."""


@dataclass(slots=True)
class ChunkRef:
    """Where a chunk lives in a file and which log times it spans."""

    offset: int  # file offset of the Chunk record's opcode byte
    length: int  # body length
    start_ns: int
    end_ns: int
    order: int  # position among the file's chunks
    # file offset of each channel's MessageIndex record for this chunk (from the summary or found by the walk)
    index_offsets: dict[int, int] = field(default_factory=dict)
    channel_ids: frozenset[int] | None = None  # channels with messages in the chunk, when the walk saw them


@dataclass(slots=True)
class SalvageReport:
    """What a walk found in one file."""

    path: Path
    file_size: int
    finished: bool = False  # footer and closing magic present
    chunks_kept: int = 0
    chunks_dropped: int = 0
    messages: int = 0
    orphan_messages: int = 0  # messages whose channel definition was lost
    valid_end: int = 0  # end offset of the last usable record
    problem: str | None = None  # why the walk stopped early / what was dropped
    data_crc_ok: bool | None = None

    @property
    def lost_bytes(self) -> int:
        """Bytes after the last usable record."""
        return max(0, self.file_size - self.valid_end) if not self.finished else 0

    def describe(self) -> str:
        """One line for humans."""
        state = "finished" if self.finished else "unfinished"
        text = f"{self.path.name}: {state}, {self.chunks_kept} complete chunk(s), {self.messages} message(s) readable"
        if self.chunks_dropped:
            text += f", {self.chunks_dropped} damaged chunk(s) dropped"
        if self.orphan_messages:
            text += f", {self.orphan_messages} message(s) without channel dropped"
        if not self.finished and self.lost_bytes:
            text += f", last {self.lost_bytes} byte(s) unusable"
        if self.problem:
            text += f" ({self.problem})"
        return text

    def note(self) -> str:
        """One line for a command's notes about a salvaged input (path, chunks kept and dropped, the problem)."""
        why = f"; {self.problem}" if self.problem else ""
        return (
            f"{self.path}: unfinished recording salvaged ({self.chunks_kept} chunks kept, "
            f"{self.chunks_dropped} dropped{why})"
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "path": str(self.path),
            "file_size": self.file_size,
            "finished": self.finished,
            "chunks_kept": self.chunks_kept,
            "chunks_dropped": self.chunks_dropped,
            "messages": self.messages,
            "orphan_messages": self.orphan_messages,
            "valid_end": self.valid_end,
            "lost_bytes": self.lost_bytes,
            "problem": self.problem,
            "data_crc_ok": self.data_crc_ok,
        }


@dataclass(slots=True)
class McapContents:
    """Index of one MCAP file: definitions, chunk locations, attachments, metadata, counts."""

    path: Path
    file_size: int
    from_summary: bool
    header: Header | None = None
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    chunks: list[ChunkRef] = field(default_factory=list)
    # messages outside chunks: (log_time, channel_id, sequence, publish_time, data)
    loose_messages: list[tuple[int, int, int, int, bytes]] = field(default_factory=list)
    attachments: list[Attachment] = field(default_factory=list)
    metadata: list[Metadata] = field(default_factory=list)
    message_counts: dict[int, int] = field(default_factory=dict)  # channel id -> count
    start_ns: int | None = None
    end_ns: int | None = None
    compression: set[str] = field(default_factory=set)
    report: SalvageReport | None = None

    @property
    def message_count(self) -> int:
        return sum(self.message_counts.values())


# -------------------------------------------------------------------------------------------------- helpers
def _stream(body: bytes | memoryview) -> ReadDataStream:
    return ReadDataStream(io.BytesIO(body))


def _parse(cls: Any, body: bytes | memoryview) -> Any:
    try:
        return cls.read(_stream(body))
    except Exception as err:  # struct / unicode / EndOfFile from mcap's readers
        raise _Corrupt(f"unreadable {cls.__name__} record") from err


def _open(path: Path) -> tuple[BinaryIO, int]:
    try:
        f = open(path, "rb")  # returned to the caller, closed there
    except FileNotFoundError:
        raise RecordingError(f"{path}: no such file") from None
    except IsADirectoryError:
        raise RecordingError(f"{path} is a directory, not an MCAP file") from None
    except OSError as err:
        raise RecordingError(f"cannot open {path}: {err}") from err
    size = os.fstat(f.fileno()).st_size
    if size == 0:
        f.close()
        raise RecordingError(f"{path} is empty (0 bytes): not an MCAP recording")
    magic = f.read(len(MAGIC))
    if magic != MAGIC:
        f.close()
        raise RecordingError(f"{path} is not an MCAP file (it does not start with the MCAP magic bytes)")
    return f, size


_per_thread = threading.local()  # one reusable zstd decompressor per thread (making one costs ≈ 18 µs)


def _decompress(compression: str, data: bytes | memoryview, size: int) -> bytes:
    if compression == "":
        return bytes(data)
    if compression == "zstd":
        import zstandard

        decompressor = getattr(_per_thread, "zstd", None)
        if decompressor is None:
            decompressor = _per_thread.zstd = zstandard.ZstdDecompressor()
        try:
            return decompressor.decompress(data, max_output_size=size)
        except zstandard.ZstdError as err:
            raise _Corrupt(f"zstd data does not decompress ({err})") from err
    if compression == "lz4":
        try:
            import lz4.frame
        except ImportError:
            raise RecordingError("this recording uses lz4 chunks: install the lz4 package to read it") from None
        try:
            return lz4.frame.decompress(bytes(data))
        except RuntimeError as err:
            raise _Corrupt(f"lz4 data does not decompress ({err})") from err
    raise RecordingError(f"unsupported chunk compression {compression!r}")


def _chunk_records(body: bytes | memoryview) -> tuple[int, int, str, bytes]:
    """Decompress and CRC-check a Chunk body → (start_ns, end_ns, compression, records)."""
    try:
        start, end, usize, crc, clen = _CHUNK_HEAD.unpack_from(body, 0)
        pos = _CHUNK_HEAD.size
        compression = bytes(body[pos : pos + clen]).decode("utf-8")
        pos += clen
        (dlen,) = struct.unpack_from("<Q", body, pos)
        pos += 8
    except (struct.error, UnicodeDecodeError) as err:
        raise _Corrupt("unreadable chunk header") from err
    if pos + dlen > len(body):
        raise _Corrupt("chunk data longer than its record")
    records = _decompress(compression, memoryview(body)[pos : pos + dlen], usize)
    if len(records) != usize:
        raise _Corrupt(f"chunk decompresses to {len(records)} bytes, header says {usize}")
    if crc != 0:
        actual = zlib.crc32(records)
        if actual != crc:
            raise _Corrupt(f"chunk CRC mismatch (stored {crc:#010x}, computed {actual:#010x})")
    return start, end, compression, records


def _iter_inner(records: bytes) -> Iterator[tuple[int, int, int]]:
    """(opcode, body start, body end) of each record inside a chunk; _Corrupt on broken framing."""
    pos, n = 0, len(records)
    while pos < n:
        if pos + 9 > n:
            raise _Corrupt("record header cut inside chunk")
        op, length = _HDR.unpack_from(records, pos)
        pos += 9
        end = pos + length
        if end > n:
            raise _Corrupt("record runs past the end of its chunk")
        yield op, pos, end
        pos = end


def read_chunk(f: BinaryIO, ref: ChunkRef, path: Path) -> list[tuple[int, int, int, int, bytes]]:
    """Messages ``(log_time, channel_id, sequence, publish_time, data)`` of one chunk, in stored order; CRC-checked.

    Raises:
        RecordingError: the chunk is damaged (CRC mismatch, bad framing, cut off).
    """
    f.seek(ref.offset)
    head = f.read(9)
    body = f.read(ref.length)
    try:
        if len(head) < 9 or head[0] != Opcode.CHUNK or len(body) < ref.length:
            raise _Corrupt("chunk record is cut off or misplaced")
        _, _, _, records = _chunk_records(body)
        out = []
        for op, start, end in _iter_inner(records):
            if op == Opcode.MESSAGE:
                if end - start < _MSG.size:
                    raise _Corrupt("message record too short")
                channel_id, sequence, log_time, publish_time = _MSG.unpack_from(records, start)
                out.append((log_time, channel_id, sequence, publish_time, records[start + _MSG.size : end]))
        return out
    except _Corrupt as err:
        raise RecordingError(
            f"{path}: chunk at offset {ref.offset} is damaged: {err}; `headingkit logs repair` keeps the good chunks"
        ) from err


_MESSAGE_HEAD_SIZE = 9 + _MSG.size  # opcode, length, channel, sequence, log time, publish time
_INDEX_HEAD = struct.Struct("<BQHI")
_MESSAGE_HEAD = struct.Struct("<BQH")  # opcode, record length, channel id


def read_chunk_columns(
    f: BinaryIO, ref: ChunkRef, path: Path, wanted: dict[int, int]
) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    """The messages of the ``wanted`` channels (``{channel id: payload bytes}``) in one chunk, without a Python loop
    per message: ``{channel id: (log times (N,) uint64, payloads (N, size) uint8)}``, in stored order.

    Messages are located through the chunk's MessageIndex records (checked against the records they point at);
    a chunk without them is walked record by record. Every payload must have the channel's fixed size.

    Raises:
        RecordingError: the chunk or its index is damaged, or a message has another size.
    """
    try:
        f.seek(ref.offset)
        head = f.read(9)
        body = f.read(ref.length)
        if len(head) < 9 or head[0] != Opcode.CHUNK or len(body) < ref.length:
            raise _Corrupt("chunk record is cut off or misplaced")
        _, _, _, records = _chunk_records(body)
        buf = np.frombuffer(records, dtype=np.uint8)
        present = ref.channel_ids if ref.channel_ids is not None else frozenset(ref.index_offsets)
        channels = [c for c in wanted if c in present]
        if all(c in ref.index_offsets for c in channels):
            located = {c: _indexed(f, ref.index_offsets[c], c) for c in channels}
        else:
            located = _walk_offsets(records, set(channels))
        out = {}
        for c, (times, offsets) in located.items():
            out[c] = (times, _payloads(buf, offsets, c, wanted[c]))
        return out
    except _Corrupt as err:
        raise RecordingError(
            f"{path}: chunk at offset {ref.offset} is damaged: {err}; `headingkit logs repair` keeps the good chunks"
        ) from err


def _indexed(f: BinaryIO, offset: int, channel_id: int) -> tuple[np.ndarray, np.ndarray]:
    f.seek(offset)
    head = f.read(_INDEX_HEAD.size)
    if len(head) < _INDEX_HEAD.size:
        raise _Corrupt("message index cut off")
    op, _, cid, nbytes = _INDEX_HEAD.unpack(head)
    if op != Opcode.MESSAGE_INDEX or cid != channel_id or nbytes % 16:
        raise _Corrupt("message index does not match its chunk index entry")
    data = f.read(nbytes)
    if len(data) < nbytes:
        raise _Corrupt("message index cut off")
    entries = np.frombuffer(data, dtype="<u8").reshape(-1, 2)
    return entries[:, 0], entries[:, 1].astype(np.int64)


def _walk_offsets(records: bytes, channels: set[int]) -> dict[int, tuple[np.ndarray, np.ndarray]]:
    found: dict[int, tuple[list[int], list[int]]] = {c: ([], []) for c in channels}
    for op, start, end in _iter_inner(records):
        if op == Opcode.MESSAGE and end - start >= _MSG.size:
            channel_id, _, log_time, _ = _MSG.unpack_from(records, start)
            if channel_id in found:
                found[channel_id][0].append(log_time)
                found[channel_id][1].append(start - 9)
    return {c: (np.array(t, dtype=np.uint64), np.array(o, dtype=np.int64)) for c, (t, o) in found.items() if t}


def _payloads(buf: np.ndarray, offsets: np.ndarray, channel_id: int, size: int) -> np.ndarray:
    """(N, size) payload bytes of the message records starting at ``offsets``, after checking their heads (a view
    into ``buf`` when the records are back to back: callers concatenate the pieces anyway)."""
    n = offsets.shape[0]
    stride = _MESSAGE_HEAD_SIZE + size
    if n == 0:
        return np.empty((0, size), dtype=np.uint8)
    if int(offsets.min()) < 0 or int(offsets.max()) + stride > buf.shape[0]:
        raise _Corrupt("message index points outside its chunk")
    start = int(offsets[0])
    if np.all(np.diff(offsets) == stride):  # back-to-back records: a reshape, no gather
        records = buf[start : start + n * stride].reshape(n, stride)
    else:  # records of several topics interleaved in time order: take each record-sized window at its offset
        windows = np.lib.stride_tricks.as_strided(buf, shape=(buf.shape[0] - stride + 1, stride), strides=(1, 1),
                                                  writeable=False)  # fmt: skip
        records = windows[offsets]  # windows[o]: the record-sized slice at offset o (copied out by the take)
    # every record must be a Message of this channel with this channel's payload size
    expected = np.frombuffer(_MESSAGE_HEAD.pack(Opcode.MESSAGE, stride - 9, channel_id), dtype=np.uint8)
    heads = records[:, : expected.shape[0]]
    if not (heads == expected).all():
        bad = np.flatnonzero(np.any(heads != expected, axis=1))[0]
        op, length, cid = _MESSAGE_HEAD.unpack(heads[bad].tobytes())
        if op != Opcode.MESSAGE or cid != channel_id:
            raise _Corrupt("message index points at other records")
        raise _Corrupt(f"a message of channel {channel_id} has {length - _MSG.size} bytes, its layout {size}")
    return records[:, _MESSAGE_HEAD_SIZE:]


# ----------------------------------------------------------------------------------------------- summary path
def _read_summary(f: BinaryIO, path: Path, size: int) -> McapContents | None:
    """Contents from the summary section, or None when there is no usable (CRC-valid) summary."""
    if size < len(MAGIC) + _TAIL:
        return None
    f.seek(size - _TAIL)
    tail = f.read(_TAIL)
    if tail[-len(MAGIC) :] != MAGIC or tail[0] != Opcode.FOOTER:
        return None
    try:
        footer: Footer = _parse(Footer, tail[9:_FOOTER_RECORD])
    except _Corrupt:
        return None
    summary_end = size - _TAIL
    if footer.summary_start == 0 or not len(MAGIC) <= footer.summary_start <= summary_end:
        return None
    f.seek(footer.summary_start)
    summary = f.read(summary_end - footer.summary_start)
    if footer.summary_crc != 0:
        crc = zlib.crc32(summary)
        crc = zlib.crc32(tail[: 9 + 16], crc)
        if crc != footer.summary_crc:
            return None
    out = McapContents(path=path, file_size=size, from_summary=True)
    stats: Statistics | None = None
    attachment_indexes: list[AttachmentIndex] = []
    metadata_indexes: list[MetadataIndex] = []
    try:
        for op, start, end in _iter_inner(summary):
            body = memoryview(summary)[start:end]
            if op == Opcode.SCHEMA:
                s = _parse(Schema, body)
                out.schemas[s.id] = s
            elif op == Opcode.CHANNEL:
                c = _parse(Channel, body)
                out.channels[c.id] = c
            elif op == Opcode.CHUNK_INDEX:
                ci: ChunkIndex = _parse(ChunkIndex, body)
                out.chunks.append(
                    ChunkRef(
                        ci.chunk_start_offset,
                        ci.chunk_length - 9,
                        ci.message_start_time,
                        ci.message_end_time,
                        len(out.chunks),
                        dict(ci.message_index_offsets),
                    )
                )
                out.compression.add(ci.compression or "none")
            elif op == Opcode.STATISTICS:
                stats = _parse(Statistics, body)
            elif op == Opcode.ATTACHMENT_INDEX:
                attachment_indexes.append(_parse(AttachmentIndex, body))
            elif op == Opcode.METADATA_INDEX:
                metadata_indexes.append(_parse(MetadataIndex, body))
        if stats is None or (stats.message_count and not out.chunks):
            return None  # counts, or messages outside indexed chunks, need a full walk
        for index in attachment_indexes:
            out.attachments.append(_record_at(f, index.offset, index.length, Opcode.ATTACHMENT, Attachment))
        for meta in metadata_indexes:
            out.metadata.append(_record_at(f, meta.offset, meta.length, Opcode.METADATA, Metadata))
    except _Corrupt:
        return None
    out.message_counts = dict(stats.channel_message_counts)
    if stats.message_count:
        out.start_ns, out.end_ns = stats.message_start_time, stats.message_end_time
    f.seek(len(MAGIC))
    head = f.read(9)
    if len(head) == 9 and head[0] == Opcode.HEADER:
        (length,) = struct.unpack_from("<Q", head, 1)
        try:
            out.header = _parse(Header, f.read(length))
        except _Corrupt:
            out.header = None
    return out


def _record_at(f: BinaryIO, offset: int, length: int, opcode: int, cls: Any) -> Any:
    f.seek(offset)
    data = f.read(length)
    if len(data) != length or data[0] != opcode:
        raise _Corrupt(f"index points at no {cls.__name__} record")
    if cls is Attachment:
        _check_attachment_crc(data[9:])
    return _parse(cls, data[9:])


def _check_attachment_crc(body: bytes | memoryview) -> None:
    (stored,) = struct.unpack_from("<I", body, len(body) - 4)
    if stored != 0 and zlib.crc32(body[:-4]) != stored:
        raise _Corrupt("attachment CRC mismatch")


# -------------------------------------------------------------------------------------------------- walking
def _walk(f: BinaryIO, path: Path, size: int) -> McapContents:
    out = McapContents(path=path, file_size=size, from_summary=False)
    report = out.report = SalvageReport(path=path, file_size=size, valid_end=len(MAGIC))
    pos = len(MAGIC)
    data_crc = zlib.crc32(MAGIC)
    f.seek(pos)

    def note(problem: str) -> None:
        report.problem = problem if report.problem is None else f"{report.problem}; {problem}"

    def add_message(log_time: int, channel_id: int) -> bool:
        if channel_id not in out.channels:
            report.orphan_messages += 1
            return False
        out.message_counts[channel_id] = out.message_counts.get(channel_id, 0) + 1
        report.messages += 1
        out.start_ns = log_time if out.start_ns is None else min(out.start_ns, log_time)
        out.end_ns = log_time if out.end_ns is None else max(out.end_ns, log_time)
        return True

    while True:
        head = f.read(9)
        if len(head) == 0:
            note("file ends without a footer (recording was not finished)")
            break
        if len(head) < 9:
            note(f"file ends inside a record header at offset {pos}")
            break
        op, length = _HDR.unpack(head)
        if op not in _KNOWN_OPCODES:
            note(f"unknown or zeroed record (opcode {op:#04x}) at offset {pos}: data after it ignored")
            break
        if pos + 9 + length > size:
            name = Opcode(op).name.lower()
            note(f"{name} record at offset {pos} is cut off ({size - pos - 9} of {length} bytes present)")
            break
        body = f.read(length)
        try:
            if op == Opcode.DATA_END:
                (stored,) = struct.unpack_from("<I", body, 0)
                report.data_crc_ok = None if stored == 0 else stored == data_crc
                if report.data_crc_ok is False:
                    note("data section CRC mismatch (some record was altered)")
            data_crc = zlib.crc32(body, zlib.crc32(head, data_crc))
            if op == Opcode.HEADER:
                out.header = _parse(Header, body)
            elif op == Opcode.SCHEMA:
                s = _parse(Schema, body)
                out.schemas[s.id] = s
            elif op == Opcode.CHANNEL:
                c = _parse(Channel, body)
                out.channels[c.id] = c
            elif op == Opcode.MESSAGE:
                channel_id, sequence, log_time, publish_time = _MSG.unpack_from(body, 0)
                if add_message(log_time, channel_id):
                    out.loose_messages.append((log_time, channel_id, sequence, publish_time, bytes(body[_MSG.size :])))
            elif op == Opcode.CHUNK:
                _walk_chunk(out, body, pos, length, add_message, note)
            elif op == Opcode.MESSAGE_INDEX and out.chunks and len(body) >= 2:
                (channel_id,) = struct.unpack_from("<H", body, 0)
                out.chunks[-1].index_offsets[channel_id] = pos
            elif op == Opcode.ATTACHMENT:
                _check_attachment_crc(body)
                out.attachments.append(_parse(Attachment, body))
            elif op == Opcode.METADATA:
                out.metadata.append(_parse(Metadata, body))
            elif op == Opcode.FOOTER:
                report.finished = f.read(len(MAGIC)) == MAGIC
                if not report.finished:
                    note("footer not followed by the closing magic")
        except (_Corrupt, struct.error) as err:
            note(f"{Opcode(op).name.lower()} record at offset {pos} dropped: {err}")
        pos += 9 + length
        report.valid_end = pos + (len(MAGIC) if report.finished else 0)
        if op == Opcode.FOOTER:
            break
    return out


def _walk_chunk(out: McapContents, body: bytes, pos: int, length: int, add_message: Any, note: Any) -> None:
    report = out.report
    if report is None:  # pragma: no cover - set by _walk
        raise RecordingError("internal: chunk walked without a report")
    try:
        start, end, compression, records = _chunk_records(body)
        defs: list[tuple[int, Any]] = []
        times: list[tuple[int, int]] = []
        for op, a, b in _iter_inner(records):
            if op == Opcode.SCHEMA:
                defs.append((op, _parse(Schema, records[a:b])))
            elif op == Opcode.CHANNEL:
                defs.append((op, _parse(Channel, records[a:b])))
            elif op == Opcode.MESSAGE:
                if b - a < _MSG.size:
                    raise _Corrupt("message record too short")
                channel_id, _, log_time, _ = _MSG.unpack_from(records, a)
                times.append((log_time, channel_id))
    except _Corrupt as err:
        report.chunks_dropped += 1
        note(f"chunk at offset {pos} dropped: {err}")
        return
    for op, record in defs:
        (out.schemas if op == Opcode.SCHEMA else out.channels)[record.id] = record
    for log_time, channel_id in times:
        add_message(log_time, channel_id)
    channel_ids = frozenset(channel_id for _, channel_id in times)
    out.chunks.append(ChunkRef(pos, length, start, end, len(out.chunks), channel_ids=channel_ids))
    out.compression.add(compression or "none")
    report.chunks_kept += 1


def scan(path: str | os.PathLike[str], *, salvage: bool = False) -> McapContents:
    """Index an MCAP file: from its summary when finished and intact, otherwise by walking it.

    ``salvage=True`` always walks (needed to find damaged chunks in a finished file). A walked file has
    ``report`` set.

    Raises:
        RecordingError: the file is missing, empty or not MCAP.
    """
    p = Path(path)
    f, size = _open(p)
    with f:
        if not salvage:
            contents = _read_summary(f, p, size)
            if contents is not None:
                return contents
        f.seek(0)
        return _walk(f, p, size)
