"""The MCAP recorder: one context manager every data-producing command writes through.

``Recorder`` writes through :class:`~headingkit.recording.mcapwriter.McapWriter` with a topic → channel cache:
every topic of the run (``topics``) is registered when a file starts, so each file lists its topics even when
some stay empty (``/calibration/events`` of a drive without events); a topic written without being listed is
registered on its first message. Binary (CDR) blocks and JSON messages are collected for the open chunk and
written, merged into log-time order, when it closes; the vehicle config goes in as metadata and the active
calibration as an attachment, so every file describes itself.

Time order
    Within a chunk, messages are sorted by log time (equal times in topic order). A message older than what an
    earlier chunk already holds — e.g. a 1 s residual statistic written after the next block's samples — is
    written at the latest log time written so far; its ``timestamp`` field (and the MCAP publish time) keep its
    own time. Log times therefore never decrease through a file (the MCAP conformance check).

Crash safety
    The open chunk is closed, compressed, written and flushed to the OS (``Writer.flush()``) as soon as it spans
    ``chunk_flush_interval_s`` of data time or of wall time (1 s by default), so a killed process loses at most about
    that much. With ``fsync="chunk"`` (default) a background thread then calls ``fdatasync`` on the file, so the
    same bound holds across a power cut without the 200 Hz loop ever waiting for the storage device. An unfinished
    file (no summary) is read by :func:`headingkit.recording.salvage` / :func:`~headingkit.recording.read_messages`
    and turned into a finished copy by ``headingkit logs repair``.

Disk faults
    A write that fails with an OS error while recording (a full disk, a directory that became read-only, an I/O
    error) does not stop the caller: the file that was open is left as it is — readable up to its last complete
    chunk, ``headingkit logs repair`` makes a finished copy — and the recorder is *suspended*: what is written
    meanwhile is dropped and counted, and every ``RETRY_S`` seconds a write tries a new file. When that works,
    recording resumes there, its first message a ``/log`` warning that says what happened (the problem, the cut
    file, how many messages were not recorded). :meth:`Recorder.status` tells the state at any time, and a warning
    goes to Python logging (``headingkit.recording``) when recording stops and when it resumes.

Signals
    Entered in the main thread, the recorder handles SIGINT and SIGTERM: the signal is raised as
    ``KeyboardInterrupt`` (SIGINT) or ``SystemExit(128 + signum)`` (SIGTERM) — but never in the middle of a write
    (it is deferred until the write is complete), so ``__exit__`` always finishes a consistent file with its summary.
    The previous handlers are restored on exit.

Files
    ``<directory>/<vehicle>/<UTC start time>.mcap``, created exclusively (an existing file is never overwritten);
    a new file is started after a chunk flush once the size or data-time limit of the settings is reached.
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import logging
import os
import re
import signal
import threading
import time
from collections.abc import Iterable, Iterator, Mapping, Sequence
from datetime import UTC, datetime
from pathlib import Path
from types import FrameType, TracebackType
from typing import IO, Any

import numpy as np
import tomli_w
from numpy.typing import ArrayLike

from headingkit.errors import ConfigError, RecordingError
from headingkit.recording.mcapwriter import McapWriter, Messages
from headingkit.recording.messages import log_message
from headingkit.recording.settings import RecordingSettings
from headingkit.recording.sink import RecordSink
from headingkit.recording.topics import get_topic, schema_bytes
from headingkit.recording.wire import as_ns_array as _as_ns_array
from headingkit.recording.wire import binary_layout as _binary_layout
from headingkit.recording.wire import encode_one as _encode
from headingkit.recording.wire import encode_rows

__all__ = ["CALIBRATION_ATTACHMENT", "CONFIG_METADATA", "RECORDING_METADATA", "RETRY_S", "Recorder", "RecorderStatus"]

#: Metadata record holding the vehicle name and config.
CONFIG_METADATA = "headingkit.vehicle"
#: Metadata record describing the recording itself (start time, file index, previous file, settings).
RECORDING_METADATA = "headingkit.recording"
#: Attachment name of the active calibration (TOML, ``[calibration]`` table).
CALIBRATION_ATTACHMENT = "calibration.toml"

RETRY_S = 2.0
"""While recording is suspended by a disk fault, a new file is tried at most this often, s (wall time)."""

_log = logging.getLogger("headingkit.recording")


class _DiskFault(Exception):
    """An OS error writing ``path`` (internal: suspends recording instead of reaching the caller)."""

    def __init__(self, path: Path, err: OSError) -> None:
        super().__init__(f"{path}: {err.strerror or err}")
        self.path = path
        self.err = err


@dataclasses.dataclass(frozen=True, slots=True)
class RecorderStatus:
    """What the recorder is doing: ``state`` ``recording``, ``suspended`` (by a disk fault, retrying) or
    ``closed``; the file being written; the last disk problem (empty: none); how often recording was suspended;
    how many messages were not recorded because of it; the files whose writing a fault cut short."""

    state: str
    path: Path | None
    problem: str
    faults: int
    dropped_messages: int
    cut_files: tuple[Path, ...]


_VEHICLE_RE = re.compile(r"^[A-Za-z0-9][A-Za-z0-9._-]{0,63}$")
_fdatasync = getattr(os, "fdatasync", os.fsync)


def _version() -> str:
    try:
        from importlib.metadata import version

        return version("headingkit")
    except Exception:  # not installed (running from a source tree): still record
        return "unknown"


class _Syncer:
    """Background ``fdatasync`` of the file being written; requests coalesce, the caller never waits."""

    def __init__(self) -> None:
        self._cond = threading.Condition()
        self._fd: int | None = None
        self._busy = False
        self._stop = False
        self.error: OSError | None = None
        self._thread = threading.Thread(target=self._run, name="headingkit-fsync", daemon=True)
        self._thread.start()

    def request(self, fd: int) -> None:
        with self._cond:
            self._fd = fd
            self._cond.notify()

    def drain(self) -> None:
        """Wait until no sync is pending or running (before the fd is closed)."""
        with self._cond:
            while self._fd is not None or self._busy:
                self._cond.wait()

    def stop(self) -> None:
        self.drain()
        with self._cond:
            self._stop = True
            self._cond.notify()
        self._thread.join()

    def _run(self) -> None:
        while True:
            with self._cond:
                while self._fd is None and not self._stop:
                    self._cond.wait()
                if self._fd is None:
                    return
                fd, self._fd, self._busy = self._fd, None, True
            try:
                _fdatasync(fd)
            except OSError as err:
                self.error = err
            finally:
                with self._cond:
                    self._busy = False
                    self._cond.notify_all()


@dataclasses.dataclass(slots=True)
class _OpenFile:
    path: Path
    stream: IO[bytes]
    writer: McapWriter
    index: int
    channels: dict[str, int] = dataclasses.field(default_factory=dict)
    sequences: dict[int, int] = dataclasses.field(default_factory=dict)
    staged: list[Messages] = dataclasses.field(default_factory=list)  # the open chunk, written when it closes
    staged_bytes: int = 0
    first_ns: int | None = None
    chunk_start_ns: int | None = None
    chunk_start_mono: float = 0.0
    staged_max_ns: int = -1  # latest log time in the open chunk
    due: bool = False  # the open chunk is to close before the next block


class Recorder(RecordSink):
    """Write headingkit topics to rotating, crash-safe MCAP files (a :class:`~headingkit.recording.sink.RecordSink`).

    Args:
        directory: root directory (default: ``settings.directory``); files go to ``<directory>/<vehicle>/``.
        vehicle: vehicle name, used as sub-directory and recorded in the metadata (letters, digits, ``._-``).
        config: the vehicle config — a mapping, a pydantic model, a dataclass or TOML text; stored as metadata
            ``headingkit.vehicle`` in every file.
        settings: :class:`RecordingSettings`.
        handle_signals: turn SIGINT/SIGTERM into a clean finish (only when entered in the main thread).
        topics: every topic the run may write (see :func:`~headingkit.recording.topics.session_topics`),
            registered at the start of each file in this order (which is also the order of equal log times);
            others are registered on their first message.

    Use::

        with Recorder("logs", vehicle="van-7", config=cfg) as rec:
            rec.attach_calibration(calibration_toml, t_ns)
            rec.write("/heading", t_ns, {"heading_deg": 12.5, ...})

    ``write`` is thread-safe (a CAN listener thread may write ``/can/rx`` while the main loop writes the rest).
    """

    def __init__(
        self,
        directory: str | os.PathLike[str] | None = None,
        *,
        vehicle: str,
        config: Any = None,
        settings: RecordingSettings | None = None,
        handle_signals: bool = True,
        topics: Sequence[str] = (),
    ) -> None:
        self.settings = settings if settings is not None else RecordingSettings()
        for topic in topics:
            get_topic(topic)  # an unknown name is refused now, not at the first file
        self._topics = list(dict.fromkeys(topics))
        if not isinstance(vehicle, str) or not _VEHICLE_RE.match(vehicle):
            raise ConfigError(
                f"vehicle name {vehicle!r} must be 1-64 characters of letters, digits, '.', '_' or '-' "
                "(it names the log directory)"
            )
        if self.settings.compression == "lz4":
            try:
                import lz4.frame  # noqa: F401
            except ImportError as err:
                raise ConfigError("recording.compression = 'lz4' needs the lz4 package (pip install lz4)") from err
        self.vehicle = vehicle
        self.directory = Path(directory if directory is not None else self.settings.directory) / vehicle
        self._config_metadata = _config_metadata(vehicle, config)
        self._handle_signals = handle_signals
        self._lock = threading.Lock()
        self._file: _OpenFile | None = None
        self._closed = False
        self._paths: list[Path] = []
        self._calibration: tuple[bytes, int] | None = None
        self._syncer: _Syncer | None = None
        self._interval_ns = self.settings.flush_interval_ns
        self._interval_s = self.settings.chunk_flush_interval_s
        self._max_bytes = self.settings.max_file_bytes
        self._max_ns = self.settings.max_duration_ns
        self._chunk_bytes = self.settings.chunk_size_kb * 1024
        self._main_ident = threading.main_thread().ident
        self._main_busy = False
        self._closing = False
        self._pending_signal: int | None = None
        self._old_handlers: dict[int, Any] = {}
        self.messages_written = 0
        self.bytes_written = 0
        self._problem = ""
        self._faults = 0
        self._dropped = 0
        self._cut: list[Path] = []
        self._next_retry = 0.0
        self._latest_ns = 0  # the latest log time handed to the recorder (for the note on resuming)
        self._say: list[str] = []  # warnings for Python logging, emitted outside the lock

    # ---------------------------------------------------------------------------------------------- lifecycle
    def __enter__(self) -> Recorder:
        self.open()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close(_raise_pending=exc_type is None)

    def open(self) -> None:
        """Create the first file (``__enter__`` does this)."""
        if self._file is not None or self._closed:
            raise RecordingError("recorder is already open or was closed; create a new Recorder")
        if self.settings.fsync == "chunk":
            self._syncer = _Syncer()
        self._install_signal_handlers()
        try:
            self._open_file()
        except BaseException:
            self._restore_signal_handlers()
            if self._syncer is not None:
                self._syncer.stop()
                self._syncer = None
            raise

    def close(self, *, _raise_pending: bool = True) -> None:
        """Finish the current file (summary, footer), sync it and close it. Idempotent."""
        self._closing = True
        try:
            with self._lock:
                if self._file is not None:
                    f, self._file = self._file, None
                    try:
                        self._finish_file(f)
                    except _DiskFault as fault:  # the file stays as it is (readable up to its last chunk)
                        self._note_fault(fault, f)
                self._closed = True
        finally:
            if self._syncer is not None:
                self._syncer.stop()
                self._syncer = None
            self._restore_signal_handlers()
            self._closing = False
            self._emit_warnings()
        if _raise_pending and self._pending_signal is not None:
            signum, self._pending_signal = self._pending_signal, None
            _raise_for_signal(signum)

    @property
    def path(self) -> Path | None:
        """The file being written (``None`` when closed)."""
        return self._file.path if self._file is not None else None

    def status(self) -> RecorderStatus:
        """The recorder's state (see :class:`RecorderStatus`)."""
        with self._lock:
            state = "closed" if self._closed else ("recording" if self._file is not None else "suspended")
            return RecorderStatus(state, self.path, self._problem, self._faults, self._dropped, tuple(self._cut))

    @property
    def paths(self) -> list[Path]:
        """Every file this recorder has created, oldest first."""
        return list(self._paths)

    # -------------------------------------------------------------------------------------------------- writing
    def write(self, topic: str, t_ns: int, message: Mapping[str, Any]) -> None:
        """Record ``message`` on ``topic`` at log time ``t_ns`` (int ns; ``timestamp`` added when missing).

        Raises:
            RecordingError: unknown topic, bad time, unencodable message, or the file cannot be written.
        """
        if t_ns.__class__ is not int:
            t_ns = _as_ns(t_ns)
        if t_ns < 0:
            raise RecordingError(f"t_ns={t_ns} on {topic}: MCAP log times must be ≥ 0")
        self._append(((topic, _encode(topic, t_ns, message)),), t_ns)

    def write_many(
        self, t_ns: int, messages: Mapping[str, Mapping[str, Any]] | Iterable[tuple[str, Mapping[str, Any]]]
    ) -> None:
        """Record several topics of one sample at the same log time (``{topic: message}`` or pairs).

        Equivalent to calling :meth:`write` for each, in order, but takes the lock and checks the chunk
        timers once — the cheapest way for a 200 Hz pipeline to record its ~8 topics per sample.
        """
        if t_ns.__class__ is not int:
            t_ns = _as_ns(t_ns)
        if t_ns < 0:
            raise RecordingError(f"t_ns={t_ns}: MCAP log times must be ≥ 0")
        items = messages.items() if isinstance(messages, Mapping) else messages
        encoded = [(topic, _encode(topic, t_ns, message)) for topic, message in items]
        if encoded:
            self._append(encoded, t_ns)

    def write_block(self, topic: str, t_ns: ArrayLike, columns: Mapping[str, ArrayLike]) -> None:
        """Record one message per entry of ``t_ns`` (int ns, (N,)) on a binary topic, from field columns.

        ``columns`` maps the layout's field names (dotted for nested fields, e.g. ``flags.at_rest``) to (N,) or
        (N, k) arrays; ``timestamp`` is taken from ``t_ns``, float fields left out are NaN. Encoded and written
        without a per-message Python loop — the way to record 200 Hz data.

        Raises:
            RecordingError: not a binary topic, an unknown field, a bad shape or time, or the file cannot be written.
        """
        times = _as_ns_array(t_ns, topic)
        if times.size:
            self._append_block(topic, times, encode_rows(topic, times, columns))

    def write_rows(self, topic: str, t_ns: ArrayLike, rows: np.ndarray) -> None:
        """Record already-encoded binary messages ((N, size) uint8, e.g. rows read from another recording)."""
        layout = _binary_layout(topic)
        times = _as_ns_array(t_ns, topic)
        data = np.asarray(rows)
        if data.dtype != np.uint8:
            data = data.view(np.uint8)
        data = data.reshape(times.size, -1) if times.size else data
        if times.size and data.shape[1] != layout.size:
            raise RecordingError(f"{topic}: rows of {data.shape[1]} bytes, the layout has {layout.size}")
        if times.size:
            self._append_block(topic, times, data)

    def _append_block(self, topic: str, times: np.ndarray, rows: np.ndarray) -> None:
        """Add a block of one binary topic to the open chunk (see :meth:`_writing`)."""
        with self._writing() as f:
            if f is None:  # suspended by a disk fault
                self._dropped += times.size
                return
            self._latest_ns = max(self._latest_ns, int(times.max()))
            f = self._before_write(f, int(times.min()))
            channel_id = f.channels.get(topic) or self._register(f, topic)
            first = f.sequences[channel_id] + 1
            f.sequences[channel_id] += times.size
            sequences = np.arange(first, first + times.size, dtype=np.int64)
            f.staged.append(Messages(channel_id, times, rows, sequences))
            f.staged_bytes += rows.size
            self.messages_written += times.size
            self.bytes_written += rows.size
            self._after_write(f, int(times.min()), int(times.max()))

    @contextlib.contextmanager
    def _writing(self) -> Iterator[_OpenFile | None]:
        """The open file, under the lock (None while recording is suspended by a disk fault: the caller drops what
        it was to write). A disk fault inside suspends recording. A signal arriving meanwhile is deferred until the
        write is complete and the file consistent, then raised in the main thread."""
        in_main = threading.get_ident() == self._main_ident
        with self._lock:
            if in_main:
                self._main_busy = True
            try:
                if self._closed or (self._file is None and not self._paths):
                    raise RecordingError("recorder is not open (use it as a context manager)")
                f = self._file if self._file is not None else self._try_resume()
                try:
                    yield f
                except _DiskFault as fault:
                    self._suspend(fault)
            finally:
                if in_main:
                    self._main_busy = False
        self._emit_warnings()
        if self._pending_signal is not None and in_main and not self._closing:
            signum, self._pending_signal = self._pending_signal, None
            _raise_for_signal(signum)

    def _before_write(self, f: _OpenFile, t_first: int) -> _OpenFile:
        """Close the open chunk before new data when the chunk is due (it spans the flush interval of data or wall
        time, or its size) — but only where the new data does not go back in time, i.e. between blocks: a block's
        topics are written one after the other over the same times, and a chunk closed between them would leave
        the later topics older than what it holds. Data starting a flush interval after the chunk's start also
        closes it. Returns the file to write to."""
        if f.chunk_start_ns is None:
            return f
        due = f.due or t_first - f.chunk_start_ns >= self._interval_ns
        if due and t_first >= f.staged_max_ns:
            self._flush_chunk(f, t_first)
            if self._file is None:  # pragma: no cover - _flush_chunk always leaves a file open
                raise RecordingError("recorder lost its file")
            return self._file
        return f

    def _after_write(self, f: _OpenFile, t_first: int, t_ns: int) -> None:
        """Note the data time the open chunk started at (its first write's) and its latest data time; mark the
        chunk due once it spans the flush interval from there (data or wall time) or reaches its size. It closes
        at the next block boundary (:meth:`end_block`, or new data that does not go back in time), never in the
        middle of a block — only a chunk twice its size limit is closed at once.

        Older data written later (a low-rate message stamped at the previous block's last sample, written after
        the new block's CAN frames) does not move that start: it would make every chunk span exactly one interval
        halfway through a block and split the block in two chunks."""
        f.staged_max_ns = max(f.staged_max_ns, t_ns)
        if f.chunk_start_ns is None:
            if f.first_ns is None:
                f.first_ns = t_first
            f.chunk_start_ns = t_first
            f.chunk_start_mono = time.monotonic()
            return
        if f.staged_bytes >= 2 * self._chunk_bytes:  # the hard bound on memory, whatever the data does
            self._flush_chunk(f, t_ns)
        elif (
            f.staged_max_ns - f.chunk_start_ns >= self._interval_ns
            or time.monotonic() - f.chunk_start_mono >= self._interval_s
            or f.staged_bytes >= self._chunk_bytes
        ):
            f.due = True

    def _append(self, encoded: Sequence[tuple[str, bytes]], t_ns: int) -> None:
        """Add already-encoded messages of one log time to the open chunk (see :meth:`_writing`)."""
        with self._writing() as f:
            if f is None:  # suspended by a disk fault
                self._dropped += len(encoded)
                return
            self._latest_ns = max(self._latest_ns, t_ns)
            f = self._before_write(f, t_ns)
            channels, sequences = f.channels, f.sequences
            # resolve every channel first: an unknown topic raises before anything is staged
            ids = [channels.get(topic) or self._register(f, topic) for topic, _ in encoded]
            times = np.array([t_ns], dtype=np.int64)
            size = 0
            for channel_id, (_, data) in zip(ids, encoded, strict=True):
                seq = sequences[channel_id] = sequences[channel_id] + 1
                f.staged.append(Messages(channel_id, times, (data,), np.array([seq], dtype=np.int64)))
                size += len(data)
            f.staged_bytes += size
            self.messages_written += len(encoded)
            self.bytes_written += size
            self._after_write(f, t_ns, t_ns)

    def log(self, level: int | str, text: str, t_ns: int, *, name: str = "headingkit") -> None:
        """Record a foxglove.Log message on ``/log`` (level: name, foxglove 0..5 or Python logging level)."""
        self.write("/log", t_ns, log_message(level, text, t_ns, name=name))

    def attach_calibration(self, calibration: Any, t_ns: int) -> bool:
        """Attach the active calibration (TOML) to the current file and to every file started after it.

        ``calibration`` is TOML text or bytes, a mapping (``{"calibration": {...}}`` or the bare fields) or a
        ``Calibration`` dataclass. Returns ``False`` (nothing written) when it equals the active one.
        """
        data = _calibration_toml(calibration)
        t_ns = _as_ns(t_ns)
        with self._lock:
            if self._calibration is not None and self._calibration[0] == data:
                return False
            self._calibration = (data, t_ns)
            if self._file is not None:
                try:
                    self._add_calibration(self._file)
                except _DiskFault as fault:  # attached again to the file recording resumes in
                    self._suspend(fault)
        self._emit_warnings()
        return True

    def end_block(self) -> None:
        """Every topic of a block of data has been written: close the open chunk here if it is due (it spans the
        flush interval). A live session calls this after each block, so that chunks end where blocks end."""
        with self._writing() as f:
            if f is not None and f.due:
                self._flush_chunk(f, f.staged_max_ns)

    def flush(self) -> None:
        """Close and flush the open chunk now (e.g. before a risky operation or when data pauses)."""
        with self._lock:
            if self._file is not None:
                try:
                    self._flush_chunk(self._file, None)
                except _DiskFault as fault:
                    self._suspend(fault)
        self._emit_warnings()

    # ------------------------------------------------------------------------------------------------ internals
    def _register(self, f: _OpenFile, topic: str) -> int:
        """Write the topic's Schema and Channel records (outside chunks, before any message on it)."""
        spec = get_topic(topic)
        try:
            schema_id = f.writer.add_schema(spec.mcap_schema_name, spec.schema_encoding, schema_bytes(topic))
            channel_id = f.writer.add_channel(topic, spec.message_encoding, schema_id)
        except OSError as err:
            raise _DiskFault(f.path, err) from err
        f.channels[topic] = channel_id
        f.sequences[channel_id] = 0
        if topic not in self._topics:
            self._topics.append(topic)  # rotated files list it from their start
        return channel_id

    def _new_path(self) -> tuple[Path, IO[bytes]]:
        try:
            self.directory.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            if self._paths:
                raise _DiskFault(self.directory, err) from err
            raise RecordingError(f"cannot create log directory {self.directory}: {err}") from err
        now = datetime.now(UTC)
        base = now.strftime("%Y-%m-%dT%H-%M-%S.") + f"{now.microsecond // 1000:03d}Z"
        for n in range(1000):
            path = self.directory / (f"{base}.mcap" if n == 0 else f"{base}-{n}.mcap")
            try:
                return path, open(path, "xb")  # closed in _finish_file
            except FileExistsError:
                continue
            except OSError as err:
                if self._paths:  # recording was running: a disk fault
                    raise _DiskFault(path, err) from err
                raise RecordingError(f"cannot create {path}: {err}") from err
        raise RecordingError(f"cannot find a free file name for {base}.mcap in {self.directory}")

    def _open_file(self) -> None:
        path, stream = self._new_path()
        previous = self._paths[-1].name if self._paths else ""
        try:
            writer = McapWriter(
                stream,
                compression=self.settings.compression,
                zstd_level=self.settings.zstd_level,
                library=f"headingkit/{_version()}",
            )
            writer.start()
            f = _OpenFile(path=path, stream=stream, writer=writer, index=len(self._paths))
            for topic in list(self._topics):
                self._register(f, topic)
            writer.add_metadata(CONFIG_METADATA, self._config_metadata)
            writer.add_metadata(
                RECORDING_METADATA,
                {
                    "started_utc": datetime.now(UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z"),
                    "file_index": str(f.index),
                    "previous_file": previous,
                    "headingkit_version": _version(),
                    "settings": json.dumps(dataclasses.asdict(self.settings), sort_keys=True),
                },
            )
            if self._calibration is not None:
                self._add_calibration(f)
            stream.flush()
        except (OSError, _DiskFault) as err:
            with contextlib.suppress(OSError):
                stream.close()
            with contextlib.suppress(OSError):
                path.unlink()  # a file that could not even be started holds nothing: not left behind
            if self._paths:
                raise _DiskFault(path, err if isinstance(err, OSError) else err.err) from err
            raise RecordingError(f"cannot write {path}: {err}") from err
        self._file = f
        self._paths.append(path)

    def _add_calibration(self, f: _OpenFile) -> None:
        if self._calibration is None:
            return
        data, t_ns = self._calibration
        try:
            f.writer.add_attachment(time.time_ns(), t_ns, CALIBRATION_ATTACHMENT, "application/toml", data)
        except OSError as err:
            raise _DiskFault(f.path, err) from err

    def _write_staged(self, f: _OpenFile) -> None:
        """Write the open chunk (merged into log-time order) and flush it to the OS."""
        staged, f.staged, f.staged_bytes = f.staged, [], 0
        try:
            if staged:
                f.writer.write_chunk(staged)
            f.stream.flush()
        except OSError as err:
            self._dropped += sum(len(m) for m in staged)
            raise _DiskFault(f.path, err) from err

    def _flush_chunk(self, f: _OpenFile, t_ns: int | None) -> None:
        self._write_staged(f)
        f.chunk_start_ns = None
        f.staged_max_ns = -1
        f.due = False
        if self._syncer is not None:
            if self._syncer.error is not None:  # the background fdatasync failed (an I/O error)
                err, self._syncer.error = self._syncer.error, None
                raise _DiskFault(f.path, err)
            self._syncer.request(f.stream.fileno())
        too_big = self._max_bytes and f.stream.tell() >= self._max_bytes
        too_long = self._max_ns and t_ns is not None and f.first_ns is not None and t_ns - f.first_ns >= self._max_ns
        if too_big or too_long:
            self._file = None
            try:
                self._finish_file(f)
            except _DiskFault as fault:  # the file stays as it is; a new one is tried later
                self._note_fault(fault, f)
                self._next_retry = time.monotonic() + RETRY_S
                return
            self._open_file()

    def _finish_file(self, f: _OpenFile) -> None:
        try:
            self._write_staged(f)
            f.writer.finish()
            f.stream.flush()
            if self._syncer is not None:
                self._syncer.drain()
            if self.settings.fsync != "never":
                _fdatasync(f.stream.fileno())
        except OSError as err:
            raise _DiskFault(f.path, err) from err
        finally:
            with contextlib.suppress(OSError):
                f.stream.close()

    # ---------------------------------------------------------------------------------------------- disk faults
    def _suspend(self, fault: _DiskFault) -> None:
        """Stop writing after a disk fault (under the lock): the open file is left as it is, recording retries."""
        f, self._file = self._file, None
        if f is not None:
            self._dropped += sum(len(m) for m in f.staged)
            with contextlib.suppress(OSError, ValueError):
                f.stream.close()  # what the OS took is in the file; the rest of the chunk is lost
        self._note_fault(fault, f)
        self._next_retry = time.monotonic() + RETRY_S

    def _note_fault(self, fault: _DiskFault, f: _OpenFile | None) -> None:
        self._faults += 1
        self._problem = str(fault)
        if f is not None and f.path not in self._cut:
            self._cut.append(f.path)
        cut = f"; {f.path.name} holds everything up to its last complete chunk" if f is not None else ""
        self._say.append(f"recording suspended: {fault}{cut}; retrying every {RETRY_S:g} s")

    def _try_resume(self) -> _OpenFile | None:
        """Start a new file after a disk fault, at most every :data:`RETRY_S` (under the lock); None: not yet."""
        if time.monotonic() < self._next_retry:
            return None
        try:
            self._open_file()
        except _DiskFault as fault:
            self._problem = str(fault)
            self._next_retry = time.monotonic() + RETRY_S
            return None
        f = self._file
        if f is None:  # pragma: no cover - _open_file sets it
            return None
        cut = ", ".join(p.name for p in self._cut) or "-"
        text = (
            f"recording resumed after a disk fault ({self._problem}); {self._dropped} message(s) were not recorded; "
            f"cut file(s): {cut} (readable up to their last complete chunk; `headingkit logs repair` makes finished "
            "copies)"
        )
        message = log_message("warning", text, self._latest_ns, name="headingkit.recording")
        channel_id = f.channels.get("/log") or self._register(f, "/log")
        seq = f.sequences[channel_id] = f.sequences[channel_id] + 1
        times = np.array([self._latest_ns], dtype=np.int64)
        f.staged.append(Messages(channel_id, times, (_encode("/log", self._latest_ns, message),), np.array([seq])))
        self._say.append(text)
        return f

    def _emit_warnings(self) -> None:
        """Tell Python logging what happened (outside the lock: a log handler may write to this recorder)."""
        while self._say:
            _log.warning(self._say.pop(0))

    # -------------------------------------------------------------------------------------------------- signals
    def _install_signal_handlers(self) -> None:
        if not self._handle_signals or threading.current_thread() is not threading.main_thread():
            return
        for signum in (signal.SIGINT, signal.SIGTERM):
            self._old_handlers[signum] = signal.signal(signum, self._on_signal)

    def _restore_signal_handlers(self) -> None:
        while self._old_handlers:
            signum, handler = self._old_handlers.popitem()
            signal.signal(signum, handler)

    def _on_signal(self, signum: int, frame: FrameType | None) -> None:
        if self._main_busy or self._closing:
            if self._pending_signal is None:
                self._pending_signal = signum
            return
        _raise_for_signal(signum)


def _raise_for_signal(signum: int) -> None:
    if signum == signal.SIGINT:
        raise KeyboardInterrupt
    raise SystemExit(128 + signum)


def _as_ns(t_ns: Any) -> int:
    if isinstance(t_ns, bool):
        raise RecordingError(f"t_ns must be an integer count of nanoseconds, got {t_ns!r}")
    if isinstance(t_ns, int):
        return int(t_ns)
    index = getattr(t_ns, "__index__", None)  # numpy integers
    if index is not None:
        return int(index())
    raise RecordingError(f"t_ns must be an integer count of nanoseconds, got {type(t_ns).__name__} {t_ns!r}")


def _plain(obj: Any) -> Any:
    """Config / calibration values as plain JSON/TOML types (numpy → lists, dataclasses → dicts, None dropped)."""
    to_dict = getattr(obj, "to_dict", None)
    if callable(to_dict) and not isinstance(obj, type):
        obj = to_dict()
    elif dataclasses.is_dataclass(obj) and not isinstance(obj, type):
        obj = dataclasses.asdict(obj)
    model_dump = getattr(obj, "model_dump", None)
    if model_dump is not None:
        obj = model_dump(mode="json")
    if isinstance(obj, Mapping):
        return {str(k): _plain(v) for k, v in obj.items() if v is not None}
    if isinstance(obj, list | tuple):
        return [_plain(v) for v in obj]
    tolist = getattr(obj, "tolist", None)
    if tolist is not None:
        return _plain(tolist())
    if isinstance(obj, Path):
        return str(obj)
    return obj


def _config_metadata(vehicle: str, config: Any) -> dict[str, str]:
    meta = {"vehicle": vehicle}
    if config is None:
        return meta
    if isinstance(config, str):
        meta["config_toml"] = config
        return meta
    plain = _plain(config)
    if not isinstance(plain, Mapping):
        raise ConfigError(
            f"vehicle config must be a mapping, model, dataclass or TOML text, not {type(config).__name__}"
        )
    try:
        meta["config_json"] = json.dumps(plain, sort_keys=True, default=str)
    except ValueError as err:
        raise ConfigError(f"vehicle config cannot be stored as JSON: {err}") from err
    with contextlib.suppress(TypeError, ValueError):
        meta["config_toml"] = tomli_w.dumps(plain)

    def flatten(prefix: str, value: Any) -> None:
        if isinstance(value, Mapping):
            for k, v in value.items():
                flatten(f"{prefix}.{k}" if prefix else str(k), v)
        elif prefix not in meta:
            meta[prefix] = value if isinstance(value, str) else json.dumps(value, default=str)

    flatten("", plain)
    return meta


def _calibration_toml(calibration: Any) -> bytes:
    if isinstance(calibration, bytes | bytearray):
        return bytes(calibration)
    if isinstance(calibration, str):
        return calibration.encode("utf-8")
    to_toml = getattr(calibration, "to_toml", None)  # headingkit.calibration.Calibration: its own file format
    if callable(to_toml) and not isinstance(calibration, type):
        return str(to_toml()).encode("utf-8")
    plain = _plain(calibration)
    if not isinstance(plain, Mapping):
        raise RecordingError(f"cannot attach a calibration given as {type(calibration).__name__}")
    if "calibration" not in plain:
        plain = {"calibration": plain}
    try:
        return tomli_w.dumps(plain).encode("utf-8")
    except (TypeError, ValueError) as err:
        raise RecordingError(f"calibration cannot be written as TOML: {err}") from err
