"""The one range check: its message format, and that every settings object reports through it."""

from __future__ import annotations

import math
import re

import pytest

from headingkit.calibration.fitting import FitSettings
from headingkit.canbus.settings import CanOutputSettings, CanSettings, SignalMapping
from headingkit.errors import ConfigError
from headingkit.fusion.settings import FusionSettings
from headingkit.ranges import check_range, format_interval
from headingkit.recal.settings import RecalSettings
from headingkit.recording.settings import RecordingSettings


@pytest.mark.parametrize(
    ("value", "kwargs", "message"),
    [
        (-1.0, {"low_open": True}, "S.x (=-1.0) must be in (0.0, 10.0]"),
        (10.0, {"high_open": True}, "S.x (=10.0) must be in [0.0, 10.0)"),
        (math.nan, {}, "S.x (=nan) must be in [0.0, 10.0]"),
        (math.inf, {}, "S.x (=inf) must be in [0.0, 10.0]"),
        (True, {}, "S.x (=True) must be a number in [0.0, 10.0]"),
        ("3", {}, "S.x (='3') must be a number in [0.0, 10.0]"),
        (2.5, {"integer": True}, "S.x (=2.5) must be an integer in [0.0, 10.0]"),
        (11, {"note": " (0 = off)"}, "S.x (=11) must be in [0.0, 10.0] (0 = off)"),
    ],
)
def test_out_of_range_values_are_named_with_value_and_interval(value: object, kwargs: dict, message: str) -> None:
    with pytest.raises(ConfigError, match="^" + re.escape(message) + "$"):
        check_range("S", "x", value, 0.0, 10.0, **kwargs)


@pytest.mark.parametrize(("value", "kwargs"), [(0.0, {}), (10, {}), (5, {"integer": True}), (1e-9, {"low_open": True})])
def test_values_inside_pass(value: object, kwargs: dict) -> None:
    check_range("S", "x", value, 0.0, 10.0, **kwargs)


def test_infinity_only_where_the_interval_is_closed_at_infinity() -> None:
    check_range("S", "x", math.inf, 0.0, math.inf)
    with pytest.raises(ConfigError, match=r"must be in \[0.0, inf\)"):
        check_range("S", "x", math.inf, 0.0, math.inf, high_open=True)
    assert format_interval(-math.inf, 1, low_open=True) == "(-inf, 1]"


@pytest.mark.parametrize(
    ("make", "prefix"),
    [
        (lambda: FusionSettings(update_rate_hz=0.0), "FusionSettings.update_rate_hz (=0.0) must be in (0.0, 1000.0]"),
        (lambda: FusionSettings(max_block_samples=2.0), "FusionSettings.max_block_samples (=2.0) must be an integer"),
        (lambda: RecalSettings(persist_s=-1.0), "RecalSettings.persist_s (=-1.0) must be in (0.0, 3600.0]"),
        (lambda: RecalSettings(bin_capacity=2.5), "RecalSettings.bin_capacity (=2.5) must be an integer"),
        (lambda: RecordingSettings(zstd_level=30), "RecordingSettings.zstd_level (=30) must be in [1, 19]"),
        (lambda: CanSettings(max_acc=-1.0), "CanSettings.max_acc (=-1.0) must be in [1.0, 10000.0]"),
        (lambda: CanOutputSettings(priority=8), "CanOutputSettings.priority (=8) must be in [0, 7]"),
        (
            lambda: SignalMapping(message="M", signals=("x", "y", "z"), unit="deg/s", timeout_ms=0.0),
            "SignalMapping.timeout_ms (=0.0) must be in [1.0, 10000.0]",
        ),
        (lambda: FitSettings(planar_ratio=2.0), "FitSettings.planar_ratio (=2.0) must be in [0.0, 1.0]"),
    ],
)
def test_every_settings_object_uses_the_one_format(make: object, prefix: str) -> None:
    with pytest.raises(ConfigError) as info:
        make()  # type: ignore[operator]
    assert str(info.value).startswith(prefix)
