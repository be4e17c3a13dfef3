"""Built-in simulator: a ground-vehicle drive with true attitude, sensor errors and magnetic events.

Pure numerics (no CAN, no files): :func:`simulate` returns a :class:`SimulatedDrive` with IMU + magnetometer samples
and the truth behind them; :func:`simulate_stream` the same drive as a :class:`DriveStream`, made piece by piece as
it is read (a day of driving in bounded memory). :mod:`headingkit.canbus.emitter` turns either into CAN frames.

>>> from headingkit.simulation import simulate
>>> drive = simulate("drive", duration_s=60.0, seed=1)
>>> drive.gyr.shape, drive.acc.shape, drive.mag.shape   # (N, 3) each, N = 60 s × 200 Hz + 1
((12001, 3), (12001, 3), (12001, 3))
"""

from typing import TYPE_CHECKING

from headingkit._lazy import lazy_exports

__all__ = [
    "DEFAULT_DECIMAL_YEAR",
    "DEFAULT_DURATION_S",
    "DEFAULT_LOCATION",
    "SCENARIOS",
    "DriveStream",
    "MagEvent",
    "SensorErrors",
    "SimulatedDrive",
    "simulate",
    "simulate_stream",
    "vehicle_errors",
]

if TYPE_CHECKING:
    from headingkit.simulation.catalog import DEFAULT_DECIMAL_YEAR, DEFAULT_DURATION_S, DEFAULT_LOCATION, SCENARIOS
    from headingkit.simulation.drive import SimulatedDrive
    from headingkit.simulation.events import MagEvent
    from headingkit.simulation.generator import DriveStream
    from headingkit.simulation.scenarios import simulate, simulate_stream, vehicle_errors
    from headingkit.simulation.sensors import SensorErrors

__getattr__ = lazy_exports(
    __name__,
    {
        "DEFAULT_DECIMAL_YEAR": "catalog",
        "DEFAULT_DURATION_S": "catalog",
        "DEFAULT_LOCATION": "catalog",
        "SCENARIOS": "catalog",
        "SimulatedDrive": "drive",
        "MagEvent": "events",
        "DriveStream": "generator",
        "simulate": "scenarios",
        "simulate_stream": "scenarios",
        "vehicle_errors": "scenarios",
        "SensorErrors": "sensors",
    },
)
