"""An MCAP conformance check: what the official MCAP tools' ``doctor`` checks, plus the summary and index details.

:func:`check` walks a file record by record (its own framing; record bodies parsed by mcap's public
:mod:`mcap.records`) and reports *errors* (the file is wrong) and *warnings* (legal but unhelpful, e.g. messages
whose log time goes backwards in file order — a streaming reader then sees them out of order). A file headingkit
writes, rotates, repairs or replays has neither.

Checked:

* framing: the magic at both ends, Header first, DataEnd then Footer, every record complete;
* definitions: schema ids ≠ 0, no empty encoding with data, every channel's schema present, no record defined
  twice in the data section, the summary repeating exactly what the data section defines;
* messages: the channel known before its first message; log times never decreasing in file order;
* chunks: decompression, uncompressed size and CRC, only schema/channel/message records inside, message start/end
  time = the earliest/latest log time inside, every message in its channel's MessageIndex at its offset with its
  log time and no index entry pointing elsewhere;
* summary: a ChunkIndex for every chunk, matching it (offset, length, times, compression, sizes, message index
  offsets); Statistics equal to the contents (message, per-channel, chunk, schema, channel, attachment and metadata
  counts, start and end time); attachment and metadata indexes pointing at their records; summary offsets
  pointing at groups of their opcode; the data section CRC (DataEnd) and the summary CRC (Footer).
"""

from __future__ import annotations

import io
import os
import struct
import zlib
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.data_stream import ReadDataStream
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
    Message,
    MessageIndex,
    Metadata,
    MetadataIndex,
    Schema,
    Statistics,
    SummaryOffset,
)

from headingkit.errors import RecordingError
from headingkit.recording.mcapfile import MAGIC

__all__ = ["Conformance", "check"]

_HEAD = struct.Struct("<BQ")
_PARSERS: dict[int, Any] = {
    Opcode.HEADER: Header, Opcode.FOOTER: Footer, Opcode.SCHEMA: Schema, Opcode.CHANNEL: Channel,
    Opcode.MESSAGE: Message, Opcode.CHUNK: Chunk, Opcode.MESSAGE_INDEX: MessageIndex, Opcode.CHUNK_INDEX: ChunkIndex,
    Opcode.ATTACHMENT: Attachment, Opcode.ATTACHMENT_INDEX: AttachmentIndex, Opcode.STATISTICS: Statistics,
    Opcode.METADATA: Metadata, Opcode.METADATA_INDEX: MetadataIndex, Opcode.SUMMARY_OFFSET: SummaryOffset,
    Opcode.DATA_END: DataEnd,
}  # fmt: skip


@dataclass(slots=True)
class Conformance:
    """What :func:`check` found in one file."""

    path: Path
    errors: list[str] = field(default_factory=list)
    warnings: list[str] = field(default_factory=list)
    messages: int = 0
    chunks: int = 0

    @property
    def ok(self) -> bool:
        """No error and no warning."""
        return not self.errors and not self.warnings

    def __str__(self) -> str:
        lines = [f"{self.path}: {len(self.errors)} error(s), {len(self.warnings)} warning(s) "
                 f"({self.messages} messages in {self.chunks} chunks)"]  # fmt: skip
        lines += [f"  error: {e}" for e in self.errors[:20]] + [f"  warning: {w}" for w in self.warnings[:20]]
        hidden = max(0, len(self.errors) - 20) + max(0, len(self.warnings) - 20)
        if hidden:
            lines.append(f"  … and {hidden} more")
        return "\n".join(lines)


_MESSAGE_HEAD = struct.Struct("<HIQQ")  # channel id, sequence, log time, publish time


def _parse(opcode: int, body: bytes | memoryview) -> Any:
    if opcode == Opcode.MESSAGE:  # the most frequent record: its fixed head only (the payload is not looked at)
        channel_id, sequence, log_time, publish_time = _MESSAGE_HEAD.unpack_from(body, 0)
        return Message(channel_id=channel_id, sequence=sequence, log_time=log_time, publish_time=publish_time,
                       data=b"")  # fmt: skip
    return _PARSERS[opcode].read(ReadDataStream(io.BytesIO(bytes(body))))


