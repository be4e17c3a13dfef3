"""``headingkit config``: validate a vehicle config (and its calibration file) before a drive."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from headingkit.commands._console import print_json, print_warning, stdout


def register(app: typer.Typer) -> None:
    """Add the ``config`` command group."""
    group = typer.Typer(help="Vehicle configs in configs/: validate them.", no_args_is_help=True)
    app.add_typer(group, name="config")

    @group.command("check")
    def check(
        path: Annotated[Path, typer.Argument(help="Vehicle config TOML, e.g. configs/example-van.toml.")],
        json_out: Annotated[bool, typer.Option("--json", help="Print the validated config as JSON.")] = False,
    ) -> None:
        """Validate a vehicle config: every key, type and range, the DBC and the calibration file."""
        from headingkit.config import load_config
        from headingkit.vehicle import load_vehicle_calibration, vehicle_earth_field

        config = load_config(path)
        problems: list[str] = []
        try:
            calibration = load_vehicle_calibration(config)
        except Exception as err:  # reported, not raised: the config itself may still be fine
            calibration = None
            problems.append(str(err))
        field = vehicle_earth_field(config)
        if json_out:
            print_json({"valid": not problems, "problems": problems, "config": config.to_dict()})
        else:
            stdout.print(
                f"[green]ok[/]: {path} — vehicle '{config.name}', CAN {config.can.interface}:"
                f"{config.can.channel} profile {config.can.profile}"
            )
            if field is not None:
                stdout.print(
                    f"  location {config.location.lat_deg:.4f}, {config.location.lon_deg:.4f}: WMM2025 declination "
                    f"{field.declination_deg:+.2f}°, dip {field.dip_deg:.2f}°, F {field.field_strength_ut:.2f} µT"
                )
            elif config.location.declination_deg is not None:
                stdout.print(f"  fixed declination {config.location.declination_deg:+.2f}°")
            if calibration is not None:
                stdout.print(
                    f"  calibration {config.calibration_path.name}: model {calibration.model}, "
                    f"H {calibration.field_strength:.2f}, residual {calibration.residual_rms:.3g}"
                )
            for p in problems:
                print_warning(p)
        if problems:
            raise typer.Exit(1)
