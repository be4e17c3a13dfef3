"""Replay: re-run the whole pipeline on a recorded drive with another calibration, into a new MCAP file.

Raw topics (``/can/rx``, ``/truth/pose``, ``/truth/sensor``) are copied byte for byte in blocks; ``/imu/raw`` and every
derived topic (``/mag/calibrated``, ``/heading``, ``/ekf/state``, ``/tf``, ``/calibration/*``) are written anew by
:class:`~headingkit.pipeline.Pipeline` (``persist=False``: the vehicle's calibration file is never touched). The
output is written under a temporary name next to ``out`` and moved into place when complete; an existing file is
never overwritten, and an input is never the output.

Heading statistics compare the new ``/heading`` with the logged one (old) and, when ``/truth/pose`` exists, both
with the truth (simulations, or a reference INS logged on that topic).
"""

from __future__ import annotations

import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from headingkit.calibration import Calibration
from headingkit.canbus import ImuDecoder, frames_to_columns, read_log
from headingkit.config import VehicleConfig
from headingkit.conventions import wrap_180
from headingkit.errors import InputError, RecordingError, SourceError
from headingkit.offline.data import _classify, salvage_note
from headingkit.pipeline import Pipeline
from headingkit.recording import Recorder, RecordingSettings, Table, open_recording, read_tables

__all__ = ["COPIED_TOPICS", "ReplayResult", "heading_stats", "replay"]

COPIED_TOPICS = ("/can/rx", "/truth/pose", "/truth/sensor")
"""Raw topics copied unchanged (``/imu/raw`` is re-written by the pipeline from the same samples)."""

BLOCK_SAMPLES = 2000
"""Samples per pipeline block (performance only; the pipeline's numbers do not depend on the split)."""

READ_WINDOW_NS = 60_000_000_000
"""Log time read at once, ns (memory holds one window of the input, not the whole drive)."""

ProgressCallback = Callable[[float], None]


@dataclass(slots=True)
class ReplayResult:
    """What a replay produced: the output file, counts, timings and heading statistics (deg)."""

    out: Path
    samples: int = 0
    copied: int = 0
    duration_s: float = 0.0
    wall_s: float = 0.0
    time_s: dict[str, float] = field(default_factory=dict)
    stats: dict[str, dict[str, float]] = field(default_factory=dict)
    calibration_events: dict[str, int] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)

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
            "time_s": self.time_s,
            "heading": self.stats,
            "calibration_events": self.calibration_events,
            "notes": self.notes,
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


def _check_output(out: Path, inputs: list[Path]) -> None:
    if out.suffix.lower() != ".mcap":
        raise InputError(f"--out {out}: the replay output must be an .mcap file")
    if out.exists():
        raise InputError(f"--out {out} already exists; refusing to overwrite it (choose another name)")
    if not out.parent.is_dir():
        raise InputError(f"--out {out}: directory {out.parent} does not exist")
    resolved = out.resolve()
    for p in inputs:
        if p.resolve() == resolved:
            raise InputError(f"--out {out} is one of the inputs; refusing to overwrite it")


class _Timer:
    def __init__(self) -> None:
        self.totals: dict[str, float] = {}

    def add(self, name: str, t0: float) -> float:
        now = time.perf_counter()
        self.totals[name] = self.totals.get(name, 0.0) + now - t0
        return now


def replay(
    paths: Iterable[str | os.PathLike[str]],
    config: VehicleConfig,
    calibration: Calibration,
    out: str | os.PathLike[str],
    *,
    recalibration: bool | None = None,
    progress: ProgressCallback | None = None,
    block_samples: int = BLOCK_SAMPLES,
) -> ReplayResult:
    """Re-run ``paths`` (MCAP recordings of one drive, or CAN logs) through the pipeline into ``out``.

    Args:
        paths: the drive's files (several MCAP files, the last possibly truncated; or CAN logs).
        config: the vehicle. calibration: the calibration to replay with (body frame).
        out: new ``.mcap`` file (must not exist).
        recalibration: online recalibration on/off (None: as configured).
        progress: called with the fraction of data time done, 0..1.
        block_samples: samples per pipeline block.

    Raises:
        InputError: bad output path or no IMU samples. SourceError: an unreadable input.
    """
    files = [Path(p) for p in paths]
    if not files:
        raise InputError("no log given")
    out_path = Path(out)
    kind = _classify(files)
    _check_output(out_path, files)
    tmp_dir = Path(tempfile.mkdtemp(prefix=f".{out_path.stem}.", dir=out_path.parent))
    result = ReplayResult(out=out_path)
    wall0 = time.perf_counter()
    try:
        settings = RecordingSettings(directory=str(tmp_dir), max_file_size_mb=0.0, max_duration_s=0.0, fsync="close")
        with Recorder(tmp_dir, vehicle=config.name, config=config.to_dict(), settings=settings) as rec:
            pipeline = Pipeline(config, calibration, recorder=rec, recalibration=recalibration, persist=False)
            if kind == "mcap":
                _replay_mcap(files, pipeline, rec, result, progress, block_samples)
            else:
                _replay_can(files, config, pipeline, rec, result, progress, block_samples)
            result.calibration_events = dict(pipeline.counters.events)
            written = list(rec.paths)
        if result.samples == 0:
            raise InputError(f"no IMU samples in {', '.join(map(str, files))}")
        if len(written) != 1:
            raise RecordingError(f"replay produced {len(written)} files instead of one")
        try:
            os.link(written[0], out_path)  # fails if out appeared meanwhile: never overwrite
        except FileExistsError as err:
            raise InputError(f"--out {out_path} appeared during the replay; not overwritten") from err
        except OSError:
            if out_path.exists():
                raise InputError(f"--out {out_path} appeared during the replay; not overwritten") from None
            os.replace(written[0], out_path)
    finally:
        shutil.rmtree(tmp_dir, ignore_errors=True)
    result.wall_s = time.perf_counter() - wall0
    if progress is not None:
        progress(1.0)
    return result


