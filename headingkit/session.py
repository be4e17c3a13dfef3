"""One heading session: a sample source → :class:`~headingkit.pipeline.Pipeline` → recorder, display, CAN out.

Used by ``headingkit run`` for a live bus, a log replay and the built-in simulation alike:
:func:`run_plan` takes a :class:`SessionPlan` (a mode from :mod:`headingkit.sources` and a vehicle config), opens
the source, the recorder and the CAN log, runs :func:`run_session` and closes everything, whatever happens. The
loop is single-threaded on the consumer side: python-can's notifier thread queues frames, the loop reads whatever
has arrived (at least every ``poll_s``), runs it as one block through the pipeline, records it, publishes the
heading and refreshes the status.
"""

from __future__ import annotations

import contextlib
import time
from collections.abc import Callable, Iterator, Sequence
from contextlib import AbstractContextManager
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import can
import numpy as np

from headingkit.calibration import Calibration
from headingkit.canbus import CanSource, HeadingPublisher, ImuSample
from headingkit.canbus.logfiles import LOG_SUFFIXES
from headingkit.canbus.records import frames_to_columns
from headingkit.config import VehicleConfig
from headingkit.errors import ConfigError, SourceError
from headingkit.gnss import GnssFixes
from headingkit.outputs import check_output_dir, check_output_file, replacing
from headingkit.pipeline import BlockOutput, Health, Pipeline
from headingkit.ranges import check_range
from headingkit.recal.events import RecalState
from headingkit.recording import Recorder
from headingkit.recording.fanout import fan_out
from headingkit.recording.live import LiveStream
from headingkit.recording.settings import FoxgloveSettings
from headingkit.recording.sink import RecordSink
from headingkit.recording.topics import session_topics
from headingkit.simulation import SimulatedDrive
from headingkit.sources import LiveBus, Mode, Simulation, TruthWindow, open_mode, with_can_overrides
from headingkit.vehicle import vehicle_calibration

MAX_BLOCK_S = 1.0
"""Longest block of data processed and recorded at once, s (a simulation or replay delivers many seconds at a time;
the recording's chunks close every second of data, as they do live)."""


@dataclass(slots=True)
class SessionSummary:
    """What a session did, for the closing report."""

    samples: int = 0
    frames: int = 0
    t_first: float = float("nan")
    t_last: float = float("nan")
    wall_s: float = 0.0
    recordings: list[str] = field(default_factory=list)
    recording_problems: list[str] = field(default_factory=list)
    imu_gaps: list[tuple[float, float]] = field(default_factory=list)
    """(last sample before, first sample after) of every stretch without IMU samples longer than the gyro's
    timeout, s: the heading output was stale there (not extrapolated)."""
    source_status: dict[str, Any] = field(default_factory=dict)
    calibration_events: dict[str, int] = field(default_factory=dict)
    final_state: RecalState = RecalState.OK
    stopped_by: str = "end of data"
    exit_code: int = 0
    source_name: str = ""
    health: Health | None = None
    live: dict[str, Any] | None = None
    """The live stream's closing status (:meth:`~headingkit.recording.live.LiveStatus.to_dict`), None without one."""
    blocks: int = 0
    block_max_s: float = 0.0
    block_total_s: float = 0.0
    """Blocks processed, and the longest and the total wall time from a block's samples to its last output (the
    pipeline, the recorder, the live stream's queue, the CAN output), s."""
    block_budget_s: float = float("inf")
    blocks_over_budget: int = 0
    """The time a block may take on a live bus (its data span: ``--block-ms``), s, and the blocks that took longer."""

    @property
    def duration_s(self) -> float:
        """Vehicle time covered, s."""
        return 0.0 if self.samples == 0 else self.t_last - self.t_first

    def block_latency(self) -> dict[str, float | int]:
        """The block figures for ``run --json``: count, mean and max ms, the budget in ms, blocks over it."""
        mean = self.block_total_s / self.blocks if self.blocks else 0.0
        return {
            "blocks": self.blocks,
            "mean_ms": round(1e3 * mean, 3),
            "max_ms": round(1e3 * self.block_max_s, 3),
            "budget_ms": round(1e3 * self.block_budget_s, 3),
            "over_budget": self.blocks_over_budget,
        }


