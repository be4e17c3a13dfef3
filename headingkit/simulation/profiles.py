"""Smooth, physically plausible motion profiles for a ground vehicle (pure numpy, vectorised).

A drive is planned as a timeline of manoeuvres — rest, speed changes, cruising with turns, braking to a stop — each
shaped by the C² quintic *smootherstep* ``S(x) = 6x⁵ − 15x⁴ + 10x³`` so speed, yaw, their rates and accelerations
are continuous. Road grade and bank are functions of the distance travelled (a stopped car stays on its slope);
suspension pitch follows longitudinal acceleration, suspension roll follows lateral acceleration; bumps add a damped
vertical oscillation with a pitch/roll jolt.

Units: s, m, m/s, rad. Sample times are ``t_k = k / rate_hz``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from headingkit.conventions import FloatArray

SMOOTHERSTEP_PEAK_SLOPE = 1.875
"""max S'(x) of the smootherstep: a change Δ over T seconds peaks at rate 1.875·Δ/T."""


def smootherstep(x: FloatArray) -> tuple[FloatArray, FloatArray]:
    """``S(x)`` and ``S'(x)`` of the quintic smootherstep for x in [0, 1] (clipped outside)."""
    x = np.clip(x, 0.0, 1.0)
    s = x * x * x * (x * (6.0 * x - 15.0) + 10.0)
    ds = 30.0 * x * x * (x - 1.0) ** 2
    return s, ds


@dataclass(slots=True)
class StepPlan:
    """Smooth steps ``value(t) = Σ amplitude_j · S((t − start_j) / duration_j)`` (rates follow analytically)."""

    start_s: list[float] = field(default_factory=list)
    duration_s: list[float] = field(default_factory=list)
    amplitude: list[float] = field(default_factory=list)

    def add(self, start_s: float, duration_s: float, amplitude: float) -> None:
        """Append a step of ``amplitude`` starting at ``start_s`` lasting ``duration_s`` (> 0)."""
        self.start_s.append(float(start_s))
        self.duration_s.append(max(float(duration_s), 1e-3))
        self.amplitude.append(float(amplitude))

    def evaluate(self, n: int, rate_hz: float, initial: float = 0.0) -> tuple[FloatArray, FloatArray]:
        """Value and rate (per second) at the ``n`` sample times ``k / rate_hz``, k = 0 … n−1."""
        return self.sampled(rate_hz, initial).at(np.arange(n))

    def sampled(self, rate_hz: float, initial: float = 0.0) -> SampledSteps:
        """The plan at sample rate ``rate_hz``, evaluable on any range of samples (see :class:`SampledSteps`)."""
        return SampledSteps(self, rate_hz, initial)


class SampledSteps:
    """A :class:`StepPlan` sampled at ``rate_hz``: its value and rate at any sample indices, one range at a time.

    Each step is ``amplitude · S(x)`` inside its window (the samples ``i0 … i1`` with ``x`` in [0, 1]) and its full
    amplitude after it. The full amplitudes reached before a sample are a running sum over the steps' end indices
    (in index order, ties in plan order), computed once; so a value depends on the sample alone, never on the range
    it is evaluated in: a drive evaluated chunk by chunk equals the drive evaluated at once, bit for bit.
    """

    def __init__(self, plan: StepPlan, rate_hz: float, initial: float = 0.0) -> None:
        self.rate_hz = float(rate_hz)
        self.initial = float(initial)
        self.t0 = np.array(plan.start_s)
        self.duration = np.array(plan.duration_s)
        self.amplitude = np.array(plan.amplitude)
        self.first = np.maximum(np.ceil(self.t0 * rate_hz), 0).astype(np.int64)  # first index inside a window
        self.last = np.floor((self.t0 + self.duration) * rate_hz).astype(np.int64)  # last index inside it
        reached: dict[int, float] = {}
        for index, amp in zip(np.maximum(self.last + 1, 0).tolist(), plan.amplitude, strict=True):
            reached[index] = reached.get(index, 0.0) + amp
        self.reached_at = np.array(sorted(reached), dtype=np.int64)
        self.reached = np.cumsum([reached[i] for i in self.reached_at.tolist()])

    def at(self, k: np.ndarray) -> tuple[FloatArray, FloatArray]:
        """Value and rate (per second) at the sorted sample indices ``k``."""
        value = np.zeros(k.shape[0])
        rate = np.zeros(k.shape[0])
        lo = np.searchsorted(k, self.first, side="left")
        hi = np.searchsorted(k, self.last, side="right")
        for j in np.flatnonzero(hi > lo).tolist():
            t0, dur, amp = self.t0[j], self.duration[j], self.amplitude[j]
            x = (k[lo[j] : hi[j]] / self.rate_hz - t0) / dur
            s, ds = smootherstep(x)
            value[lo[j] : hi[j]] += amp * s
            rate[lo[j] : hi[j]] += amp / dur * ds
        before = np.searchsorted(self.reached_at, k, side="right") - 1
        reached = np.where(before >= 0, self.reached[np.maximum(before, 0)] if self.reached.size else 0.0, 0.0)
        return self.initial + value + reached, rate