def _replay_mcap(
    files: list[Path],
    pipeline: Pipeline,
    rec: Recorder,
    result: ReplayResult,
    progress: ProgressCallback | None,
    block_samples: int,
) -> None:
    timer = _Timer()
    t0 = time.perf_counter()
    notes: dict[str, None] = {}
    windows = _windows(files, READ_WINDOW_NS)

    def read(window: tuple[int, int]) -> dict[str, Table]:
        try:
            return read_tables(
                files,
                ["/imu/raw", "/heading", *COPIED_TOPICS],
                *window,
                on_salvage=lambda rep: notes.setdefault(salvage_note(rep)),
            )
        except RecordingError as err:
            raise SourceError(f"cannot read {', '.join(map(str, files))}: {err}") from err

    new_h: list[np.ndarray] = []
    old_h: list[np.ndarray] = []
    true_h: list[np.ndarray] = []
    t_first = t_last = prev_ns = None
    span = max(1, windows[-1][1] - windows[0][0]) if windows else 1
    for window in windows:
        tables = read(window)
        imu = tables["/imu/raw"]
        t_ns = imu.t_ns
        keep = np.ones(t_ns.shape[0], dtype=bool)
        keep[1:] = np.diff(t_ns) > 0  # overlapping files repeat samples: one sample per time
        if prev_ns is not None and t_ns.size:
            keep &= t_ns > prev_ns
        t_ns = t_ns[keep]
        gyr, acc, mag, speed = (np.asarray(imu[k][keep], dtype=float) for k in ("gyr", "acc", "mag", "speed_mps"))
        copied = [tables[topic] for topic in COPIED_TOPICS if len(tables[topic])]
        t0 = timer.add("read", t0)
        n = t_ns.shape[0]
        cursors = [0] * len(copied)
        t = t_ns / 1e9
        h = np.empty(n)
        for a in range(0, n, block_samples):
            b = min(n, a + block_samples)
            sp = speed[a:b]
            output = pipeline.process(t[a:b], gyr[a:b], acc[a:b], mag[a:b], None if np.isnan(sp).all() else sp)
            h[a:b] = output.heading.heading_deg
            t0 = timer.add("pipeline+record", t0)
            # the raw topics of the same time span, so the new file's chunks hold the same seconds as the old's
            end = int(t_ns[b - 1]) if b < n else None
            for k, table in enumerate(copied):
                stop = len(table) if end is None else int(np.searchsorted(table.t_ns, end, side="right"))
                if stop > cursors[k]:
                    rec.write_rows(table.topic, table.t_ns[cursors[k] : stop], table.raw()[cursors[k] : stop])
                    result.copied += stop - cursors[k]
                    cursors[k] = stop
            t0 = timer.add("copy", t0)
            result.samples += b - a
            if progress is not None:
                progress(min(1.0, (int(t_ns[b - 1]) - windows[0][0]) / span))
        for k, table in enumerate(copied):  # raw messages after the window's last sample
            if cursors[k] < len(table):
                rec.write_rows(table.topic, table.t_ns[cursors[k] :], table.raw()[cursors[k] :])
                result.copied += len(table) - cursors[k]
        if n:
            t_first = int(t_ns[0]) if t_first is None else t_first
            t_last = prev_ns = int(t_ns[-1])
            new_h.append(h)
            old_h.append(tables["/heading"].at("heading_deg", t_ns))
            true_h.append(tables["/truth/pose"].at("heading_deg", t_ns))
        t0 = timer.add("copy", t0)
    result.notes.extend(notes)
    result.time_s = timer.totals
    if t_first is None or t_last is None:
        return
    result.duration_s = float((t_last - t_first) / 1e9)
    h_new, h_old, h_true = (np.concatenate(x) for x in (new_h, old_h, true_h))
    result.stats["new_vs_old"] = heading_stats(h_new - h_old)
    if np.isfinite(h_true).any():
        result.stats["new_vs_truth"] = heading_stats(h_new - h_true)
        result.stats["old_vs_truth"] = heading_stats(h_old - h_true)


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
    timer = _Timer()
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
                out = pipeline.process_samples(samples)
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
        out = pipeline.process_samples(samples)
        if out is not None:
            t_all.extend(out.t.tolist())
        result.samples += len(samples)
        timer.add("pipeline+record", t0)
    result.time_s = timer.totals
    if t_all:
        result.duration_s = float(t_all[-1] - t_all[0])