class TruthWriter:
    """Writes ``/truth/pose`` and ``/truth/sensor`` (and ``/truth/gnss`` at the receiver's fixes) for the samples of a
    simulated drive as they are processed: a whole drive, or the :class:`~headingkit.sources.TruthWindow` of a drive
    made piece by piece."""

    POSE = ("quat_nb", "heading_deg", "true_heading_deg", "roll_deg", "pitch_deg", "speed_mps")
    SENSOR = ("gyro_bias", "hard_iron", "mag_disturbed", "t")

    def __init__(self, drive: SimulatedDrive | TruthWindow, t0: float) -> None:
        self.window = drive if isinstance(drive, TruthWindow) else TruthWindow.holding(drive)
        self.t0 = t0

    def write(self, recorder: RecordSink, t: np.ndarray) -> None:
        """Record the truth at the sample times ``t`` (s, vehicle time plus the drive's start ``t0``)."""
        k = np.rint((t - self.t0) * self.window.rate_hz).astype(np.int64)
        d = self.window.gather(k, self.POSE + self.SENSOR)
        t_ns = np.rint(t * 1e9).astype(np.int64)
        pose = {"quat": d["quat_nb"]} | {name: d[name] for name in self.POSE[1:]}
        recorder.write_block("/truth/pose", t_ns, pose)
        recorder.write_block("/truth/sensor", t_ns, {name: d[name] for name in self.SENSOR[:-1]})
        self._write_gnss(recorder, float(d["t"][0]), float(d["t"][-1]))

    def _write_gnss(self, recorder: RecordSink, t_first: float, t_last: float) -> None:
        """``/truth/gnss`` of the receiver's fixes from ``t_first`` to ``t_last`` (vehicle time, s; fixes fall on
        sample times)."""
        for g in self.window.fixes(t_first - 1e-9, t_last + 1e-9):
            if len(g):
                recorder.write_block(
                    "/truth/gnss",
                    np.rint((self.t0 + g.t) * 1e9).astype(np.int64),
                    {
                        "latitude_deg": g.true_latitude_deg,
                        "longitude_deg": g.true_longitude_deg,
                        "course_deg": g.true_course_deg,
                        "speed_mps": g.true_speed_mps,
                    },
                )


