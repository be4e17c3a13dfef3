"""Named scenarios and :func:`simulate`, the one entry point of the simulator.

Scenarios (default duration in brackets):

* ``drive`` [120 s] — turns, hills, accelerations, bumps, stops; tilt ≤ ~5°.
* ``hard-iron-change`` [600 s] — a drive with turns; a persistent hard-iron step of 20 % of H (random direction,
  sensor axes) at ``min(180 s, 0.3 × duration)``, ramped in over 2 s.
* ``transient-disturbances`` [600 s] — a drive with several 10 s world-fixed disturbances of 0.5·H (horizontal,
  random direction): one every 300 s starting at 60 s (at least three, squeezed into shorter drives).
* ``disturbance`` [120 s] — a drive with one 20 s disturbance of 0.3·H at 0.5 × duration.
* ``tumble`` [120 s] — the sensor turned through every orientation at one place (sphere calibration data).
* ``ground-calibration`` [240 s] — a slow drive of full 360°/720° circles in both directions (ground calibration).
* ``mounting-error`` [300 s] — full circles both ways with straight stretches between them, the IMU mounted
  :data:`MOUNTING_ERROR_DEG` off in yaw from the mounting the caller gives (what the vehicle config says), and a
  GNSS receiver on the bus (5 Hz unless ``gnss_rate_hz`` says otherwise).
* ``fast-laps`` [240 s] — laps of full circles both ways at 11–16 m/s with up to ~1.2 g lateral acceleration:
  the accelerometer is no tilt reference in the turns.
* ``sensor-dropout`` [120 s] — a drive in which the IMU goes silent for 5 s and restarts (counters reset), and the
  magnetometer's frame freezes for 10 s (:mod:`headingkit.simulation.faults`).
* ``clock-steps`` [120 s] — a drive whose frame timestamps step forward by 5 s and back again (a host clock step).
* ``attached-magnet`` [240 s] — a drive during which a magnet sticks to the sensor for 60 s from 0.3 × duration:
  a sensor-fixed field of 0.6·H (random direction, sensor axes) on and off again, like BROAD's attached-magnet
  trials (:data:`ATTACHED_MAGNET`).
* ``magnetic-landmark`` [240 s] — a drive past two fixed magnetic sources beside the road (dipoles 3 m from the
  path at 0.35 and 0.7 × duration whose field is 1.0·H at 3 m): a disturbance that depends on where the vehicle
  is, like BROAD's stationary-magnet trials.

GNSS (``gnss_rate_hz``, 1–10 Hz): position, course and speed over ground with realistic noise
(:mod:`headingkit.simulation.gnss`), truth included.

Randomness is split into independent streams (plan, road, errors, noise, events) from one seed, so the same seed
gives the same sensor errors whatever the duration.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any

import numpy as np

from headingkit.conventions import FloatArray, rotation_z
from headingkit.errors import ConfigError
from headingkit.fusion.wmm import EarthField, earth_field
from headingkit.simulation.catalog import DEFAULT_DECIMAL_YEAR, DEFAULT_DURATION_S, DEFAULT_LOCATION, SCENARIOS
from headingkit.simulation.drive import SimulatedDrive
from headingkit.simulation.events import MagEvent
from headingkit.simulation.faults import scenario_faults
from headingkit.simulation.generator import DriveSpec, DriveStream, path_positions
from headingkit.simulation.gnss import check_gnss_rate
from headingkit.simulation.profiles import DriveMotion, Motion, RoadShape, TumbleMotion, plan_drive
from headingkit.simulation.sensors import SensorErrors

MOUNTING_ERROR_DEG = 3.0
"""Yaw of the true IMU mounting relative to the given one in the ``mounting-error`` scenario, deg."""
DEFAULT_GNSS_RATE_HZ: dict[str, float] = {"mounting-error": 5.0}
ATTACHED_MAGNET = (0.6, 60.0)
"""The ``attached-magnet`` scenario's magnet: its field as a fraction of H, and how long it stays, s."""
LANDMARKS = ((0.35, 0.7), 3.0, 1.0)
"""The ``magnetic-landmark`` scenario: when the vehicle passes each source (fractions of the duration), how far
from the path it stands (m), and its field at that distance (fraction of H)."""
"""Scenarios with a GNSS receiver on the bus by default, and its fix rate (Hz)."""


def vehicle_errors(errors_seed: int = 0) -> SensorErrors:
    """The sensor errors of simulated vehicle ``errors_seed`` (what ``simulate(..., errors_seed=...)`` uses)."""
    return SensorErrors.random(np.random.default_rng(np.random.SeedSequence([int(errors_seed), 0x5E45])))


def _horizontal(rng: np.random.Generator, magnitude: float) -> tuple[float, float, float]:
    a = rng.uniform(0.0, 2.0 * np.pi)
    return (magnitude * np.cos(a), magnitude * np.sin(a), 0.0)


