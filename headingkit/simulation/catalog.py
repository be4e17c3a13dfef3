"""The simulator's scenarios and fixed defaults, as plain constants (no numerics imported).

The command line lists and checks scenario names before it imports the simulator, so ``--help`` and a wrong
``--scenario`` answer at once; :mod:`headingkit.simulation.scenarios` builds them. A new scenario gets its default
length here and its construction there.
"""

from __future__ import annotations

DEFAULT_LOCATION = (52.52, 13.40, 34.0)
"""Berlin: latitude, longitude (deg), altitude (m)."""
DEFAULT_DECIMAL_YEAR = 2026.5
"""Fixed WMM epoch so simulations are deterministic."""

DEFAULT_DURATION_S: dict[str, float] = {
    "drive": 120.0,
    "hard-iron-change": 600.0,
    "transient-disturbances": 600.0,
    "disturbance": 120.0,
    "tumble": 120.0,
    "ground-calibration": 240.0,
    "mounting-error": 300.0,
    "fast-laps": 240.0,
    "sensor-dropout": 120.0,
    "clock-steps": 120.0,
    "attached-magnet": 240.0,
    "magnetic-landmark": 240.0,
}
SCENARIOS: tuple[str, ...] = tuple(DEFAULT_DURATION_S)
"""Every scenario name, in the order above."""
