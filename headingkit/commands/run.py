"""``headingkit run``: the main job — CAN (live, replayed or simulated) → heading, recorded to MCAP."""

from __future__ import annotations

import contextlib
import dataclasses
import functools
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from headingkit.canbus.logfiles import LOG_SUFFIXES
from headingkit.commands._console import print_fact, print_json, print_warning, stderr, stdout
from headingkit.errors import ConfigError, InputError
from headingkit.simulation.catalog import SCENARIOS

if TYPE_CHECKING:  # the stages are imported when a command runs, so `headingkit --help` starts fast
    from headingkit.canbus import CanSource
    from headingkit.config import VehicleConfig
    from headingkit.pipeline import BlockOutput, Pipeline
    from headingkit.recording import Recorder
    from headingkit.recording.live import LiveStream
    from headingkit.recording.settings import FoxgloveSettings
    from headingkit.session import BlockHook, SessionSummary
    from headingkit.sources import Mode


@dataclasses.dataclass(slots=True)
class _LiveRef:
    """The run's live stream once it is listening (the status display shows it)."""

    stream: LiveStream | None = None


def _status_table(
    pipeline: Pipeline, source: CanSource, recorder: Recorder | None, clock: _Clock, live: _LiveRef
) -> Table:
    last = pipeline.last
    st = source.status()
    table = Table(show_header=False, box=None, pad_edge=False)
    table.add_column(style="bold")
    table.add_column()
    if last:
        table.add_row(
            "heading",
            f"{last['heading_deg']:7.2f}° mag   {last['true_heading_deg']:7.2f}° true   "
            f"σ {last['heading_sigma_deg']:.2f}°" + ("   [yellow]mag rejected[/]" if last["mag_rejected"] else ""),
        )
        table.add_row("attitude", f"roll {last['roll_deg']:6.2f}°   pitch {last['pitch_deg']:6.2f}°")
        table.add_row(
            "calibration",
            f"residual {100 * last['residual']:+.2f} % of H   state {_state_text(last)}",
        )
    frames = st.get("frames", {})
    bad = ", ".join(f"{k} {v}" for k, v in frames.get("rejected", {}).items() if v) or "none"
    table.add_row("frames", f"{frames.get('frames', 0)} received, samples {pipeline.counters.samples}, rejected: {bad}")
    stale = st.get("stale", ())
    source_text = escape(f"{st.get('source', '')} [{st.get('state', '')}]")
    if stale:
        source_text += f"  [yellow]stale: {escape(', '.join(stale))}[/]"
    table.add_row("source", source_text)
    table.add_row("time", clock.text())
    table.add_row("recording", _recording_text(recorder))
    if live.stream is not None:
        table.add_row("foxglove", _live_text(live.stream))
    return table


def _live_text(live: LiveStream) -> str:
    st = live.status()
    text = f"{escape(st.url)}   {st.viewers} viewer(s), {st.sent} messages sent"
    if st.dropped:
        text += f"   [yellow]{st.dropped} dropped (queue full)[/]"
    return text


def _recording_text(recorder: Recorder | None) -> str:
    if recorder is None:
        return "off"
    st = recorder.status()
    if st.state == "suspended":
        return f"[yellow]SUSPENDED: {escape(st.problem)} — {st.dropped_messages} messages not recorded, retrying[/]"
    text = escape(str(st.path)) if st.path is not None else st.state
    if st.faults:
        text += f"  [yellow](resumed after {st.faults} disk fault(s): {st.dropped_messages} messages lost)[/]"
    return text


def _state_text(last: dict[str, Any]) -> str:
    state = str(last.get("state", "ok")).replace("_", " ")
    coverage = last.get("coverage", float("nan"))
    if state in ("collecting", "candidate") and coverage == coverage:
        return f"{state} ({100 * coverage:.0f} %)"
    return state


