"""Recording settings (the vehicle config's ``[recording]`` section) and the live stream's (``[foxglove]``)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from headingkit.errors import ConfigError
from headingkit.ranges import check_range

__all__ = ["COMPRESSIONS", "FSYNC_POLICIES", "FoxgloveSettings", "RecordingSettings"]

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


@dataclass(frozen=True, slots=True, kw_only=True)
class FoxgloveSettings:
    """The live stream of ``headingkit run`` to the Foxglove app (``--foxglove``; needs ``pip install
    'headingkit[live]'``).

    Fields:
        enabled: stream every ``run`` of this vehicle live, as if ``--foxglove`` were given. Default false.
        host: the address the WebSocket server listens on: ``"127.0.0.1"`` (default) for this machine only,
            ``"0.0.0.0"`` for every interface (a viewer on another machine), or one interface's address.
        port: the TCP port; 0 picks a free one (the URL printed at the start says which). In [0, 65535], default
            8765 (what the Foxglove app's "Open connection" proposes).
        queue_messages: messages the live stream holds for the server while it falls behind (a replay at full
            speed, a starved CPU); beyond that the oldest are dropped and counted — the recording never waits for
            the live stream. In [100, 10⁷], default 50000 (≈ 25 s of every topic at 200 Hz).
        viewer_backlog: messages the server buffers for each viewer (the Foxglove SDK's ``message_backlog_size``);
            a viewer that falls further behind loses the oldest. In [100, 10⁶], default 10000 (≈ 5 s of every
            topic at 200 Hz).
    """

    enabled: bool = False
    host: str = "127.0.0.1"
    port: int = 8765
    queue_messages: int = 50_000
    viewer_backlog: int = 10_000

    def __post_init__(self) -> None:
        if not isinstance(self.enabled, bool):
            raise ConfigError(f"foxglove.enabled (={self.enabled!r}) must be true or false")
        host = self.host
        if not isinstance(host, str) or not host or host != host.strip() or any(c in host for c in "/ \t"):
            raise ConfigError(
                f"foxglove.host (={host!r}) must be a host name or an IP address such as 127.0.0.1 or 0.0.0.0 "
                "(no scheme, no port, no spaces)"
            )
        check_range("foxglove", "port", self.port, 0, 65535, integer=True, note=" (0 = any free port)")
        check_range("foxglove", "queue_messages", self.queue_messages, 100, 10_000_000, integer=True)
        check_range("foxglove", "viewer_backlog", self.viewer_backlog, 100, 1_000_000, integer=True)