@dataclass(frozen=True, slots=True, kw_only=True)
class DrivePlan:
    """A planned drive: speed and yaw steps plus bump times (all in seconds)."""

    speed: StepPlan
    yaw: StepPlan
    bumps_s: tuple[float, ...]
    initial_yaw_rad: float


def plan_drive(
    duration_s: float,
    rng: np.random.Generator,
    *,
    loops: bool = False,
    initial_rest_s: float = 4.0,
    max_lateral_acc: float = 3.0,
    dynamics: float = 1.0,
    loop_speed_mps: tuple[float, float] = (4.0, 7.0),
    straight_after_turn_s: tuple[float, float] | None = None,
) -> DrivePlan:
    """Plan a drive of ``duration_s``: rest, accelerate, cruise with turns, change speed, brake, stop, repeat.

    Args:
        duration_s: length, s. The plan may run past it; evaluation clips.
        rng: random generator (the only randomness).
        loops: ``True`` for a calibration drive: mostly full 360°/720° circles at low speed in both directions.
        initial_rest_s: the vehicle stands still this long at the start (for gyro-bias learning), s.
        max_lateral_acc: upper bound of the lateral acceleration ``v·ψ'`` in turns, m/s².
        dynamics: factor on every planned acceleration (peak longitudinal 1.0–2.5 m/s², braking 1.5–3 m/s²,
            lateral 0.5–1 × ``max_lateral_acc``); < 1 gives gentler, longer manoeuvres with the same random draws.
        loop_speed_mps: ``(low, high)`` of the speeds a calibration drive (``loops``) is driven at, m/s.
        straight_after_turn_s: ``(low, high)``: after each turn drive straight for a uniform random time in this
            range, s (a GNSS course needs straight driving); None (default): the turn fills the cruise.
    """
    speed, yaw = StepPlan(), StepPlan()
    bumps: list[float] = []
    t, v = float(initial_rest_s), 0.0
    direction = 1.0
    while t < duration_s:
        if v < 0.1:  # start off
            target = rng.uniform(*loop_speed_mps) if loops else rng.uniform(6.0, 16.0)
            t = _speed_change(speed, t, v, target, dynamics * rng.uniform(1.0, 2.5))
            v = target
        cruise = rng.uniform(5.0, 15.0)
        turn_p = 0.9 if loops else 0.75
        if rng.uniform() < turn_p:
            if loops:
                angle = direction * 2.0 * np.pi * rng.choice([1.0, 1.0, 2.0])
                direction = -direction
            else:
                angle = rng.choice([-1.0, 1.0]) * np.radians(rng.uniform(20.0, 120.0))
            a_lat = dynamics * rng.uniform(0.5, 1.0) * max_lateral_acc
            turn_s = max(3.0, SMOOTHERSTEP_PEAK_SLOPE * v * abs(angle) / a_lat)
            yaw.add(t + 0.5, turn_s, angle)
            cruise = max(cruise, turn_s + 1.0)
            if straight_after_turn_s is not None:
                cruise = turn_s + 0.5 + rng.uniform(*straight_after_turn_s)
        bumps.extend(t + rng.uniform(0.0, cruise, size=rng.poisson(cruise / 15.0)))
        t += cruise
        if rng.uniform() < (0.15 if loops else 0.25):  # brake to a stop, wait
            t = _speed_change(speed, t, v, 0.0, dynamics * rng.uniform(1.5, 3.0))
            v = 0.0
            t += rng.uniform(2.0, 10.0)
        elif rng.uniform() < 0.5:
            low, high = loop_speed_mps
            target = rng.uniform(low, high + 1.0) if loops else rng.uniform(5.0, 20.0)
            t = _speed_change(speed, t, v, target, dynamics * rng.uniform(1.0, 2.5))
            v = target
    return DrivePlan(
        speed=speed, yaw=yaw, bumps_s=tuple(sorted(bumps)), initial_yaw_rad=float(rng.uniform(0.0, 2.0 * np.pi))
    )


def _speed_change(plan: StepPlan, t: float, v0: float, v1: float, peak_acc: float) -> float:
    """Add a smooth speed change v0 → v1 with peak |acceleration| ``peak_acc`` m/s²; returns its end time."""
    dur = max(SMOOTHERSTEP_PEAK_SLOPE * abs(v1 - v0) / peak_acc, 0.5)
    plan.add(t, dur, v1 - v0)
    return t + dur