def run_session(
    source: CanSource,
    pipeline: Pipeline,
    *,
    recorder: RecordSink | None = None,
    truth: TruthWriter | None = None,
    publisher: HeadingPublisher | None = None,
    can_logger: can.Listener | None = None,
    on_block: Callable[[BlockOutput, CanSource], None] | None = None,
    poll_s: float = 0.1,
    max_duration_s: float | None = None,
    live: LiveStream | None = None,
) -> SessionSummary:
    """Consume ``source`` until it ends (replay/simulation), ``max_duration_s`` of data passed, or Ctrl-C/SIGTERM.

    Bad frames never stop the loop (the source counts them); a signal ends it cleanly and the recorder finishes
    its file. ``can_logger`` (a python-can ``Listener`` such as ``can.Logger("drive.asc")``) gets every raw frame.
    ``recorder`` is every sink of the run (the recorder and the ``live`` stream fanned out); the live stream's
    viewer notes go to ``/log`` after each block.
    """
    summary = SessionSummary(source_name=source.name, block_budget_s=poll_s)
    wall0 = time.monotonic()
    t_first: float | None = None
    ahead: list[can.Message] = []  # frames received after the last sample handed over: recorded with the next block
    try:
        while not source.finished:
            batch = _gather(source, poll_s)
            fixes: GnssFixes | None = source.take_gnss()  # the pipeline keeps those after a block for the next one
            new_frames = source.take_frames() if recorder is not None or can_logger is not None else []
            if can_logger is not None:
                for msg in new_frames:
                    can_logger.on_message_received(msg)
            all_frames, ahead = _frames_due(ahead + new_frames, batch, source.finished)
            done = False
            for samples, frames in _parts(batch, all_frames, MAX_BLOCK_S):
                if recorder is not None and frames:
                    recorder.write_block("/can/rx", *frames_to_columns(frames))
                    summary.frames += len(frames)
                if not samples:
                    continue
                if t_first is None:
                    t_first = samples[0].t
                if max_duration_s is not None and samples[-1].t - t_first > max_duration_s:
                    samples = [s for s in samples if s.t - t_first <= max_duration_s]
                    if samples:
                        _block(pipeline, samples, fixes, recorder, truth, publisher, on_block, source, summary)
                    summary.stopped_by = "duration reached"
                    done = True
                    break
                _block(pipeline, samples, fixes, recorder, truth, publisher, on_block, source, summary)
                fixes = None
                if live is not None and recorder is not None and summary.samples:
                    for level, note in live.take_events():
                        recorder.log(level, note, round(summary.t_last * 1e9))
            if fixes is not None and len(fixes):  # a batch without samples: the fixes wait in the pipeline
                pipeline.process_samples([], fixes)
            if done:
                break
    except KeyboardInterrupt:
        summary.stopped_by = "interrupted (Ctrl-C)"
        summary.exit_code = 130
    except SystemExit as stop:  # the recorder turns SIGTERM into SystemExit(143) once the file is consistent
        summary.stopped_by = "terminated (SIGTERM)"
        summary.exit_code = stop.code if isinstance(stop.code, int) else 1
    summary.wall_s = time.monotonic() - wall0
    summary.source_status = source.status()
    summary.calibration_events = dict(pipeline.counters.events)
    summary.final_state = pipeline.state
    summary.health = pipeline.counters.health()
    if not summary.frames:
        summary.frames = int(summary.source_status.get("frames", {}).get("frames", 0))
    return summary


def _frames_due(
    frames: list[can.Message], samples: list[ImuSample], finished: bool
) -> tuple[list[can.Message], list[can.Message]]:
    """Split the received frames into those to record with this batch and those held for the next one.

    Frames come in ahead of the samples decoded from them; a frame newer than the batch's last sample is held, so
    that it is recorded with the block of its sample and the recording stays in time order. While no samples come
    (a sensor that is gone), frames are not held longer than ``MAX_BLOCK_S`` of frame time; nothing is held once
    the source has ended.
    """
    if finished or not frames:
        return frames, []
    limit = samples[-1].t if samples else frames[-1].timestamp - MAX_BLOCK_S
    cut = len(frames)
    while cut and frames[cut - 1].timestamp > limit:
        cut -= 1
    return frames[:cut], frames[cut:]


def _parts(
    samples: list[ImuSample], frames: list[can.Message], span_s: float
) -> Iterator[tuple[list[ImuSample], list[can.Message]]]:
    """Split a batch into blocks of at most ``span_s`` of data, each with the frames received up to its last sample.

    A simulation or a replay hands over many seconds at once; processed as one block, each topic of it would be
    written as one long run, and the recording's chunks would no longer close every second of data.
    """
    if not samples:
        yield [], frames
        return
    start = 0
    fi = 0
    n = len(samples)
    while start < n:
        t_end = samples[start].t + span_s
        stop = start + 1
        while stop < n and samples[stop].t < t_end:
            stop += 1
        if stop == n:
            yield samples[start:], frames[fi:]
            return
        t_last = samples[stop - 1].t
        fj = fi
        while fj < len(frames) and frames[fj].timestamp <= t_last:
            fj += 1
        yield samples[start:stop], frames[fi:fj]
        start, fi = stop, fj


