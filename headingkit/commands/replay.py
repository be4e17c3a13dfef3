"""``headingkit replay``: re-run the whole pipeline on a recorded drive with a (new) calibration, into a new MCAP."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer
from rich.progress import BarColumn, Progress, TextColumn, TimeElapsedColumn, TimeRemainingColumn

from headingkit.commands._console import print_fact, print_json, print_warning, stderr, stdout
from headingkit.errors import CalibrationError, ConfigError, InputError
from headingkit.outputs import check_output_file

if TYPE_CHECKING:  # the pipeline is imported when the command runs, so `headingkit --help` starts fast
    from headingkit.offline import ReplayResult


def _print(res: ReplayResult) -> None:
    stdout.print(
        f"[bold]headingkit replay[/]: {res.samples} samples over {res.duration_s:.1f} s in {res.wall_s:.1f} s "
        f"({res.samples_per_s:,.0f} samples/s)"
    )
    labels = {
        "new_vs_old": "new − old heading",
        "old_vs_truth": "old − truth",
        "new_vs_truth": "new − truth",
    }
    for key, label in labels.items():
        s = res.stats.get(key)
        if s:
            stdout.print(
                f"  {label:18s} mean {s['mean_deg']:+7.3f}°  RMS {s['rms_deg']:6.3f}°  "
                f"p95 {s['p95_abs_deg']:6.3f}°  max {s['max_abs_deg']:6.3f}°"
            )
    for note in res.notes:
        stdout.print(f"  note: {note}")
    if res.health is not None:
        stdout.print(f"  {res.health.line()}", highlight=False, markup=False)
        if res.health.diagnosis:
            print_warning(res.health.diagnosis)
    if res.calibration_events:
        stdout.print(f"  online calibration events {res.calibration_events}")


def register(app: typer.Typer) -> None:
    """Add the ``replay`` command."""

    @app.command("replay")
    def replay_command(
        logs: Annotated[
            list[Path], typer.Argument(help="MCAP recordings of one drive (or CAN logs).", exists=True, dir_okay=False)
        ],
        vehicle: Annotated[Path, typer.Option(help="Vehicle config TOML.", exists=True, dir_okay=False)],
        out: Annotated[Path, typer.Option(help="MCAP file to write (an existing one only with --force).")],
        calibration: Annotated[
            Path | None, typer.Option(help="Calibration TOML to replay with (default: the vehicle's).")
        ] = None,
        recalibrate: Annotated[
            bool | None, typer.Option(help="Online recalibration on/off (default: as configured).")
        ] = None,
        parallel: Annotated[
            bool | None,
            typer.Option(
                "--parallel/--serial",
                help="Read and write the files in a second process, beside the pipeline (default: when two cores "
                "are usable). The output is the same either way.",
            ),
        ] = None,
        force: Annotated[bool, typer.Option("--force", help="Replace an existing --out file.")] = False,
        json_out: Annotated[bool, typer.Option("--json", help="Print the result as JSON.")] = False,
    ) -> None:
        """Re-run every derived topic of a recording through the pipeline; print heading change statistics."""
        if any(p.resolve() == out.resolve() for p in logs):
            raise InputError(f"--out {out} is one of the inputs; refusing to overwrite it")
        check_output_file(out, force=force, option="--out", suffixes=(".mcap",))
        from headingkit.calibration import Calibration
        from headingkit.config import load_config
        from headingkit.offline import replay
        from headingkit.vehicle import load_vehicle_calibration

        config = load_config(vehicle)
        if calibration is not None:
            try:
                cal = Calibration.load(calibration)
            except CalibrationError as err:
                raise ConfigError(f"{calibration}: {err}") from err
        else:
            cal = load_vehicle_calibration(config)
        columns = (
            TextColumn("replay"),
            BarColumn(),
            TextColumn("{task.percentage:>3.0f} %"),
            TimeElapsedColumn(),
            TimeRemainingColumn(),
        )
        with Progress(*columns, console=stderr, disable=json_out, transient=True) as bar:
            task = bar.add_task("replay", total=1.0)
            res = replay(logs, config, cal, out, recalibration=recalibrate, parallel=parallel, force=force,
                         progress=lambda f: bar.update(task, completed=f))  # fmt: skip
        if json_out:
            print_json(res.to_dict())
            return
        _print(res)
        print_fact(f"wrote {res.out}")
