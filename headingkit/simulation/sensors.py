"""Sensor error models: a MEMS gyro, accelerometer and 3-axis magnetometer with hard/soft iron.

Measurement models (sensor frame ``s``; ``R_bs`` the mounting rotation, ``v_b = R_bs v_s``):

    gyr = R_bsᵀ ω_b + b_g(t) + n_g,        b_g(t) = b_g0 + random walk (density σ_bw, rad/s/√s)
    acc = R_bsᵀ f_b + b_a + n_a + n_vib·(speed / 20 m/s)
    mag = K_e M (R_bsᵀ (B_b + D_b)) + h(t) + n_m

``B_b = R_nbᵀ B_n`` is the earth field in body axes, ``D_b`` a transient disturbance, ``K_e`` the soft-iron
distortion (symmetric, near identity), ``M`` the magnetometer-to-IMU misalignment rotation, ``h(t)`` hard iron
(time-varying when an object is placed near the sensor). The ideal correction recovering the undisturbed field in
IMU sensor axes is therefore ``R_bsᵀ B_b = Mᵀ K_e⁻¹ (mag − h)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from headingkit.conventions import FloatArray, quat_from_rotvec, quat_to_matrix
from headingkit.errors import ConfigError
from headingkit.simulation.randomness import advanced_copy


def _frozen(a: Any, shape: tuple[int, ...], name: str) -> FloatArray:
    arr = np.array(a, dtype=float)
    if arr.shape != shape or not np.all(np.isfinite(arr)):
        raise ConfigError(f"SensorErrors.{name}: expected a finite array of shape {shape}, got {arr.tolist()!r}")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)  # arrays: compare fields explicitly
class SensorErrors:
    """True sensor errors of one simulated IMU (what a perfect calibration would recover).

    Attributes:
        soft_iron: K_e, 3×3 soft-iron distortion (unitless), default identity.
        hard_iron: h₀, (3,) hard-iron offset at t = 0 in sensor axes, µT, default 0.
        misalignment: M, 3×3 rotation of the magnetometer axes relative to the IMU axes, default identity.
        mag_noise_ut: white noise σ per axis, µT, default 0.2.
        gyro_bias: b_g0, (3,) initial gyro bias, rad/s, default 0.
        gyro_bias_walk: random-walk density σ_bw of the gyro bias, rad/s/√s, default 2e-5 (≈0.07 °/s per hour).
        gyro_noise: white noise σ per axis, rad/s, default 0.005.
        acc_bias: (3,) accelerometer bias, m/s², default 0.
        acc_noise: white noise σ per axis, m/s², default 0.03.
        acc_vibration: extra white noise σ at 20 m/s (scales with speed), m/s², default 0.05.
    """

    soft_iron: FloatArray = field(default_factory=lambda: np.eye(3))
    hard_iron: FloatArray = field(default_factory=lambda: np.zeros(3))
    misalignment: FloatArray = field(default_factory=lambda: np.eye(3))
    mag_noise_ut: float = 0.2
    gyro_bias: FloatArray = field(default_factory=lambda: np.zeros(3))
    gyro_bias_walk: float = 2e-5
    gyro_noise: float = 0.005
    acc_bias: FloatArray = field(default_factory=lambda: np.zeros(3))
    acc_noise: float = 0.03
    acc_vibration: float = 0.05

    def __post_init__(self) -> None:
        for name, shape in (
            ("soft_iron", (3, 3)),
            ("hard_iron", (3,)),
            ("misalignment", (3, 3)),
            ("gyro_bias", (3,)),
            ("acc_bias", (3,)),
        ):
            object.__setattr__(self, name, _frozen(getattr(self, name), shape, name))
        if abs(np.linalg.det(self.soft_iron)) < 1e-6:
            raise ConfigError("SensorErrors.soft_iron must be invertible (|det| ≥ 1e-6)")
        m = self.misalignment
        if not np.allclose(m @ m.T, np.eye(3), atol=1e-9) or np.linalg.det(m) < 0:
            raise ConfigError("SensorErrors.misalignment must be a proper rotation matrix")
        for name in ("mag_noise_ut", "gyro_bias_walk", "gyro_noise", "acc_noise", "acc_vibration"):
            value = getattr(self, name)
            if not (np.isfinite(value) and value >= 0.0):
                raise ConfigError(f"SensorErrors.{name} (={value}) must be a finite number ≥ 0")

    @classmethod
    def ideal(cls) -> SensorErrors:
        """No distortion and no noise at all (truth == measurement)."""
        return cls(mag_noise_ut=0.0, gyro_bias_walk=0.0, gyro_noise=0.0, acc_noise=0.0, acc_vibration=0.0)

    @classmethod
    def random(cls, rng: np.random.Generator, **overrides: Any) -> SensorErrors:
        """Realistic automotive-MEMS errors drawn from ``rng``; keyword overrides replace single fields.

        Hard iron uniform in ±40 µT per axis (|z| ≥ 10 µT), soft iron diag U(0.9, 1.1) with symmetric
        off-diagonals U(±0.05), misalignment up to ±2° per axis, gyro bias N(0, 0.5 °/s) per axis, accelerometer
        bias N(0, 0.05 m/s²).
        """
        hard = rng.uniform(-40.0, 40.0, size=3)
        hard[2] = np.sign(hard[2] or 1.0) * max(abs(hard[2]), 10.0)
        off = rng.uniform(-0.05, 0.05, size=3)
        soft = np.diag(rng.uniform(0.9, 1.1, size=3))
        soft[0, 1] = soft[1, 0] = off[0]
        soft[0, 2] = soft[2, 0] = off[1]
        soft[1, 2] = soft[2, 1] = off[2]
        mis = quat_to_matrix(quat_from_rotvec(np.radians(rng.uniform(-2.0, 2.0, size=3))))
        values: dict[str, Any] = {
            "soft_iron": soft,
            "hard_iron": hard,
            "misalignment": mis,
            "gyro_bias": rng.normal(0.0, np.radians(0.5), size=3),
            "acc_bias": rng.normal(0.0, 0.05, size=3),
        }
        values.update(overrides)
        return cls(**values)

    def as_dict(self) -> dict[str, Any]:
        """Plain JSON-friendly dict (lists of floats), e.g. for the ``/truth/sensor`` topic."""
        out: dict[str, Any] = {}
        for name in self.__dataclass_fields__:
            value = getattr(self, name)
            out[name] = value.tolist() if isinstance(value, np.ndarray) else float(value)
        return out


def gyro_bias_history(errors: SensorErrors, n: int, rate_hz: float, rng: np.random.Generator) -> FloatArray:
    """(N,3) gyro bias: ``b_g0`` plus a random walk with density ``gyro_bias_walk`` (rad/s/√s)."""
    return GyroBiasWalk(errors, rate_hz, rng).next(n)


class GyroBiasWalk:
    """The gyro bias of consecutive ranges of samples (:func:`gyro_bias_history` in pieces, equal to it)."""

    def __init__(self, errors: SensorErrors, rate_hz: float, rng: np.random.Generator) -> None:
        self.errors = errors
        self.sigma = errors.gyro_bias_walk / np.sqrt(rate_hz)
        self.rng = rng
        self.walked: FloatArray | None = None  # the walk at the last sample so far (None: no sample yet)

    def next(self, m: int) -> FloatArray:
        """(m,3) bias of the next ``m`` samples, rad/s."""
        steps = self.rng.normal(0.0, self.sigma, size=(m, 3))
        if self.walked is None:
            steps[:1] = 0.0  # the walk starts at b_g0
            walk = np.cumsum(steps, axis=0)
        else:
            walk = np.cumsum(np.vstack([self.walked[None, :], steps]), axis=0)[1:]
        if m:
            self.walked = walk[-1].copy()
        return self.errors.gyro_bias + walk


class SensorNoise:
    """The white noise of the three sensors from one stream (``rng``) over a drive of ``n`` samples, by range.

    The stream holds the gyro noise of every sample, then the accelerometer's, then the magnetometer's (3·N
    standard normals each, the order a whole-drive simulation draws them in); each part is read by its own copy
    of the stream (:func:`~headingkit.simulation.randomness.advanced_copy`).
    """

    def __init__(self, rng: np.random.Generator, n: int) -> None:
        self.gyro = rng
        self.acc = advanced_copy(rng, 3 * n)
        self.mag = advanced_copy(self.acc, 3 * n)


def measure_gyro(
    omega_sensor: FloatArray, bias: FloatArray, errors: SensorErrors, rng: np.random.Generator
) -> FloatArray:
    """Gyro samples (N,3) rad/s from the true rate in sensor axes plus bias history and white noise."""
    return omega_sensor + bias + rng.normal(0.0, errors.gyro_noise, size=omega_sensor.shape)


def measure_acc(
    force_sensor: FloatArray, speed: FloatArray, errors: SensorErrors, rng: np.random.Generator
) -> FloatArray:
    """Accelerometer samples (N,3) m/s² from the true specific force in sensor axes (+ bias, noise, vibration)."""
    n = force_sensor.shape[0]
    sigma = np.sqrt(errors.acc_noise**2 + (errors.acc_vibration * np.clip(speed / 20.0, 0.0, 1.5)) ** 2)
    return force_sensor + errors.acc_bias + rng.normal(0.0, 1.0, size=(n, 3)) * sigma[:, None]


def measure_mag(
    field_sensor: FloatArray, hard_iron: FloatArray, errors: SensorErrors, rng: np.random.Generator
) -> FloatArray:
    """Raw magnetometer samples (N,3) µT: ``K_e M field + h(t) + noise`` (field in IMU sensor axes, µT)."""
    distortion = errors.soft_iron @ errors.misalignment
    noise = rng.normal(0.0, errors.mag_noise_ut, size=field_sensor.shape)
    return np.einsum("ij,nj->ni", distortion, field_sensor) + hard_iron + noise
