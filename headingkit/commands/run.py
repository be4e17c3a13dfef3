"""``headingkit run``: the main job — CAN (live, replayed or simulated) → heading, recorded to MCAP."""

from __future__ import annotations

import dataclasses
import datetime as _dt
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Annotated, Any

import typer
from rich.markup import escape
from rich.table import Table

from headingkit.canbus.logfiles import LOG_SUFFIXES
from headingkit.commands._console import print_json, stderr, stdout
from headingkit.errors import ConfigError, InputError, SourceError
from headingkit.simulation.scenarios import DEFAULT_DECIMAL_YEAR, SCENARIOS

if TYPE_CHECKING:  # the stages are imported when a command runs, so `headingkit --help` starts fast
    import can

    from headingkit.canbus import CanSource, HeadingPublisher
    from headingkit.config import VehicleConfig
    from headingkit.pipeline import Pipeline
    from headingkit.recording import Recorder
    from headingkit.session import SessionSummary, TruthWriter

DEFAULT_SIM_VEHICLE = Path("configs/simulated.toml")
"""Vehicle config used by ``run --simulate`` when ``--vehicle`` is not given."""


def default_sim_vehicle() -> Path:
    """``configs/simulated.toml`` of the working directory, else the one installed with the package
    (``headingkit/configs``), so that ``headingkit run --simulate`` works from any directory."""
    if DEFAULT_SIM_VEHICLE.is_file():
        return DEFAULT_SIM_VEHICLE
    shipped = Path(__file__).resolve().parents[1] / DEFAULT_SIM_VEHICLE
    return shipped if shipped.is_file() else DEFAULT_SIM_VEHICLE


SIMULATED_VEHICLE_ERRORS_SEED = 0
"""Sensor-error seed of the built-in simulated vehicle (its shipped calibration was fitted for these errors)."""


def simulation_epoch() -> float:
    """UNIX time (s) at which a non-real-time simulation starts: the simulator's fixed WMM epoch."""
    year = int(DEFAULT_DECIMAL_YEAR)
    start = _dt.datetime(year, 1, 1, tzinfo=_dt.UTC)
    span = (_dt.datetime(year + 1, 1, 1, tzinfo=_dt.UTC) - start).total_seconds()
    return round(start.timestamp() + (DEFAULT_DECIMAL_YEAR - year) * span)


def mcap_frames(path: Path) -> Iterator[can.Message]:
    """Raw frames recorded on ``/can/rx`` of an MCAP file (time order; a truncated file is salvaged)."""
    from headingkit.canbus.records import frames_from_rows
    from headingkit.recording import read_tables

    table = read_tables([path], ["/can/rx"])["/can/rx"]
    return frames_from_rows(table.t_ns, table.rows)