def _print_summary(summary: SessionSummary, pipeline: Pipeline, *, as_json: bool) -> None:
    frames = summary.source_status.get("frames", {})
    payload: dict[str, Any] = {
        "samples": summary.samples,
        "frames": frames.get("frames", summary.frames),
        "rejects": frames.get("rejected", {}),
        "stale_sensors": summary.source_status.get("stale", []),
        "frozen_events": summary.source_status.get("samples", {}).get("frozen_events", {}),
        "clock_steps": summary.source_status.get("clock_steps", 0),
        "reacquisitions": pipeline.counters.reacquisitions,
        "imu_gaps": [{"from": a, "to": b, "s": round(b - a, 3)} for a, b in summary.imu_gaps],
        "queue": {k: summary.source_status.get(k, 0) for k in ("max_queued_frames", "queue_limit", "dropped_frames")},
        "duration_s": round(summary.duration_s, 3),
        "wall_s": round(summary.wall_s, 3),
        "recordings": summary.recordings,
        "recording_problems": summary.recording_problems,
        "calibration_events": summary.calibration_events,
        "recalibration_state": summary.final_state,
        "stopped_by": summary.stopped_by,
        "health": None if summary.health is None else summary.health.to_dict(),
        "block_latency": summary.block_latency(),
        "foxglove": summary.live,
        "last": pipeline.last,
    }
    if as_json:
        print_json(payload)
        return
    stdout.print(
        f"[bold]headingkit run[/]: {summary.samples} samples over {summary.duration_s:.1f} s of vehicle time "
        f"in {summary.wall_s:.1f} s ({summary.stopped_by})"
    )
    if pipeline.last:
        last = pipeline.last
        stdout.print(
            f"  final heading {last['heading_deg']:.2f}° magnetic, {last['true_heading_deg']:.2f}° true "
            f"(σ {last['heading_sigma_deg']:.2f}°)"
        )
    rejects = {k: v for k, v in payload["rejects"].items() if v}
    stdout.print(f"  frames {payload['frames']}, rejected {rejects or 'none'}")
    if summary.calibration_events:
        stdout.print(f"  calibration events {summary.calibration_events}; state {summary.final_state}")
    if summary.health is not None and summary.samples:
        stdout.print(f"  {summary.health.line()}", highlight=False, markup=False)
        if summary.health.diagnosis:
            print_warning(summary.health.diagnosis)
    if summary.live is not None:
        fox = summary.live
        stdout.print(
            f"  foxglove {fox['url']}: {fox['messages_sent']} messages sent to {fox['viewers_seen']} viewer(s), "
            f"{fox['messages_dropped']} dropped (queue full)",
            highlight=False,
            markup=False,
        )
    for path in summary.recordings:
        print_fact(f"recorded {path}")
    for problem in summary.recording_problems:
        print_warning(f"recording: {problem}")


