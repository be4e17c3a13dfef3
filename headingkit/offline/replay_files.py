"""The file half of a replay: read the input drive window by window, write the new recording.

A replay is two halves that exchange only arrays:

* the *pipeline* half runs :class:`~headingkit.pipeline.Pipeline` over each window's samples;
* the *file* half (:class:`ReplayFiles`) decompresses and indexes the input, copies its raw topics byte for byte,
  and encodes, compresses and writes what the pipeline recorded.

:func:`open_file_side` runs the file half in the caller's process or in a worker process (``multiprocessing`` with
the spawn start method; the two exchange the typed messages below through queues), so that on a machine with two
cores both halves work at once. The pipeline records into a :class:`RecorderCalls`, whose typed calls
(:class:`BlockCall`, :class:`MessageCall`, :class:`LogCall`, :class:`CalibrationCall`) are applied to the real
recorder by the file half, block by block, in the same order either way: the output file holds the same messages in
the same chunks whichever way it ran (only the start time in its metadata differs).

Memory: the file half reads one window ahead of the pipeline, so at most two windows of the input are held.
"""

from __future__ import annotations

import contextlib
import math
import multiprocessing
import os
import pickle
import queue
import signal
import threading
import time
import traceback
from collections.abc import Iterator, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from headingkit.errors import HeadingkitError, RecordingError, SourceError
from headingkit.recording import Recorder, RecordingSettings, Table, open_recording, read_tables
from headingkit.recording.sink import RecordSink
from headingkit.recording.topics import DERIVED_TOPICS

if TYPE_CHECKING:
    from headingkit.recal.residual import CalibrationLike

__all__ = [
    "COPIED_TOPICS",
    "READ_WINDOW_NS",
    "BlockCall",
    "CalibrationCall",
    "Calls",
    "FileSide",
    "FilesResult",
    "LogCall",
    "MessageCall",
    "RecorderCalls",
    "ReplayFiles",
    "StageTimer",
    "WindowSamples",
    "open_file_side",
    "progress_fraction",
    "usable_cores",
]

COPIED_TOPICS = ("/imu/raw", "/can/rx", "/truth/pose", "/truth/sensor", "/truth/gnss")
"""Raw topics copied unchanged (``/imu/raw`` one message per sample time where input files overlap: the samples the
pipeline ran on). The pipeline's own ``/imu/raw`` writes are dropped (:class:`RecorderCalls` ``skip_topics``)."""

READ_WINDOW_NS = 60_000_000_000
"""Log time read at once, ns (memory holds two windows of the input, not the whole drive)."""

CHUNK_SPAN_S = 60.0
"""Chunk flush interval of the output, s: longer than a block, so that chunks end where blocks end."""

CHUNK_SIZE_KB = 16384
"""Chunk size limit of the output, KiB: above a block of every topic (≈ 1.2 kB per 200 Hz sample: 2.3 MB for 10 s)."""


@dataclass(frozen=True, slots=True)
class BlockCall:
    """``Recorder.write_block(topic, t_ns, columns)``: a block of a binary topic."""

    topic: str
    t_ns: ArrayLike
    columns: Mapping[str, ArrayLike]


@dataclass(frozen=True, slots=True)
class MessageCall:
    """``Recorder.write(topic, t_ns, message)``: one message (a JSON topic's)."""

    topic: str
    t_ns: int
    message: Mapping[str, Any]


@dataclass(frozen=True, slots=True)
class LogCall:
    """``Recorder.log(level, text, t_ns, name=name)``: a ``/log`` message."""

    level: int | str
    text: str
    t_ns: int
    name: str = "headingkit"


@dataclass(frozen=True, slots=True)
class CalibrationCall:
    """``Recorder.attach_calibration(calibration, t_ns)``: the calibration active from ``t_ns`` on."""

    calibration: Any
    t_ns: int


RecordCall = BlockCall | MessageCall | LogCall | CalibrationCall
Calls = list[RecordCall]
"""Recorder calls of one block, in order."""


