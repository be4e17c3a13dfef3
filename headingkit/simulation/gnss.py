"""A GNSS receiver on the simulated vehicle: position, course and speed over ground at 1–10 Hz, with truth.

The true track is the drive's NED velocity integrated from the start location (a local tangent plane: north and
east metres to latitude and longitude with the WGS 84 radii of curvature; exact enough over a drive). The
receiver's errors:

* position: a first-order Gauss–Markov error per horizontal axis (σ ``position_sigma_m``, correlation time
  ``position_tau_s``: the slowly wandering error of an autonomous fix) plus white noise ``position_white_m``, so
  the error is about 0.5–2 m as for an automotive receiver without corrections;
* velocity: white noise ``velocity_sigma_mps`` per horizontal axis on the true velocity (Doppler velocity is far
  better than differenced positions). Course and speed over ground are the direction and norm of the noisy
  velocity, so the course noise is ``≈ σ_v / v``: it grows as the vehicle slows and is meaningless at rest.

No sideslip is modelled: the simulated body always points along its velocity, so the true course is the true
heading whenever the vehicle moves forward.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headingkit.conventions import FloatArray
from headingkit.errors import ConfigError
from headingkit.ranges import check_range
from headingkit.simulation.randomness import advanced_copy

WGS84_A = 6378137.0
"""Semi-major axis, m."""
WGS84_E2 = 6.69437999014e-3
"""First eccentricity squared."""

MIN_RATE_HZ, MAX_RATE_HZ = 1.0, 10.0
"""Fix rates a receiver offers."""


@dataclass(frozen=True, slots=True, kw_only=True)
class GnssErrors:
    """Errors of the simulated receiver (see module docstring).

    Attributes:
        position_sigma_m: σ of the slowly wandering position error per horizontal axis, m (default 1.0).
        position_tau_s: its correlation time, s (default 60).
        position_white_m: white position noise per horizontal axis, m (default 0.3).
        velocity_sigma_mps: white velocity noise per horizontal axis, m/s (default 0.05).
    """

    position_sigma_m: float = 1.0
    position_tau_s: float = 60.0
    position_white_m: float = 0.3
    velocity_sigma_mps: float = 0.05

    def __post_init__(self) -> None:
        for name in ("position_sigma_m", "position_white_m", "velocity_sigma_mps"):
            check_range("GnssErrors", name, getattr(self, name), 0.0, 100.0)
        check_range("GnssErrors", "position_tau_s", self.position_tau_s, 0.1, 1e5)


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)
class SimulatedGnss:
    """M receiver fixes with their truth.

    Attributes:
        t: (M,) fix times, s (on the drive's clock; each is also an IMU sample time).
        latitude_deg, longitude_deg: (M,) measured position, deg.
        course_deg: (M,) measured course over ground, deg clockwise from true north, [0, 360).
        speed_mps: (M,) measured speed over ground, m/s.
        true_latitude_deg, true_longitude_deg, true_course_deg, true_speed_mps: (M,) the truth (the true course is
            the direction of the true velocity, i.e. the true heading when moving forward; at rest it is the
            heading).
        rate_hz: fix rate, Hz. errors: the receiver's :class:`GnssErrors`.
    """

    t: FloatArray
    latitude_deg: FloatArray
    longitude_deg: FloatArray
    course_deg: FloatArray
    speed_mps: FloatArray
    true_latitude_deg: FloatArray
    true_longitude_deg: FloatArray
    true_course_deg: FloatArray
    true_speed_mps: FloatArray
    rate_hz: float
    errors: GnssErrors

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def between(self, t_start: float, t_end: float) -> SimulatedGnss:
        """The fixes with ``t_start ≤ t ≤ t_end`` (s)."""
        keep = (self.t >= t_start) & (self.t <= t_end)
        arrays = {
            name: getattr(self, name)[keep]
            for name in (
                "t",
                "latitude_deg",
                "longitude_deg",
                "course_deg",
                "speed_mps",
                "true_latitude_deg",
                "true_longitude_deg",
                "true_course_deg",
                "true_speed_mps",
            )
        }
        return SimulatedGnss(**arrays, rate_hz=self.rate_hz, errors=self.errors)


def check_gnss_rate(rate_hz: float) -> None:
    """Raise :class:`ConfigError` unless ``rate_hz`` is a fix rate a receiver offers (1–10 Hz)."""
    if not (np.isfinite(rate_hz) and MIN_RATE_HZ <= rate_hz <= MAX_RATE_HZ):
        raise ConfigError(f"gnss rate (={rate_hz}) must be in [{MIN_RATE_HZ:g}, {MAX_RATE_HZ:g}] Hz")


def radii_of_curvature(lat_deg: float) -> tuple[float, float]:
    """Meridian and prime-vertical radii of curvature (m) of WGS 84 at latitude ``lat_deg``."""
    s2 = np.sin(np.radians(lat_deg)) ** 2
    w = np.sqrt(1.0 - WGS84_E2 * s2)
    return WGS84_A * (1.0 - WGS84_E2) / w**3, WGS84_A / w


def simulate_gnss(
    t: FloatArray,
    velocity_ned: FloatArray,
    yaw_rad: FloatArray,
    *,
    location: tuple[float, float, float],
    rate_hz: float,
    rng: np.random.Generator,
    errors: GnssErrors | None = None,
) -> SimulatedGnss:
    """Fixes at ``rate_hz`` along a whole drive (:class:`GnssReceiver` over all its samples at once).

    Args:
        t: (N,) IMU sample times, s, starting at 0, uniform.
        velocity_ned: (N, 3) true velocity, m/s.
        yaw_rad: (N,) true heading (from true north), rad: the true course at rest.
        location: (lat_deg, lon_deg, alt_m) of the start.
        rate_hz: fix rate, 1–10 Hz.
        rng: the receiver's random stream.
        errors: :class:`GnssErrors` (defaults if None).
    """
    imu_rate = 1.0 / float(t[1] - t[0]) if t.size > 1 else 1.0
    receiver = GnssReceiver(t.size, imu_rate, location=location, rate_hz=rate_hz, rng=rng, errors=errors)
    return receiver.fixes(0, t.size, velocity_ned, yaw_rad)


class GnssReceiver:
    """The receiver along a drive of ``n`` IMU samples at ``imu_rate_hz``, its fixes made one range of samples at a
    time (:meth:`fixes`, ranges in order), equal to making them all at once.

    Fixes fall on the IMU samples nearest ``j / rate_hz``. The receiver's random stream is, in this order: the
    position error's starting value (2 normals), the Gauss–Markov driving noise of every fix, the white position
    noise of every fix, the velocity noise of every fix (2 normals per fix each); three copies of the stream,
    advanced to the start of their part, read the parts fix by fix. The carried state: the north/east displacement
    at the last sample and the position error at the last fix.
    """

    def __init__(
        self,
        n: int,
        imu_rate_hz: float,
        *,
        location: tuple[float, float, float],
        rate_hz: float,
        rng: np.random.Generator,
        errors: GnssErrors | None = None,
    ) -> None:
        check_gnss_rate(rate_hz)
        self.errors = e = errors or GnssErrors()
        self.rate_hz = float(rate_hz)
        self.dt_imu = 1.0 / imu_rate_hz if n > 1 else 1.0
        t_end = (n - 1) / imu_rate_hz if n > 1 else 0.0
        fix_t = np.arange(0.0, t_end + 1e-9, 1.0 / rate_hz)
        self.index = np.unique(np.clip(np.rint(fix_t / self.dt_imu).astype(np.int64), 0, n - 1))
        self.imu_rate_hz = float(imu_rate_hz)
        m = self.index.size
        self.lat0, self.lon0 = location[0], location[1]
        r_m, r_n = radii_of_curvature(self.lat0)
        self.to_lat = np.degrees(1.0 / r_m)
        self.to_lon = np.degrees(1.0 / (r_n * np.cos(np.radians(self.lat0))))
        self.phi = np.exp(-(1.0 / rate_hz) / e.position_tau_s)
        self.start = rng.normal(0.0, e.position_sigma_m, size=2)
        self.drive_noise, self.white_noise, self.velocity_noise = (
            advanced_copy(rng, skip) for skip in (0, 2 * m, 4 * m)
        )
        self.north_east = np.zeros(2)  # displacement at the sample before the next range, m
        self.wander: FloatArray | None = None  # position error at the last fix made, m
        self.next_sample = 0

    def fixes(self, start: int, stop: int, velocity_ned: FloatArray, yaw_rad: FloatArray) -> SimulatedGnss:
        """The fixes on samples ``start … stop−1`` (``start`` = the previous range's ``stop``).

        Args:
            start, stop: the range of IMU samples.
            velocity_ned: (M, 3) true velocity, m/s, of the samples ``start − 1 … stop − 1`` (from ``start`` for the
                first range).
            yaw_rad: (M,) true heading (from true north), rad, of the same samples.
        """
        from scipy.signal import lfilter  # scipy is a dependency, but slow to import: only when a receiver is on

        if start != self.next_sample:
            raise ValueError(f"GnssReceiver.fixes: range starts at {start}, expected {self.next_sample}")
        e = self.errors
        step = 0.5 * (velocity_ned[1:, :2] + velocity_ned[:-1, :2]) * self.dt_imu
        if start == 0:
            north_east = np.vstack([np.zeros((1, 2)), np.cumsum(step, axis=0)])
        else:
            north_east = np.cumsum(np.vstack([self.north_east[None, :], step]), axis=0)[1:]
            velocity_ned, yaw_rad = velocity_ned[1:], yaw_rad[1:]
        self.north_east = north_east[-1].copy()
        self.next_sample = stop
        lo, hi = np.searchsorted(self.index, [start, stop])
        k = self.index[lo:hi] - start
        true_lat = self.lat0 + north_east[k, 0] * self.to_lat
        true_lon = self.lon0 + north_east[k, 1] * self.to_lon
        v_true = velocity_ned[k, :2]
        speed_true = np.hypot(v_true[:, 0], v_true[:, 1])
        moving = speed_true > 1e-6
        course_true = np.where(moving, np.arctan2(v_true[:, 1], v_true[:, 0]), yaw_rad[k])

        # Position error: Gauss–Markov (exact discretisation, w_i = φ w_{i−1} + d_i, started in the stationary
        # distribution) + white noise.
        m = k.size
        drive = self.drive_noise.normal(0.0, e.position_sigma_m * np.sqrt(1.0 - self.phi**2), size=(m, 2))
        if lo == 0 and m:
            drive[0] = 0.0
        wander = drive
        if m:
            zi = self.start[None, :] if self.wander is None else self.phi * self.wander[None, :]
            wander, _ = lfilter([1.0], [1.0, -self.phi], drive, axis=0, zi=zi)
            self.wander = wander[-1].copy()
        pos_err = wander + self.white_noise.normal(0.0, e.position_white_m, size=(m, 2))
        v_meas = v_true + self.velocity_noise.normal(0.0, e.velocity_sigma_mps, size=(m, 2))
        return SimulatedGnss(
            t=(self.index[lo:hi] / self.imu_rate_hz).astype(float),
            latitude_deg=true_lat + pos_err[:, 0] * self.to_lat,
            longitude_deg=true_lon + pos_err[:, 1] * self.to_lon,
            course_deg=np.degrees(np.arctan2(v_meas[:, 1], v_meas[:, 0])) % 360.0,
            speed_mps=np.hypot(v_meas[:, 0], v_meas[:, 1]),
            true_latitude_deg=true_lat,
            true_longitude_deg=true_lon,
            true_course_deg=np.degrees(course_true) % 360.0,
            true_speed_mps=speed_true,
            rate_hz=self.rate_hz,
            errors=e,
        )