def _status_table(pipeline: Pipeline, source: CanSource, recorder: Recorder | None) -> Table:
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
    table.add_row("recording", str(recorder.path) if recorder is not None and recorder.path else "off")
    return table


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
        "duration_s": round(summary.duration_s, 3),
        "wall_s": round(summary.wall_s, 3),
        "recordings": summary.recordings,
        "calibration_events": summary.calibration_events,
        "recalibration_state": summary.final_state,
        "stopped_by": summary.stopped_by,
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
    for path in summary.recordings:
        stdout.print(f"  recorded {path}")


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
            Path | None, typer.Option(help=f"Vehicle config TOML (default with --simulate: {DEFAULT_SIM_VEHICLE}).")
        ] = None,
        interface: Annotated[
            str | None, typer.Option(help="python-can interface, overriding the config (socketcan, virtual, ...).")
        ] = None,
        scenario: Annotated[str, typer.Option(help=f"Simulation scenario: {', '.join(SCENARIOS)}.")] = "drive",
        duration: Annotated[
            float | None, typer.Option(help="Stop after this much vehicle time, s (simulation: its length).")
        ] = None,
        seed: Annotated[int, typer.Option(help="Simulation seed (trajectory, noise, events).")] = 0,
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
                help="Live buses: process the samples of this much wall time as one block (the heading "
                "latency, ms; 10-1000)."
            ),
        ] = 100.0,
        quiet: Annotated[bool, typer.Option(help="No live status display.")] = False,
        json_out: Annotated[bool, typer.Option("--json", help="Print the closing summary as JSON.")] = False,
    ) -> None:
        """Estimate heading from a CAN bus (live, replayed or simulated), record to MCAP, show the live status."""
        import can

        from headingkit.canbus import HeadingPublisher, open_replay, open_simulation, open_source
        from headingkit.config import load_config
        from headingkit.pipeline import Pipeline, data_decimal_year, load_vehicle_calibration
        from headingkit.session import TruthWriter
        from headingkit.simulation import simulate

        if not 10.0 <= block_ms <= 1000.0:
            raise InputError(f"--block-ms {block_ms} must be in [10, 1000] ms")
        modes = [m for m, on in (("--can", can_channel), ("--replay", replay), ("--simulate", simulate_)) if on]
        if len(modes) != 1:
            raise InputError("give exactly one of --can CHANNEL, --replay FILE or --simulate")
        if vehicle is None:
            if not simulate_:
                raise InputError(f"{modes[0]} needs --vehicle configs/<vehicle>.toml")
            vehicle = default_sim_vehicle()
        config = load_config(vehicle)
        if interface is not None or can_channel is not None:
            changes: dict[str, Any] = {}
            if interface is not None:
                changes["interface"] = interface
            if can_channel is not None:
                changes["channel"] = can_channel
            config = dataclasses.replace(config, can=dataclasses.replace(config.can, **changes))
        calibration = load_vehicle_calibration(config)
        keep = persist if persist is not None else bool(can_channel)
        if can_log is not None:
            _check_can_log_path(can_log)
        keep_frames = record or can_log is not None

        drive = None
        if simulate_:
            # Vehicle time starts at a fixed date (or now, in real time): MCAP times are real dates and WMM is
            # evaluated at the date of the data, in the run and in any later replay of it.
            t0 = time.time() if realtime else simulation_epoch()
            loc = config.location
            kwargs: dict[str, Any] = {"duration_s": duration, "seed": seed}
            if loc.has_position:
                kwargs["location"] = (loc.lat_deg, loc.lon_deg, loc.alt_m)
            drive = simulate(
                scenario,
                errors_seed=SIMULATED_VEHICLE_ERRORS_SEED,
                mounting=config.mounting.rotation,
                decimal_year=data_decimal_year(t0) or DEFAULT_DECIMAL_YEAR,
                **kwargs,
            )
            source = open_simulation(drive, config.can, realtime=realtime, t0=t0, keep_frames=keep_frames)
        elif replay is not None:
            if not replay.is_file():
                raise SourceError(f"replay file {replay} not found")
            frames = mcap_frames(replay) if replay.suffix.lower() == ".mcap" else None
            source = open_replay(replay, config.can, realtime=realtime, frames=frames, keep_frames=keep_frames)
        else:
            source = open_source(config.can, keep_frames=keep_frames)

        with source:
            recorder = _open_recorder(config, log_dir) if record else None
            can_logger = can.Logger(can_log) if can_log is not None else None
            try:
                pipeline = Pipeline(
                    config, calibration, recorder=recorder, recalibration=recalibrate, persist=keep,
                )  # fmt: skip
                truth = TruthWriter(drive, t0) if drive is not None and recorder is not None else None
                publisher = None
                if config.can_output.enabled and source.bus is not None:
                    publisher = HeadingPublisher(source.bus, config.can_output)
                summary = _run_with_display(
                    source, pipeline, recorder, truth, publisher, can_logger, quiet=quiet or json_out,
                    max_duration_s=None if simulate_ else duration, poll_s=block_ms / 1000.0,
                )  # fmt: skip
            finally:
                if recorder is not None:
                    recorder.close()
                if can_logger is not None:
                    can_logger.stop()
            if recorder is not None:
                summary.recordings = [str(p) for p in recorder.paths]
        _print_summary(summary, pipeline, as_json=json_out)
        if summary.exit_code:
            raise typer.Exit(summary.exit_code)  # stopped by a signal: the recording is finished, say so by the code
        if summary.samples == 0:
            frames = summary.source_status.get("frames", {})
            rejected = {k: v for k, v in frames.get("rejected", {}).items() if v}
            raise SourceError(
                f"no IMU samples decoded from {source.name} (frames {frames.get('frames', 0)}, rejected "
                f"{rejected or 'none'}); check the vehicle's [can] profile and DBC"
            )


def _check_can_log_path(path: Path) -> None:
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise InputError(f"--can-log {path}: unknown CAN log format; use one of {', '.join(LOG_SUFFIXES)}")
    if path.exists():
        raise InputError(f"--can-log {path} already exists; refusing to overwrite it")
    if not path.parent.is_dir():
        raise InputError(f"--can-log {path}: directory {path.parent} does not exist")


def _open_recorder(config: VehicleConfig, log_dir: Path | None) -> Recorder:
    from headingkit.recording import Recorder

    directory = log_dir if log_dir is not None else Path(config.recording.directory)
    try:
        rec = Recorder(directory, vehicle=config.name, config=config.to_dict(), settings=config.recording)
        rec.open()
    except OSError as err:
        raise ConfigError(f"cannot record to {directory}: {err}") from err
    return rec


def _run_with_display(
    source: CanSource,
    pipeline: Pipeline,
    recorder: Recorder | None,
    truth: TruthWriter | None,
    publisher: HeadingPublisher | None,
    can_logger: Any,
    *,
    quiet: bool,
    max_duration_s: float | None,
    poll_s: float,
) -> SessionSummary:
    from rich.live import Live

    from headingkit.session import run_session

    common: dict[str, Any] = {
        "poll_s": poll_s,
        "recorder": recorder,
        "truth": truth,
        "publisher": publisher,
        "can_logger": can_logger,
        "max_duration_s": max_duration_s,
    }
    if quiet or not sys.stderr.isatty():
        return run_session(source, pipeline, **common)
    last_refresh = [0.0]
    with Live(_status_table(pipeline, source, recorder), console=stderr, refresh_per_second=4) as live:

        def on_block(_out: Any, src: CanSource) -> None:
            now = time.monotonic()
            if now - last_refresh[0] >= 0.25:
                last_refresh[0] = now
                live.update(_status_table(pipeline, src, recorder))

        summary = run_session(source, pipeline, on_block=on_block, **common)
        live.update(_status_table(pipeline, source, recorder))
    return summary