def _gather(source: CanSource, poll_s: float) -> list[ImuSample]:
    """Samples that arrived within one poll interval.

    A live bus delivers one sample at a time; running the pipeline per sample would pay its per-call cost at
    200 Hz, so samples are collected for ``poll_s`` (the heading latency) and processed as one block.
    """
    deadline = time.monotonic() + poll_s
    samples = source.read(poll_s)
    if samples and source.bus is not None and not source.finished:  # a replay hands over big batches itself
        left = deadline - time.monotonic()
        if left > 0.0:
            time.sleep(left)  # one wake-up per block, not one per sample
        samples.extend(source.read(0.0))
    return samples


def _block(
    pipeline: Pipeline,
    samples: Sequence[ImuSample],
    fixes: GnssFixes | None,
    recorder: RecordSink | None,
    truth: TruthWriter | None,
    publisher: HeadingPublisher | None,
    on_block: Callable[[BlockOutput, CanSource], None] | None,
    source: CanSource,
    summary: SessionSummary,
) -> None:
    started = time.perf_counter()
    _note_gaps(pipeline, samples, recorder, summary)
    out = pipeline.process_samples(samples, fixes)
    if out is None:
        return
    if truth is not None and recorder is not None:
        truth.write(recorder, out.t)
    if recorder is not None:
        recorder.end_block()  # the chunk may close here, with every topic of the block in it
    if publisher is not None:
        h = out.heading
        i = len(out.t) - 1
        heading = float(h.true_heading_deg[i] if publisher.settings.reference == "true" else h.heading_deg[i])
        # body z points down, so a positive z rate turns clockwise (starboard), as N2K's rate of turn
        yaw_rate = float((pipeline.mounting @ samples[i].gyr)[2] - h.gyro_bias[i, 2])
        variation = pipeline.filter.declination_rad
        publisher.update(out.t[i], heading, yaw_rate, variation_deg=float(np.degrees(variation)))
    took = time.perf_counter() - started
    summary.blocks += 1
    summary.block_total_s += took
    summary.block_max_s = max(summary.block_max_s, took)
    span = samples[-1].t - samples[0].t  # a replay's or simulation's block holds up to MAX_BLOCK_S of data
    summary.blocks_over_budget += int(took > max(summary.block_budget_s, span))
    if summary.samples == 0:
        summary.t_first = float(out.t[0])
    summary.samples += len(out.t)
    summary.t_last = float(out.t[-1])
    if on_block is not None:
        on_block(out, source)


def _note_gaps(
    pipeline: Pipeline, samples: Sequence[ImuSample], recorder: RecordSink | None, summary: SessionSummary
) -> None:
    """Record each stretch without IMU samples longer than the gyro's timeout (the IMU was gone: the heading output
    was stale, not extrapolated) on ``/log`` and in the summary."""
    timeout_s = pipeline.config.can.gyro.timeout_ms / 1000.0
    t = np.fromiter((s.t for s in samples), float, len(samples))
    if summary.samples:
        t = np.concatenate(([summary.t_last], t))
    for i in np.flatnonzero(np.diff(t) > timeout_s):
        a, b = float(t[i]), float(t[i + 1])
        summary.imu_gaps.append((a, b))
        if recorder is not None:
            recorder.log("warning", f"no IMU samples for {b - a:.2f} s: the heading output was stale (not "
                         "extrapolated) until the IMU came back", round(b * 1e9))  # fmt: skip


# ------------------------------------------------------------------------------------------------ plans
BlockHook = Callable[[BlockOutput, CanSource], None]
"""Called after every block (e.g. to refresh a status display)."""

Display = Callable[[Pipeline, CanSource, Recorder | None, float | None], AbstractContextManager[BlockHook | None]]
"""Opens a display for a running session — given the pipeline, the source, the recorder and the expected vehicle
time, s (a simulation's length; None when unknown) — as a context manager giving the per-block hook."""