def _records(data: bytes | memoryview, start: int, end: int) -> list[tuple[int, int, int]]:
    """(opcode, offset of the record, body length) of the records in ``data[start:end]``; stops at a cut record."""
    out = []
    pos = start
    while pos + 9 <= end:
        op, length = _HEAD.unpack_from(data, pos)
        if pos + 9 + length > end:
            raise ValueError(f"record at offset {pos} (opcode {op:#04x}) runs past the end")
        out.append((op, pos, length))
        pos += 9 + length
    if pos != end:
        raise ValueError(f"{end - pos} stray byte(s) at offset {pos}")
    return out


@dataclass(slots=True)
class _State:
    report: Conformance
    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    latest: int = -1
    min_time: int | None = None
    max_time: int | None = None
    counts: dict[int, int] = field(default_factory=dict)
    chunks: dict[int, tuple[Chunk, set[int]]] = field(default_factory=dict)  # by offset: the chunk, its channels
    attachments: dict[int, Attachment] = field(default_factory=dict)
    metadata: dict[int, Metadata] = field(default_factory=dict)
    summary_schemas: dict[int, Schema] = field(default_factory=dict)
    summary_channels: dict[int, Channel] = field(default_factory=dict)
    chunk_indexes: list[ChunkIndex] = field(default_factory=list)
    attachment_indexes: list[AttachmentIndex] = field(default_factory=list)
    metadata_indexes: list[MetadataIndex] = field(default_factory=list)
    summary_offsets: list[SummaryOffset] = field(default_factory=list)
    statistics: list[Statistics] = field(default_factory=list)
    index_offsets: dict[int, dict[int, int]] = field(default_factory=dict)  # chunk offset → channel → record offset

    def error(self, text: str) -> None:
        self.report.errors.append(text)

    def warn(self, text: str) -> None:
        self.report.warnings.append(text)

    def schema(self, s: Schema, in_summary: bool) -> None:
        if s.id == 0:
            self.error("Schema id 0 is reserved")
        if s.encoding == "" and s.data:
            self.error(f"Schema {s.id} has an empty encoding but data")
        if in_summary:
            if self.schemas.get(s.id) != s:
                self.error(f"Schema {s.id} in the summary differs from (or is missing in) the data section")
            self.summary_schemas[s.id] = s
        else:
            if s.id in self.schemas:
                self.warn(f"Schema {s.id} defined twice in the data section")
            self.schemas[s.id] = s

    def channel(self, c: Channel, in_summary: bool) -> None:
        if c.schema_id != 0 and c.schema_id not in self.schemas:
            self.error(f"Channel {c.id} ({c.topic}) refers to schema {c.schema_id}, which is not defined before it")
        if in_summary:
            if self.channels.get(c.id) != c:
                self.error(f"Channel {c.id} in the summary differs from (or is missing in) the data section")
            self.summary_channels[c.id] = c
        else:
            if c.id in self.channels:
                self.warn(f"Channel {c.id} defined twice in the data section")
            self.channels[c.id] = c
            self.counts.setdefault(c.id, 0)

    def message(self, m: Message) -> None:
        channel = self.channels.get(m.channel_id)
        if channel is None:
            self.error(f"a message on channel {m.channel_id} comes before that channel's record")
        topic = channel.topic if channel is not None else "?"
        if m.log_time < self.latest:
            self.warn(f"Message.log_time {m.log_time} on {topic!r} is less than the latest log time {self.latest}")
        self.latest = max(self.latest, m.log_time)
        self.min_time = m.log_time if self.min_time is None else min(self.min_time, m.log_time)
        self.max_time = m.log_time if self.max_time is None else max(self.max_time, m.log_time)
        self.counts[m.channel_id] = self.counts.get(m.channel_id, 0) + 1
        self.report.messages += 1