def register(app: typer.Typer) -> None:
    """Add the ``run`` command."""

    @app.command("run")
    def run_command(
        can_channel: Annotated[
            str | None, typer.Option("--can", help="Live CAN channel, e.g. can0 (interface from the vehicle config).")
        ] = None,
        replay: Annotated[
            Path | None,
            typer.Option(help=f"Replay a recorded CAN log ({', '.join(LOG_SUFFIXES)}) or an MCAP recording."),
        ] = None,
        simulate_: Annotated[
            bool, typer.Option("--simulate", help="Run the built-in simulated vehicle over a virtual CAN bus.")
        ] = False,
        vehicle: Annotated[
            Path | None,
            typer.Option(help="Vehicle config TOML (default with --simulate: the built-in configs/simulated.toml)."),
        ] = None,
        interface: Annotated[
            str | None, typer.Option(help="python-can interface, overriding the config (socketcan, virtual, ...).")
        ] = None,
        scenario: Annotated[str, typer.Option(help=f"Simulation scenario: {', '.join(SCENARIOS)}.")] = "drive",
        duration: Annotated[
            float | None, typer.Option(help="Stop after this much vehicle time, s (simulation: its length).")
        ] = None,
        seed: Annotated[int, typer.Option(help="Simulation seed (trajectory, noise, events).")] = 0,
        gnss: Annotated[
            float | None,
            typer.Option("--gnss", help="Simulation: GNSS fix rate, Hz (1-10; 0 = none; default: the scenario's)."),
        ] = None,
        background_load: Annotated[
            float,
            typer.Option(
                help="Simulation: J1939-like traffic of other controllers on the same bus, frames/s (3200 with "
                "the IMU's ≈ 600 fill a 500 kbit/s bus; 0: none)."
            ),
        ] = 0.0,
        realtime: Annotated[bool, typer.Option(help="Pace replay/simulation at wall-clock speed.")] = False,
        log_dir: Annotated[
            Path | None, typer.Option(help="Recording root (default: the config's [recording].directory).")
        ] = None,
        record: Annotated[bool, typer.Option(help="Record everything to MCAP.")] = True,
        can_log: Annotated[
            Path | None,
            typer.Option(
                help=f"Also write every raw frame to a CAN log ({', '.join(LOG_SUFFIXES)}), e.g. for candump."
            ),
        ] = None,
        recalibrate: Annotated[
            bool | None, typer.Option(help="Online recalibration on/off (default: as configured).")
        ] = None,
        persist: Annotated[
            bool | None,
            typer.Option(help="Write accepted calibrations to the vehicle's file (default: on for --can only)."),
        ] = None,
        block_ms: Annotated[
            float,
            typer.Option(
                min=10.0,
                max=1000.0,
                help="Live buses: process the samples of this much wall time as one block (the heading "
                "latency, ms; 10-1000).",
            ),
        ] = 100.0,
        force: Annotated[bool, typer.Option("--force", help="Replace an existing --can-log file.")] = False,
        foxglove: Annotated[
            bool | None,
            typer.Option(
                "--foxglove/--no-foxglove",
                help="Stream every topic live to the Foxglove app while recording (default: the config's "
                "[foxglove] enabled; needs pip install 'headingkit[live]').",
            ),
        ] = None,
        foxglove_host: Annotated[
            str | None, typer.Option(help="Live stream: listen on this address (default: [foxglove] host, 127.0.0.1).")
        ] = None,
        foxglove_port: Annotated[
            int | None, typer.Option(help="Live stream: TCP port, 0 = any free one (default: [foxglove] port, 8765).")
        ] = None,
        quiet: Annotated[bool, typer.Option(help="No live status display.")] = False,
        json_out: Annotated[bool, typer.Option("--json", help="Print the closing summary as JSON.")] = False,
    ) -> None:
        """Estimate heading from a CAN bus (live, replayed or simulated), record to MCAP, show the live status."""
        from headingkit.config import load_config
        from headingkit.session import SessionPlan, no_samples_error, run_plan
        from headingkit.vehicle import default_sim_vehicle

        mode = _mode(can_channel, interface, replay, simulate_, scenario, duration, seed, gnss, background_load)
        if vehicle is None:
            if not simulate_:
                raise InputError(f"{_flag(mode)} needs --vehicle configs/<vehicle>.toml")
            vehicle = default_sim_vehicle()
        config = load_config(vehicle)
        plan = SessionPlan(
            mode=mode, config=config, record=record, log_dir=log_dir, can_log=can_log,
            recalibrate=recalibrate, persist=persist, realtime=realtime, block_ms=block_ms, force=force,
            max_duration_s=None if simulate_ else duration,
            foxglove=_foxglove_settings(config, foxglove, foxglove_host, foxglove_port),
        )  # fmt: skip
        live = _LiveRef()
        shown = None if quiet or json_out or not sys.stderr.isatty() else functools.partial(_live_status, live=live)
        outcome = run_plan(plan, display=shown, on_live=functools.partial(_announce, live))
        _print_summary(outcome.summary, outcome.pipeline, as_json=json_out)
        if outcome.summary.exit_code:  # stopped by a signal: the recording is finished, say so by the code
            raise typer.Exit(outcome.summary.exit_code)
        if outcome.summary.samples == 0:
            raise no_samples_error(outcome.summary)