@dataclass(frozen=True, slots=True, kw_only=True)
class SessionPlan:
    """Everything ``headingkit run`` decides before the first sample.

    Attributes:
        mode: where the samples come from (:mod:`headingkit.sources`: live bus, log replay, simulation).
        config: the validated vehicle config (a :class:`~headingkit.sources.LiveBus`'s overrides are applied here).
        record: record everything to MCAP under ``log_dir`` (default: the config's ``[recording].directory``).
        log_dir: recording root, or None for the config's.
        can_log: also write every raw frame to this CAN log (``.asc``/``.blf``/``.log``/…; must not exist).
        recalibrate: online recalibration on/off (None: as configured).
        persist: write accepted calibrations to the vehicle's file (None: on for a live bus only).
        realtime: pace a replay or simulation at wall-clock speed.
        max_duration_s: stop after this much vehicle time, s (None: until the source ends or a signal).
        block_ms: live buses: the samples of this much wall time are processed as one block, ms (10–1000).
        force: replace an existing ``can_log``.
        foxglove: stream every topic live to Foxglove with these settings (None: no live stream).
    """

    mode: Mode
    config: VehicleConfig
    record: bool = True
    log_dir: Path | None = None
    can_log: Path | None = None
    recalibrate: bool | None = None
    persist: bool | None = None
    realtime: bool = False
    max_duration_s: float | None = None
    block_ms: float = 100.0
    force: bool = False
    foxglove: FoxgloveSettings | None = None

    def __post_init__(self) -> None:
        check_range("SessionPlan", "block_ms", self.block_ms, 10, 1000)


@dataclass(slots=True)
class SessionOutcome:
    """What :func:`run_plan` returns: the closing summary and the pipeline (its last values and counters)."""

    summary: SessionSummary
    pipeline: Pipeline


def open_recorder(config: VehicleConfig, log_dir: Path | None, *, truth: bool = False) -> Recorder:
    """An open :class:`Recorder` for the vehicle under ``log_dir`` (default: its ``[recording].directory``), every
    topic of the run registered from the start (``truth``: a simulation's ground truth too)."""
    directory = log_dir if log_dir is not None else Path(config.recording.directory)
    try:
        rec = Recorder(directory, vehicle=config.name, config=config.to_dict(), settings=config.recording,
                       topics=session_topics(truth=truth))  # fmt: skip
        rec.open()
    except OSError as err:
        raise ConfigError(f"cannot record to {directory}: {err}") from err
    return rec


def check_plan_outputs(plan: SessionPlan) -> None:
    """The output policy for a run, before anything opens: the ``--can-log`` file (its format, and replaced only
    with ``force``) and the recording directory (created or reused)."""
    if plan.can_log is not None:
        check_output_file(
            plan.can_log, force=plan.force, option="--can-log", suffixes=LOG_SUFFIXES, kind="CAN log format"
        )
    if plan.record:
        # created by the recorder once the session starts
        check_output_dir(plan.log_dir or Path(plan.config.recording.directory), option="--log-dir", create=False)


def run_plan(
    plan: SessionPlan, *, display: Display | None = None, on_live: Callable[[LiveStream], None] | None = None
) -> SessionOutcome:
    """Open the plan's live stream, source, recorder and CAN log, run the session to its end, close everything.

    The recorder finishes its file and the CAN log is stopped whatever ends the session (end of data, duration,
    Ctrl-C, SIGTERM, an error); the CAN log is written to a temporary file beside ``can_log`` and renamed when the
    session ends. A session that decoded no sample leaves no recording behind (unless raw frames were recorded,
    which are kept for inspection). ``display`` (see :data:`Display`) shows the live status while it runs. With
    ``plan.foxglove`` the live stream's server is listening before the source opens, and ``on_live`` is given it
    then (e.g. to print its URL); it gets the same per-block outputs as the recorder.

    Raises:
        ConfigError: the vehicle's calibration is missing, invalid or does not fit the vehicle's field; the live
            stream cannot listen on its host and port, or foxglove-sdk is missing.
        OutputError, OutputExistsError: a bad ``can_log`` or recording directory.
        SourceError: the source cannot be opened.
    """
    check_plan_outputs(plan)
    config = with_can_overrides(plan.config, plan.mode)
    calibration = vehicle_calibration(config)
    persist = plan.persist if plan.persist is not None else isinstance(plan.mode, LiveBus)
    keep_frames = plan.record or plan.can_log is not None or plan.foxglove is not None
    truth_topics = isinstance(plan.mode, Simulation)
    with contextlib.ExitStack() as stack:
        live = None
        if plan.foxglove is not None:
            live = stack.enter_context(LiveStream(plan.foxglove, session_topics(truth=truth_topics)))
            if on_live is not None:
                on_live(live)
        outcome = _run_opened(plan, config, calibration, persist, keep_frames, live, display)
    if live is not None:
        outcome.summary.live = live.status().to_dict()
    return outcome


