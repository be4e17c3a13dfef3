"""``headingkit simulate``: write a simulated drive as a CAN log (.asc/.blf/.log/.trc) and/or a sensor CSV."""

from __future__ import annotations

import csv
from pathlib import Path
from typing import TYPE_CHECKING, Annotated

import typer

from headingkit.canbus.logfiles import LOG_SUFFIXES
from headingkit.commands._console import print_fact, print_json
from headingkit.errors import InputError
from headingkit.outputs import check_output_file, replacing
from headingkit.simulation.catalog import SCENARIOS

if TYPE_CHECKING:  # the simulator and CAN encoders are imported when the command runs: a fast `--help`
    import numpy as np

    from headingkit.canbus import CanSettings
    from headingkit.simulation import SimulatedDrive
    from headingkit.sources import Simulation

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


def _write_csv(path: Path, header: tuple[str, ...], data: np.ndarray) -> None:
    """A CSV through the output policy (temporary file beside it, renamed when complete)."""
    with replacing(path) as tmp, tmp.open("w", newline="", encoding="utf-8") as fh:
        writer = csv.writer(fh)
        writer.writerow(header)
        writer.writerows([f"{v:.9g}" if v == v else "" for v in row] for row in data)  # NaN: empty cell


def sensor_table(drive: SimulatedDrive) -> np.ndarray:
    """(N, 11) array in :data:`CSV_COLUMNS` order, plus the :data:`GNSS_COLUMNS` (NaN between fixes) with GNSS."""
    import numpy as np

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
    import numpy as np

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
        seed: Annotated[int, typer.Option(help="Random seed (trajectory, noise, events).")] = 0,
        vehicle: Annotated[
            Path | None,
            typer.Option(
                help="Vehicle config to simulate (mounting, location, CAN profile); default: the built-in simulated "
                "van, the vehicle of `run --simulate`.",
                exists=True,
                dir_okay=False,
            ),
        ] = None,
        errors_seed: Annotated[
            int | None,
            typer.Option(help="Seed of another vehicle's sensor errors (default: the simulated van's, seed 0)."),
        ] = None,
        rate: Annotated[float, typer.Option(help="Sample rate in Hz.")] = 200.0,
        profile: Annotated[
            str | None, typer.Option(help="CAN profile dbc or j1939 (default: the vehicle config's).")
        ] = None,
        mag_divider: Annotated[int, typer.Option(min=1, help="Send the magnetometer every n-th sample.")] = 1,
        speed_divider: Annotated[
            int,
            typer.Option(
                min=0,
                help="Send the vehicle speed (dbc: VEH_WheelSpeed, j1939: CCVS PGN 65265) every n-th sample; "
                "0 = no speed frames. Default 10 = 20 Hz at 200 Hz.",
            ),
        ] = 10,
        gnss: Annotated[
            float | None,
            typer.Option(
                "--gnss",
                help="GNSS receiver fix rate, Hz (1-10; 0 = none; default: the scenario's, 5 Hz for mounting-error).",
            ),
        ] = None,
        background_load: Annotated[
            float,
            typer.Option(
                min=0.0,
                max=20_000.0,
                help="CAN logs: J1939-like traffic of other controllers on the same bus, frames/s (3200 with the "
                "IMU's ≈ 600 fill a 500 kbit/s bus; 0: none).",
            ),
        ] = 0.0,
        truth: Annotated[Path | None, typer.Option(help="Also write the truth (heading, tilt, ...) as CSV.")] = None,
        force: Annotated[bool, typer.Option("--force", help="Replace existing output files.")] = False,
        json_out: Annotated[bool, typer.Option("--json", help="Print a JSON summary on stdout.")] = False,
    ) -> None:
        """Simulate a drive of the built-in simulated vehicle (or --vehicle); write CAN frames and/or samples."""
        if scenario not in SCENARIOS:
            raise InputError(f"unknown scenario {scenario!r}; choose one of: {', '.join(SCENARIOS)}")
        for path in out:
            check_output_file(path, force=force, option="--out", suffixes=(*LOG_SUFFIXES, ".csv"))
        if truth is not None:
            check_output_file(truth, force=force, option="--truth", suffixes=(".csv",))
        if len({p.resolve() for p in [*out, *([truth] if truth else [])]}) < len(out) + (truth is not None):
            raise InputError("the same file is named twice among --out/--truth")
        from headingkit.sources import Simulation

        drive, settings, vehicle_errors = _simulated(
            Simulation(scenario=scenario, duration_s=duration, seed=seed, gnss_rate_hz=gnss),
            vehicle, errors_seed, rate, profile, speed_divider,
        )  # fmt: skip
        written = _write_outputs(drive, settings, out, truth, mag_divider, speed_divider, background_load)
        summary = {
            "scenario": scenario,
            "seed": seed,
            "errors_seed": vehicle_errors,
            "duration_s": drive.duration_s,
            "samples": len(drive),
            "profile": settings.profile,
            "speed_frames": "none" if settings.speed is None or speed_divider == 0 else settings.speed.message,
            "gnss_fixes": 0 if drive.gnss is None else len(drive.gnss),
            "background_load_fps": background_load,
            "field_strength_ut": drive.field.field_strength_ut,
            "declination_deg": drive.field.declination_deg,
            "events": [e.as_dict() for e in drive.events],
            "files": written,
        }
        if json_out:
            print_json(summary)
            return
        for written_path, count in written.items():
            unit = "samples" if written_path.endswith(".csv") else "frames"
            print_fact(f"wrote {written_path}: {count} {unit}")
        print_fact(
            f"{scenario}, seed {seed}: {drive.duration_s:.1f} s at {rate:g} Hz, H = "
            f"{drive.field.field_strength_ut:.2f} µT, declination {drive.field.declination_deg:+.2f}°, "
            f"{len(drive.events)} event(s)"
        )


