"""Gravity in the sensor frame during a drive: the gyro carries it, the accelerometer corrects it only when quiet.

On a drive the accelerometer is no tilt reference: braking, accelerating and cornering add specific force that
tilts its reading by several degrees (0.1 g of lateral acceleration: 6°), while the true tilt of a car is a few
degrees. The ground model needs the down direction ``d`` of every sample to a fraction of a degree, so it is
estimated the way an attitude filter does, reduced to the one vector that matters here:

* **propagate** with the gyro: a vector fixed in the world turns the other way in the body, ``ḋ = −(ω − b) × d``
  (``b`` the gyro bias);
* **correct** towards the accelerometer's direction ``u = −a/‖a‖`` with time constant ``time_constant_s`` — but
  only on quiet samples: ``‖a‖`` within ``max_norm_deviation`` of its median, the rate about the vertical
  ``|ω·d|`` below ``max_turn_rate_dps`` (turning at speed means centripetal acceleration), and ``u`` within
  ``max_innovation_deg`` of the propagated ``d`` (braking or accelerating tilts ``u`` away; a slowly changing road
  grade does not);
* run **forwards and backwards** over the drive (offline, the future is known) and keep, at each sample, the pass
  whose last correction is more recent; a sample further than ``max_unaided_s`` from any correction is not trusted
  (left out of the fit).

The gyro bias is the mean rate of the drive's first stretch of standing still (the seconds from the start whose
gyro spread is below ``rest_rate``, whose rates are all below ``rest_max_rate_dps`` and whose accelerometer is
quiet; later "still" seconds may be straight driving on a rolling road, whose pitch rate looks like bias); a
drive that does not start standing still is propagated with zero bias (a MEMS gyro's 0.5 °/s then tilts ``d``
by ~4° over an 8 s turn: the fit's gates then refuse). Rates in rad/s, specific force in m/s² (any unit: only its
direction and its norm relative to the median are used), time in s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from headingkit.conventions import STANDARD_GRAVITY, FloatArray
from headingkit.errors import InputError
from headingkit.ranges import check_range

__all__ = ["GravityEstimate", "GravitySettings", "estimate_gravity"]


@dataclass(frozen=True, slots=True, kw_only=True)
class GravitySettings:
    """Settings of :func:`estimate_gravity`.

    Attributes:
        time_constant_s: accelerometer correction time constant on quiet samples, s (default 5.0).
        max_innovation_deg: a sample whose accelerometer direction is further than this from the gyro-propagated
            gravity is a manoeuvre and does not correct it, deg (default 1.0).
        max_norm_deviation: nor does one whose ``‖a‖`` differs from the median by more than this fraction
            (default 0.02).
        max_turn_rate_dps: nor does one turning faster than this about the vertical, deg/s (default 2.0).
        max_unaided_s: samples further than this from a correction (either way in time) are not trusted, s
            (default 10.0: a 20 s turn, half of it bridged from each side).
        rest_rate: gyro spread over a second below which the vehicle stands still, rad/s (default 0.01).
        rest_max_rate_dps: and every rate below this, deg/s (default 3.0: a steady turn is not a stop).
        rest_acc_change: and the mean specific force within this of the first second's, per axis, m/s² (default
            0.05: pulling away changes it).
    """

    time_constant_s: float = 5.0
    max_innovation_deg: float = 1.0
    max_norm_deviation: float = 0.02
    max_turn_rate_dps: float = 2.0
    max_unaided_s: float = 10.0
    rest_rate: float = 0.01
    rest_max_rate_dps: float = 3.0
    rest_acc_change: float = 0.05

    def __post_init__(self) -> None:
        check_range("GravitySettings", "time_constant_s", self.time_constant_s, 0.01, 3600.0)
        check_range("GravitySettings", "max_innovation_deg", self.max_innovation_deg, 0.01, 90.0)
        check_range("GravitySettings", "max_norm_deviation", self.max_norm_deviation, 0.0, 1.0)
        check_range("GravitySettings", "max_turn_rate_dps", self.max_turn_rate_dps, 0.0, 360.0)
        check_range("GravitySettings", "max_unaided_s", self.max_unaided_s, 0.0, 86_400.0)
        check_range("GravitySettings", "rest_rate", self.rest_rate, 0.0, 1.0)
        check_range("GravitySettings", "rest_max_rate_dps", self.rest_max_rate_dps, 0.0, 360.0)
        check_range("GravitySettings", "rest_acc_change", self.rest_acc_change, 0.0, 1000.0)


@dataclass(frozen=True, slots=True)
class GravityEstimate:
    """The down direction at every sample and which samples to trust.

    Attributes:
        down: (N, 3) unit down vector in the sensor frame (what ``−a/‖a‖`` is at rest).
        trusted: (N,) the sample is within ``max_unaided_s`` of an accelerometer correction.
        quiet: (N,) the accelerometer corrected the estimate at this sample (no manoeuvre).
        bias: (N, 3) the gyro bias used at each sample (learned at the stops), rad/s.
        stops: seconds of standing still the bias was learned from.
    """

    down: FloatArray
    trusted: np.ndarray
    quiet: np.ndarray
    bias: FloatArray
    stops: int

    @property
    def specific_force(self) -> FloatArray:
        """(N, 3) the specific force gravity alone would give, ``−g · down`` (m/s², standard gravity)."""
        return -STANDARD_GRAVITY * self.down


def _rest_bias(
    t: FloatArray, gyr: FloatArray, acc: FloatArray, quiet_norm: np.ndarray, s: GravitySettings
) -> tuple[FloatArray, int]:
    """Gyro bias per sample: the mean rate of the latest second of standing still (the first one before it)."""
    n = t.size
    second = np.floor(t - t[0]).astype(np.int64)
    bounds = np.flatnonzero(np.diff(second)) + 1
    starts, stops = np.concatenate([[0], bounds]), np.concatenate([bounds, [n]])
    bias = np.full((n, 3), np.nan)
    found = 0
    max_rate = math.radians(s.rest_max_rate_dps)
    acc_ref = np.mean(acc[: stops[0]], axis=0)  # standing still, the specific force does not change
    for a, b in zip(starts.tolist(), stops.tolist(), strict=True):
        w = gyr[a:b]
        steady = b - a >= 10 and quiet_norm[a:b].all() and float(np.max(np.std(w, axis=0))) < s.rest_rate
        if steady and float(np.max(np.abs(np.mean(acc[a:b], axis=0) - acc_ref))) < s.rest_acc_change:
            if float(np.max(np.abs(w))) < max_rate:
                bias[a:b] = w.mean(axis=0)
                found += 1
        elif found:
            break  # the first stretch of standing still only: later "still" seconds may be straight driving
    known = np.all(np.isfinite(bias), axis=1)
    if not known.any():
        return np.zeros((n, 3)), 0
    # hold the latest stop's bias; before the first stop use the first one
    idx = np.where(known, np.arange(n), 0)
    np.maximum.accumulate(idx, out=idx)
    idx[: int(np.argmax(known))] = int(np.argmax(known))
    return bias[idx], found


def _pass(
    t: FloatArray, gyr: FloatArray, u: FloatArray, quiet_norm: np.ndarray, bias: FloatArray, s: GravitySettings
) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """One complementary-filter pass in the order of ``t`` (which may run backwards): ``(down, since_s, quiet)``."""
    n = t.size
    down = np.empty((n, 3))
    since = np.empty(n)
    quiet = np.zeros(n, dtype=bool)
    cos_gate = math.cos(math.radians(s.max_innovation_deg))
    turn_gate = math.radians(s.max_turn_rate_dps)
    dx, dy, dz = (float(v) for v in u[0])
    elapsed = math.inf
    tl, ul, ql = t.tolist(), u.tolist(), quiet_norm.tolist()
    wl = (gyr - bias).tolist()
    for k in range(n):
        dt = tl[k] - tl[k - 1] if k else 0.0
        if not abs(dt) <= 1.0:
            dt = 0.0
        wx, wy, wz = wl[k]
        # ḋ = −ω × d (dt < 0 when the pass runs backwards in time)
        cx, cy, cz = wy * dz - wz * dy, wz * dx - wx * dz, wx * dy - wy * dx
        dx, dy, dz = dx - cx * dt, dy - cy * dt, dz - cz * dt
        norm = math.sqrt(dx * dx + dy * dy + dz * dz)
        dx, dy, dz = dx / norm, dy / norm, dz / norm
        elapsed += abs(dt)
        ux, uy, uz = ul[k]
        turning = abs(wx * dx + wy * dy + wz * dz) > turn_gate
        if ql[k] and not turning and dx * ux + dy * uy + dz * uz >= cos_gate:
            gain = min(abs(dt) / s.time_constant_s, 1.0)
            dx, dy, dz = dx + gain * (ux - dx), dy + gain * (uy - dy), dz + gain * (uz - dz)
            norm = math.sqrt(dx * dx + dy * dy + dz * dz)
            dx, dy, dz = dx / norm, dy / norm, dz / norm
            elapsed = 0.0
            quiet[k] = True
        down[k] = (dx, dy, dz)
        since[k] = elapsed
    return down, since, quiet


def estimate_gravity(
    t: FloatArray, gyr: FloatArray, acc: FloatArray, settings: GravitySettings | None = None
) -> GravityEstimate:
    """The down direction at every sample of a drive (see the module docstring).

    Args:
        t: (N,) sample times, s, non-decreasing.
        gyr: (N, 3) angular rate, rad/s, sensor frame.
        acc: (N, 3) specific force, same frame (m/s² or any unit).
        settings: :class:`GravitySettings` (defaults if None).

    Raises:
        InputError: wrong shapes, time going backwards, or no usable accelerometer sample.
    """
    s = settings or GravitySettings()
    tt = np.asarray(t, dtype=float).reshape(-1)
    g = np.asarray(gyr, dtype=float)
    a = np.asarray(acc, dtype=float)
    if g.shape != (tt.size, 3) or a.shape != (tt.size, 3):
        raise InputError(
            f"gravity estimate: t (N,), gyro and accel (N, 3) expected, got {tt.shape}, {g.shape}, {a.shape}"
        )
    if not np.all(np.isfinite(tt)) or (tt.size and np.any(np.diff(tt) < 0.0)):
        raise InputError("gravity estimate: sample times must be finite and must not go backwards (sort by t)")
    norm = np.linalg.norm(a, axis=1)
    finite = np.isfinite(norm) & (norm > 0.0) & np.all(np.isfinite(g), axis=1)
    if not finite.any():
        raise InputError("gravity estimate: no sample with both gyro and accelerometer values")
    # gravity's own norm: the median over the samples that barely rotate (laps at 1 g inflate the overall median)
    calm = finite & (np.linalg.norm(np.where(np.isfinite(g), g, 0.0), axis=1) < math.radians(s.rest_max_rate_dps))
    median = float(np.median(norm[calm] if calm.sum() >= 10 else norm[finite]))
    u = np.where(finite[:, None], -a / np.where(finite, norm, 1.0)[:, None], 0.0)
    quiet_norm = finite & (np.abs(norm / median - 1.0) <= s.max_norm_deviation)
    g = np.where(np.isfinite(g), g, 0.0)
    first = int(np.argmax(quiet_norm)) if quiet_norm.any() else int(np.argmax(finite))
    u[: first + 1] = u[first]
    bias, stops = _rest_bias(tt, g, np.where(finite[:, None], a, 0.0), quiet_norm, s)
    fwd, since_f, quiet_f = _pass(tt, g, u, quiet_norm, bias, s)
    rev = slice(None, None, -1)
    bwd, since_b, quiet_b = _pass(tt[rev], g[rev], u[rev], quiet_norm[rev], bias[rev], s)
    bwd, since_b, quiet_b = bwd[rev], since_b[rev], quiet_b[rev]
    down = np.where((since_f <= since_b)[:, None], fwd, bwd)
    trusted = np.minimum(since_f, since_b) <= s.max_unaided_s
    return GravityEstimate(down=down, trusted=trusted, quiet=quiet_f | quiet_b, bias=bias, stops=stops)
