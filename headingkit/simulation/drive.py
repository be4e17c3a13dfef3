"""The result of a simulation: sensor samples plus the complete truth behind them."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Any

import numpy as np

from headingkit.calibration.result import Calibration
from headingkit.conventions import FloatArray
from headingkit.fusion.wmm import EarthField
from headingkit.simulation.events import MagEvent
from headingkit.simulation.faults import SensorFaults
from headingkit.simulation.gnss import SimulatedGnss
from headingkit.simulation.sensors import SensorErrors


@dataclass(frozen=True, slots=True, kw_only=True, eq=False)  # arrays: compare fields explicitly
class SimulatedDrive:
    """N samples of a simulated IMU + magnetometer with truth.

    Sensor arrays are in the IMU sensor frame, which equals body FRD unless ``mounting`` (``R_bs``) is not the
    identity. Gyro sample k is the body rate over ``(t_{k−1}, t_k]`` (see :mod:`headingkit.simulation.kinematics`).

    Attributes:
        t: (N,) sample times, s, starting at 0 (a piece of a :class:`~headingkit.simulation.DriveStream`, or a
            :meth:`slice`: at its first sample's vehicle time).
        gyr: (N,3) gyro, rad/s (true rate + bias + noise).
        acc: (N,3) accelerometer specific force, m/s² (level at rest ≈ [0, 0, −9.81]).
        mag: (N,3) raw (distorted) magnetometer, µT.
        quat_nb: (N,4) true attitude body → NED (geographic north), w-first, w ≥ 0.
        heading_deg: (N,) true *magnetic* heading, deg [0, 360) (= true heading − declination).
        true_heading_deg: (N,) true geographic heading, deg [0, 360).
        roll_deg, pitch_deg: (N,) true ZYX Euler roll and pitch, deg.
        gyro_bias: (N,3) true gyro bias in sensor axes, rad/s.
        speed_mps: (N,) ground speed, m/s.
        mag_disturbed: (N,) true while a transient disturbance is present.
        hard_iron: (N,3) true hard iron in sensor axes, µT (steps in the ``hard-iron-change`` scenario).
        omega_body: (N,3) true body angular rate (FRD), rad/s.
        specific_force_body: (N,3) true specific force (FRD), m/s².
        field_body: (N,3) undisturbed earth field in body axes (FRD), µT.
        disturbance_body: (N,3) transient disturbance field in body axes, µT.
        errors: the true :class:`SensorErrors`.
        field: the WMM :class:`EarthField` used.
        events: magnetic events, time-ordered.
        mounting: R_bs, 3×3 sensor → body rotation.
        scenario, seed, rate_hz: how it was made.
        gnss: the GNSS receiver's fixes with their truth (:class:`SimulatedGnss`), or None without a receiver.
        faults: sensor and clock faults the bus adapter applies to the frames (:class:`SensorFaults`), or None.
    """

    t: FloatArray
    gyr: FloatArray
    acc: FloatArray
    mag: FloatArray
    quat_nb: FloatArray
    heading_deg: FloatArray
    true_heading_deg: FloatArray
    roll_deg: FloatArray
    pitch_deg: FloatArray
    gyro_bias: FloatArray
    speed_mps: FloatArray
    mag_disturbed: np.ndarray
    hard_iron: FloatArray
    omega_body: FloatArray
    specific_force_body: FloatArray
    field_body: FloatArray
    disturbance_body: FloatArray
    errors: SensorErrors
    field: EarthField
    events: tuple[MagEvent, ...]
    mounting: FloatArray
    scenario: str
    seed: int
    rate_hz: float
    gnss: SimulatedGnss | None = None
    faults: SensorFaults | None = None

    def __len__(self) -> int:
        return int(self.t.shape[0])

    @property
    def duration_s(self) -> float:
        """Time span covered, s."""
        return float(self.t[-1] - self.t[0]) if len(self) else 0.0

    def _index(self, t_s: float | None) -> int:
        if t_s is None:
            return 0
        return int(np.clip(np.searchsorted(self.t, t_s, side="right") - 1, 0, len(self) - 1))

    def calibration_truth_arrays(self, t_s: float | None = None) -> dict[str, Any]:
        """The ideal correction at time ``t_s`` (default: the start) as plain arrays.

        ``calibrated = rotation @ soft_iron @ (raw − hard_iron)`` recovers the undisturbed earth field in IMU sensor
        axes, with norm ``field_strength`` (µT): ``soft_iron = K_e⁻¹``, ``rotation = Mᵀ``, ``hard_iron = h(t_s)``.
        ``matrix`` is the product ``rotation @ soft_iron``.
        """
        soft = np.linalg.inv(self.errors.soft_iron)
        rot = self.errors.misalignment.T.copy()
        return {
            "soft_iron": soft,
            "hard_iron": self.hard_iron[self._index(t_s)].copy(),
            "rotation": rot,
            "matrix": rot @ soft,
            "field_strength": float(self.field.field_strength_ut),
            "dip_rad": float(self.field.dip_rad),
        }

    def calibration_truth(self, t_s: float | None = None) -> Calibration:
        """The ideal :class:`headingkit.calibration.Calibration` at ``t_s`` (see :meth:`calibration_truth_arrays`)."""
        arrays = self.calibration_truth_arrays(t_s)
        return Calibration(
            soft_iron=arrays["soft_iron"],
            hard_iron=arrays["hard_iron"],
            rotation=arrays["rotation"],
            field_strength=arrays["field_strength"],
            model="full",
            residual_rms=float(self.errors.mag_noise_ut),
            coverage=1.0,
            n_samples=len(self),
            units="uT",
            reason=f"simulation truth ({self.scenario}, seed {self.seed})",
            dip_deg=float(np.degrees(arrays["dip_rad"])),
        )

    def truth_sensor_dict(self) -> dict[str, Any]:
        """The true sensor errors, field and events as a JSON-friendly dict (``/truth/sensor``)."""
        return {
            "errors": self.errors.as_dict(),
            "field_strength_ut": self.field.field_strength_ut,
            "dip_deg": self.field.dip_deg,
            "declination_deg": self.field.declination_deg,
            "location": [self.field.lat_deg, self.field.lon_deg, self.field.alt_m],
            "decimal_year": self.field.decimal_year,
            "mounting": self.mounting.tolist(),
            "events": [e.as_dict() for e in self.events],
            "scenario": self.scenario,
            "seed": self.seed,
        }

    def truth_pose(self, k: int) -> dict[str, Any]:
        """``/truth/pose`` record of sample ``k``: quat, headings, roll, pitch (deg), speed (m/s)."""
        return {
            "quat": self.quat_nb[k].tolist(),
            "heading_deg": float(self.heading_deg[k]),
            "true_heading_deg": float(self.true_heading_deg[k]),
            "roll_deg": float(self.roll_deg[k]),
            "pitch_deg": float(self.pitch_deg[k]),
            "speed_mps": float(self.speed_mps[k]),
        }

    def truth_sensor(self, k: int) -> dict[str, Any]:
        """``/truth/sensor`` record of sample ``k``: gyro bias (rad/s), hard iron (µT), disturbance flag."""
        return {
            "gyro_bias": self.gyro_bias[k].tolist(),
            "hard_iron": self.hard_iron[k].tolist(),
            "mag_disturbed": bool(self.mag_disturbed[k]),
        }

    def index_at(self, t_s: float) -> int:
        """Index of the sample at or just before vehicle time ``t_s`` (clipped to the drive)."""
        return self._index(t_s)

    def slice(self, start: int, stop: int) -> SimulatedDrive:
        """Samples ``start:stop`` (per-sample arrays sliced, metadata kept)."""
        changes: dict[str, Any] = {}
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            if (
                isinstance(value, np.ndarray)
                and value.ndim >= 1
                and value.shape[0] == len(self)
                and f.name != "mounting"
            ):
                changes[f.name] = value[start:stop]
        if self.gnss is not None and len(self):
            times = self.t[start:stop]
            changes["gnss"] = self.gnss.between(float(times[0]), float(times[-1])) if times.size else None
        return dataclasses.replace(self, **changes)