def _mode(
    can_channel: str | None,
    interface: str | None,
    replay: Path | None,
    simulate_: bool,
    scenario: str,
    duration: float | None,
    seed: int,
    gnss: float | None,
    background_load: float = 0.0,
) -> Mode:
    """The one mode the options name (exactly one of --can, --replay, --simulate)."""
    from headingkit.sources import LiveBus, LogReplay, Simulation

    given = [flag for flag, on in (("--can", can_channel), ("--replay", replay), ("--simulate", simulate_)) if on]
    if len(given) != 1:
        raise InputError("give exactly one of --can CHANNEL, --replay FILE or --simulate")
    if background_load and not simulate_:
        raise InputError("--background-load is the simulator's: it needs --simulate")
    if not 0.0 <= background_load <= 20_000.0:
        raise InputError(f"--background-load (={background_load:g}) must be in [0, 20000] frames/s")
    if replay is not None:
        return LogReplay(replay)
    if simulate_:
        return Simulation(
            scenario=scenario, duration_s=duration, seed=seed, gnss_rate_hz=gnss, background_load=background_load
        )
    return LiveBus(channel=can_channel, interface=interface)


def _foxglove_settings(
    config: VehicleConfig, enabled: bool | None, host: str | None, port: int | None
) -> FoxgloveSettings | None:
    """The live stream's settings: the vehicle's ``[foxglove]`` with the command line's overrides (None: off)."""
    on = config.foxglove.enabled if enabled is None else enabled
    if not on:
        if host is not None or port is not None:
            raise InputError("--foxglove-host/--foxglove-port are the live stream's: add --foxglove")
        return None
    try:
        return dataclasses.replace(
            config.foxglove,
            enabled=True,
            host=config.foxglove.host if host is None else host,
            port=config.foxglove.port if port is None else port,
        )
    except ConfigError as err:
        raise InputError(f"--foxglove-host/--foxglove-port: {err}") from err


def _announce(ref: _LiveRef, live: LiveStream) -> None:
    """Say once, on stderr, where the live stream is (a terminal or not)."""
    ref.stream = live
    print_fact(f"foxglove: live at {live.url}  (Foxglove app: Open connection → Foxglove WebSocket → this URL)")


def _flag(mode: Mode) -> str:
    from headingkit.sources import LiveBus, LogReplay

    return "--can" if isinstance(mode, LiveBus) else "--replay" if isinstance(mode, LogReplay) else "--simulate"


@contextlib.contextmanager
def _live_status(
    pipeline: Pipeline, source: CanSource, recorder: Recorder | None, total_s: float | None, *, live: _LiveRef
) -> Iterator[BlockHook]:
    """The live status table on stderr, refreshed at most 4 times a second while the session runs."""
    from rich.live import Live

    clock = _Clock(total_s)
    with Live(_status_table(pipeline, source, recorder, clock, live), console=stderr, refresh_per_second=4) as shown:

        def on_block(out: BlockOutput, src: CanSource) -> None:
            clock.seen(out)
            now = time.monotonic()
            if now - clock.refreshed >= 0.25:
                clock.refreshed = now
                shown.update(_status_table(pipeline, src, recorder, clock, live))

        yield on_block
        shown.update(_status_table(pipeline, source, recorder, clock, live))


class _Clock:
    """Vehicle time seen so far (of ``total_s`` when known) and wall time, for the status's ``time`` row."""

    def __init__(self, total_s: float | None) -> None:
        self.total_s = total_s
        self.wall0 = time.monotonic()
        self.refreshed = 0.0
        self.t_first: float | None = None
        self.t_last: float | None = None

    def seen(self, out: BlockOutput) -> None:
        if len(out.t):
            self.t_first = float(out.t[0]) if self.t_first is None else self.t_first
            self.t_last = float(out.t[-1])

    def text(self) -> str:
        done = 0.0 if self.t_first is None or self.t_last is None else self.t_last - self.t_first
        of = f" of {self.total_s:.0f} s ({100 * done / self.total_s:.0f} %)" if self.total_s else ""
        return f"{done:.1f} s of data{of}, {time.monotonic() - self.wall0:.0f} s elapsed"