def _run_opened(
    plan: SessionPlan,
    config: VehicleConfig,
    calibration: Calibration,
    persist: bool,
    keep_frames: bool,
    live: LiveStream | None,
    display: Display | None,
) -> SessionOutcome:
    """The part of :func:`run_plan` after the checks and the live stream: source, recorder, CAN log, session."""
    keep_truth = plan.record or live is not None  # a simulation's truth is recorded or streamed
    opened = open_mode(plan.mode, config, realtime=plan.realtime, keep_frames=keep_frames, keep_truth=keep_truth)
    with opened.source as source, _can_log(plan.can_log) as can_logger:
        recorder = open_recorder(config, plan.log_dir, truth=opened.drive is not None) if plan.record else None
        sink = fan_out(recorder, live)
        try:
            pipeline = Pipeline(config, calibration, recorder=sink, recalibration=plan.recalibrate, persist=persist)
            truth = None
            if opened.truth is not None and sink is not None:
                truth = TruthWriter(opened.truth, opened.t0)
            publisher = None
            if config.can_output.enabled and source.bus is not None:
                publisher = HeadingPublisher(source.bus, config.can_output)
            total = opened.drive.duration_s if opened.drive is not None else None
            shown = display(pipeline, source, recorder, total) if display is not None else contextlib.nullcontext()
            with shown as on_block:
                summary = run_session(
                    source, pipeline, recorder=sink, truth=truth, publisher=publisher, can_logger=can_logger,
                    on_block=on_block, poll_s=plan.block_ms / 1000.0, max_duration_s=plan.max_duration_s, live=live,
                )  # fmt: skip
        finally:
            if recorder is not None:
                recorder.close()
        if recorder is not None:
            summary.recordings = _kept_recordings(recorder.paths, summary)
            st = recorder.status()
            if st.faults:
                summary.recording_problems.append(
                    f"suspended {st.faults} time(s) by disk faults (last: {st.problem}); {st.dropped_messages} "
                    f"message(s) not recorded; cut file(s), readable up to their last complete chunk: "
                    + ", ".join(str(p) for p in st.cut_files)
                )
    return SessionOutcome(summary, pipeline)


@contextlib.contextmanager
def _can_log(path: Path | None) -> Iterator[can.Listener | None]:
    """A python-can logger writing ``path`` through a temporary file, renamed when the session ends."""
    if path is None:
        yield None
        return
    with replacing(path, sync=False) as tmp:
        logger = can.Logger(tmp)
        try:
            yield logger
        finally:
            logger.stop()


def _kept_recordings(paths: Sequence[Path], summary: SessionSummary) -> list[str]:
    """The recording files to report; a session without a sample or a frame leaves none behind."""
    if summary.samples == 0 and summary.frames == 0:
        for p in paths:
            p.unlink(missing_ok=True)
        return []
    return [str(p) for p in paths]


def no_samples_error(summary: SessionSummary) -> SourceError:
    """The error for a session that decoded no IMU sample, with the frame and reject counts."""
    frames = summary.source_status.get("frames", {})
    rejected = {k: v for k, v in frames.get("rejected", {}).items() if v}
    return SourceError(
        f"no IMU samples decoded from {summary.source_name} (frames {frames.get('frames', 0)}, rejected "
        f"{rejected or 'none'}); check the vehicle's [can] profile and DBC"
    )
