"""The one range check of every settings object, with one message format.

Every stage's settings dataclass validates its numeric fields in ``__post_init__`` through :func:`check_range`, so
a bad value reads the same wherever it comes from (a TOML key, a keyword argument, a command-line option)::

    fusion.update_rate_hz (=-1.0) must be in (0.0, 1000.0]
    recording.chunk_size_kb (=1.5) must be an integer in [16, 65536]
    recalibration.persist_s (='3') must be a number in (0.0, 3600.0]

The owner is the settings' vehicle-config section (``fusion``, ``recalibration``, ``recording``, ``can``,
``can_output``, ``location``, ``mounting``, ``gnss``), so the message names the TOML key to fix; settings that are
no section of their own (``SignalMapping``, ``FitSettings``, ``GnssErrors``, …) are named by their class.

Rules: booleans are not numbers; NaN is never in range; an infinite value is in range only when the interval is
closed at that infinity (``high=math.inf``, ``high_open=False``).
"""

from __future__ import annotations

import math
import numbers

from headingkit.errors import ConfigError

__all__ = ["check_range", "format_interval"]


def _bound(x: float) -> str:
    if isinstance(x, float) and math.isinf(x):
        return "inf" if x > 0 else "-inf"
    return repr(x)


def format_interval(low: float, high: float, *, low_open: bool = False, high_open: bool = False) -> str:
    """``[low, high]`` with ``(``/``)`` on open ends, e.g. ``(0.0, 1000.0]``."""
    return f"{'(' if low_open else '['}{_bound(low)}, {_bound(high)}{')' if high_open else ']'}"


def check_range(
    owner: str,
    name: str,
    value: object,
    low: float,
    high: float,
    *,
    low_open: bool = False,
    high_open: bool = False,
    integer: bool = False,
    note: str = "",
) -> None:
    """Raise :class:`ConfigError` unless ``value`` is a number (an int with ``integer``) inside the interval.

    Args:
        owner: the settings' config section (``"fusion"``) or class (``"FitSettings"``), named with the field.
        name: the field.
        value: the value to check (any object: a wrong type is reported, not raised as ``TypeError``).
        low, high: the bounds, in the field's unit (``math.inf`` for none).
        low_open, high_open: exclude that bound.
        integer: the field takes whole numbers only.
        note: appended to the message, e.g. ``" (0 = off)"``.

    Raises:
        ConfigError: ``"{owner}.{name} (={value!r}) must be in [low, high]"`` (``"must be a number in …"`` /
            ``"must be an integer in …"`` when the type is wrong).
    """
    interval = format_interval(low, high, low_open=low_open, high_open=high_open)
    wanted = numbers.Integral if integer else numbers.Real
    if isinstance(value, bool) or not isinstance(value, wanted):
        kind = "an integer" if integer else "a number"
        raise ConfigError(f"{owner}.{name} (={value!r}) must be {kind} in {interval}{note}")
    x = float(value)
    inside = (x > low if low_open else x >= low) and (x < high if high_open else x <= high)
    if math.isnan(x) or not inside:
        raise ConfigError(f"{owner}.{name} (={value!r}) must be in {interval}{note}")