@dataclass(frozen=True, slots=True, kw_only=True)
class Attitude:
    """Attitude and translational motion sampled at a range of sample times.

    Attributes:
        roll, pitch, yaw: ZYX Euler angles of ``q_nb`` (rad), yaw relative to geographic north, unwrapped.
        velocity_ned: vehicle velocity in NED, m/s, (N, 3).
        speed: ground speed, m/s, (N,).
        distance: distance travelled since the start of the drive, m, (N,).
    """

    roll: FloatArray
    pitch: FloatArray
    yaw: FloatArray
    velocity_ned: FloatArray
    speed: FloatArray
    distance: FloatArray


@dataclass(frozen=True, slots=True, kw_only=True)
class RoadShape:
    """Road and suspension parameters (angles in deg, lengths in m) of a drive."""

    grade_amp_deg: tuple[float, float] = (2.5, 1.0)
    grade_wavelength_m: tuple[float, float] = (450.0, 160.0)
    bank_amp_deg: float = 1.0
    bank_wavelength_m: float = 260.0
    pitch_per_acc_deg: float = 0.25  # squat/dive, deg per m/s² of longitudinal acceleration
    roll_per_acc_deg: float = 0.4  # body roll outward, deg per m/s² of lateral acceleration
    bump_height_m: tuple[float, float] = (0.01, 0.03)
    bump_pitch_deg: tuple[float, float] = (0.2, 0.6)
    bump_freq_hz: float = 1.5
    bump_damping: float = 0.3


class Motion(Protocol):
    """A vehicle's motion over a drive of ``n`` samples, evaluated one range of samples at a time.

    ``attitude(start, stop, distance)`` gives samples ``start … stop−1``; ``distance`` is the distance travelled at
    sample ``start`` (m; 0 at the start of the drive), the one quantity carried from range to range. A sample's
    values do not depend on the range it is evaluated in.
    """

    def attitude(self, start: int, stop: int, distance: float) -> Attitude: ...


class DriveMotion:
    """A :class:`DrivePlan` on a road (:class:`RoadShape`): Euler angles and NED velocity of ``n`` samples.

    The road's random phases and every bump's height and jolts are drawn from ``rng`` when it is made (in bump
    order, for the bumps the vehicle drives over at ≥ 1 m/s), so any range of samples can be evaluated afterwards.
    """

    def __init__(self, plan: DrivePlan, n: int, rate_hz: float, rng: np.random.Generator, road: RoadShape) -> None:
        self.rate_hz = float(rate_hz)
        self.road = road
        self.speed = plan.speed.sampled(rate_hz)
        self.yaw = plan.yaw.sampled(rate_hz, initial=plan.initial_yaw_rad)
        self.phases = rng.uniform(0.0, 2.0 * np.pi, size=3)
        self.omega = 2.0 * np.pi * road.bump_freq_hz
        self.decay = road.bump_damping * self.omega
        window = int(np.log(1e4) / self.decay * rate_hz)
        self.tau = np.arange(window) / rate_hz
        self.envelope = np.exp(-self.decay * self.tau)
        first = np.ceil(np.asarray(plan.bumps_s) * rate_hz).astype(np.int64)
        inside = first < n
        speed_at = np.zeros(first.shape[0])
        speed_at[inside] = np.maximum(self.speed.at(first[inside])[0], 0.0)
        keep = np.flatnonzero(inside & (speed_at >= 1.0))
        self.bump_t = np.asarray(plan.bumps_s)[keep]
        self.bump_first = first[keep]
        self.bump_stop = np.minimum(self.bump_first + window, n)
        jolts = [
            (-rng.uniform(*road.bump_height_m), np.radians(rng.uniform(*road.bump_pitch_deg)),
             np.radians(rng.uniform(-0.5, 0.5) * road.bump_pitch_deg[1]))
            for _ in range(keep.size)
        ]  # fmt: skip
        self.jolts = np.array(jolts).reshape(-1, 3)  # (heave amplitude, pitch, roll) per bump

    def attitude(self, start: int, stop: int, distance: float) -> Attitude:
        """Samples ``start … stop−1`` (see :class:`Motion`)."""
        road, rate_hz = self.road, self.rate_hz
        k = np.arange(start, stop)
        speed, acc_long = self.speed.at(k)
        speed = np.maximum(speed, 0.0)  # guards round-off only; the plan never asks for negative speed
        yaw, yaw_rate = self.yaw.at(k)
        steps = 0.5 * (speed[1:] + speed[:-1]) / rate_hz
        dist = np.cumsum(np.concatenate([[distance], steps]))

        grade = np.zeros(k.shape[0])
        for amp, lam, ph in zip(road.grade_amp_deg, road.grade_wavelength_m, self.phases[:2], strict=True):
            grade += np.radians(amp) * np.sin(2.0 * np.pi * dist / lam + ph)
        bank = np.radians(road.bank_amp_deg) * np.sin(2.0 * np.pi * dist / road.bank_wavelength_m + self.phases[2])

        pitch = grade + np.radians(road.pitch_per_acc_deg) * acc_long
        roll = bank - np.radians(road.roll_per_acc_deg) * speed * yaw_rate
        z_bump = self._bumps(start, stop, pitch, roll)
        cg = np.cos(grade)
        vel = np.stack([speed * cg * np.cos(yaw), speed * cg * np.sin(yaw), -speed * np.sin(grade)], axis=-1)
        if k.shape[0] > 1:
            vel[:, 2] += np.gradient(z_bump, 1.0 / rate_hz)
        return Attitude(roll=roll, pitch=pitch, yaw=yaw, velocity_ned=vel, speed=speed, distance=dist)

    def _bumps(self, start: int, stop: int, pitch: FloatArray, roll: FloatArray) -> FloatArray:
        """Heave of the bumps over samples ``start … stop−1`` (NED z, m); their jolts added to ``pitch``, ``roll``.

        A bump at ``t_b`` (first sample ``i0``): ``z(τ) = −A e^{−ζωτ}(1 − cos ωτ)`` (up is negative) and a pitch
        jolt ``B e^{−ζωτ} sin ωτ`` (roll likewise), ``τ`` the time since ``t_b``, until the envelope is 1e-4.
        """
        z_bump = np.zeros(stop - start)
        for j in np.flatnonzero((self.bump_first < stop) & (self.bump_stop > start)).tolist():
            i0 = int(self.bump_first[j])
            lo, hi = max(i0, start), min(int(self.bump_stop[j]), stop)
            tt = self.tau[lo - i0 : hi - i0] + (i0 / self.rate_hz - self.bump_t[j])
            e = self.envelope[lo - i0 : hi - i0]
            heave, jolt_pitch, jolt_roll = self.jolts[j]
            z_bump[lo - start : hi - start] += heave * e * (1.0 - np.cos(self.omega * tt))
            pitch[lo - start : hi - start] += jolt_pitch * e * np.sin(self.omega * tt)
            roll[lo - start : hi - start] += jolt_roll * e * np.sin(self.omega * tt)
        return z_bump


