"""``headingkit config``: validate a vehicle config (and its calibration file) before a drive."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer
from rich.markup import escape

from headingkit.commands._console import print_json, stdout
from headingkit.errors import ConfigError


def register(app: typer.Typer) -> None:
    """Add the ``config`` command group."""
    group = typer.Typer(help="Vehicle configs in configs/: validate them.", no_args_is_help=True)
    app.add_typer(group, name="config")

    @group.command("check")
    def check(
        path: Annotated[Path, typer.Argument(help="Vehicle config TOML, e.g. configs/example-van.toml.")],
        json_out: Annotated[bool, typer.Option("--json", help="Print the validated config as JSON.")] = False,
    ) -> None:
        """Validate a vehicle config exactly as `run` does: every key, type and range, the DBC, the calibration file
        (finite, its unit, its field strength against WMM at the vehicle's location). Exit code ≠ 0 on any problem."""
        if not path.is_file():
            raise ConfigError(f"{path}: vehicle config not found")
        from headingkit.config import load_config
        from headingkit.errors import HeadingkitError
        from headingkit.vehicle import (
            FIELD_STRENGTH_TOLERANCE,
            load_vehicle_calibration,
            vehicle_calibration,
            vehicle_earth_field,
        )

        config = load_config(path)
        field = vehicle_earth_field(config)
        try:
            calibration = vehicle_calibration(config)  # the same check `run` makes before it starts
        except HeadingkitError as err:
            if json_out:
                print_json({"valid": False, "problems": [str(err)], "config": config.to_dict()})
                raise typer.Exit(err.exit_code) from err
            raise
        if json_out:
            print_json({"valid": True, "problems": [], "config": config.to_dict()})
            return
        stdout.print(
            f"[green]ok[/]: {escape(str(path))} — vehicle '{escape(config.name)}', CAN {config.can.interface}:"
            f"{config.can.channel} profile {config.can.profile}"
        )
        if field is not None:
            stdout.print(
                f"  location {config.location.lat_deg:.4f}, {config.location.lon_deg:.4f}: WMM2025 declination "
                f"{field.declination_deg:+.2f}°, dip {field.dip_deg:.2f}°, F {field.field_strength_ut:.2f} µT"
            )
        elif config.location.declination_deg is not None:
            stdout.print(f"  fixed declination {config.location.declination_deg:+.2f}°")
        units = load_vehicle_calibration(config).units or "uT"
        fitted = "" if units in ("uT", "µT") else f" (file in {units}, converted)"
        against = f" (WMM F ±{FIELD_STRENGTH_TOLERANCE:.0%})" if field is not None else ""
        stdout.print(
            f"  calibration {config.calibration_path.name}: model {calibration.model}, "
            f"H {calibration.field_strength:.2f} µT{fitted}{against}, residual {calibration.residual_rms:.3g} µT"
        )
