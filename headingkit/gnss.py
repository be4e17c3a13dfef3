"""GNSS course and position as arrays, and when a course over ground is a heading reference.

A ground vehicle that drives forward without slipping moves where it points: its course over ground (the
direction of the GNSS velocity, clockwise from *true* north) is its true heading. That holds only

* at speed — the receiver's course comes from its velocity, whose noise ``σ_v`` (m/s per horizontal axis) turns
  into a course noise ``σ_ψ ≈ σ_v / v`` (rad) that grows without bound as the vehicle slows;
* while driving straight — in a turn the body slips sideways a little (sideslip) and the receiver's velocity
  filter lags the turn;
* on a steady course — a course that jumps between fixes is a manoeuvre, a reversal or a receiver glitch.

:func:`course_references` applies those three tests and gives each fix its 1σ (``σ_ψ`` plus a floor for
sideslip, antenna lever arm and latency). Every stage that uses GNSS course takes the same arrays: the
online recalibration's gates, the offline recalibration's yaw fit, and the EKF's course measurement.

Pure numerics: no bus, no files. Frames: course clockwise from true north in [0, 2π) rad; speed ≥ 0 m/s;
positions WGS 84 degrees.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import ArrayLike

from headingkit.conventions import FloatArray, wrap_pi
from headingkit.errors import InputError
from headingkit.ranges import check_range

__all__ = ["GnssCourse", "GnssFixes", "GnssSettings", "HeadingOffset", "course_references", "heading_offset"]


@dataclass(frozen=True, slots=True, kw_only=True)
class GnssSettings:
    """When a GNSS course over ground counts as a heading reference (the vehicle config's ``[gnss]``).

    Attributes:
        min_speed_mps: slowest speed over ground at which the course is used, m/s (default 3.0; at 3 m/s a
            receiver with 0.1 m/s velocity noise gives 1.9° of course noise).
        max_yaw_rate_dps: largest body yaw rate (gyro z, bias removed) at which the course is used, deg/s
            (default 3.0: straight driving; in turns the body slips and the receiver's course lags).
        max_course_rate_dps: largest course change between consecutive fixes, deg/s (default 5.0: a steady
            course; reversals and glitches jump).
        velocity_sigma_mps: the receiver's horizontal velocity noise, 1σ per axis, m/s (default 0.1, a typical
            automotive receiver; survey receivers reach 0.02).
        sigma_floor_deg: the smallest course σ ever assumed, deg (default 0.3: sideslip on straight roads, antenna
            lever arm, latency).
        max_sigma_deg: courses with a larger σ are not used, deg (default 2.0).
    """

    min_speed_mps: float = 3.0
    max_yaw_rate_dps: float = 3.0
    max_course_rate_dps: float = 5.0
    velocity_sigma_mps: float = 0.1
    sigma_floor_deg: float = 0.3
    max_sigma_deg: float = 2.0

    def __post_init__(self) -> None:
        check_range("gnss", "min_speed_mps", self.min_speed_mps, 0.1, 100.0)
        check_range("gnss", "max_yaw_rate_dps", self.max_yaw_rate_dps, 0.0, 360.0)
        check_range("gnss", "max_course_rate_dps", self.max_course_rate_dps, 0.0, 360.0)
        check_range("gnss", "velocity_sigma_mps", self.velocity_sigma_mps, 0.0, 10.0)
        check_range("gnss", "sigma_floor_deg", self.sigma_floor_deg, 0.0, 45.0)
        check_range("gnss", "max_sigma_deg", self.max_sigma_deg, 0.01, 180.0)


def _column(values: ArrayLike, n: int, name: str) -> FloatArray:
    arr = np.asarray(values, dtype=float).reshape(-1)
    if arr.shape != (n,):
        raise InputError(f"GNSS {name} must have shape ({n},), got {arr.shape}")
    return arr


@dataclass(frozen=True, slots=True)
class GnssFixes:
    """N GNSS fixes as received (one per course/speed message, the newest position attached).

    Attributes:
        t: (N,) fix times, s, non-decreasing (the same clock as the IMU samples).
        course_rad: (N,) course over ground, rad clockwise from true north, [0, 2π); NaN when not available.
        speed_mps: (N,) speed over ground, m/s; NaN when not available.
        latitude_deg, longitude_deg: (N,) the newest position at the fix, WGS 84 deg; NaN when none is fresh.
        magnetic: (N,) bool, the receiver gave the course from *magnetic* north (NMEA 2000 can say so);
            :meth:`to_true` converts those.
    """

    t: FloatArray
    course_rad: FloatArray
    speed_mps: FloatArray
    latitude_deg: FloatArray = field(default_factory=lambda: np.zeros(0))
    longitude_deg: FloatArray = field(default_factory=lambda: np.zeros(0))
    magnetic: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=bool))

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=float).reshape(-1)
        n = t.shape[0]
        object.__setattr__(self, "t", t)
        object.__setattr__(self, "course_rad", _column(self.course_rad, n, "course_rad"))
        object.__setattr__(self, "speed_mps", _column(self.speed_mps, n, "speed_mps"))
        for name in ("latitude_deg", "longitude_deg"):
            value = getattr(self, name)
            filled = np.full(n, np.nan) if np.size(value) == 0 and n else value
            object.__setattr__(self, name, _column(filled, n, name))
        flags = np.zeros(n, dtype=bool) if np.size(self.magnetic) == 0 else np.asarray(self.magnetic, dtype=bool)
        if flags.shape != (n,):
            raise InputError(f"GNSS magnetic must have shape ({n},), got {flags.shape}")
        object.__setattr__(self, "magnetic", flags)

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def empty(cls) -> GnssFixes:
        """No fixes."""
        return cls(np.zeros(0), np.zeros(0), np.zeros(0))

    @classmethod
    def concatenate(cls, parts: Sequence[GnssFixes]) -> GnssFixes:
        """Consecutive pieces joined."""
        if not parts:
            return cls.empty()
        return cls(*(np.concatenate([getattr(p, n) for p in parts]) for n in _FIELDS))

    def select(self, mask: ArrayLike) -> GnssFixes:
        """The fixes where ``mask`` (bool (N,) or indices) selects."""
        return GnssFixes(*(getattr(self, n)[mask] for n in _FIELDS))

    def between(self, t_start: float, t_end: float) -> GnssFixes:
        """The fixes with ``t_start < t ≤ t_end`` (s)."""
        return self.select((self.t > t_start) & (self.t <= t_end))

    @property
    def has_position(self) -> bool:
        """True when at least one fix carries a position."""
        return bool(np.isfinite(self.latitude_deg).any())

    def to_true(self, declination_rad: float) -> GnssFixes:
        """The fixes with every magnetic course turned into a true one (``+ declination``, east-positive)."""
        if not self.magnetic.any():
            return self
        course = np.where(self.magnetic, (self.course_rad + declination_rad) % (2.0 * math.pi), self.course_rad)
        return GnssFixes(self.t, course, self.speed_mps, self.latitude_deg, self.longitude_deg)


_FIELDS = ("t", "course_rad", "speed_mps", "latitude_deg", "longitude_deg", "magnetic")


@dataclass(frozen=True, slots=True)
class GnssCourse:
    """GNSS course as a heading reference: what the recalibration gates, the offline yaw fit and the EKF consume.

    Attributes:
        t: (N,) fix times, s.
        course_rad: (N,) course over ground, rad clockwise from true north, [0, 2π) (NaN: not available).
        speed_mps: (N,) speed over ground, m/s.
        sigma_rad: (N,) 1σ of the course as a measurement of the true heading, rad (inf where unusable).
        valid: (N,) the course passed every test of :func:`course_references` (speed, yaw rate, steadiness, σ).
    """

    t: FloatArray
    course_rad: FloatArray
    speed_mps: FloatArray
    sigma_rad: FloatArray
    valid: np.ndarray

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @classmethod
    def empty(cls) -> GnssCourse:
        """No fixes."""
        z = np.zeros(0)
        return cls(z, z.copy(), z.copy(), z.copy(), np.zeros(0, dtype=bool))

    @classmethod
    def concatenate(cls, parts: Sequence[GnssCourse]) -> GnssCourse:
        """Consecutive pieces joined."""
        if not parts:
            return cls.empty()
        names = ("t", "course_rad", "speed_mps", "sigma_rad", "valid")
        return cls(*(np.concatenate([getattr(p, n) for p in parts]) for n in names))

    def select(self, mask: ArrayLike) -> GnssCourse:
        """The fixes where ``mask`` (bool (N,) or indices) selects."""
        m = np.asarray(mask)
        return GnssCourse(self.t[m], self.course_rad[m], self.speed_mps[m], self.sigma_rad[m], self.valid[m])

    def usable(self) -> GnssCourse:
        """Only the valid fixes."""
        v = self.valid
        return GnssCourse(self.t[v], self.course_rad[v], self.speed_mps[v], self.sigma_rad[v], v[v])


def course_sigma_rad(speed_mps: ArrayLike, settings: GnssSettings) -> FloatArray:
    """1σ of a course over ground as a heading measurement, rad: ``√((σ_v / v)² + floor²)`` (inf at v ≤ 0)."""
    v = np.asarray(speed_mps, dtype=float)
    with np.errstate(divide="ignore", invalid="ignore"):
        noise = np.where(v > 0.0, settings.velocity_sigma_mps / np.where(v > 0.0, v, 1.0), np.inf)
    return np.sqrt(noise**2 + math.radians(settings.sigma_floor_deg) ** 2)


def course_references(
    fixes: GnssFixes,
    yaw_rate_rad_s: ArrayLike,
    settings: GnssSettings | None = None,
    *,
    previous: tuple[float, float] | None = None,
) -> GnssCourse:
    """Each fix's σ and whether its course is a heading reference (see the module docstring).

    Args:
        fixes: the GNSS fixes, time-ordered.
        yaw_rate_rad_s: (N,) body yaw rate at each fix (gyro z in body FRD, bias removed where known), rad/s;
            NaN where unknown (then only speed and steadiness decide).
        settings: :class:`GnssSettings` (defaults if None).
        previous: ``(t, course_rad)`` of the fix before ``fixes[0]`` (continuing a stream block by block), or
            None; the first fix without a predecessor is judged without the steadiness test.
    """
    s = settings or GnssSettings()
    n = len(fixes)
    yaw = _column(yaw_rate_rad_s, n, "yaw_rate_rad_s")
    course, speed = fixes.course_rad, fixes.speed_mps
    sigma = course_sigma_rad(speed, s)
    t_prev = np.concatenate([[np.nan if previous is None else previous[0]], fixes.t[:-1]]) if n else fixes.t
    c_prev = np.concatenate([[np.nan if previous is None else previous[1]], course[:-1]]) if n else course
    dt = fixes.t - t_prev
    with np.errstate(invalid="ignore", divide="ignore"):
        course_rate = np.abs(wrap_pi(course - c_prev)) / np.where(dt > 0.0, dt, np.nan)
    steady = ~(course_rate > math.radians(s.max_course_rate_dps))  # NaN (no predecessor) passes
    straight = ~(np.abs(yaw) > math.radians(s.max_yaw_rate_dps))  # NaN (unknown) passes
    valid = (
        np.isfinite(course)
        & np.isfinite(speed)
        & (speed >= s.min_speed_mps)
        & straight
        & steady
        & (sigma <= math.radians(s.max_sigma_deg))
    )
    return GnssCourse(fixes.t, course, speed, np.where(valid, sigma, np.inf), valid)


@dataclass(frozen=True, slots=True)
class HeadingOffset:
    """A constant heading offset estimated from GNSS course: ``course − heading``, robustly.

    Attributes:
        offset_rad: the offset (median of the wrapped differences), rad, in (−π, π].
        sigma_rad: its standard error, rad (from the spread of the per-stretch means; see :func:`heading_offset`).
        rms_rad: RMS of the differences about the offset, rad (what is left per fix).
        n: differences used. stretches: independent straight stretches they came from.
    """

    offset_rad: float
    sigma_rad: float
    rms_rad: float
    n: int
    stretches: int


STRETCH_GAP_S = 2.0
"""Consecutive references more than this apart belong to different straight stretches, s."""


def heading_offset(t: ArrayLike, difference_rad: ArrayLike) -> HeadingOffset:
    """Robust constant offset of ``course − heading`` differences (rad) at times ``t`` (s).

    The differences of one straight stretch share their errors (the same heading, the same calibration error, a
    slowly wandering receiver error), so they are not independent: the standard error comes from the spread of
    the per-stretch medians over the stretches (references more than :data:`STRETCH_GAP_S` apart start a new
    one), ``1.2533 · 1.4826 · MAD / √stretches``; with fewer than 3 stretches from the per-fix spread with one
    independent value per 10 fixes. Outliers (a reversal, a glitch) do not move the median.
    """
    tt = np.asarray(t, dtype=float).reshape(-1)
    d = wrap_pi(np.asarray(difference_rad, dtype=float).reshape(-1))
    ok = np.isfinite(d) & np.isfinite(tt)
    tt, d = tt[ok], d[ok]
    n = int(d.size)
    if n == 0:
        return HeadingOffset(math.nan, math.inf, math.nan, 0, 0)
    # the median on the circle: centre on a first estimate so that the wrap lies opposite
    centre = math.atan2(float(np.mean(np.sin(d))), float(np.mean(np.cos(d))))
    rel = wrap_pi(d - centre)
    offset = float(wrap_pi(centre + float(np.median(rel))))
    res = wrap_pi(d - offset)
    rms = float(np.sqrt(np.mean(res**2)))
    starts = np.flatnonzero(np.diff(tt) > STRETCH_GAP_S) + 1
    groups = np.split(res, starts)
    medians = np.array([np.median(g) for g in groups])
    k = medians.size
    mad_to_sigma = 1.4826
    if k >= 3:
        spread = mad_to_sigma * float(np.median(np.abs(medians - np.median(medians))))
        sigma = 1.2533 * max(spread, 1e-12) / math.sqrt(k)
    else:
        spread = mad_to_sigma * float(np.median(np.abs(res)))
        sigma = 1.2533 * max(spread, 1e-12) / math.sqrt(max(n / 10.0, 1.0))
    return HeadingOffset(offset, sigma, rms, n, k)