def apply_call(recorder: Recorder, call: RecordCall) -> None:
    """Make ``call`` on ``recorder``."""
    if isinstance(call, BlockCall):
        recorder.write_block(call.topic, call.t_ns, call.columns)
    elif isinstance(call, MessageCall):
        recorder.write(call.topic, call.t_ns, call.message)
    elif isinstance(call, LogCall):
        recorder.log(call.level, call.text, call.t_ns, name=call.name)
    elif isinstance(call, CalibrationCall):
        recorder.attach_calibration(call.calibration, call.t_ns)
    else:
        raise RecordingError(f"replay: {type(call).__name__} is not a recorder call")


@dataclass(slots=True)
class WindowSamples:
    """What the pipeline half gets of one window: the IMU samples (one per log time, in time order) and the
    headings to compare against.

    ``t_ns`` (N,) int64 log times; ``gyr``, ``acc`` (N, 3) rad/s, m/s²; ``mag`` (N, 3) raw field (sensor frame);
    ``speed_mps`` (N,) NaN where unknown; ``old_heading_deg`` the logged ``/heading`` and ``true_heading_deg`` the
    logged ``/truth/pose`` at the same times (NaN where absent); ``start_ns``/``span_ns`` the whole drive's log-time
    range (for progress); ``gnss`` the window's logged ``/gnss`` fixes (re-judged and re-recorded by the pipeline).
    """

    t_ns: np.ndarray
    gyr: np.ndarray
    acc: np.ndarray
    mag: np.ndarray
    speed_mps: np.ndarray
    old_heading_deg: np.ndarray
    true_heading_deg: np.ndarray
    start_ns: int
    span_ns: int
    gnss: Table | None = None


@dataclass(slots=True)
class FilesResult:
    """What the file half did: the files written, raw messages copied, notes (salvaged inputs), wall times per
    stage (s) and, in a worker, the worker process's CPU time (s; None in the caller's process)."""

    paths: list[Path]
    copied: int
    notes: list[str]
    time_s: dict[str, float]
    cpu_s: float | None = None


class RecorderCalls(RecordSink):
    """A :class:`~headingkit.recording.sink.RecordSink` standing in for a :class:`~headingkit.recording.Recorder`:
    keeps the pipeline's recording calls, in order, for the file half to apply (:meth:`take`). The arrays passed
    are kept, not copied: callers hand over fresh ones.

    ``skip_topics``: binary topics whose blocks are dropped (the file half copies them from the input instead).
    """

    __slots__ = ("_calls", "skip_topics")

    def __init__(self, skip_topics: tuple[str, ...] = ()) -> None:
        self._calls: Calls = []
        self.skip_topics = frozenset(skip_topics)

    def write_block(self, topic: str, t_ns: ArrayLike, columns: Mapping[str, ArrayLike]) -> None:
        if topic not in self.skip_topics:
            self._calls.append(BlockCall(topic, t_ns, columns))

    def write(self, topic: str, t_ns: int, message: Mapping[str, Any]) -> None:
        self._calls.append(MessageCall(topic, t_ns, message))

    def log(self, level: int | str, text: str, t_ns: int, *, name: str = "headingkit") -> None:
        self._calls.append(LogCall(level, text, t_ns, name))

    def attach_calibration(self, calibration: CalibrationLike, t_ns: int) -> None:
        self._calls.append(CalibrationCall(calibration, t_ns))

    def end_block(self) -> None:
        """Nothing to do: the file half closes one chunk per block of its own."""

    def take(self) -> Calls:
        """The calls so far (and forget them)."""
        calls, self._calls = self._calls, []
        return calls


@dataclass(slots=True)
class _Window:
    samples: WindowSamples
    copied: list[Table]
    cursors: list[int] = field(default_factory=list)


