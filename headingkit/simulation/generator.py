"""A simulated drive made range by range: memory bounded by the range, not by the drive's length.

A drive is decided before its first sample (:class:`DriveSpec`: the plan of manoeuvres, the road, the sensor errors,
the events, the field: small whatever the duration) and then made in consecutive ranges of samples
(:class:`DriveGenerator`), carrying from one range to the next only what a drive accumulates: the distance
travelled, the gyro bias's random walk, the GNSS receiver's track and error, the positions in the random streams.
Each sample is computed from the same numbers in the same order whatever range it falls in, so a drive made in
ranges of any size equals the drive made at once (:func:`headingkit.simulation.simulate`), bit for bit.

Each range is evaluated with one sample more on either side (inside the drive): the body rate of a sample is the
rotation from the sample before it, the acceleration a central difference of the velocity (whose vertical part is
itself a central difference of a bump's heave: the motion is evaluated with two samples more).
"""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import numpy as np

from headingkit.conventions import FloatArray, quat_normalize, wrap_360, wrap_pi
from headingkit.fusion.wmm import EarthField
from headingkit.simulation.drive import SimulatedDrive
from headingkit.simulation.events import MagEvent, apply_events
from headingkit.simulation.faults import SensorFaults
from headingkit.simulation.gnss import GnssReceiver
from headingkit.simulation.kinematics import inertial_truth, rotate_inverse, transform_rows
from headingkit.simulation.profiles import Attitude, Motion
from headingkit.simulation.sensors import (
    GyroBiasWalk,
    SensorErrors,
    SensorNoise,
    measure_acc,
    measure_gyro,
    measure_mag,
)

__all__ = ["CHUNK_SAMPLES", "DriveGenerator", "DriveSpec", "DriveStream", "path_positions"]

CHUNK_SAMPLES = 4096
"""Samples per range of a :class:`DriveStream` by default (≈ 20 s at 200 Hz, ≈ 1.3 MB of samples and truth)."""


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class DriveSpec:
    """Everything about a drive that is decided before its first sample.

    Attributes:
        scenario, seed: what it is and its seed. rate_hz: sample rate, Hz. n: number of samples.
        motion: the vehicle's :class:`~headingkit.simulation.profiles.Motion` (plan, road, bumps drawn).
        errors: the true sensor errors. field: the WMM earth field. events: magnetic events, time-ordered.
        mounting: R_bs, 3×3 sensor → body rotation. location: (lat_deg, lon_deg, alt_m) of the start.
        gnss_rate_hz: the receiver's fix rate, Hz (0: none). faults: the bus faults, or None.
        noise_seed, bias_seed, gnss_seed: the random streams of the sensor noise, the gyro bias walk and the
            receiver.
    """

    scenario: str
    seed: int
    rate_hz: float
    n: int
    motion: Motion
    errors: SensorErrors
    field: EarthField
    events: tuple[MagEvent, ...]
    mounting: FloatArray
    location: tuple[float, float, float]
    gnss_rate_hz: float
    faults: SensorFaults | None
    noise_seed: np.random.SeedSequence
    bias_seed: np.random.SeedSequence
    gnss_seed: np.random.SeedSequence

    @property
    def duration_s(self) -> float:
        """Vehicle time from the first sample to the last, s."""
        return (self.n - 1) / self.rate_hz


def _integrate_positions(carried: FloatArray, velocity: FloatArray, has_before: int, rate_hz: float) -> FloatArray:
    """Positions (N, 3) m of the samples of ``velocity`` (trapezoidal, in sample order): with ``has_before`` = 1 the
    first row is the sample before the range, whose position is ``carried``; with 0 the range starts the drive at 0.
    Sequential sums (``np.cumsum``), so ranges of any size give the same numbers as the drive at once."""
    steps = 0.5 * (velocity[1:] + velocity[:-1]) / rate_hz
    first = carried if has_before else np.zeros(3)
    return np.cumsum(np.vstack([first[None, :], steps]), axis=0)


def path_positions(motion: Motion, n: int, rate_hz: float, samples: list[int]) -> list[tuple[FloatArray, FloatArray]]:
    """Where the vehicle is and how fast it moves (NED position m, velocity m/s) at each of ``samples`` (sample
    indices, increasing), running its ``motion`` ahead in ranges (what a scenario that places things along the
    path needs before the first sample is made)."""
    out: list[tuple[FloatArray, FloatArray]] = []
    position, distance, lo = np.zeros(3), 0.0, 0
    todo = sorted(samples)
    while todo and lo < n:
        hi = min(lo + CHUNK_SAMPLES, n)
        att = motion.attitude(lo, hi, distance)
        pos = _integrate_positions(position, att.velocity_ned, 1 if lo else 0, rate_hz)
        while todo and todo[0] < hi:
            k = todo.pop(0) - lo
            out.append((pos[k].copy(), att.velocity_ned[k].copy()))
        position, distance, lo = pos[-1], float(att.distance[-1]), hi - 1
        if hi == n:
            break
    return out


