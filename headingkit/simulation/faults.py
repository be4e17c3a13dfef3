"""Sensor and clock faults of a simulated drive: when the IMU goes silent, a signal freezes, the IMU resets, the
host clock steps.

A schedule only (times in vehicle seconds); the bus adapter (:func:`headingkit.canbus.faults.with_bus_faults`)
applies it to the CAN frames, so every fault reaches headingkit the way it would on a vehicle: through the bus.

Scenarios:

* ``sensor-dropout`` — the IMU stops sending for :data:`DROPOUT_S` at 40 % of the drive and restarts after it with
  its counters back at zero (a reset); at 70 % the magnetometer's frame freezes at its last value for
  :data:`FROZEN_S` (a stuck sensor: same payload, counter included).
* ``clock-steps`` — the host clock (the frame timestamps) steps forward by :data:`CLOCK_STEP_S` at 30 % of the drive
  and back by as much at 60 %.
"""

from __future__ import annotations

from dataclasses import dataclass

__all__ = ["CLOCK_STEP_S", "DROPOUT_S", "FROZEN_S", "SensorFaults", "scenario_faults"]

DROPOUT_S = 5.0
"""How long the IMU is silent in ``sensor-dropout``, s."""
FROZEN_S = 10.0
"""How long the magnetometer's frame stays frozen in ``sensor-dropout``, s."""
CLOCK_STEP_S = 5.0
"""Size of the host clock steps in ``clock-steps``, s."""


@dataclass(frozen=True, slots=True)
class SensorFaults:
    """What goes wrong, in vehicle time (s).

    Attributes:
        silent: ``(start, end)`` windows in which the IMU sends nothing.
        resets: times at which the IMU restarts (its rolling counters begin again at 0).
        frozen: ``(sensor, start, end)``: the sensor's frame repeats its last payload (``"gyro"``, ``"accel"``,
            ``"mag"``).
        clock_steps: ``(time, step)``: from ``time`` on, frame timestamps are ``step`` s later (negative: earlier).
    """

    silent: tuple[tuple[float, float], ...] = ()
    resets: tuple[float, ...] = ()
    frozen: tuple[tuple[str, float, float], ...] = ()
    clock_steps: tuple[tuple[float, float], ...] = ()


def scenario_faults(scenario: str, duration_s: float) -> SensorFaults | None:
    """The fault schedule of ``scenario`` (None: a scenario without faults)."""
    if scenario == "sensor-dropout":
        start = round(0.4 * duration_s, 3)
        frozen = round(0.7 * duration_s, 3)
        return SensorFaults(
            silent=((start, start + DROPOUT_S),),
            resets=(start + DROPOUT_S,),
            frozen=(("mag", frozen, frozen + FROZEN_S),),
        )
    if scenario == "clock-steps":
        return SensorFaults(
            clock_steps=((round(0.3 * duration_s, 3), CLOCK_STEP_S), (round(0.6 * duration_s, 3), -CLOCK_STEP_S))
        )
    return None
