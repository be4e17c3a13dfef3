"""GNSS course as a heading reference: σ from speed, the straight / steady / fast-enough tests."""

from __future__ import annotations

import math

import numpy as np
import pytest

from headingkit.errors import ConfigError, InputError
from headingkit.gnss import GnssCourse, GnssFixes, GnssSettings, course_references, course_sigma_rad


def test_sigma_grows_as_speed_falls() -> None:
    s = GnssSettings(velocity_sigma_mps=0.1, sigma_floor_deg=0.3)
    sigma = np.degrees(course_sigma_rad([20.0, 5.0, 1.0, 0.0], s))
    assert sigma[0] < sigma[1] < sigma[2] and math.isinf(sigma[3])
    assert sigma[1] == pytest.approx(math.degrees(math.hypot(0.1 / 5.0, math.radians(0.3))))
    assert sigma[0] >= 0.3  # the floor


def test_each_test_rejects_what_it_should() -> None:
    t = np.arange(8.0) * 0.2
    course = np.radians([10.0, 10.1, 10.2, 10.3, 40.0, 40.1, 40.2, np.nan])
    speed = np.array([10.0, 10.0, 2.0, 10.0, 10.0, 10.0, 10.0, 10.0])
    yaw = np.radians([0.0, 0.0, 0.0, 0.0, 0.0, 10.0, 0.0, 0.0])
    ref = course_references(GnssFixes(t, course, speed), yaw, GnssSettings())
    # 2: too slow; 4: course jumped 30° in 0.2 s; 5: turning at 10°/s; 7: no course
    assert ref.valid.tolist() == [True, True, False, True, False, False, True, False]
    assert np.isinf(ref.sigma_rad[~ref.valid]).all() and np.isfinite(ref.sigma_rad[ref.valid]).all()
    assert len(ref.usable()) == 4


def test_blocks_continue_with_the_previous_fix() -> None:
    t = np.array([0.0, 0.2, 0.4])
    course = np.radians([10.0, 10.1, 60.0])
    speed = np.full(3, 8.0)
    whole = course_references(GnssFixes(t, course, speed), np.zeros(3))
    head = course_references(GnssFixes(t[:2], course[:2], speed[:2]), np.zeros(2))
    tail = course_references(GnssFixes(t[2:], course[2:], speed[2:]), np.zeros(1), previous=(0.2, course[1]))
    assert np.concatenate([head.valid, tail.valid]).tolist() == whole.valid.tolist() == [True, True, False]
    # across north: 359.9° → 0.1° is steady
    wrap = course_references(GnssFixes([0.0, 0.2], np.radians([359.9, 0.1]), [8.0, 8.0]), np.zeros(2))
    assert wrap.valid.all()


def test_bad_shapes_and_settings() -> None:
    with pytest.raises(InputError, match="speed_mps"):
        GnssFixes([0.0, 1.0], [0.0, 0.0], [1.0])
    with pytest.raises(ConfigError, match="min_speed_mps"):
        GnssSettings(min_speed_mps=-1.0)
    assert len(GnssCourse.empty()) == 0 and len(GnssFixes.empty()) == 0
    both = GnssFixes.concatenate([GnssFixes([0.0], [1.0], [2.0]), GnssFixes([1.0], [1.5], [3.0], [52.0], [13.0])])
    assert len(both) == 2 and np.isnan(both.latitude_deg[0]) and both.latitude_deg[1] == 52.0
    assert len(both.between(0.5, 1.0)) == 1