def _decompress(chunk: Chunk) -> bytes:
    if chunk.compression == "":
        return bytes(chunk.data)
    if chunk.compression == "zstd":
        import zstandard

        return zstandard.ZstdDecompressor().decompress(chunk.data, max_output_size=chunk.uncompressed_size)
    if chunk.compression == "lz4":
        import lz4.frame

        return bytes(lz4.frame.decompress(chunk.data))
    raise ValueError(f"unknown compression {chunk.compression!r}")


def _check_chunk(st: _State, chunk: Chunk, offset: int, indexes: dict[int, MessageIndex]) -> set[int]:
    """Check one chunk's contents against its header and its MessageIndex records; returns its channels."""
    where = f"chunk at offset {offset}"
    try:
        data = _decompress(chunk)
    except Exception as err:
        st.error(f"{where} does not decompress: {err}")
        return set()
    if len(data) != chunk.uncompressed_size:
        st.error(f"{where}: decompressed size {len(data)} != uncompressed_size {chunk.uncompressed_size}")
        return set()
    if chunk.uncompressed_crc and zlib.crc32(data) != chunk.uncompressed_crc:
        st.error(f"{where}: CRC mismatch")
        return set()
    try:
        records = _records(data, 0, len(data))
    except ValueError as err:
        st.error(f"{where}: {err}")
        return set()
    entries = {c: {int(o): int(t) for t, o in ix.records} for c, ix in indexes.items()}
    for c, ix in indexes.items():
        if len(entries[c]) != len(ix.records):
            st.error(f"{where}: MessageIndex of channel {c} lists an offset twice")
    seen: dict[int, set[int]] = {}
    lo = hi = None
    for op, pos, length in records:
        body = memoryview(data)[pos + 9 : pos + 9 + length]
        if op == Opcode.SCHEMA:
            st.schema(_parse(op, body), in_summary=False)
        elif op == Opcode.CHANNEL:
            st.channel(_parse(op, body), in_summary=False)
        elif op == Opcode.MESSAGE:
            m = _parse(op, body)
            st.message(m)
            lo = m.log_time if lo is None else min(lo, m.log_time)
            hi = m.log_time if hi is None else max(hi, m.log_time)
            seen.setdefault(m.channel_id, set()).add(pos)
            index = entries.get(m.channel_id)
            if index is None:
                st.warn(f"{where}: no MessageIndex record for channel {m.channel_id}")
                entries[m.channel_id] = {}
            elif pos not in index:
                st.warn(f"{where}: message of channel {m.channel_id} at offset {pos} is not in its MessageIndex")
            elif index[pos] != m.log_time:
                st.error(f"{where}: MessageIndex of channel {m.channel_id} says log time {index[pos]} at offset "
                         f"{pos}, the message has {m.log_time}")  # fmt: skip
        else:
            st.error(f"{where}: record with opcode {op:#04x} is not allowed inside a chunk")
    for c, index in entries.items():
        extra = set(index) - seen.get(c, set())
        if extra:
            st.error(f"{where}: MessageIndex of channel {c} has {len(extra)} entries that point at no message of it")
    if lo is not None and (lo != chunk.message_start_time or hi != chunk.message_end_time):
        st.error(f"{where}: message start/end time {chunk.message_start_time}/{chunk.message_end_time}, the "
                 f"messages span {lo}/{hi}")  # fmt: skip
    return set(seen)


