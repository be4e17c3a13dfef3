"""The shortcuts of the monitoring path give exactly (bit for bit) what the plain computations give.

The online monitor runs at ~10 Hz per vehicle for whole drives, so a few expressions are evaluated in a cheaper but
identical form: a calibration's combined matrix formed once, the first due sample found vectorised, the window size
returned by the push. These tests compare each with the plain form using exact equality — the point of the
shortcut is that nothing changes, not that it is close.
"""

from __future__ import annotations

import copy
import math
import pickle

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from headingkit.calibration import Calibration
from headingkit.conventions import quat_from_euler, quat_to_matrix
from headingkit.recal import RecalSettings
from headingkit.recal.monitor import DriftMonitor, MonitorSample, _OneSampleApply
from headingkit.recal.residual import SlidingMedian


def _random_calibration(rng: np.random.Generator) -> Calibration:
    rotation = quat_to_matrix(quat_from_euler(*rng.uniform(-0.3, 0.3, 3)))
    soft = np.tril(rng.normal(0.0, 0.1, (3, 3))) + np.eye(3)
    return Calibration(
        soft_iron=soft, hard_iron=rng.normal(0.0, 20.0, 3), rotation=rotation, field_strength=50.0, model="full"
    )


class _PlainCalibration:
    """A CalibrationLike that is not a :class:`Calibration` (the monitor must call its own ``apply``)."""

    def __init__(self, cal: Calibration) -> None:
        self.cal = cal
        self.soft_iron, self.hard_iron, self.rotation = cal.soft_iron, cal.hard_iron, cal.rotation
        self.field_strength, self.residual_rms = cal.field_strength, cal.residual_rms
        self.calls = 0

    def apply(self, mag: np.ndarray) -> np.ndarray:
        self.calls += 1
        return self.cal.apply(mag) + 1.0  # deliberately different, so that the test sees which path ran


def test_one_sample_apply_is_calibration_apply_bit_for_bit() -> None:
    rng = np.random.default_rng(7)
    for _ in range(20):
        cal = _random_calibration(rng)
        fast = _OneSampleApply(cal)
        for raw in rng.normal(0.0, 60.0, (50, 3)):
            assert fast(raw).tobytes() == cal.apply(raw).tobytes()
        several = rng.normal(0.0, 60.0, (4, 3))  # not one sample: goes through apply itself
        assert fast(several).tobytes() == cal.apply(several).tobytes()
        raw = rng.normal(0.0, 60.0, 3)  # a copied monitor (Recalibrator.copy, pickled state) keeps the same numbers
        for other in (copy.deepcopy(fast), pickle.loads(pickle.dumps(fast))):
            assert other(raw).tobytes() == cal.apply(raw).tobytes()


def test_one_sample_apply_uses_apply_of_any_other_calibration() -> None:
    plain = _PlainCalibration(_random_calibration(np.random.default_rng(1)))
    raw = np.array([10.0, -20.0, 30.0])
    assert np.array_equal(_OneSampleApply(plain)(raw), plain.cal.apply(raw) + 1.0)
    assert plain.calls == 1


def test_first_due_equals_due_applied_to_each_sample() -> None:
    rng = np.random.default_rng(3)
    mon = DriftMonitor(Calibration.identity(50.0), RecalSettings(monitor_rate_hz=10.0))
    empty = np.array([], dtype=float)
    assert mon.first_due(empty) == 0
    mon.push(0.0, np.array([50.0, 0.0, 0.0]), None, True)
    assert mon.first_due(empty) == 0
    for _ in range(200):
        # jittered 200 Hz times, sometimes with a step back, around the 0.1 s decimation boundary
        t = np.cumsum(rng.uniform(-0.001, 0.01, int(rng.integers(1, 40))))
        expected = next((k for k, tk in enumerate(t.tolist()) if mon.due(tk)), len(t))
        assert mon.first_due(t) == expected
    assert mon.first_due(np.array([0.0, 0.05, math.nan])) == 3  # nan is never due


def test_every_sample_is_due_without_decimation() -> None:
    mon = DriftMonitor(Calibration.identity(50.0), RecalSettings(monitor_rate_hz=0.0))
    mon.push(0.0, np.array([50.0, 0.0, 0.0]), None, True)
    assert mon.due(0.0)
    assert mon.first_due(np.array([0.0, 0.001])) == 0


@given(st.lists(st.floats(-1e3, 1e3), min_size=1, max_size=60), st.floats(0.5, 20.0))
def test_sliding_median_push_returns_the_window_size(values: list[float], window: float) -> None:
    med = SlidingMedian(window)
    for k, v in enumerate(values):
        assert med.push(0.5 * k, v) == len(med)
        assert len(med) == sum(1 for j in range(k + 1) if 0.5 * j > 0.5 * k - window)


def test_monitor_sample_is_immutable() -> None:
    sample = MonitorSample(0.0, 0.01, math.nan, math.nan, 0.5, math.nan, 0.0, False, False)
    with pytest.raises(AttributeError):
        sample.level = 2.0  # type: ignore[misc]
    assert sample.deviation == 0.5