class TumbleMotion:
    """A sensor turned by hand through every orientation (for sphere calibration), standing at one place.

    Roll and yaw run through several full turns, pitch swings up to ±75°, all smooth (sums of sinusoids plus a
    ramp), so the field and gravity directions sweep the whole sphere in the body frame. Rates stay below ~1 rad/s.
    Its random turns and phases are drawn from ``rng`` when it is made.
    """

    def __init__(self, n: int, rate_hz: float, rng: np.random.Generator) -> None:
        self.rate_hz = float(rate_hz)
        self.duration = max(n / rate_hz, 1.0)
        self.turns_roll, self.turns_yaw = rng.uniform(2.0, 3.0), rng.uniform(1.5, 2.5)
        self.ph = rng.uniform(0.0, 2.0 * np.pi, size=4)
        self.yaw0 = rng.uniform(0.0, 2.0 * np.pi)

    def attitude(self, start: int, stop: int, distance: float = 0.0) -> Attitude:
        """Samples ``start … stop−1`` (see :class:`Motion`; it stands still: ``distance`` stays)."""
        t = np.arange(start, stop) / self.rate_hz
        n = t.shape[0]
        blend, _ = smootherstep(np.clip(t / 3.0, 0.0, 1.0))  # start at rest, blend the motion in over 3 s
        ph, tn = self.ph, t / self.duration
        roll = blend * (2.0 * np.pi * self.turns_roll * tn + 0.6 * np.sin(2.0 * np.pi * 3.0 * tn + ph[0]))
        yaw = self.yaw0 + blend * (2.0 * np.pi * self.turns_yaw * tn + 0.5 * np.sin(2.0 * np.pi * 2.0 * tn + ph[1]))
        pitch = (
            blend * np.radians(75.0) * np.sin(2.0 * np.pi * 2.5 * tn + ph[2]) * np.cos(2.0 * np.pi * 0.5 * tn + ph[3])
        )
        return Attitude(roll=roll, pitch=pitch, yaw=yaw, velocity_ned=np.zeros((n, 3)), speed=np.zeros(n),
                        distance=np.full(n, float(distance)))  # fmt: skip
