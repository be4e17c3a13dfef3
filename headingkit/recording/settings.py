"""Recording settings (the vehicle config's ``[recording]`` section)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from headingkit.errors import ConfigError
from headingkit.ranges import check_range

__all__ = ["COMPRESSIONS", "FSYNC_POLICIES", "RecordingSettings"]

#: Chunk compressions the recorder can write.
COMPRESSIONS: tuple[str, ...] = ("zstd", "lz4", "none")

#: When the recorder asks the OS to put data on the storage device (``fdatasync``).
FSYNC_POLICIES: tuple[str, ...] = ("chunk", "close", "never")


@dataclass(frozen=True, slots=True, kw_only=True)
class RecordingSettings:
    """Where and how MCAP recordings are written.

    Fields:
        directory: root directory; files go to ``<directory>/<vehicle>/<UTC start time>.mcap``. Default ``"logs"``.
        max_file_size_mb: start a new file once the current one reaches this size, MB (10⁶ bytes); ``0`` disables
            size rotation. Default 512.
        max_duration_s: start a new file once the current one spans this much data time, s; ``0`` disables duration
            rotation. Default 3600.
        chunk_flush_interval_s: close, compress and flush the open chunk at least this often, s (of data time and
            of wall time, whichever comes first). This bounds what a crash (``kill -9``) can lose. In (0, 60],
            default 1.0.
        chunk_size_kb: close a chunk earlier when its uncompressed size exceeds this, KiB. In [16, 65536], default
            4096.
        compression: chunk compression, one of ``"zstd"`` (default), ``"lz4"`` (needs the lz4 package), ``"none"``.
        zstd_level: zstd compression level, 1 (fastest) … 19 (smallest). Default 1: on this data it is ≈ 1.5× faster
            than level 3 (the mcap tools' default) for files ≈ 4 % larger.
        fsync: when flushed data is forced to the storage device: ``"chunk"`` (after every chunk, in a background
            thread so the caller never waits; survives a power cut with at most ~one flush interval lost —
            default), ``"close"`` (only when a file is finished), ``"never"`` (leave it to the OS; survives a
            process crash, not a power cut).
    """

    directory: str = "logs"
    max_file_size_mb: float = 512.0
    max_duration_s: float = 3600.0
    chunk_flush_interval_s: float = 1.0
    chunk_size_kb: int = 4096
    compression: str = "zstd"
    zstd_level: int = 1
    fsync: str = "chunk"

    def __post_init__(self) -> None:
        if not isinstance(self.directory, str) or not self.directory.strip():
            raise ConfigError(f"recording.directory (={self.directory!r}) must be a non-empty path string")
        owner = "recording"
        check_range(owner, "max_file_size_mb", self.max_file_size_mb, 0.0, math.inf, high_open=True, note=" (0 = off)")
        check_range(owner, "max_duration_s", self.max_duration_s, 0.0, math.inf, high_open=True, note=" (0 = off)")
        check_range(owner, "chunk_flush_interval_s", self.chunk_flush_interval_s, 0, 60, low_open=True)
        check_range(owner, "chunk_size_kb", self.chunk_size_kb, 16, 65536, integer=True)
        if self.compression not in COMPRESSIONS:
            raise ConfigError(f"recording.compression (={self.compression!r}) must be one of {', '.join(COMPRESSIONS)}")
        check_range(owner, "zstd_level", self.zstd_level, 1, 19, integer=True)
        if self.fsync not in FSYNC_POLICIES:
            raise ConfigError(f"recording.fsync (={self.fsync!r}) must be one of {', '.join(FSYNC_POLICIES)}")

    @property
    def max_file_bytes(self) -> int:
        """Size rotation threshold in bytes (0 = off)."""
        return int(self.max_file_size_mb * 1_000_000)

    @property
    def max_duration_ns(self) -> int:
        """Duration rotation threshold in ns (0 = off)."""
        return int(self.max_duration_s * 1e9)

    @property
    def flush_interval_ns(self) -> int:
        """Chunk flush interval in ns."""
        return int(self.chunk_flush_interval_s * 1e9)
