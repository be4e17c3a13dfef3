"""Where a session's samples come from, built from a mode and a vehicle config.

Three modes, one kind of source (:class:`~headingkit.canbus.CanSource`), so everything after it is the same:

* :class:`LiveBus` — the vehicle's CAN bus (interface and channel from the config, optionally overridden);
* :class:`LogReplay` — a CAN log (``.asc``/``.blf``/``.log``/…) or the ``/can/rx`` frames of an MCAP recording;
* :class:`Simulation` — the built-in simulator over a python-can ``virtual`` bus.

This module is the simulator-to-CAN adapter: :mod:`headingkit.canbus` sends any
:class:`~headingkit.canbus.SensorSeries` and knows nothing of :mod:`headingkit.simulation`; here a simulated drive
is made for the vehicle (its mounting, location and the simulated vehicle's sensor errors) and handed to it, piece by
piece as the frames are sent (:class:`~headingkit.simulation.DriveStream`: memory bounded whatever the duration).
When the truth is recorded, the pieces made and not yet recorded are kept in a :class:`TruthWindow`.
"""

from __future__ import annotations

import dataclasses
import datetime as _dt
import threading
import time
from collections import deque
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from headingkit.canbus.settings import GnssMapping
from headingkit.config import VehicleConfig
from headingkit.errors import SourceError
from headingkit.simulation import DEFAULT_DECIMAL_YEAR, DriveStream, SimulatedDrive, simulate_stream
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


class TruthWindow:
    """The pieces of a simulated drive made and not yet recorded: the truth behind the samples being processed.

    The emitter's thread adds each piece as it is made (:meth:`tap`); the session's thread reads the truth at
    sample indices (:meth:`gather`), and pieces ending more than :attr:`KEEP_S` before the oldest index asked for
    are let go, so what is held is bounded by how far the emitter runs ahead (its queues), not by the drive.
    """

    KEEP_S = 10.0
    """Vehicle time kept before the oldest sample asked for, s (a host clock step of a few seconds stays inside)."""

    def __init__(self, rate_hz: float, pieces: Iterable[SimulatedDrive] = ()) -> None:
        self.rate_hz = float(rate_hz)
        self._pieces: deque[tuple[int, SimulatedDrive]] = deque()  # (index of the first sample, piece)
        self._next = 0  # index of the first sample of the next piece
        self._lock = threading.Lock()
        self._hold = False  # a whole drive: never let go
        for piece in pieces:
            self._add(piece)

    @classmethod
    def holding(cls, drive: SimulatedDrive) -> TruthWindow:
        """A window over a whole drive, kept whole."""
        window = cls(drive.rate_hz, (drive,))
        window._hold = True
        return window

    def _add(self, piece: SimulatedDrive) -> None:
        with self._lock:
            self._pieces.append((self._next, piece))
            self._next += len(piece)

    def tap(self, pieces: Iterable[SimulatedDrive]) -> Iterator[SimulatedDrive]:
        """``pieces``, each added to the window before it is passed on."""
        for piece in pieces:
            self._add(piece)
            yield piece

    def gather(self, k: np.ndarray, names: Iterable[str]) -> dict[str, np.ndarray]:
        """The per-sample arrays ``names`` of :class:`~headingkit.simulation.SimulatedDrive` at the sample indices
        ``k`` (clipped to the samples held)."""
        with self._lock:
            if not self._hold:
                keep = int(k.min()) - round(self.KEEP_S * self.rate_hz) if k.size else 0
                while len(self._pieces) > 1 and self._pieces[0][0] + len(self._pieces[0][1]) <= keep:
                    self._pieces.popleft()
            pieces = list(self._pieces)
        first, last = pieces[0][0], pieces[-1][0] + len(pieces[-1][1]) - 1
        k = np.clip(k, first, last)
        out: dict[str, np.ndarray] = {}
        for name in names:
            for start, piece in pieces:
                values = getattr(piece, name)
                if name not in out:
                    out[name] = np.empty((k.size, *values.shape[1:]), dtype=values.dtype)
                inside = (k >= start) & (k < start + len(piece))
                out[name][inside] = values[k[inside] - start]
        return out

    def fixes(self, t_first: float, t_last: float) -> list[Any]:
        """The GNSS fixes (:class:`~headingkit.simulation.gnss.SimulatedGnss`, one per piece) with
        ``t_first ≤ t ≤ t_last`` (vehicle time, s)."""
        with self._lock:
            pieces = [piece for _, piece in self._pieces]
        return [
            p.gnss.between(t_first, t_last)
            for p in pieces
            if p.gnss is not None and len(p) and p.t[0] <= t_last and p.t[-1] >= t_first
        ]