def _events_for(scenario: str, duration_s: float, strength_ut: float, rng: np.random.Generator) -> list[MagEvent]:
    if scenario == "hard-iron-change":
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        t0 = min(180.0, 0.3 * duration_s)
        vec = tuple(0.2 * strength_ut * direction)
        return [MagEvent(kind="hard_iron_change", t_start_s=t0, vector_ut=vec, ramp_s=2.0, description="toolbox")]
    if scenario == "transient-disturbances":
        starts = list(np.arange(60.0, duration_s - 15.0, 300.0))
        if len(starts) < 3:
            starts = list(np.linspace(0.2, 0.8, 3) * duration_s)
        return [
            MagEvent(
                kind="disturbance",
                t_start_s=float(t0),
                duration_s=10.0,
                vector_ut=_horizontal(rng, 0.5 * strength_ut),
                description="passing truck",
            )
            for t0 in starts
        ]
    if scenario == "attached-magnet":
        direction = rng.normal(size=3)
        fraction, length_s = ATTACHED_MAGNET
        vec = tuple(fraction * strength_ut * direction / np.linalg.norm(direction))
        t0 = 0.3 * duration_s
        return [MagEvent(kind="attached_magnet", t_start_s=t0, duration_s=min(length_s, 0.6 * duration_s),
                         vector_ut=vec, description="magnet on the sensor")]  # fmt: skip
    if scenario == "disturbance":
        return [
            MagEvent(
                kind="disturbance",
                t_start_s=0.5 * duration_s,
                duration_s=20.0,
                vector_ut=_horizontal(rng, 0.3 * strength_ut),
                description="bridge",
            )
        ]
    return []


def _landmarks(motion: Motion, n: int, rate_hz: float, strength_ut: float, rng: np.random.Generator) -> list[MagEvent]:
    """The ``magnetic-landmark`` sources: beside the path (left or right at random) where the vehicle is at the
    times :data:`LANDMARKS` gives, dipole axes horizontal in a random direction. Where the vehicle will be is found
    by running its motion ahead (:func:`~headingkit.simulation.generator.path_positions`)."""
    fractions, distance_m, fraction_h = LANDMARKS
    samples = [min(n - 1, round(f * (n - 1))) for f in fractions]
    where_at = path_positions(motion, n, rate_hz, samples)
    out = []
    for f, (position, velocity) in zip(fractions, where_at, strict=True):
        v = velocity[:2]
        along = v / np.linalg.norm(v) if np.linalg.norm(v) > 0.1 else np.array([1.0, 0.0])
        side = np.array([-along[1], along[0]]) * rng.choice([-1.0, 1.0])
        where = (float(position[0] + distance_m * side[0]), float(position[1] + distance_m * side[1]),
                 float(position[2]))  # fmt: skip
        out.append(MagEvent(kind="landmark", t_start_s=f * (n - 1) / rate_hz, vector_ut=_horizontal(rng, fraction_h
                            * strength_ut), position_m=where, reference_distance_m=distance_m,
                            description="steel beside the road"))  # fmt: skip
    return out


def _motion(scenario: str, n: int, rate_hz: float, duration_s: float, streams: list[Any], dynamics: float) -> Motion:
    if scenario == "tumble":
        return TumbleMotion(n, rate_hz, np.random.default_rng(streams[0]))
    rng = np.random.default_rng(streams[0])
    if scenario == "mounting-error":
        plan = plan_drive(duration_s, rng, loops=True, dynamics=dynamics, loop_speed_mps=(5.0, 9.0),
                          straight_after_turn_s=(6.0, 14.0))  # fmt: skip
    elif scenario == "fast-laps":
        plan = plan_drive(duration_s, rng, loops=True, dynamics=dynamics, loop_speed_mps=(11.0, 15.0),
                          max_lateral_acc=11.5)  # fmt: skip
    else:
        plan = plan_drive(duration_s, rng, loops=scenario == "ground-calibration", dynamics=dynamics)
    return DriveMotion(plan, n, rate_hz, np.random.default_rng(streams[1]), RoadShape())


def simulate(
    scenario: str = "drive",
    *,
    duration_s: float | None = None,
    rate_hz: float = 200.0,
    seed: int = 0,
    errors: SensorErrors | None = None,
    errors_seed: int | None = None,
    location: tuple[float, float, float] = DEFAULT_LOCATION,
    decimal_year: float = DEFAULT_DECIMAL_YEAR,
    mounting: FloatArray | None = None,
    events: Sequence[MagEvent] | None = None,
    dynamics: float = 1.0,
    gnss_rate_hz: float | None = None,
) -> SimulatedDrive:
    """Simulate a scenario and return samples with full truth: the whole drive of :func:`simulate_stream` (the
    same arguments), held at once (≈ 300 bytes a sample: 200 MB for an hour at 200 Hz)."""
    return simulate_stream(
        scenario, duration_s=duration_s, rate_hz=rate_hz, seed=seed, errors=errors, errors_seed=errors_seed,
        location=location, decimal_year=decimal_year, mounting=mounting, events=events, dynamics=dynamics,
        gnss_rate_hz=gnss_rate_hz,
    ).whole()  # fmt: skip


