"""Magnetic events of a simulated drive: transient disturbances and persistent hard-iron changes.

* ``disturbance`` — an external field (a passing truck, a bridge) fixed in the world frame NED, ``vector_ut``,
  faded in and out with raised-cosine ramps of ``ramp_s``; ``mag_disturbed`` is true while its envelope is > 0.
* ``hard_iron_change`` — an object placed near the sensor (a toolbox): a step ``vector_ut`` in sensor axes added to
  the hard iron, ramped in over ``ramp_s`` (smootherstep) and kept. Not flagged as "disturbed": it is the new truth.
* ``attached_magnet`` — a magnet stuck to the sensor for ``duration_s``: ``vector_ut`` in sensor axes added to the
  hard iron with raised-cosine ramps, then removed again (BROAD's "attached magnet" trials). It turns with the
  sensor, so it is a sensor-fixed disturbance, not a world field; flagged ``mag_disturbed``.
* ``landmark`` — a fixed magnetic source beside the road (a parked truck, a steel gate): a dipole at
  ``position_m`` (NED, m, relative to the start of the drive) whose field ``B = μ₀/4π (3 (m·r̂) r̂ − m) / r³`` has
  magnitude ``vector_ut`` (its norm, along its direction) at ``reference_distance_m`` on the dipole's axis. The
  vehicle passes it, so the disturbance it sees depends on where it is; flagged ``mag_disturbed`` where the
  dipole's field exceeds 2 % of the event's magnitude.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from headingkit.conventions import FloatArray
from headingkit.errors import ConfigError
from headingkit.simulation.profiles import smootherstep

EventKind = Literal["disturbance", "hard_iron_change", "attached_magnet", "landmark"]
_KINDS = ("disturbance", "hard_iron_change", "attached_magnet", "landmark")
_TRANSIENT = ("disturbance", "attached_magnet")


@dataclass(frozen=True, slots=True, kw_only=True)
class MagEvent:
    """One magnetic event.

    Attributes:
        kind: ``"disturbance"`` (world-fixed NED field, transient), ``"hard_iron_change"`` (sensor axes, kept),
            ``"attached_magnet"`` (sensor axes, transient) or ``"landmark"`` (a dipole fixed in the world).
        t_start_s: start time, s (a landmark is there all the time).
        duration_s: length of a transient event including its ramps, s.
        vector_ut: (3,) field added, µT (NED for a disturbance and a landmark's dipole axis and strength, sensor
            axes for a hard-iron change and an attached magnet).
        position_m: a landmark's position, NED, m, relative to the start of the drive.
        reference_distance_m: a landmark's field has the magnitude of ``vector_ut`` at this distance on its axis.
        ramp_s: fade-in/out time, s, default 1.0.
        description: human-readable text.
    """

    kind: EventKind
    t_start_s: float
    vector_ut: tuple[float, float, float]
    duration_s: float = 0.0
    ramp_s: float = 1.0
    description: str = ""
    position_m: tuple[float, float, float] = (0.0, 0.0, 0.0)
    reference_distance_m: float = 3.0

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise ConfigError(f"MagEvent.kind (={self.kind!r}) must be one of {', '.join(_KINDS)}")
        if self.kind == "landmark" and not (np.all(np.isfinite(self.position_m)) and self.reference_distance_m > 0):
            raise ConfigError("MagEvent: a landmark needs a finite position_m and reference_distance_m > 0")
        if self.kind in _TRANSIENT and not self.duration_s > 2.0 * self.ramp_s:
            raise ConfigError(f"MagEvent.duration_s (={self.duration_s}) must exceed 2 × ramp_s (={self.ramp_s})")
        if len(self.vector_ut) != 3 or not np.all(np.isfinite(self.vector_ut)):
            raise ConfigError(f"MagEvent.vector_ut (={self.vector_ut!r}) must be 3 finite numbers (µT)")
        object.__setattr__(self, "vector_ut", tuple(float(v) for v in self.vector_ut))

    @property
    def t_end_s(self) -> float:
        """End time of a transient event (s); for a hard-iron change the end of its ramp."""
        return self.t_start_s + (self.duration_s if self.kind in _TRANSIENT else self.ramp_s)

    @property
    def magnitude_ut(self) -> float:
        """``‖vector_ut‖`` in µT."""
        return float(np.linalg.norm(self.vector_ut))

    def envelope(self, t: FloatArray) -> FloatArray:
        """Weight in [0, 1] of the event at times ``t`` (s)."""
        if self.kind == "hard_iron_change":
            return smootherstep((t - self.t_start_s) / self.ramp_s)[0]
        rise = 0.5 - 0.5 * np.cos(np.pi * np.clip((t - self.t_start_s) / self.ramp_s, 0.0, 1.0))
        fall = 0.5 - 0.5 * np.cos(np.pi * np.clip((self.t_end_s - t) / self.ramp_s, 0.0, 1.0))
        return np.minimum(rise, fall)

    def as_dict(self) -> dict[str, Any]:
        """JSON-friendly dict (for recording truth)."""
        return {
            "kind": self.kind,
            "t_start_s": self.t_start_s,
            "t_end_s": self.t_end_s,
            "duration_s": self.duration_s,
            "ramp_s": self.ramp_s,
            "vector_ut": list(self.vector_ut),
            "magnitude_ut": self.magnitude_ut,
            "description": self.description,
            **({"position_m": list(self.position_m), "reference_distance_m": self.reference_distance_m}
               if self.kind == "landmark" else {}),
        }  # fmt: skip

    def dipole_field_ned(self, position_ned: FloatArray) -> FloatArray:
        """A landmark's field (N, 3) µT, NED, at vehicle positions (N, 3) m."""
        r = position_ned - np.asarray(self.position_m)
        dist = np.maximum(np.linalg.norm(r, axis=1, keepdims=True), 0.5)  # not inside the source
        r_hat = r / dist
        # On the axis at the reference distance the field is 2 m / d³ (μ₀/4π absorbed): m = B_ref d³ / 2.
        moment = np.asarray(self.vector_ut) * self.reference_distance_m**3 / 2.0
        return (3.0 * (r_hat @ moment)[:, None] * r_hat - moment) / dist**3


def apply_events(
    events: tuple[MagEvent, ...], t: FloatArray, hard_iron0: FloatArray, position_ned: FloatArray | None = None
) -> tuple[FloatArray, FloatArray, np.ndarray]:
    """Disturbance field in NED (N,3) µT, hard-iron history (N,3) µT and the ``mag_disturbed`` flag (N,).

    ``position_ned`` (N, 3) m, the vehicle's position, is needed for landmarks.
    """
    n = t.shape[0]
    disturbance = np.zeros((n, 3))
    hard = np.tile(hard_iron0, (n, 1))
    disturbed = np.zeros(n, dtype=bool)
    for ev in events:
        vec = np.asarray(ev.vector_ut)
        if ev.kind == "landmark":
            if position_ned is None:
                raise ConfigError("a landmark event needs the vehicle's positions")
            dipole = ev.dipole_field_ned(position_ned)
            disturbance += dipole
            disturbed |= np.linalg.norm(dipole, axis=1) > 0.02 * ev.magnitude_ut
            continue
        w = ev.envelope(t)
        if ev.kind == "disturbance":
            disturbance += w[:, None] * vec
        else:
            hard += w[:, None] * vec
        if ev.kind in _TRANSIENT:
            disturbed |= w > 0.0
    return disturbance, hard, disturbed