@dataclass(frozen=True, slots=True)
class OpenedSource:
    """An open source, and for a simulation the drive behind it, its start time and (when its truth is recorded)
    the :class:`TruthWindow` of the pieces sent."""

    source: CanSource
    drive: DriveStream | None = None
    t0: float = 0.0
    truth: TruthWindow | None = None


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


def simulated_stream(
    sim: Simulation,
    config: VehicleConfig,
    *,
    t0: float,
    rate_hz: float = 200.0,
    errors_seed: int = SIMULATED_VEHICLE_ERRORS_SEED,
) -> DriveStream:
    """The simulated vehicle's drive for ``config``, made piece by piece as it is read: its mounting and location,
    the simulated vehicle's sensor errors (``errors_seed``, default
    :data:`~headingkit.vehicle.SIMULATED_VEHICLE_ERRORS_SEED`: the errors the shipped ``configs/simulated.cal.toml``
    was fitted for), WMM evaluated at the date ``t0`` (UNIX s), sampled at ``rate_hz``. ``run --simulate`` and
    ``simulate`` both make their drive here."""
    loc = config.location
    where: dict[str, Any] = {}
    if loc.lat_deg is not None and loc.lon_deg is not None:
        where["location"] = (loc.lat_deg, loc.lon_deg, loc.alt_m)
    return simulate_stream(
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


def simulated_drive(
    sim: Simulation,
    config: VehicleConfig,
    *,
    t0: float,
    rate_hz: float = 200.0,
    errors_seed: int = SIMULATED_VEHICLE_ERRORS_SEED,
) -> SimulatedDrive:
    """The whole drive of :func:`simulated_stream` at once."""
    return simulated_stream(sim, config, t0=t0, rate_hz=rate_hz, errors_seed=errors_seed).whole()


def open_mode(
    mode: Mode, config: VehicleConfig, *, realtime: bool = False, keep_frames: bool = False, keep_truth: bool = False
) -> OpenedSource:
    """Open the source of ``mode`` for the vehicle ``config`` (apply :func:`with_can_overrides` first).

    Args:
        mode: live bus, log replay or simulation.
        config: the validated vehicle config (its ``[can]`` decodes the frames).
        realtime: pace a replay or simulation at wall-clock speed (a simulation then starts now, not at the
            simulator's fixed epoch).
        keep_frames: keep every raw frame for recording ``/can/rx`` or a CAN log.
        keep_truth: keep a simulation's truth for recording (:attr:`OpenedSource.truth`).

    Raises:
        SourceError: a replay file that does not exist, or a bus that cannot be opened (with the fix).
    """
    from headingkit.canbus import open_replay, open_simulation, open_source

    if isinstance(mode, Simulation):
        # Vehicle time starts at a fixed date (or now, in real time): MCAP times are real dates and WMM is
        # evaluated at the date of the data, in the run and in any later replay of it.
        t0 = time.time() if realtime else simulation_epoch()
        drive = simulated_stream(mode, config, t0=t0)
        can_settings = config.can
        if drive.has_gnss and can_settings.gnss is None:  # the simulated receiver is always decoded
            can_settings = dataclasses.replace(can_settings, gnss=GnssMapping())
        truth = TruthWindow(drive.rate_hz) if keep_truth else None
        pieces = truth.tap(drive) if truth is not None else drive
        source = open_simulation(
            pieces, can_settings, realtime=realtime, t0=t0, keep_frames=keep_frames,
            name=f"simulation:{drive.scenario}", background_load=mode.background_load, background_seed=mode.seed,
            faults=drive.faults,
        )  # fmt: skip
        return OpenedSource(source, drive, t0, truth)
    if isinstance(mode, LogReplay):
        if not mode.path.is_file():
            raise SourceError(f"replay file {mode.path} not found")
        frames = mcap_frames(mode.path) if mode.path.suffix.lower() == ".mcap" else None
        return OpenedSource(
            open_replay(mode.path, config.can, realtime=realtime, frames=frames, keep_frames=keep_frames)
        )
    return OpenedSource(open_source(config.can, keep_frames=keep_frames))
