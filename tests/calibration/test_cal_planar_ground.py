"""Yaw-only data (tilt ≤ 5°): never garbage — a reduced model or a named refusal; with WMM, the ground model."""

from __future__ import annotations

import numpy as np
import pytest

from headingkit.calibration import FitSettings, fit
from headingkit.calibration.sampling import SEED_SOFT_IRON, sample_static, tilt_heading_deg
from headingkit.conventions import field_ned, quat_to_euler, rotation_z
from headingkit.errors import CalibrationError

H, DIP = 50.0, 64.0
HARD = np.array([12.0, -7.0, 25.0])  # includes a large z hard iron (half of H)


@pytest.fixture(scope="module")
def drive():
    # 2000 quasi-static samples: uniform yaw, roll/pitch within ±5°, σ 0.1 µT mag and 0.02 m/s² accel noise.
    return sample_static(
        2000,
        soft_iron=SEED_SOFT_IRON,
        hard_iron=HARD,
        field_strength=H,
        dip_deg=DIP,
        noise=0.1,
        acc_noise=0.02,
        attitudes="planar",
        max_tilt_deg=5.0,
        seed=7,
    )


def _heading_errors(cal, drive) -> np.ndarray:
    """Heading error (deg) of the calibration on the noise-free readings at the drive's attitudes."""
    clean = drive.field_body @ SEED_SOFT_IRON.T + HARD
    roll, pitch, yaw = quat_to_euler(drive.quat_nb)
    psi = tilt_heading_deg(cal.apply(clean), roll, pitch)
    return (psi - np.degrees(yaw) + 180.0) % 360.0 - 180.0


def test_planar_without_reference_gives_reduced_model(drive) -> None:
    cal = fit(drive.mag)
    assert cal.model == "planar" and "planar" in cal.reason
    assert any("unobservable" in w for w in cal.warnings)
    # Hard-iron x/y within 1 % of H (issue bound; measured 0.1–0.2 %). z is not estimated (left 0, said so).
    assert np.all(np.abs(cal.hard_iron[:2] - HARD[:2]) <= 0.01 * H)
    assert cal.hard_iron[2] == 0.0
    # Level heading from the horizontal terms alone: the 5° of tilt in the data (Z·sin 5° ≈ 4 µT of horizontal
    # disturbance) limits it; measured max 0.2–1.0° over seeds, so 2° is the bound that says "usable, not garbage".
    yaw = np.radians(np.arange(0.0, 360.0, 5.0))
    h_level = np.array([rotation_z(y).T @ field_ned(H, np.radians(DIP)) for y in yaw])
    c = cal.apply(h_level @ SEED_SOFT_IRON.T + HARD)
    err = (np.degrees(np.arctan2(-c[:, 1], c[:, 0])) - np.degrees(yaw) + 180.0) % 360.0 - 180.0
    assert np.max(np.abs(err)) <= 2.0


@pytest.mark.parametrize("model", ["full", "diag", "offset"])
def test_planar_data_refuses_sphere_models_by_name(drive, model: str) -> None:
    with pytest.raises(CalibrationError) as info:
        fit(drive.mag, model=model)
    assert info.value.reason == "planar_data"


def test_ground_model_full_hard_iron_and_heading(drive) -> None:
    # the estimation noise alone (the 1° prior on the unobservable yaw alignment is checked below)
    cal = fit(drive.mag, accel=drive.acc, field_strength=H, dip_deg=DIP, settings=FitSettings(unobservable_yaw_deg=0.0))
    assert cal.model == "ground" and "ground" in cal.reason
    assert "lower K_c convention" in cal.reason  # the seed's K_e is lower-triangular (residual 0.09 vs 0.18 µT)
    # z hard iron within 2 % of H (issue 7 bound; measured 0.1 %), x/y within 1 %.
    assert abs(cal.hard_iron[2] - HARD[2]) <= 0.02 * H
    assert np.all(np.abs(cal.hard_iron[:2] - HARD[:2]) <= 0.01 * H)
    err = _heading_errors(cal, drive)
    # Heading ≤ 0.5° (issue 7 bound, here as the max over all attitudes; measured max 0.05°, RMS 0.02°).
    assert np.max(np.abs(err)) <= 0.5
    np.testing.assert_allclose(cal.soft_iron @ SEED_SOFT_IRON, np.eye(3), atol=5e-3)
    assert cal.expected_heading_error_deg < 0.1
    # by default a yaw-only fit's expected error includes what such a drive cannot see: the rotation about the
    # vertical (1° of magnetometer alignment), added in quadrature
    default = fit(drive.mag, accel=drive.acc, field_strength=H, dip_deg=DIP)
    assert default.expected_heading_error_deg == pytest.approx(np.hypot(cal.expected_heading_error_deg, 1.0))