class StageTimer:
    """Wall time per named stage, s (``t0 = timer.add(name, t0)`` after each stage)."""

    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    def add(self, name: str, t0: float) -> float:
        now = time.perf_counter()
        self.totals[name] = self.totals.get(name, 0.0) + now - t0
        return now


class ReplayFiles:
    """The file half of a replay of MCAP ``files`` into a new recording under ``out_dir``.

    Use: for each of :attr:`windows`, :meth:`read` it, then :meth:`apply` the pipeline's calls block by block (each
    followed by the raw messages up to the block's last sample) and :meth:`finish` it; then :meth:`close`.

    Raises:
        SourceError: an input cannot be read.
    """

    def __init__(
        self,
        files: list[Path],
        out_dir: Path,
        *,
        vehicle: str,
        config: dict[str, Any],
        handle_signals: bool = True,
        window_ns: int = READ_WINDOW_NS,
    ) -> None:
        self.files = files
        self._notes: dict[str, None] = {}
        self._timer = StageTimer()
        self._prev_ns: int | None = None
        self._copied = 0
        self.windows = _windows(files, window_ns)
        self._start = self.windows[0][0] if self.windows else 0
        self._span = max(1, self.windows[-1][1] - self._start) if self.windows else 1
        # One chunk per block (apply() closes it): every topic of the block's seconds together, as a live recording's
        # chunks hold every topic of theirs, and no chunk per topic or per low-rate message.
        settings = RecordingSettings(
            directory=str(out_dir),
            max_file_size_mb=0.0,
            max_duration_s=0.0,
            chunk_flush_interval_s=CHUNK_SPAN_S,
            chunk_size_kb=CHUNK_SIZE_KB,
            fsync="close",
        )
        self._recorder = Recorder(out_dir, vehicle=vehicle, config=config, settings=settings,
                                  handle_signals=handle_signals, topics=_output_topics(files))  # fmt: skip
        self._recorder.open()

    def read(self, bounds: tuple[int, int]) -> _Window:
        """Read the window ``[lo, hi)`` of log time: its samples (overlapping files' repeats dropped) and raw topics."""
        t0 = time.perf_counter()
        try:
            tables = read_tables(
                self.files,
                ["/heading", "/gnss", *COPIED_TOPICS],
                *bounds,
                on_salvage=lambda report: self._notes.setdefault(report.note()),
            )
        except RecordingError as err:
            raise SourceError(f"cannot read {', '.join(map(str, self.files))}: {err}") from err
        imu = tables["/imu/raw"]
        t_ns = imu.t_ns
        keep = np.ones(t_ns.shape[0], dtype=bool)
        keep[1:] = np.diff(t_ns) > 0  # overlapping files repeat samples: one sample per time
        if self._prev_ns is not None and t_ns.size:
            keep &= t_ns > self._prev_ns
        t_ns = t_ns[keep]
        if t_ns.size:
            self._prev_ns = int(t_ns[-1])
        rows = imu.rows[keep]
        gyr, acc, mag, speed = (np.asarray(rows[k], dtype=float) for k in ("gyr", "acc", "mag", "speed_mps"))
        samples = WindowSamples(
            t_ns=t_ns,
            gyr=gyr,
            acc=acc,
            mag=mag,
            speed_mps=speed,
            old_heading_deg=tables["/heading"].at("heading_deg", t_ns),
            true_heading_deg=tables["/truth/pose"].at("heading_deg", t_ns),
            start_ns=self._start,
            span_ns=self._span,
            gnss=tables["/gnss"] if len(tables["/gnss"]) else None,
        )
        tables["/imu/raw"] = Table(imu.topic, t_ns, rows)  # copied as the samples the pipeline ran on
        copied = [tables[topic] for topic in COPIED_TOPICS if len(tables[topic])]
        self._timer.add("read", t0)
        return _Window(samples, copied, [0] * len(copied))

    def apply(self, window: _Window, calls: Calls, end_ns: int) -> None:
        """Apply the pipeline's recording ``calls`` of one block, copy the raw messages up to ``end_ns`` and close
        the chunk (one chunk per block)."""
        t0 = time.perf_counter()
        for call in calls:
            apply_call(self._recorder, call)
        t0 = self._timer.add("write", t0)
        # The raw topics of the same time span go into the same chunk.
        for k, table in enumerate(window.copied):
            stop = int(np.searchsorted(table.t_ns, end_ns, side="right"))
            self._copy(table, window.cursors[k], stop)
            window.cursors[k] = max(window.cursors[k], stop)
        self._recorder.flush()
        self._timer.add("copy", t0)

    def finish(self, window: _Window) -> None:
        """Copy the window's raw messages after its last sample."""
        t0 = time.perf_counter()
        for k, table in enumerate(window.copied):
            self._copy(table, window.cursors[k], len(table))
            window.cursors[k] = len(table)
        self._timer.add("copy", t0)

    def _copy(self, table: Table, start: int, stop: int) -> None:
        if stop > start:
            self._recorder.write_rows(table.topic, table.t_ns[start:stop], table.raw()[start:stop])
            self._copied += stop - start

    def close(self) -> FilesResult:
        """Finish the recording."""
        t0 = time.perf_counter()
        self._recorder.close()
        self._timer.add("finish (summary, sync to disk)", t0)
        return FilesResult(self._recorder.paths, self._copied, list(self._notes), self._timer.totals)

    def abort(self) -> None:
        """Stop writing (the caller discards the output)."""
        with contextlib.suppress(Exception):
            self._recorder.close(_raise_pending=False)


