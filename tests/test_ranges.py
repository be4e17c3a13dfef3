"""The one range check: its message format, and that every settings object reports through it."""

from __future__ import annotations

import ast
import math
import re
from pathlib import Path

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
        (lambda: FusionSettings(update_rate_hz=0.0), "fusion.update_rate_hz (=0.0) must be in (0.0, 1000.0]"),
        (lambda: FusionSettings(max_block_samples=2.0), "fusion.max_block_samples (=2.0) must be an integer"),
        (lambda: RecalSettings(persist_s=-1.0), "recalibration.persist_s (=-1.0) must be in (0.0, 3600.0]"),
        (lambda: RecalSettings(bin_capacity=2.5), "recalibration.bin_capacity (=2.5) must be an integer"),
        (lambda: RecordingSettings(zstd_level=30), "recording.zstd_level (=30) must be in [1, 19]"),
        (lambda: CanSettings(max_acc=-1.0), "can.max_acc (=-1.0) must be in [1.0, 10000.0]"),
        (lambda: CanOutputSettings(priority=8), "can_output.priority (=8) must be in [0, 7]"),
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


def test_no_settings_object_writes_its_own_range_message() -> None:
    """Every ``__post_init__`` in the package reports ranges through check_range: none spells "must be in" itself,
    and no module keeps a private range checker."""
    root = Path(__file__).resolve().parents[1] / "headingkit"
    offenders = []
    for path in sorted(root.rglob("*.py")):
        if path.name == "ranges.py":
            continue
        tree = ast.parse(path.read_text(encoding="utf-8"))
        for node in ast.walk(tree):
            if isinstance(node, ast.FunctionDef) and node.name in ("_check", "_check_range", "check_range"):
                offenders.append(f"{path.name}: own range checker {node.name}")
            if isinstance(node, ast.FunctionDef) and node.name == "__post_init__":
                for inner in ast.walk(node):
                    if (
                        isinstance(inner, ast.Constant)
                        and isinstance(inner.value, str)
                        and "must be in " in inner.value
                    ):
                        offenders.append(f"{path.name}:{inner.lineno}: {inner.value!r}")
    assert offenders == []