def test_ground_beats_planar_when_tilted(drive) -> None:
    planar = fit(drive.mag)
    ground = fit(drive.mag, accel=drive.acc, field_strength=H, dip_deg=DIP, model="ground")
    # Without the vertical terms, 5° of tilt at 64° dip costs degrees of heading (measured ~9° max).
    assert np.max(np.abs(_heading_errors(planar, drive))) > 5 * np.max(np.abs(_heading_errors(ground, drive)))


def test_ground_needs_its_references(drive) -> None:
    with pytest.raises(CalibrationError) as info:
        fit(drive.mag, accel=drive.acc, field_strength=H, model="ground")
    assert info.value.reason == "missing_reference" and "dip_deg" in str(info.value)


def test_vehicle_that_never_turned_is_refused() -> None:
    s = sample_static(500, hard_iron=HARD, field_strength=H, dip_deg=DIP, noise=0.1, attitudes="planar", seed=3)
    keep = np.radians(0) <= quat_to_euler(s.quat_nb)[2]  # only half the compass (yaw ≥ 0)
    with pytest.raises(CalibrationError) as info:
        fit(s.mag[keep])
    assert info.value.reason in {"insufficient_coverage", "not_ellipsoid", "ill_conditioned"}


def test_symmetric_convention_for_symmetric_soft_iron() -> None:
    """A yaw-only drive cannot see a rotation about the vertical: the convention must match the sensor."""
    from headingkit.calibration import FitSettings

    sym = np.array([[1.05, 0.04, -0.03], [0.04, 0.96, 0.02], [-0.03, 0.02, 1.01]])
    s = sample_static(
        2000,
        soft_iron=sym,
        hard_iron=HARD,
        field_strength=H,
        dip_deg=DIP,
        noise=0.1,
        acc_noise=0.02,
        attitudes="planar",
        seed=8,
    )
    clean = s.field_body @ sym.T + HARD
    roll, pitch, yaw = quat_to_euler(s.quat_nb)

    def max_err(cal) -> float:
        psi = tilt_heading_deg(cal.apply(clean), roll, pitch)
        return float(np.max(np.abs((psi - np.degrees(yaw) + 180.0) % 360.0 - 180.0)))

    lower = fit(s.mag, accel=s.acc, field_strength=H, dip_deg=DIP, settings=FitSettings(ground_convention="lower"))
    symmetric = fit(
        s.mag, accel=s.acc, field_strength=H, dip_deg=DIP, settings=FitSettings(ground_convention="symmetric")
    )
    auto = fit(s.mag, accel=s.acc, field_strength=H, dip_deg=DIP)
    assert symmetric.model == "ground"
    assert max_err(symmetric) <= 0.5  # measured 0.03°
    assert max_err(lower) > 1.0  # the lower-triangular frame is off by the soft iron's rotation (measured 2.8°)
    # auto fits both and keeps the smaller sensor-space residual (measured 0.088 vs 0.099 µT): here symmetric.
    assert "symmetric K_c convention" in auto.reason
    np.testing.assert_array_equal(auto.soft_iron, symmetric.soft_iron)
    assert abs(symmetric.hard_iron[2] - HARD[2]) <= 0.02 * H


def test_dynamic_acceleration_is_refused_not_garbage(drive) -> None:
    """Driving accelerations (here ±0.2 g lateral/longitudinal) make the gravity direction useless for tilt."""
    rng = np.random.default_rng(5)
    acc = drive.acc.copy()
    acc[:, :2] += rng.normal(scale=2.0, size=(len(acc), 2))
    with pytest.raises(CalibrationError) as info:
        fit(drive.mag, accel=acc, model="ground", field_strength=H, dip_deg=DIP)
    assert info.value.reason in {"poorly_determined", "ill_conditioned"}
    # auto falls back to planar (horizontal terms only) and says why and what would help
    cal = fit(drive.mag, accel=acc, field_strength=H, dip_deg=DIP)
    assert cal.model == "planar" and "ground fit was refused" in cal.reason
    assert any("gx,gy,gz" in w for w in cal.warnings)