def _output_topics(files: list[Path]) -> list[str]:
    """The replay's topics: the raw ones the inputs have (copied), then everything the pipeline writes."""
    present: set[str] = set()
    for p in files:
        try:
            present.update(c.topic for c in open_recording(p).channels.values())
        except RecordingError as err:
            raise SourceError(f"cannot read {p}: {err}") from err
    copied = [t for t in ("/can/rx", "/imu/raw", "/truth/pose", "/truth/sensor") if t in present]
    return [*copied, *DERIVED_TOPICS]


def _windows(files: list[Path], width_ns: int) -> list[tuple[int, int]]:
    """Consecutive ``[lo, hi)`` log-time windows covering every message of ``files``."""
    starts, ends = [], []
    for p in files:
        try:
            c = open_recording(p)
        except RecordingError as err:
            raise SourceError(f"cannot read {p}: {err}") from err
        if c.start_ns is not None and c.end_ns is not None:
            starts.append(c.start_ns)
            ends.append(c.end_ns)
    if not starts:
        return []
    lo, end = min(starts), max(ends) + 1
    return [(a, min(a + width_ns, end)) for a in range(lo, end, width_ns)]


# ------------------------------------------------------------------------------------------------ the two ways
class FileSide(Protocol):
    """The file half as the pipeline half drives it."""

    def windows(self) -> Iterator[WindowSamples]:
        """Each window's samples, in time order; :meth:`end_window` must follow each before the next is taken."""
        ...

    def write(self, calls: Calls, end_ns: int) -> None:
        """One block's recording calls; ``end_ns`` the log time of its last sample."""
        ...

    def end_window(self) -> None:
        """The current window's blocks are all written."""
        ...

    def close(self) -> FilesResult:
        """Finish the output file."""
        ...

    def abort(self) -> None:
        """Give up (the output is discarded by the caller); idempotent."""
        ...


@dataclass(frozen=True, slots=True)
class _Spec:
    files: list[Path]
    out_dir: Path
    vehicle: str
    config: dict[str, Any]
    window_ns: int