class DriveGenerator:
    """Makes a :class:`DriveSpec`'s samples in consecutive ranges (:meth:`next`), from its first sample on."""

    def __init__(self, spec: DriveSpec) -> None:
        self.spec = spec
        self.noise = SensorNoise(np.random.default_rng(spec.noise_seed), spec.n)
        self.bias = GyroBiasWalk(spec.errors, spec.rate_hz, np.random.default_rng(spec.bias_seed))
        self.receiver = None
        if spec.gnss_rate_hz:
            self.receiver = GnssReceiver(spec.n, spec.rate_hz, location=spec.location, rate_hz=spec.gnss_rate_hz,
                                         rng=np.random.default_rng(spec.gnss_seed))  # fmt: skip
        self.start = 0  # the next sample to make
        self.distance = 0.0  # distance travelled at sample start − 2 (at sample 0 for the first range), m
        self.position = np.zeros(3)  # NED position at sample start − 1 (landmarks need it), m from the start
        self.track = any(e.kind == "landmark" for e in spec.events)

    @property
    def done(self) -> bool:
        """Whether every sample has been made."""
        return self.start >= self.spec.n

    def next(self, count: int) -> SimulatedDrive:
        """The next ``count`` samples (fewer at the end of the drive) with their truth; times are vehicle time."""
        s = self.spec
        start, stop = self.start, min(self.start + max(int(count), 1), s.n)
        first, end = max(start - 1, 0), min(stop + 1, s.n)  # the range with a sample more on either side
        lo = max(start - 2, 0)  # two more: the velocity there has a derivative in it (the heave of a bump)
        wide = s.motion.attitude(lo, min(stop + 2, s.n), self.distance)
        self.distance = float(wide.distance[max(stop - 2, 0) - lo])
        self.start = stop
        att = Attitude(**{name: getattr(wide, name)[first - lo : end - lo] for name in Attitude.__slots__})
        truth, r_nb = inertial_truth(att.roll, att.pitch, att.yaw, att.velocity_ned, s.rate_hz,
                                     differentiate=s.n > 2)  # fmt: skip
        inner = slice(start - first, stop - first)
        m = stop - start
        t = np.arange(start, stop) / s.rate_hz
        position = None
        if self.track:
            position = _integrate_positions(self.position, att.velocity_ned, start - first, s.rate_hz)[inner]
            self.position = position[-1].copy()
        disturbance_ned, hard_iron, disturbed = apply_events(s.events, t, s.errors.hard_iron, position)
        r_nb = r_nb[inner]
        field_body = rotate_inverse(r_nb, np.broadcast_to(s.field.ned_ut(), (m, 3)))
        disturbance_body = rotate_inverse(r_nb, disturbance_ned)
        omega, force = truth.omega_body[inner], truth.specific_force_body[inner]
        to_sensor = s.mounting.T
        bias = self.bias.next(m)
        speed = att.speed[inner]
        gyr = measure_gyro(transform_rows(to_sensor, omega), bias, s.errors, self.noise.gyro)
        acc = measure_acc(transform_rows(to_sensor, force), speed, s.errors, self.noise.acc)
        field_sensor = transform_rows(to_sensor, field_body + disturbance_body)
        mag = measure_mag(field_sensor, hard_iron, s.errors, self.noise.mag)
        gnss = None
        if self.receiver is not None:
            gnss = self.receiver.fixes(start, stop, att.velocity_ned[: stop - first], att.yaw[: stop - first])
        # The Euler angles are the generating ones (|pitch| < 90° in every scenario), no need to convert back.
        true_heading = wrap_360(np.degrees(att.yaw[inner]))
        return SimulatedDrive(
            t=t,
            gyr=gyr,
            acc=acc,
            mag=mag,
            quat_nb=quat_normalize(truth.quat_nb[inner]),
            heading_deg=wrap_360(true_heading - s.field.declination_deg),
            true_heading_deg=true_heading,
            roll_deg=np.degrees(wrap_pi(att.roll[inner])),
            pitch_deg=np.degrees(att.pitch[inner]),
            gyro_bias=bias,
            speed_mps=speed,
            mag_disturbed=disturbed,
            hard_iron=hard_iron,
            omega_body=omega,
            specific_force_body=force,
            field_body=field_body,
            disturbance_body=disturbance_body,
            errors=s.errors,
            field=s.field,
            events=s.events,
            mounting=s.mounting,
            scenario=s.scenario,
            seed=s.seed,
            rate_hz=s.rate_hz,
            gnss=gnss,
            faults=s.faults,
        )


class DriveStream:
    """A simulated drive as consecutive ranges of samples (:meth:`chunks`), never held whole.

    Made by :func:`headingkit.simulation.simulate_stream`; iterating it gives ranges of :data:`CHUNK_SAMPLES`
    samples, each a :class:`~headingkit.simulation.SimulatedDrive` of vehicle times ``t`` (its ``gnss``: the fixes
    inside it). Every iteration starts again from the first sample and gives the same samples.
    """

    def __init__(self, spec: DriveSpec) -> None:
        self.spec = spec

    def __len__(self) -> int:
        return self.spec.n

    def __iter__(self) -> Iterator[SimulatedDrive]:
        return self.chunks()

    def chunks(self, samples: int = CHUNK_SAMPLES) -> Iterator[SimulatedDrive]:
        """The drive in consecutive ranges of ``samples`` samples (the last one shorter)."""
        generator = DriveGenerator(self.spec)
        while not generator.done:
            yield generator.next(samples)

    def whole(self) -> SimulatedDrive:
        """The whole drive at once (what :func:`headingkit.simulation.simulate` returns)."""
        return DriveGenerator(self.spec).next(self.spec.n)

    @property
    def duration_s(self) -> float:
        """Vehicle time covered, s."""
        return self.spec.duration_s

    @property
    def rate_hz(self) -> float:
        """Sample rate, Hz."""
        return self.spec.rate_hz

    @property
    def scenario(self) -> str:
        """The scenario's name."""
        return self.spec.scenario

    @property
    def faults(self) -> SensorFaults | None:
        """The bus faults of the scenario, or None."""
        return self.spec.faults

    @property
    def has_gnss(self) -> bool:
        """Whether a GNSS receiver is on the bus."""
        return bool(self.spec.gnss_rate_hz)
