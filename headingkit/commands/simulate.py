"""``headingkit simulate``: write a simulated drive as a CAN log (.asc/.blf/.log/.trc) and/or a sensor CSV."""

from __future__ import annotations

import csv
import os
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import numpy as np
import typer

from headingkit.canbus.logfiles import LOG_SUFFIXES
from headingkit.commands._console import print_json, stderr
from headingkit.errors import InputError
from headingkit.simulation.scenarios import SCENARIOS

if TYPE_CHECKING:  # the simulator and CAN encoders are imported when the command runs: a fast `--help`
    from headingkit.simulation import SimulatedDrive

CSV_COLUMNS = ("mx", "my", "mz", "ax", "ay", "az", "gx", "gy", "gz", "t", "speed_mps")
"""Sensor CSV columns: raw field µT, specific force m/s², angular rate rad/s (sensor axes), time s, vehicle speed
m/s (what the speed frames carry, before quantisation)."""
GNSS_COLUMNS = ("lat", "lon", "cog_deg", "sog_mps")
"""Extra sensor CSV columns of a drive with a GNSS receiver: position deg, course over ground deg (true), speed over
ground m/s — on the rows of the receiver's fixes, empty on the others."""

TRUTH_COLUMNS = (
    "t",
    "true_heading_deg",
    "heading_deg",
    "roll_deg",
    "pitch_deg",
    "speed_mps",
    "mag_disturbed",
    "hard_iron_x",
    "hard_iron_y",
    "hard_iron_z",
    "gyro_bias_x",
    "gyro_bias_y",
    "gyro_bias_z",
)


def _write_csv_atomic(path: Path, header: tuple[str, ...], data: np.ndarray, *, overwrite: bool) -> None:
    if path.exists() and not overwrite:
        raise InputError(f"{path} already exists; refusing to overwrite it (use --force)")
    if not path.parent.is_dir():
        raise InputError(f"cannot write {path}: directory {path.parent} does not exist")
    tmp = path.with_name(f".{path.name}.partial")
    try:
        with tmp.open("w", newline="", encoding="utf-8") as fh:
            writer = csv.writer(fh)
            writer.writerow(header)
            writer.writerows([f"{v:.9g}" if v == v else "" for v in row] for row in data)  # NaN: empty cell
        os.replace(tmp, path)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise InputError(f"cannot write {path}: {err}") from err


def sensor_table(drive: SimulatedDrive) -> np.ndarray:
    """(N, 11) array in :data:`CSV_COLUMNS` order, plus the :data:`GNSS_COLUMNS` (NaN between fixes) with GNSS."""
    table = np.column_stack([drive.mag, drive.acc, drive.gyr, drive.t, drive.speed_mps])
    g = drive.gnss
    if g is None:
        return table
    extra = np.full((len(drive), len(GNSS_COLUMNS)), np.nan)
    k = np.clip(np.rint(g.t * drive.rate_hz).astype(np.int64), 0, len(drive) - 1)
    extra[k] = np.column_stack([g.latitude_deg, g.longitude_deg, g.course_deg, g.speed_mps])
    return np.column_stack([table, extra])


def truth_table(drive: SimulatedDrive) -> np.ndarray:
    """(N, 13) array in :data:`TRUTH_COLUMNS` order."""
    return np.column_stack(
        [
            drive.t,
            drive.true_heading_deg,
            drive.heading_deg,
            drive.roll_deg,
            drive.pitch_deg,
            drive.speed_mps,
            drive.mag_disturbed.astype(float),
            drive.hard_iron,
            drive.gyro_bias,
        ]
    )