class _InProcess:
    """The file half in this process."""

    def __init__(self, spec: _Spec) -> None:
        self._files = ReplayFiles(
            spec.files, spec.out_dir, vehicle=spec.vehicle, config=spec.config, window_ns=spec.window_ns
        )
        self._window: _Window | None = None

    def windows(self) -> Iterator[WindowSamples]:
        for bounds in self._files.windows:
            self._window = self._files.read(bounds)
            yield self._window.samples

    def _current(self) -> _Window:
        if self._window is None:
            raise RecordingError("replay: a block was written outside a window")
        return self._window

    def write(self, calls: Calls, end_ns: int) -> None:
        self._files.apply(self._current(), calls, end_ns)

    def end_window(self) -> None:
        self._files.finish(self._current())
        self._window = None

    def close(self) -> FilesResult:
        return self._files.close()

    def abort(self) -> None:
        self._files.abort()


# Messages between the two processes. To the worker:
@dataclass(frozen=True, slots=True)
class WriteBlock:
    """Apply one block's recording calls (``end_ns``: the log time of its last sample)."""

    calls: Calls
    end_ns: int


@dataclass(frozen=True, slots=True)
class EndWindow:
    """The current window's blocks are all written."""


@dataclass(frozen=True, slots=True)
class Close:
    """Finish the output file."""


# From the worker:
@dataclass(frozen=True, slots=True)
class Window:
    """The next window's samples."""

    samples: WindowSamples


@dataclass(frozen=True, slots=True)
class NoMoreWindows:
    """Every window has been sent."""


@dataclass(frozen=True, slots=True)
class Done:
    """The output file is finished."""

    result: FilesResult


@dataclass(frozen=True, slots=True)
class Failed:
    """The worker stopped on an error: a headingkit error to raise again in the parent, else its traceback."""

    error: HeadingkitError | None
    text: str


_POLL_S = 0.5
"""How often the parent looks whether a silent worker is still alive, s."""


class _InWorker:
    """The file half in a worker process (``multiprocessing``, spawn start method), messages through two queues."""

    def __init__(self, spec: _Spec) -> None:
        context = multiprocessing.get_context("spawn")
        self._requests: Any = context.Queue()
        self._replies: Any = context.Queue()
        self._process = context.Process(
            target=worker_main, args=(spec, self._requests, self._replies), name="headingkit-replay-files", daemon=True
        )
        self._process.start()
        self._heard = False
        # The replies are read by a thread of their own: a worker killed while it writes leaves half a message in
        # the pipe, and a read of it would block for ever; the thread may block, this process keeps looking.
        self._inbox: queue.Queue[Any] = queue.Queue()
        threading.Thread(target=self._read_replies, name="headingkit-replay-replies", daemon=True).start()

    def _read_replies(self) -> None:
        while True:
            try:
                self._inbox.put(self._replies.get())
            except (EOFError, OSError, ValueError):  # the queue was closed: nothing more will come
                return

    def _reply(self) -> Window | NoMoreWindows | Done:
        while True:
            try:
                reply = self._inbox.get(timeout=_POLL_S)
                self._heard = True
                break
            except queue.Empty:
                if not self._process.is_alive():
                    code = self._process.exitcode
                    hint = "" if self._heard else (
                        "; it ended before its first reply: when replay() is called from a script, the call must "
                        "be under `if __name__ == '__main__':` (the worker is started with multiprocessing's spawn "
                        "method, which imports the main module), or pass parallel=False"
                    )  # fmt: skip
                    raise RecordingError(
                        f"the replay's file process ended unexpectedly (exit code {code}){hint}"
                    ) from None
        if isinstance(reply, Failed):
            if reply.error is not None:
                raise reply.error
            raise RuntimeError(f"the replay's file process failed:\n{reply.text}")
        return reply

    def windows(self) -> Iterator[WindowSamples]:
        while True:
            reply = self._reply()
            if isinstance(reply, NoMoreWindows):
                return
            if not isinstance(reply, Window):
                raise RecordingError(f"the replay's file process sent {type(reply).__name__} instead of a window")
            yield reply.samples

    def write(self, calls: Calls, end_ns: int) -> None:
        self._requests.put(WriteBlock(calls, end_ns))

    def end_window(self) -> None:
        self._requests.put(EndWindow())

    def close(self) -> FilesResult:
        self._requests.put(Close())
        reply = self._reply()
        if not isinstance(reply, Done):
            raise RecordingError(f"the replay's file process answered {type(reply).__name__} to close")
        self._process.join(timeout=30.0)
        self._release()
        return reply.result

    def abort(self) -> None:
        if self._process.is_alive():
            self._process.kill()
        self._process.join(timeout=30.0)
        self._release()

    def _release(self) -> None:
        for q in (self._requests, self._replies):
            q.cancel_join_thread()  # what is still queued for a process that has gone is dropped, not waited for
            q.close()


