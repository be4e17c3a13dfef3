"""``headingkit logs info|check|repair|plot``: inspect, check, recover and plot MCAP recordings."""

from __future__ import annotations

from datetime import UTC, datetime
from pathlib import Path
from typing import Annotated

import typer

from headingkit.commands._console import print_fact, print_json, print_table, print_warning, stderr, stdout
from headingkit.errors import RecordingError
from headingkit.outputs import check_output_file


def _utc(t_ns: int | None) -> str:
    if t_ns is None:
        return "-"
    return datetime.fromtimestamp(t_ns / 1e9, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z")


def info_command(
    file: Annotated[Path, typer.Argument(help="MCAP recording (finished or not).", show_default=False)],
    json_output: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")] = False,
    verify: Annotated[
        bool, typer.Option("--verify", help="Walk and CRC-check every chunk, even in a finished file.")
    ] = False,
) -> None:
    """Duration, topics, message counts, vehicle and calibrations of a recording."""
    from headingkit.recording import info

    result = info(file, verify=verify)
    if not result.finished and result.message_count == 0:
        problem = result.salvage.problem if result.salvage is not None else None
        raise RecordingError(f"{file}: unfinished and no complete chunk could be read ({problem or 'no data'})")
    if json_output:
        print_json(result.to_dict())
        return
    if result.salvage is not None and (not result.salvage.finished or result.salvage.problem):
        print_warning(result.salvage.describe() + "; run `headingkit logs repair` for a finished copy")
    stdout.print(f"[bold]{result.path}[/bold]  ({result.file_size / 1e6:.2f} MB, {', '.join(result.compression)})")
    stdout.print(f"  state     : {'finished' if result.finished else 'UNFINISHED (salvaged view)'}")
    stdout.print(f"  vehicle   : {result.vehicle or '-'}")
    stdout.print(f"  start     : {_utc(result.start_ns)}")
    stdout.print(f"  end       : {_utc(result.end_ns)}")
    stdout.print(f"  duration  : {result.duration_s:.3f} s")
    stdout.print(f"  messages  : {result.message_count} in {result.chunk_count} chunk(s)")
    rows = []
    for t in result.topics:
        rate = t.message_count / result.duration_s if result.duration_s > 0 else 0.0
        rows.append((t.topic, t.schema_name, str(t.message_count), f"{rate:.1f}"))
    print_table(("topic", "schema", "messages", "rate Hz"), rows)
    if result.calibrations:
        stdout.print("  calibrations:")
        for c in result.calibrations:
            strength = "-" if c.field_strength is None else f"{c.field_strength:.2f}"
            stdout.print(f"    {_utc(c.log_time_ns)}  {c.name}  model={c.model or '-'}  H={strength}  ({c.size} B)")
    else:
        stdout.print("  calibrations: none")


def repair_command(
    file: Annotated[Path, typer.Argument(help="Unfinished or damaged MCAP recording.", show_default=False)],
    out: Annotated[
        Path | None, typer.Option("--out", "-o", help="Output file (default: <name>.repaired.mcap).")
    ] = None,
    force: Annotated[bool, typer.Option("--force", help="Replace an existing output file (never the input).")] = False,
) -> None:
    """Write a finished copy of a recording holding every complete, CRC-valid chunk."""
    if not file.is_file():
        raise RecordingError(f"{file}: no such file")
    from headingkit.recording.repair import default_repair_path, repair

    target = out if out is not None else default_repair_path(file)
    if target.resolve() != file.resolve():  # repair refuses the input itself, with its own message
        check_output_file(target, force=force, option="--out", suffixes=(".mcap",))

    result = repair(file, out, overwrite=force)
    stderr.print(result.report.describe(), highlight=False)
    print_fact(f"wrote {result.output} ({result.messages_written} messages)")


def check_command(
    files: Annotated[list[Path], typer.Argument(help="MCAP file(s) to check.", show_default=False)],
    json_output: Annotated[bool, typer.Option("--json", help="Print machine-readable JSON.")] = False,
) -> None:
    """Check files against the MCAP format, as the MCAP tools' ``doctor`` does (message order, chunk and message
    indexes, summary statistics, CRCs, schemas); exit code 1 when any file has an error or a warning."""
    from headingkit.recording.conformance import check

    results = [check(f) for f in files]
    if json_output:
        print_json([{"path": str(r.path), "errors": r.errors, "warnings": r.warnings, "messages": r.messages,
                     "chunks": r.chunks} for r in results])  # fmt: skip
    else:
        for r in results:
            stdout.print(str(r), highlight=False, markup=False, soft_wrap=True)
    if not all(r.ok for r in results):
        raise typer.Exit(1)


def plot_command(
    files: Annotated[list[Path], typer.Argument(help="MCAP recording(s) of one drive.", show_default=False)],
    out: Annotated[Path, typer.Option("--out", "-o", help="PNG to write.")],
    force: Annotated[bool, typer.Option("--force", help="Replace an existing PNG.")] = False,
) -> None:
    """Heading over time (and its error vs truth when recorded), σ, field rejections, residual and calibration
    events as one PNG."""
    import numpy as np

    from headingkit.offline.timeline import load_timeline, plot_timeline

    check_output_file(out, force=force, option="--out", suffixes=(".png",))
    timeline = load_timeline(files)
    plot_timeline(timeline, out, title=", ".join(f.name for f in files))
    err = timeline.error_deg
    summary = f"wrote {out}: {timeline.t[-1]:.1f} s, {len(timeline.events)} calibration event(s)"
    if err is not None:
        steady = err[timeline.t > 10.0]
        if steady.size:
            summary += f", true-heading RMSE vs truth {float(np.sqrt(np.nanmean(steady**2))):.2f}° after 10 s"
    print_fact(summary)


def register(app: typer.Typer) -> None:
    """Add the ``logs`` command group."""
    logs = typer.Typer(help="Inspect and repair MCAP recordings.", no_args_is_help=True)
    logs.command("info")(info_command)
    logs.command("check")(check_command)
    logs.command("repair")(repair_command)
    logs.command("plot")(plot_command)
    app.add_typer(logs, name="logs")