def simulate_stream(
    scenario: str = "drive",
    *,
    duration_s: float | None = None,
    rate_hz: float = 200.0,
    seed: int = 0,
    errors: SensorErrors | None = None,
    errors_seed: int | None = None,
    location: tuple[float, float, float] = DEFAULT_LOCATION,
    decimal_year: float = DEFAULT_DECIMAL_YEAR,
    mounting: FloatArray | None = None,
    events: Sequence[MagEvent] | None = None,
    dynamics: float = 1.0,
    gnss_rate_hz: float | None = None,
) -> DriveStream:
    """Simulate a scenario as a :class:`~headingkit.simulation.generator.DriveStream`: samples with full truth,
    made range by range as they are read (memory bounded whatever the duration; equal to :func:`simulate`).

    Args:
        scenario: one of :data:`SCENARIOS`.
        duration_s: vehicle time, s (default per scenario, see module docstring; ``drive``: 120 s).
        rate_hz: sample rate of all three sensors, Hz (1 – 2000).
        seed: seed of every random choice (trajectory, sensor errors, noise, event directions).
        errors: true sensor errors; default :meth:`SensorErrors.random` from ``errors_seed``.
        errors_seed: seed of the sensor errors alone (a fixed simulated *vehicle* whose shipped calibration stays
            valid whatever the drive ``seed``); default: derived from ``seed``.
        location: (lat_deg, lon_deg, alt_m) for the WMM2025 earth field.
        decimal_year: WMM epoch (fixed for determinism).
        mounting: R_bs, 3×3 rotation sensor → body (default identity: sensor axes = body FRD). In the
            ``mounting-error`` scenario the true mounting is this one turned by :data:`MOUNTING_ERROR_DEG` in yaw.
        events: magnetic events replacing the scenario's own.
        dynamics: factor on the drive's planned accelerations (0.2 – 2; 1 = default city/country driving with
            peaks of 2.5 m/s² longitudinal, 3 m/s² braking and lateral; 0.5 = gentle driving).
        gnss_rate_hz: GNSS fix rate, 1–10 Hz; 0 = no receiver; None (default) = the scenario's default
            (:data:`DEFAULT_GNSS_RATE_HZ`, otherwise none).

    Raises:
        ConfigError: unknown scenario, bad duration/rate/mounting.
    """
    if scenario not in DEFAULT_DURATION_S:
        raise ConfigError(f"unknown scenario {scenario!r}; choose one of: {', '.join(SCENARIOS)}")
    duration = DEFAULT_DURATION_S[scenario] if duration_s is None else float(duration_s)
    if not (np.isfinite(duration) and 0.0 < duration <= 86_400.0):
        raise ConfigError(f"duration_s (={duration_s}) must be in (0, 86400] s")
    if not (np.isfinite(rate_hz) and 1.0 <= rate_hz <= 2000.0):
        raise ConfigError(f"rate_hz (={rate_hz}) must be in [1, 2000] Hz")
    if not (np.isfinite(dynamics) and 0.2 <= dynamics <= 2.0):
        raise ConfigError(f"dynamics (={dynamics}) must be in [0.2, 2]")
    r_bs = np.eye(3) if mounting is None else np.asarray(mounting, dtype=float)
    if r_bs.shape != (3, 3) or not np.allclose(r_bs @ r_bs.T, np.eye(3), atol=1e-6) or np.linalg.det(r_bs) < 0:
        raise ConfigError("mounting must be a 3×3 proper rotation matrix (sensor → body)")
    if scenario == "mounting-error":
        r_bs = rotation_z(np.radians(MOUNTING_ERROR_DEG)) @ r_bs
    gnss_hz = DEFAULT_GNSS_RATE_HZ.get(scenario, 0.0) if gnss_rate_hz is None else float(gnss_rate_hz)
    if gnss_hz:
        check_gnss_rate(gnss_hz)

    streams = np.random.SeedSequence(int(seed)).spawn(7)  # plan, road, errors, noise, events, bias walk, GNSS
    field: EarthField = earth_field(*location, when=decimal_year)
    if errors is None:
        errors = (
            vehicle_errors(errors_seed)
            if errors_seed is not None
            else SensorErrors.random(np.random.default_rng(streams[2]))
        )
    n = round(duration * rate_hz) + 1
    motion = _motion(scenario, n, rate_hz, duration, streams, dynamics)
    ev = (
        tuple(events)
        if events is not None
        else tuple(_events_for(scenario, duration, field.field_strength_ut, np.random.default_rng(streams[4])))
    )
    if events is None and scenario == "magnetic-landmark":
        ev = tuple(_landmarks(motion, n, rate_hz, field.field_strength_ut, np.random.default_rng(streams[4])))
    spec = DriveSpec(
        scenario=scenario, seed=int(seed), rate_hz=float(rate_hz), n=n, motion=motion, errors=errors, field=field,
        events=tuple(sorted(ev, key=lambda e: e.t_start_s)), mounting=r_bs, location=location, gnss_rate_hz=gnss_hz,
        faults=scenario_faults(scenario, duration), noise_seed=streams[3], bias_seed=streams[5],
        gnss_seed=streams[6],
    )  # fmt: skip
    return DriveStream(spec)
