"""Outputs of the heading filter: :class:`HeadingResult` (N samples) and :class:`HeadingSample` (one sample)."""

from __future__ import annotations

import math
from collections.abc import Iterable
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from headingkit.conventions import FloatArray

#: Raw per-sample output arrays filled by the filter core: name → (trailing shape, fill value).
FIELDS: dict[str, tuple[tuple[int, ...], float | bool]] = {
    "t": ((), math.nan),
    "quat": ((4,), math.nan),
    "gyro_bias": ((3,), math.nan),
    "covariance_diag": ((6,), math.nan),
    "mag_rejected": ((), True),
    "acc_rejected": ((), True),
    "at_rest": ((), False),
    "skipped": ((), True),
    "time_gap": ((), False),
    "updated": ((), False),
    "acc_innovation": ((2,), math.nan),
    "mag_innovation": ((), math.nan),
    "mag_norm": ((), math.nan),
    "mag_dip": ((), math.nan),
    "field_state": ((), 0),
    "mag_offset": ((3,), 0.0),
    "field_direction": ((), math.nan),
    "course_innovation": ((), math.nan),
    "course_used": ((), False),
}
_BOOL = ("mag_rejected", "acc_rejected", "at_rest", "skipped", "time_gap", "updated", "course_used")


def _euler_deg(q: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Roll, pitch (deg) and heading (deg in [0, 360)) of unit quaternions, elementwise:

    roll = atan2(2 (w x + y z), 1 − 2 (x² + y²)), pitch = asin(2 (w y − z x)), yaw = atan2(2 (w z + x y),
    1 − 2 (y² + z²)).
    """
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.degrees(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
    pitch = np.degrees(np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0)))
    yaw = np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))) % 360.0
    return roll, pitch, np.where(yaw >= 360.0, 0.0, yaw)


@dataclass(frozen=True, slots=True, kw_only=True)
class HeadingResult:
    """Per-sample filter output for N samples (body FRD, world NED, q_nb w-first).

    Attributes:
        t: (N,) sample time, s.
        quat: (N, 4) attitude q_nb in the *magnetic* NED frame.
        heading_deg, true_heading_deg: (N,) magnetic / true heading, deg in [0, 360).
        roll_deg, pitch_deg: (N,) deg.
        heading_sigma_deg: (N,) 1σ heading uncertainty from the covariance, deg.
        gyro_bias: (N, 3) estimated gyro bias, rad/s, body.
        covariance_diag: (N, 6) error-state variances [δθ_N, δθ_E, δθ_D (rad²), δb_x, δb_y, δb_z ((rad/s)²)].
        mag_rejected, acc_rejected: (N,) the field / accelerometer was not used (disturbed, gated, invalid).
        at_rest: (N,) rest detected (gyro bias being learned).
        skipped: (N,) sample not processed (NaN time/gyro, or before the filter could initialise): outputs held.
        time_gap: (N,) dt ≤ 0 or dt > max_gap_s at this sample (not integrated; covariance grown on a gap).
        updated: (N,) a measurement update took effect at this sample; the next four are set only there:
        acc_innovation: (N, 2) inclination innovation [δθ_N, δθ_E], rad.
        mag_innovation: (N,) heading innovation, rad.
        mag_norm: (N,) mean |B| of the update block, field units.
        mag_dip: (N,) dip of the update block, rad.
        field_state: (N,) int8, :class:`~headingkit.fusion.field_trust.FieldState` of the field at the last update
            (0 unavailable, 1 trusted, 2 disturbed, 3 sensor-fixed disturbance, 4 degraded).
        mag_offset: (N, 3) body-frame field offset of a sensor-fixed disturbance removed at the last update (zero
            when none): what online recalibration may take over as a hard-iron step, field units.
        field_direction: (N,) estimated local field direction β (east of the reference north), rad.
        course_innovation: (N,) GNSS course innovation ``course − true heading`` of the last fix evaluated at the
            update (before it was applied), rad; NaN where no usable fix was evaluated (set only where ``updated``).
        course_used: (N,) a GNSS course fix was applied at the update of this sample (``gnss_course``; a fix
            refused by the χ² gate or during a turn is not).
        final_state: the filter state after the last sample (set by ``estimate``).
    """

    t: FloatArray
    quat: FloatArray
    heading_deg: FloatArray
    true_heading_deg: FloatArray
    roll_deg: FloatArray
    pitch_deg: FloatArray
    heading_sigma_deg: FloatArray
    gyro_bias: FloatArray
    covariance_diag: FloatArray
    mag_rejected: np.ndarray
    acc_rejected: np.ndarray
    at_rest: np.ndarray
    skipped: np.ndarray
    time_gap: np.ndarray
    updated: np.ndarray
    acc_innovation: FloatArray
    mag_innovation: FloatArray
    mag_norm: FloatArray
    mag_dip: FloatArray
    field_state: np.ndarray
    mag_offset: FloatArray
    field_direction: FloatArray
    course_innovation: FloatArray
    course_used: np.ndarray
    final_state: Any = None
    """The filter state after the last sample (``estimate`` sets it; pass it as ``state=`` to continue)."""

    @classmethod
    def from_arrays(cls, out: dict[str, FloatArray], declination_rad: float) -> HeadingResult:
        roll, pitch, heading = _euler_deg(out["quat"])
        true = (heading + math.degrees(declination_rad)) % 360.0
        # The flag arrays are bool already (FIELDS fills them with bools, the filter computes them as bools).
        return cls(
            heading_deg=heading,
            true_heading_deg=np.where(true >= 360.0, 0.0, true),
            roll_deg=roll,
            pitch_deg=pitch,
            heading_sigma_deg=np.degrees(np.sqrt(out["covariance_diag"][:, 2])),
            **out,
        )

    def __len__(self) -> int:
        return int(self.t.shape[0])

    def sample(self, i: int) -> HeadingSample:
        """Sample ``i`` as a :class:`HeadingSample`."""
        values = {}
        for f in fields(HeadingSample):
            v = getattr(self, f.name)[i]
            if np.ndim(v):
                values[f.name] = v.copy()
            elif f.name in _BOOL:
                values[f.name] = bool(v)
            else:
                values[f.name] = int(v) if f.name == "field_state" else float(v)
        return HeadingSample(**values)

    @staticmethod
    def concatenate(parts: list[HeadingResult]) -> HeadingResult:
        """Join results of consecutive calls (without ``final_state``). A single part without one is returned as
        it is (its arrays are not copied)."""
        if len(parts) == 1 and parts[0].final_state is None:
            return parts[0]
        names = _ARRAY_FIELDS
        return HeadingResult(**{k: np.concatenate([getattr(p, k) for p in parts]) for k in names})

    @staticmethod
    def assemble(n: int, parts: Iterable[HeadingResult]) -> HeadingResult:
        """Join consecutive results of ``n`` samples in all, taking the parts one at a time (e.g. from a generator):
        the output arrays are allocated once, so memory peaks at the result plus one part, not twice the result."""
        out: dict[str, np.ndarray] = {}
        filled = 0
        for part in parts:
            m = len(part)
            if not out:
                first = {k: getattr(part, k) for k in _ARRAY_FIELDS}
                out = {k: np.empty((n, *v.shape[1:]), v.dtype) for k, v in first.items()}
            for k, v in out.items():
                v[filled : filled + m] = getattr(part, k)
            filled += m
        if not out or filled != n:
            raise ValueError(f"assemble: the parts hold {filled} samples, not {n}")
        return HeadingResult(**out)


_ARRAY_FIELDS = tuple(f.name for f in fields(HeadingResult) if f.name != "final_state")


@dataclass(frozen=True, slots=True, kw_only=True)
class HeadingSample:
    """One sample of :class:`HeadingResult` (same fields, scalars and small arrays)."""

    t: float
    quat: FloatArray
    heading_deg: float
    true_heading_deg: float
    roll_deg: float
    pitch_deg: float
    heading_sigma_deg: float
    gyro_bias: FloatArray
    covariance_diag: FloatArray
    mag_rejected: bool
    acc_rejected: bool
    at_rest: bool
    skipped: bool
    time_gap: bool
    updated: bool
    acc_innovation: FloatArray
    mag_innovation: float
    mag_norm: float
    mag_dip: float
    field_state: int
    mag_offset: FloatArray
    field_direction: float
    course_innovation: float
    course_used: bool