def _simulated(
    sim: Simulation,
    vehicle: Path | None,
    errors_seed: int | None,
    rate: float,
    profile: str | None,
    speed_divider: int,
) -> tuple[SimulatedDrive, CanSettings, int]:
    """The drive of the vehicle (default: the simulated van, as `run --simulate` makes it), its CAN settings and the
    sensor-error seed used."""
    import dataclasses

    from headingkit.canbus.settings import GnssMapping, SpeedMapping
    from headingkit.config import load_config
    from headingkit.sources import simulated_drive, simulation_epoch
    from headingkit.vehicle import SIMULATED_VEHICLE_ERRORS_SEED, default_sim_vehicle

    config = load_config(vehicle if vehicle is not None else default_sim_vehicle())
    settings = config.can
    if profile is not None:  # another profile: its own magnetometer and speed frames
        settings = dataclasses.replace(settings, profile=profile, mag=None, speed=SpeedMapping())
    if speed_divider == 0:
        settings = dataclasses.replace(settings, speed=None)
    elif settings.speed is None:  # the profile's default speed frame, so a replay has the speed
        settings = dataclasses.replace(settings, speed=SpeedMapping())
    used = SIMULATED_VEHICLE_ERRORS_SEED if errors_seed is None else errors_seed
    drive = simulated_drive(sim, config, t0=simulation_epoch(), rate_hz=rate, errors_seed=used)
    if drive.gnss is not None and settings.gnss is None:  # the simulated receiver goes on the bus too
        settings = dataclasses.replace(settings, gnss=GnssMapping())
    return drive, settings, used


def _write_outputs(
    drive: SimulatedDrive,
    settings: CanSettings,
    out: list[Path],
    truth: Path | None,
    mag_divider: int,
    speed_divider: int,
    background_load: float = 0.0,
) -> dict[str, int]:
    """Write every output (checked before the simulation ran); ``{path: frames or samples}``. CAN logs carry the
    ``background_load`` (frames/s) of other controllers and the scenario's sensor and clock faults."""
    from headingkit.canbus import drive_frames, write_log
    from headingkit.sources import simulation_epoch

    written: dict[str, int] = {}
    for path in out:
        if path.suffix.lower() == ".csv":
            _write_csv(path, CSV_COLUMNS + (GNSS_COLUMNS if drive.gnss is not None else ()), sensor_table(drive))
            written[str(path)] = len(drive)
        else:  # frame times are real dates (the simulator's epoch), as in `run --simulate`, so a replay dates WMM
            t0 = simulation_epoch()
            frames = drive_frames(drive, settings, t0=t0, mag_divider=mag_divider, speed_divider=speed_divider)
            if background_load:
                from headingkit.canbus.background import BackgroundTraffic, with_background

                frames = with_background(
                    frames, BackgroundTraffic.make(background_load, seed=drive.seed), seed=drive.seed
                )
            if drive.faults is not None:
                from headingkit.canbus.decoder import load_dbc
                from headingkit.canbus.faults import with_bus_faults

                frames = with_bus_faults(
                    frames, drive.faults, t0=t0, settings=settings, database=load_dbc(settings.dbc_file)
                )
            written[str(path)] = write_log(path, frames, overwrite=True)
    if truth is not None:
        _write_csv(truth, TRUTH_COLUMNS, truth_table(drive))
        written[str(truth)] = len(drive)
    return written
