"""Turn an unfinished or damaged MCAP file into a finished copy holding everything salvageable.

The input is never modified: the copy is written to a temporary file next to the output and renamed into place
only when complete.
"""

from __future__ import annotations

import contextlib
import os
from dataclasses import dataclass
from datetime import UTC, datetime
from pathlib import Path

import numpy as np

from headingkit.errors import RecordingError
from headingkit.recording.mcapfile import SalvageReport, read_chunk
from headingkit.recording.mcapwriter import McapWriter, Messages
from headingkit.recording.reader import chunk_refs, salvage

__all__ = ["REPAIR_METADATA", "RepairResult", "default_repair_path", "repair"]

#: Metadata record a repaired file carries (source file and salvage report).
REPAIR_METADATA = "headingkit.repair"


@dataclass(frozen=True, slots=True)
class RepairResult:
    """Outcome of :func:`repair`."""

    source: Path
    output: Path
    report: SalvageReport
    messages_written: int


def default_repair_path(path: Path) -> Path:
    """``drive.mcap`` → ``drive.repaired.mcap`` (same directory)."""
    return path.with_name(f"{path.stem}.repaired{path.suffix or '.mcap'}")


def _same_file(a: Path, b: Path) -> bool:
    try:
        return a.resolve() == b.resolve() or (b.exists() and os.path.samefile(a, b))
    except OSError:
        return False


def repair(
    path: str | os.PathLike[str], out: str | os.PathLike[str] | None = None, *, overwrite: bool = False
) -> RepairResult:
    """Write a finished copy of ``path`` with every complete, CRC-valid chunk, its attachments and metadata.

    Args:
        path: the (possibly unfinished) recording.
        out: output file (default ``<stem>.repaired.mcap`` beside the input); never the input itself.
        overwrite: replace an existing output file.

    Raises:
        RecordingError: nothing could be salvaged, the output is the input or exists, or writing fails.
    """
    src = Path(path)
    dst = Path(out) if out is not None else default_repair_path(src)
    if _same_file(src, dst):
        raise RecordingError(f"refusing to overwrite the input {src}: choose another --out")
    if dst.exists() and not overwrite:
        raise RecordingError(f"{dst} already exists (use --force to replace it)")
    contents = salvage(src)
    report = contents.report
    if report is None:  # pragma: no cover - salvage always walks
        raise RecordingError(f"internal: no salvage report for {src}")
    if report.messages == 0:
        raise RecordingError(
            f"nothing could be salvaged from {src}: no complete chunk of messages ({report.problem or 'it is empty'})"
        )
    dst.parent.mkdir(parents=True, exist_ok=True)
    tmp = dst.with_name(f".{dst.name}.tmp-{os.getpid()}")
    written = 0
    try:
        with open(src, "rb") as fin, open(tmp, "wb") as fout:
            library = contents.header.library if contents.header is not None else ""
            profile = contents.header.profile if contents.header is not None else ""
            writer = McapWriter(fout, compression="zstd", zstd_level=3, profile=profile,
                                library=f"headingkit logs repair (from {library or 'unknown'})")  # fmt: skip
            writer.start()
            schema_ids = {
                old: writer.add_schema(s.name, s.encoding, s.data) for old, s in sorted(contents.schemas.items())
            }
            channel_ids = {
                old: writer.add_channel(c.topic, c.message_encoding, schema_ids.get(c.schema_id, 0), c.metadata)
                for old, c in sorted(contents.channels.items())
            }
            for m in contents.metadata:
                writer.add_metadata(m.name, m.metadata)
            writer.add_metadata(
                REPAIR_METADATA,
                {
                    "source": src.name,
                    "repaired_utc": datetime.now(UTC).isoformat(timespec="seconds").replace("+00:00", "Z"),
                    "source_finished": str(report.finished).lower(),
                    "chunks_kept": str(report.chunks_kept),
                    "chunks_dropped": str(report.chunks_dropped),
                    "lost_bytes": str(report.lost_bytes),
                    "problem": report.problem or "",
                },
            )
            for a in contents.attachments:
                writer.add_attachment(a.create_time, a.log_time, a.name, a.media_type, a.data)
            if contents.loose_messages:  # messages outside chunks (another writer's): one chunk of their own
                written += writer.write_chunk(_by_channel(contents.loose_messages, channel_ids))
            for ref in chunk_refs(contents):
                written += writer.write_chunk(_by_channel(read_chunk(fin, ref, src), channel_ids))
            writer.finish()
            fout.flush()
            os.fsync(fout.fileno())
        os.replace(tmp, dst)
    except OSError as err:
        raise RecordingError(f"cannot write {dst}: {err}") from err
    finally:
        with contextlib.suppress(OSError):
            tmp.unlink(missing_ok=True)
    return RepairResult(source=src, output=dst, report=report, messages_written=written)


def _by_channel(messages: list[tuple[int, int, int, int, bytes]], channel_ids: dict[int, int]) -> list[Messages]:
    """A salvaged chunk's ``(log_time, channel, sequence, publish_time, data)`` messages as one piece per channel
    (fixed-size payloads as rows), renumbered to the repaired file's channels; messages keep their times."""
    grouped: dict[int, list[tuple[int, int, int, int, bytes]]] = {}
    for m in messages:
        if m[1] in channel_ids:
            grouped.setdefault(channel_ids[m[1]], []).append(m)
    pieces = []
    for channel_id, group in grouped.items():
        log_times = np.array([m[0] for m in group], dtype=np.int64)
        sequences = np.array([m[2] for m in group], dtype=np.int64)
        publish = np.array([m[3] for m in group], dtype=np.int64)
        payloads: np.ndarray | list[bytes] = [bytes(m[4]) for m in group]
        if len({len(p) for p in payloads}) == 1:
            payloads = np.frombuffer(b"".join(payloads), dtype=np.uint8).reshape(len(group), -1)
        pieces.append(Messages(channel_id, log_times, payloads, sequences, publish))
    return pieces