def check(path: str | os.PathLike[str]) -> Conformance:
    """Check one MCAP file (see the module docstring).

    Raises:
        RecordingError: the file cannot be read.
    """
    p = Path(path)
    try:
        data = p.read_bytes()
    except OSError as err:
        raise RecordingError(f"cannot read {p}: {err}") from err
    report = Conformance(p)
    st = _State(report)
    if not data.startswith(MAGIC):
        st.error("the file does not start with the MCAP magic")
        return report
    if not data.endswith(MAGIC) or len(data) < 2 * len(MAGIC):
        st.error("the file does not end with the MCAP magic (unfinished?)")
        end = len(data)
    else:
        end = len(data) - len(MAGIC)
    try:
        records = _records(data, len(MAGIC), end)
    except ValueError as err:
        st.error(str(err))
        return report
    if not records or records[0][0] != Opcode.HEADER:
        st.error("the first record is not a Header")
    data_end_at: int | None = None
    footer: Footer | None = None
    last_chunk: tuple[Chunk, int] | None = None
    chunk_indexes: dict[int, MessageIndex] = {}
    in_summary = False
    message_outside = False

    def close_chunk() -> None:
        nonlocal last_chunk, chunk_indexes
        if last_chunk is not None:
            chunk, offset = last_chunk
            channels = _check_chunk(st, chunk, offset, chunk_indexes)
            st.chunks[offset] = (chunk, channels)
            report.chunks += 1
        last_chunk, chunk_indexes = None, {}

    for op, pos, length in records:
        body = memoryview(data)[pos + 9 : pos + 9 + length]
        if op != Opcode.MESSAGE_INDEX:
            close_chunk()
        if op not in _PARSERS:
            continue  # unknown opcodes are allowed (the spec reserves them for extensions)
        try:
            record = _parse(op, body)
        except Exception as err:
            st.error(f"{Opcode(op).name} record at offset {pos} does not parse: {err}")
            continue
        if footer is not None:
            st.error(f"{Opcode(op).name} record after the Footer")
        if op == Opcode.SCHEMA:
            st.schema(record, in_summary)
        elif op == Opcode.CHANNEL:
            st.channel(record, in_summary)
        elif op == Opcode.MESSAGE:
            message_outside = True
            st.message(record)
        elif op == Opcode.CHUNK:
            if in_summary:
                st.error(f"chunk at offset {pos} in the summary section")
            last_chunk = (record, pos)
        elif op == Opcode.MESSAGE_INDEX:
            if last_chunk is None:
                st.error(f"MessageIndex at offset {pos} does not follow a chunk")
            elif record.channel_id in chunk_indexes:
                st.warn(f"two MessageIndex records for channel {record.channel_id} after the chunk at {last_chunk[1]}")
            else:
                chunk_indexes[record.channel_id] = record
                st.index_offsets.setdefault(last_chunk[1], {})[record.channel_id] = pos
        elif op == Opcode.ATTACHMENT:
            st.attachments[pos] = record
            stored = struct.unpack_from("<I", body, len(body) - 4)[0]
            if stored and zlib.crc32(body[:-4]) != stored:
                st.error(f"attachment {record.name!r} at offset {pos}: CRC mismatch")
        elif op == Opcode.METADATA:
            st.metadata[pos] = record
        elif op == Opcode.DATA_END:
            data_end_at = pos
            in_summary = True
            crc = zlib.crc32(data[:pos])
            if record.data_section_crc and record.data_section_crc != crc:
                st.error("data section CRC mismatch (DataEnd)")
        elif op == Opcode.CHUNK_INDEX:
            st.chunk_indexes.append(record)
        elif op == Opcode.ATTACHMENT_INDEX:
            st.attachment_indexes.append(record)
        elif op == Opcode.METADATA_INDEX:
            st.metadata_indexes.append(record)
        elif op == Opcode.STATISTICS:
            st.statistics.append(record)
        elif op == Opcode.SUMMARY_OFFSET:
            st.summary_offsets.append(record)
        elif op == Opcode.FOOTER:
            footer = record
            _check_footer(st, data, record, pos)
    close_chunk()
    if data_end_at is None:
        st.error("no DataEnd record")
    if footer is None:
        st.error("no Footer record")
    if message_outside and st.chunk_indexes:
        st.warn("messages outside chunks in an indexed file: indexed readers miss them")
    _check_summary(st, data)
    return report


