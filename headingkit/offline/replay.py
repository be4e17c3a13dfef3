"""Replay: re-run the whole pipeline on a recorded drive with another calibration, into a new MCAP file.

Raw topics (``/imu/raw``, ``/can/rx``, ``/truth/pose``, ``/truth/sensor``) of an MCAP drive are copied byte for byte in
blocks; every derived topic (``/mag/calibrated``, ``/heading``, ``/ekf/state``, ``/tf``, ``/calibration/*``) is
written anew by :class:`~headingkit.pipeline.Pipeline` (``persist=False``: the vehicle's calibration file is never
touched). A CAN log's ``/can/rx`` frames are copied and its decoded samples recorded on ``/imu/raw``. The
output is written under a temporary name next to ``out`` and moved into place when complete; an existing file is
never overwritten, and an input is never the output.

An MCAP replay runs as two halves (:mod:`headingkit.offline.replay_files`): the pipeline here, the files
(reading, copying, encoding, compressing, writing) in a worker process when a second core is available. The output
holds the same messages in the same chunks either way.

Heading statistics compare the new ``/heading`` with the logged one (old) and, when ``/truth/pose`` exists, both
with the truth (simulations, or a reference INS logged on that topic).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import stat
import tempfile
import threading
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from headingkit.calibration import Calibration
from headingkit.canbus import ImuDecoder, frames_to_columns, read_log
from headingkit.config import VehicleConfig
from headingkit.conventions import wrap_180
from headingkit.errors import InputError, OutputExistsError, RecordingError
from headingkit.offline.data import _classify, gnss_fixes
from headingkit.offline.replay_files import (
    COPIED_TOPICS,
    FileSide,
    RecorderCalls,
    StageTimer,
    open_file_side,
    progress_fraction,
)
from headingkit.outputs import check_output_file, new_file_mode
from headingkit.recording import Recorder, RecordingSettings
from headingkit.recording.sink import RecordSink

if TYPE_CHECKING:  # imported when the pipeline is built: a worker starting meanwhile overlaps the import
    from headingkit.pipeline import Health, Pipeline

__all__ = ["COPIED_TOPICS", "ReplayResult", "heading_stats", "replay"]

BLOCK_SAMPLES = 2000
"""Samples per pipeline block (performance only; the pipeline's numbers do not depend on the split)."""

ProgressCallback = Callable[[float], None]


@dataclass(slots=True)
class ReplayResult:
    """What a replay produced: the output file, counts, timings (s) and heading statistics (deg).

    ``parallel`` tells whether the file half ran in a worker process; ``time_s`` has the pipeline's wall time, the
    time it waited for the file half, and the file half's own (``files: read`` / ``write`` / ``copy`` / ``finish``);
    ``cpu_s`` the CPU time of this process and, with a worker, of the worker (what a busy machine does not inflate).
    """

    out: Path
    samples: int = 0
    copied: int = 0
    duration_s: float = 0.0
    wall_s: float = 0.0
    parallel: bool = False
    time_s: dict[str, float] = field(default_factory=dict)
    cpu_s: dict[str, float] = field(default_factory=dict)
    stats: dict[str, dict[str, float]] = field(default_factory=dict)
    calibration_events: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    health: Health | None = None

    @property
    def samples_per_s(self) -> float:
        """End-to-end throughput, samples per wall-clock second."""
        return self.samples / self.wall_s if self.wall_s > 0 else float("nan")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready summary."""
        return {
            "out": str(self.out),
            "samples": self.samples,
            "copied_messages": self.copied,
            "duration_s": self.duration_s,
            "wall_s": self.wall_s,
            "samples_per_s": self.samples_per_s,
            "parallel": self.parallel,
            "time_s": self.time_s,
            "cpu_s": self.cpu_s,
            "heading": self.stats,
            "calibration_events": self.calibration_events,
            "notes": self.notes,
            "health": None if self.health is None else self.health.to_dict(),
        }


def heading_stats(diff_deg: np.ndarray) -> dict[str, float]:
    """Mean, RMS, 95th percentile and max of |wrapped differences| (deg) over the finite entries."""
    d = wrap_180(np.asarray(diff_deg, dtype=float))
    d = d[np.isfinite(d)]
    if d.size == 0:
        return {}
    a = np.abs(d)
    return {
        "n": int(d.size),
        "mean_deg": float(d.mean()),
        "rms_deg": float(np.sqrt(np.mean(d**2))),
        "p95_abs_deg": float(np.percentile(a, 95)),
        "max_abs_deg": float(a.max()),
    }


def check_replay_output(out: Path, inputs: list[Path], *, force: bool = False) -> None:
    """The output policy for a replay's ``--out`` (:func:`headingkit.outputs.check_output_file`), and never one of
    the inputs, even with ``force``."""
    resolved = out.resolve()
    for p in inputs:
        if p.resolve() == resolved:
            raise InputError(f"--out {out} is one of the inputs; refusing to overwrite it")
    check_output_file(out, force=force, option="--out", suffixes=(".mcap",))


def replay(
    paths: Iterable[str | os.PathLike[str]],
    config: VehicleConfig,
    calibration: Calibration,
    out: str | os.PathLike[str],
    *,
    recalibration: bool | None = None,
    progress: ProgressCallback | None = None,
    block_samples: int = BLOCK_SAMPLES,
    parallel: bool | None = None,
    force: bool = False,
) -> ReplayResult:
    """Re-run ``paths`` (MCAP recordings of one drive, or CAN logs) through the pipeline into ``out``.

    Args:
        paths: the drive's files (several MCAP files, the last possibly truncated; or CAN logs).
        config: the vehicle. calibration: the calibration to replay with (body frame).
        out: the ``.mcap`` file to write (an existing one only with ``force``; never an input).
        recalibration: online recalibration on/off (None: as configured).
        progress: called with the fraction of data time done, 0..1.
        block_samples: samples per pipeline block.
        parallel: MCAP inputs: read and write the files in a worker process (None: when ≥ 2 cores are usable;
            the output is the same either way). CAN logs are replayed in this process.
        force: replace an existing ``out`` (it keeps its permissions).

    Raises:
        InputError: bad output path or no IMU samples. SourceError: an unreadable input.
    """
    files = [Path(p) for p in paths]
    if not files:
        raise InputError("no log given")
    out_path = Path(out)
    kind = _classify(files)
    check_replay_output(out_path, files, force=force)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{out_path.stem}.", dir=out_path.parent))
    result = ReplayResult(out=out_path)
    wall0, cpu0 = time.perf_counter(), time.process_time()
    try:
        with _sigterm_as_exit():  # a terminated replay cleans up too (as Ctrl-C does)
            job = _Job(files, config, calibration, tmp_dir, recalibration, progress, block_samples)
            written = _run_mcap(job, result, parallel) if kind == "mcap" else _run_can(job, result)
            if result.samples == 0:
                raise InputError(f"no IMU samples in {', '.join(map(str, files))}")
            if len(written) != 1:
                raise RecordingError(f"replay produced {len(written)} files instead of one")
            _publish(written[0], out_path, force=force)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    result.wall_s = time.perf_counter() - wall0
    result.cpu_s["this process"] = time.process_time() - cpu0
    if progress is not None:
        progress(1.0)
    return result


def _publish(made: Path, out: Path, *, force: bool) -> None:
    """Move the finished recording to ``out``: with ``force`` replacing it (its mode kept); without, an ``out`` that
    appeared during the replay is never overwritten."""
    if force:
        _replace_keeping_mode(made, out)
        return
    appeared = OutputExistsError(f"--out {out} appeared during the replay; not overwritten (use --force)")
    try:
        os.link(made, out)  # fails if out exists
    except FileExistsError as err:
        raise appeared from err
    except OSError:  # a file system without hard links
        if out.exists():
            raise appeared from None
        _replace_keeping_mode(made, out)


def _replace_keeping_mode(made: Path, out: Path) -> None:
    """Move the finished recording onto ``out``: the mode of the file it replaces, or the umask's for a new one."""
    os.chmod(made, stat.S_IMODE(out.stat().st_mode) if out.exists() else new_file_mode())
    os.replace(made, out)


@dataclass(frozen=True, slots=True)
class _Job:
    """One replay's inputs (``out_dir``: the temporary directory the new recording is written to)."""

    files: list[Path]
    config: VehicleConfig
    calibration: Calibration
    out_dir: Path
    recalibration: bool | None
    progress: ProgressCallback | None
    block_samples: int

    def pipeline(self, recorder: RecordSink) -> Pipeline:
        from headingkit.pipeline import Pipeline

        return Pipeline(
            self.config, self.calibration, recorder=recorder, recalibration=self.recalibration, persist=False
        )


@contextlib.contextmanager
def _sigterm_as_exit() -> Iterator[None]:
    """Turn SIGTERM into ``SystemExit(143)`` (in the main thread), so that the worker is stopped and the temporary
    directory removed instead of left behind."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return

    def stop(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    previous = signal.signal(signal.SIGTERM, stop)
    try:
        yield
    finally:
        signal.signal(signal.SIGTERM, previous)


def _run_mcap(job: _Job, result: ReplayResult, parallel: bool | None) -> list[Path]:
    config = job.config
    side, result.parallel = open_file_side(job.files, job.out_dir, vehicle=config.name, config=config.to_dict(),
                                           parallel=parallel)  # fmt: skip
    try:
        pipeline = job.pipeline(RecorderCalls(skip_topics=("/imu/raw",)))  # copied from the input instead
        _replay_mcap(side, pipeline, result, job.progress, job.block_samples)
        done = side.close()
    except BaseException:
        side.abort()
        raise
    result.calibration_events = dict(pipeline.counters.events)
    result.health = pipeline.counters.health()
    result.copied = done.copied
    result.notes.extend(done.notes)
    result.time_s.update({f"files: {k}": v for k, v in done.time_s.items()})
    if done.cpu_s is not None:
        result.cpu_s["file process"] = done.cpu_s
    return done.paths


def _replay_mcap(
    side: FileSide,
    pipeline: Pipeline,
    result: ReplayResult,
    progress: ProgressCallback | None,
    block_samples: int,
) -> None:
    """The pipeline half: each window's samples through ``pipeline`` in blocks, their recording calls to ``side``."""
    calls = pipeline.recorder
    assert isinstance(calls, RecorderCalls)
    timer = StageTimer()
    new_h: list[np.ndarray] = []
    old_h: list[np.ndarray] = []
    true_h: list[np.ndarray] = []
    t_first = t_last = None
    t0 = time.perf_counter()
    for w in side.windows():
        t0 = timer.add("waiting for the files", t0)
        n = w.t_ns.shape[0]
        t = w.t_ns / 1e9
        h = np.empty(n)
        fixes = gnss_fixes(w.gnss) if w.gnss is not None else None
        for a in range(0, n, block_samples):
            b = min(n, a + block_samples)
            sp = w.speed_mps[a:b]
            out = pipeline.process(t[a:b], w.gyr[a:b], w.acc[a:b], w.mag[a:b], None if np.isnan(sp).all() else sp,
                                   fixes if a == 0 else None)  # fmt: skip
            h[a:b] = out.heading.heading_deg
            t0 = timer.add("pipeline", t0)
            side.write(calls.take(), int(w.t_ns[b - 1]))
            result.samples += b - a
            if progress is not None:
                progress(progress_fraction(w, b - 1))
            t0 = timer.add("handing over", t0)
        side.end_window()
        if n:
            t_first = int(w.t_ns[0]) if t_first is None else t_first
            t_last = int(w.t_ns[-1])
            new_h.append(h)
            old_h.append(w.old_heading_deg)
            true_h.append(w.true_heading_deg)
        t0 = timer.add("handing over", t0)
    timer.add("waiting for the files", t0)
    result.time_s.update(timer.totals)
    if t_first is None or t_last is None:
        return
    result.duration_s = float((t_last - t_first) / 1e9)
    h_new, h_old, h_true = (np.concatenate(x) for x in (new_h, old_h, true_h))
    result.stats["new_vs_old"] = heading_stats(h_new - h_old)
    if np.isfinite(h_true).any():
        result.stats["new_vs_truth"] = heading_stats(h_new - h_true)
        result.stats["old_vs_truth"] = heading_stats(h_old - h_true)


def _run_can(job: _Job, result: ReplayResult) -> list[Path]:
    config = job.config
    settings = RecordingSettings(directory=str(job.out_dir), max_file_size_mb=0.0, max_duration_s=0.0, fsync="close")
    with Recorder(job.out_dir, vehicle=config.name, config=config.to_dict(), settings=settings) as rec:
        pipeline = job.pipeline(rec)
        _replay_can(job.files, config, pipeline, rec, result, job.progress, job.block_samples)
        result.calibration_events = dict(pipeline.counters.events)
        result.health = pipeline.counters.health()
    return rec.paths


def _replay_can(
    files: list[Path],
    config: VehicleConfig,
    pipeline: Pipeline,
    rec: Recorder,
    result: ReplayResult,
    progress: ProgressCallback | None,
    block_samples: int,
) -> None:
    decoder = ImuDecoder(config.can)
    samples: list[Any] = []
    timer = StageTimer()
    t_all: list[float] = []
    frames: list[Any] = []
    for i, p in enumerate(files):
        t0 = time.perf_counter()
        for msg in read_log(p):
            frames.append(msg)
            s = decoder.feed(msg)
            if s is not None:
                samples.append(s)
            if len(samples) >= block_samples:
                rec.write_block("/can/rx", *frames_to_columns(frames))
                result.copied += len(frames)
                frames = []
                t0 = timer.add("read+copy", t0)
                out = pipeline.process_samples(samples, decoder.take_gnss())
                if out is not None:
                    t_all.extend(out.t.tolist())
                result.samples += len(samples)
                samples = []
                t0 = timer.add("pipeline+record", t0)
        if frames:
            rec.write_block("/can/rx", *frames_to_columns(frames))
            result.copied += len(frames)
            frames = []
        timer.add("read+copy", t0)
        if progress is not None:
            progress((i + 1) / len(files))
    if samples:
        t0 = time.perf_counter()
        out = pipeline.process_samples(samples, decoder.take_gnss())
        if out is not None:
            t_all.extend(out.t.tolist())
        result.samples += len(samples)
        timer.add("pipeline+record", t0)
    result.time_s = timer.totals
    if t_all:
        result.duration_s = float(t_all[-1] - t_all[0])