def worker_main(spec: _Spec, requests: Any, replies: Any) -> None:
    """The worker process: read a window ahead, write the previous one as its requests arrive."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)  # Ctrl-C is the parent's to handle: it stops this process
    files: ReplayFiles | None = None
    try:
        files = ReplayFiles(spec.files, spec.out_dir, vehicle=spec.vehicle, config=spec.config,
                            handle_signals=False, window_ns=spec.window_ns)  # fmt: skip
        previous: _Window | None = None
        for bounds in files.windows:
            window = files.read(bounds)
            replies.put(Window(window.samples))
            if previous is not None:
                _write_window(files, previous, requests)
            previous = window
        replies.put(NoMoreWindows())
        if previous is not None:
            _write_window(files, previous, requests)
        request = requests.get()
        if not isinstance(request, Close):
            raise RecordingError(f"replay: expected Close, got {type(request).__name__}")
        done = files.close()
        done.cpu_s = time.process_time()
        replies.put(Done(done))
    except Exception as err:  # reported to the parent, which raises it
        if files is not None:
            files.abort()
        replies.put(_failure(err))
    finally:
        replies.close()
        replies.join_thread()  # the last reply is sent before the process ends


def _write_window(files: ReplayFiles, window: _Window, requests: Any) -> None:
    while True:
        request = requests.get()
        if isinstance(request, WriteBlock):
            files.apply(window, request.calls, request.end_ns)
        elif isinstance(request, EndWindow):
            files.finish(window)
            return
        else:
            raise RecordingError(f"replay: unexpected {type(request).__name__} while writing a window")


def _failure(err: BaseException) -> Failed:
    """The error as a reply the parent can unpickle (its traceback text when the exception itself does not
    pickle, or is not a headingkit error)."""
    text = "".join(traceback.format_exception(err))
    if isinstance(err, HeadingkitError):
        try:
            pickle.loads(pickle.dumps(err))
        except Exception:
            return Failed(None, text)
        return Failed(err, text)
    return Failed(None, text)


def usable_cores() -> int:
    """CPUs this process may run on."""
    try:
        return len(os.sched_getaffinity(0))
    except AttributeError:  # not on Linux
        return os.cpu_count() or 1


def open_file_side(
    files: list[Path],
    out_dir: Path,
    *,
    vehicle: str,
    config: dict[str, Any],
    parallel: bool | None = None,
    window_ns: int = READ_WINDOW_NS,
) -> tuple[FileSide, bool]:
    """Start the file half (in a worker process when ``parallel``; None: when this process may use ≥ 2 cores).

    Returns the file side and whether it runs in a worker.
    """
    if parallel is None:
        parallel = usable_cores() >= 2
    spec = _Spec(files, out_dir, vehicle, config, window_ns)
    if parallel:
        return _InWorker(spec), True
    return _InProcess(spec), False


def progress_fraction(samples: WindowSamples, index: int) -> float:
    """Fraction (0..1) of the drive's log time done at sample ``index`` of a window."""
    if samples.t_ns.size == 0:
        return 0.0
    f = (int(samples.t_ns[index]) - samples.start_ns) / samples.span_ns
    return min(1.0, max(0.0, f)) if math.isfinite(f) else 0.0