def _check_footer(st: _State, data: bytes, footer: Footer, pos: int) -> None:
    if footer.summary_start == 0:
        return
    if footer.summary_crc:
        crc = zlib.crc32(data[footer.summary_start : pos])
        crc = zlib.crc32(data[pos : pos + 9 + 16], crc)
        if crc != footer.summary_crc:
            st.error("summary CRC mismatch (Footer)")


def _check_summary(st: _State, data: bytes) -> None:
    chunks = st.chunks
    if st.chunk_indexes or st.statistics:
        indexed = {ci.chunk_start_offset for ci in st.chunk_indexes}
        for offset in chunks:
            if offset not in indexed:
                st.error(f"chunk at offset {offset} has no ChunkIndex in the summary")
    for ci in st.chunk_indexes:
        found = chunks.get(ci.chunk_start_offset)
        where = f"ChunkIndex of the chunk at offset {ci.chunk_start_offset}"
        if found is None:
            st.error(f"{where}: there is no chunk there")
            continue
        chunk, channels = found
        length = 9 + struct.unpack_from("<Q", data, ci.chunk_start_offset + 1)[0]
        fields = (
            ("chunk_length", ci.chunk_length, length),
            ("message_start_time", ci.message_start_time, chunk.message_start_time),
            ("message_end_time", ci.message_end_time, chunk.message_end_time),
            ("compression", ci.compression, chunk.compression),
            ("compressed_size", ci.compressed_size, len(chunk.data)),
            ("uncompressed_size", ci.uncompressed_size, chunk.uncompressed_size),
        )
        for name, said, actual in fields:
            if said != actual:
                st.error(f"{where}: {name} {said!r}, the chunk has {actual!r}")
        actual_offsets = st.index_offsets.get(ci.chunk_start_offset, {})
        index_said = dict(ci.message_index_offsets)
        if index_said != actual_offsets:
            st.error(f"{where}: message_index_offsets {index_said} != where the records are, {actual_offsets}")
        for c in channels:
            if c not in st.summary_channels:
                st.error(f"{where}: channel {c} of an indexed chunk is not repeated in the summary")
            elif (sid := st.channels[c].schema_id) and sid not in st.summary_schemas:
                st.error(f"{where}: schema {sid} of an indexed chunk is not repeated in the summary")
    for ai in st.attachment_indexes:
        a = st.attachments.get(ai.offset)
        if a is None or (a.name, a.media_type, a.log_time, a.create_time, len(a.data)) != (
            ai.name, ai.media_type, ai.log_time, ai.create_time, ai.data_size
        ):  # fmt: skip
            st.error(f"AttachmentIndex {ai.name!r} does not match an attachment at offset {ai.offset}")
    for mi in st.metadata_indexes:
        m = st.metadata.get(mi.offset)
        if m is None or m.name != mi.name:
            st.error(f"MetadataIndex {mi.name!r} does not match a metadata record at offset {mi.offset}")
    for so in st.summary_offsets:
        if so.group_length and (so.group_start + 9 > len(data) or data[so.group_start] != so.group_opcode):
            st.error(f"SummaryOffset for opcode {so.group_opcode:#04x} does not point at such a record")
    if len(st.statistics) > 1:
        st.error("more than one Statistics record")
    for stats in st.statistics[:1]:
        expected: dict[str, int | None] = {
            "message_count": st.report.messages,
            "chunk_count": len(chunks),
            "schema_count": len(st.schemas),
            "channel_count": len(st.channels),
            "attachment_count": len(st.attachments),
            "metadata_count": len(st.metadata),
        }
        if st.report.messages:
            expected["message_start_time"] = st.min_time
            expected["message_end_time"] = st.max_time
        for name, value in expected.items():
            if getattr(stats, name) != value:
                st.error(f"Statistics.{name} {getattr(stats, name)}, the file holds {value}")
        counts = {c: n for c, n in st.counts.items() if n}
        stated = {c: n for c, n in stats.channel_message_counts.items() if n}
        if counts != stated:
            st.error(f"Statistics.channel_message_counts {stated} != the messages per channel {counts}")