def register(app: typer.Typer) -> None:
    """Add the ``simulate`` command."""

    @app.command("simulate")
    def simulate_command(
        out: Annotated[
            list[Path],
            typer.Option(
                "--out", "-o", help="Output file(s): .asc/.blf/.log/.trc = CAN log, .csv = sensor CSV (repeatable)."
            ),
        ],
        scenario: Annotated[str, typer.Option(help=f"One of: {', '.join(SCENARIOS)}.")] = "drive",
        duration: Annotated[float | None, typer.Option(help="Vehicle time in s (default per scenario).")] = None,
        seed: Annotated[int, typer.Option(help="Random seed (trajectory, sensor errors, noise).")] = 0,
        errors_seed: Annotated[
            int | None, typer.Option(help="Seed of the sensor errors alone (a fixed simulated vehicle).")
        ] = None,
        rate: Annotated[float, typer.Option(help="Sample rate in Hz.")] = 200.0,
        profile: Annotated[str, typer.Option(help="CAN profile: dbc or j1939.")] = "dbc",
        mag_divider: Annotated[int, typer.Option(help="Send the magnetometer every n-th sample.")] = 1,
        speed_divider: Annotated[
            int,
            typer.Option(
                help="Send the vehicle speed (dbc: VEH_WheelSpeed, j1939: CCVS PGN 65265) every n-th sample; "
                "0 = no speed frames. Default 10 = 20 Hz at 200 Hz."
            ),
        ] = 10,
        gnss: Annotated[
            float | None,
            typer.Option(
                "--gnss",
                help="GNSS receiver fix rate, Hz (1-10; 0 = none; default: the scenario's, 5 Hz for mounting-error).",
            ),
        ] = None,
        truth: Annotated[Path | None, typer.Option(help="Also write the truth (heading, tilt, ...) as CSV.")] = None,
        force: Annotated[bool, typer.Option("--force", help="Overwrite existing output files.")] = False,
        json_out: Annotated[bool, typer.Option("--json", help="Print a JSON summary on stdout.")] = False,
    ) -> None:
        """Simulate a drive with sensor errors and magnetic events; write CAN frames and/or sensor samples."""
        from headingkit.canbus import CanSettings, SpeedMapping, drive_frames, write_log
        from headingkit.simulation import simulate

        if scenario not in SCENARIOS:
            raise InputError(f"unknown scenario {scenario!r}; choose one of: {', '.join(SCENARIOS)}")
        if mag_divider < 1:
            raise InputError(f"--mag-divider (={mag_divider}) must be ≥ 1")
        if speed_divider < 0:
            raise InputError(f"--speed-divider (={speed_divider}) must be ≥ 1, or 0 for no speed frames")
        for path in [*out, *([truth] if truth else [])]:
            suffix = path.suffix.lower()
            if suffix not in (*LOG_SUFFIXES, ".csv") or (path is truth and suffix != ".csv"):
                raise InputError(f"{path}: unsupported output type {suffix!r} (CAN log: {', '.join(LOG_SUFFIXES)})")
            if path.exists() and not force:
                raise InputError(f"{path} already exists; refusing to overwrite it (use --force)")
        speed = SpeedMapping() if speed_divider > 0 else None  # the profile's default speed frame
        settings = CanSettings(interface="virtual", channel="headingkit-sim", profile=profile, speed=speed)
        drive = simulate(
            scenario, duration_s=duration, rate_hz=rate, seed=seed, errors_seed=errors_seed, gnss_rate_hz=gnss
        )
        columns = CSV_COLUMNS + (GNSS_COLUMNS if drive.gnss is not None else ())
        written: dict[str, int] = {}
        for path in out:
            if path.suffix.lower() == ".csv":
                _write_csv_atomic(path, columns, sensor_table(drive), overwrite=force)
                written[str(path)] = len(drive)
            else:
                frames = drive_frames(drive, settings, mag_divider=mag_divider, speed_divider=speed_divider)
                written[str(path)] = write_log(path, frames, overwrite=force)
        if truth is not None:
            _write_csv_atomic(truth, TRUTH_COLUMNS, truth_table(drive), overwrite=force)
            written[str(truth)] = len(drive)
        summary = {
            "scenario": scenario,
            "seed": seed,
            "duration_s": drive.duration_s,
            "samples": len(drive),
            "profile": profile,
            "speed_frames": "none" if settings.speed is None else settings.speed.message,
            "gnss_fixes": 0 if drive.gnss is None else len(drive.gnss),
            "field_strength_ut": drive.field.field_strength_ut,
            "declination_deg": drive.field.declination_deg,
            "events": [e.as_dict() for e in drive.events],
            "files": written,
        }
        if json_out:
            print_json(summary)
        else:
            for written_path, count in written.items():
                unit = "samples" if written_path.endswith(".csv") else "frames"
                stderr.print(f"wrote {written_path}: {count} {unit}", highlight=False)
            stderr.print(
                f"{scenario}, seed {seed}: {drive.duration_s:.1f} s at {rate:g} Hz, H = "
                f"{drive.field.field_strength_ut:.2f} µT, declination {drive.field.declination_deg:+.2f}°, "
                f"{len(drive.events)} event(s)",
                highlight=False,
            )
