"""Where a session's samples come from, built from a mode and a vehicle config.

Three modes, one kind of source (:class:`~headingkit.canbus.CanSource`), so everything after it is the same:

* :class:`LiveBus` — the vehicle's CAN bus (interface and channel from the config, optionally overridden);
* :class:`LogReplay` — a CAN log (``.asc``/``.blf``/``.log``/…) or the ``/can/rx`` frames of an MCAP recording;
* :class:`Simulation` — the built-in simulator over a python-can ``virtual`` bus.

This module is the simulator-to-CAN adapter: :mod:`headingkit.canbus` sends any
:class:`~headingkit.canbus.SensorSeries` and knows nothing of :mod:`headingkit.simulation`; here a simulated drive
is made for the vehicle (its mounting, location and the simulated vehicle's sensor errors) and handed to it.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from headingkit.canbus.settings import GnssMapping
from headingkit.config import VehicleConfig
from headingkit.errors import SourceError
from headingkit.simulation import DEFAULT_DECIMAL_YEAR, SimulatedDrive, simulate
from headingkit.vehicle import SIMULATED_VEHICLE_ERRORS_SEED, data_decimal_year

if TYPE_CHECKING:
    import can

    from headingkit.canbus import CanSource


@dataclass(frozen=True, slots=True)
class LiveBus:
    """The vehicle's live bus; ``channel``/``interface`` override the config's ``[can]`` (None: as configured)."""

    channel: str | None = None
    interface: str | None = None


@dataclass(frozen=True, slots=True)
class LogReplay:
    """A recorded CAN log or MCAP file, replayed through the same decode path."""

    path: Path


@dataclass(frozen=True, slots=True)
class Simulation:
    """The built-in simulator: ``scenario`` (see :data:`headingkit.simulation.SCENARIOS`), its length ``duration_s``
    (None: the scenario's default), s, ``seed`` (trajectory, noise, events) and the GNSS receiver's fix rate
    ``gnss_rate_hz`` (1–10 Hz; 0: none; None: the scenario's default)."""

    scenario: str = "drive"
    duration_s: float | None = None
    seed: int = 0
    gnss_rate_hz: float | None = None
    background_load: float = 0.0
    """Other controllers' traffic on the same bus, frames/s (see :mod:`headingkit.canbus.background`)."""


Mode = LiveBus | LogReplay | Simulation
"""How a session gets its samples."""


@dataclass(frozen=True, slots=True)
class OpenedSource:
    """An open source, and for a simulation the drive behind it (its truth is recorded) and its start time."""

    source: CanSource
    drive: SimulatedDrive | None = None
    t0: float = 0.0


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


def with_can_overrides(config: VehicleConfig, mode: Mode) -> VehicleConfig:
    """The config with a :class:`LiveBus`'s interface/channel overrides applied (unchanged otherwise)."""
    if not isinstance(mode, LiveBus):
        return config
    changes: dict[str, Any] = {
        k: v for k, v in (("interface", mode.interface), ("channel", mode.channel)) if v is not None
    }
    return dataclasses.replace(config, can=dataclasses.replace(config.can, **changes)) if changes else config


def simulated_drive(
    sim: Simulation,
    config: VehicleConfig,
    *,
    t0: float,
    rate_hz: float = 200.0,
    errors_seed: int = SIMULATED_VEHICLE_ERRORS_SEED,
) -> SimulatedDrive:
    """The simulated vehicle's drive for ``config``: its mounting and location, the simulated vehicle's sensor
    errors (``errors_seed``, default :data:`~headingkit.vehicle.SIMULATED_VEHICLE_ERRORS_SEED`: the errors the
    shipped ``configs/simulated.cal.toml`` was fitted for), WMM evaluated at the date ``t0`` (UNIX s), sampled at
    ``rate_hz``. ``run --simulate`` and ``simulate`` both make their drive here."""
    loc = config.location
    where: dict[str, Any] = {}
    if loc.lat_deg is not None and loc.lon_deg is not None:
        where["location"] = (loc.lat_deg, loc.lon_deg, loc.alt_m)
    return simulate(
        sim.scenario,
        duration_s=sim.duration_s,
        seed=sim.seed,
        rate_hz=rate_hz,
        errors_seed=errors_seed,
        mounting=config.mounting.rotation,
        decimal_year=data_decimal_year(t0) or DEFAULT_DECIMAL_YEAR,
        gnss_rate_hz=sim.gnss_rate_hz,
        **where,
    )


def open_mode(mode: Mode, config: VehicleConfig, *, realtime: bool = False, keep_frames: bool = False) -> OpenedSource:
    """Open the source of ``mode`` for the vehicle ``config`` (apply :func:`with_can_overrides` first).

    Args:
        mode: live bus, log replay or simulation.
        config: the validated vehicle config (its ``[can]`` decodes the frames).
        realtime: pace a replay or simulation at wall-clock speed (a simulation then starts now, not at the
            simulator's fixed epoch).
        keep_frames: keep every raw frame for recording ``/can/rx`` or a CAN log.

    Raises:
        SourceError: a replay file that does not exist, or a bus that cannot be opened (with the fix).
    """
    from headingkit.canbus import open_replay, open_simulation, open_source

    if isinstance(mode, Simulation):
        # Vehicle time starts at a fixed date (or now, in real time): MCAP times are real dates and WMM is
        # evaluated at the date of the data, in the run and in any later replay of it.
        t0 = time.time() if realtime else simulation_epoch()
        drive = simulated_drive(mode, config, t0=t0)
        can_settings = config.can
        if drive.gnss is not None and can_settings.gnss is None:  # the simulated receiver is always decoded
            can_settings = dataclasses.replace(can_settings, gnss=GnssMapping())
        source = open_simulation(
            drive, can_settings, realtime=realtime, t0=t0, keep_frames=keep_frames, name=f"simulation:{drive.scenario}",
            background_load=mode.background_load, background_seed=mode.seed, faults=drive.faults,
        )  # fmt: skip
        return OpenedSource(source, drive, t0)
    if isinstance(mode, LogReplay):
        if not mode.path.is_file():
            raise SourceError(f"replay file {mode.path} not found")
        frames = mcap_frames(mode.path) if mode.path.suffix.lower() == ".mcap" else None
        return OpenedSource(
            open_replay(mode.path, config.can, realtime=realtime, frames=frames, keep_frames=keep_frames)
        )
    return OpenedSource(open_source(config.can, keep_frames=keep_frames))
