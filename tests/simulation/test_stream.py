"""A drive made piece by piece (:func:`simulate_stream`) equals the drive made at once (:func:`simulate`)."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from headingkit.simulation import SCENARIOS, SimulatedDrive, simulate, simulate_stream
from headingkit.simulation.gnss import SimulatedGnss
from headingkit.simulation.profiles import StepPlan


def _per_sample(drive: SimulatedDrive) -> dict[str, np.ndarray]:
    return {
        f.name: getattr(drive, f.name)
        for f in dataclasses.fields(drive)
        if isinstance(getattr(drive, f.name), np.ndarray) and f.name != "mounting"
    }


def _fixes(gnss: SimulatedGnss) -> dict[str, np.ndarray]:
    return {f.name: getattr(gnss, f.name) for f in dataclasses.fields(gnss) if f.name not in ("rate_hz", "errors")}


def _assert_pieces_equal_whole(pieces: list[SimulatedDrive], whole: SimulatedDrive) -> None:
    # Bit for bit: every sample is computed from the same numbers in the same order whatever piece it falls in, so a
    # seam (a carried distance, bias walk, GNSS track or random stream position off by one) shows as a difference.
    assert sum(len(p) for p in pieces) == len(whole)
    for name, values in _per_sample(whole).items():
        np.testing.assert_array_equal(np.concatenate([getattr(p, name) for p in pieces]), values, err_msg=name)
    if whole.gnss is None:
        assert all(p.gnss is None for p in pieces)
        return
    for name, values in _fixes(whole.gnss).items():
        joined = np.concatenate([getattr(p.gnss, name) for p in pieces if p.gnss is not None])
        np.testing.assert_array_equal(joined, values, err_msg=f"gnss.{name}")


@pytest.mark.parametrize("scenario", SCENARIOS)
@pytest.mark.parametrize("size", [2, 7, 613])
def test_pieces_of_any_size_equal_the_whole_drive(scenario: str, size: int) -> None:
    stream = simulate_stream(scenario, duration_s=20.0, seed=4, rate_hz=50.0, gnss_rate_hz=5.0)
    whole = simulate(scenario, duration_s=20.0, seed=4, rate_hz=50.0, gnss_rate_hz=5.0)
    _assert_pieces_equal_whole(list(stream.chunks(size)), whole)


def test_single_samples_and_the_default_pieces_equal_the_whole_drive() -> None:
    # One sample a piece: every sample is a seam. The default pieces (4096 samples) of a 60 s drive at 200 Hz.
    kwargs = {"duration_s": 8.0, "seed": 2, "rate_hz": 100.0, "gnss_rate_hz": 10.0}
    _assert_pieces_equal_whole(list(simulate_stream("drive", **kwargs).chunks(1)), simulate("drive", **kwargs))
    stream = simulate_stream("hard-iron-change", duration_s=60.0, seed=1)
    pieces = list(stream)
    assert len(pieces) == 3 and len(pieces[0]) == 4096
    _assert_pieces_equal_whole(pieces, simulate("hard-iron-change", duration_s=60.0, seed=1))


def test_pieces_are_in_vehicle_time_and_every_iteration_is_the_same() -> None:
    stream = simulate_stream("drive", duration_s=30.0, seed=3, rate_hz=20.0)
    first, second = list(stream.chunks(100)), list(stream.chunks(100))
    assert [p.t[0] for p in first] == pytest.approx([k * 100 / 20.0 for k in range(len(first))])
    for a, b in zip(first, second, strict=True):
        np.testing.assert_array_equal(a.gyr, b.gyr)
    assert len(stream) == 601 and stream.duration_s == pytest.approx(30.0)


def test_the_whole_drive_keeps_its_statistics_across_piece_sizes() -> None:
    # The noise a piece reads is its own part of the one stream: white, with the configured σ, on both sides of a
    # seam (samples 99 and 100 of pieces of 100), not repeated from the piece before.
    stream = simulate_stream("drive", duration_s=200.0, seed=6, rate_hz=50.0)
    pieces = list(stream.chunks(100))
    gyr = np.concatenate([p.gyr for p in pieces])
    noise = gyr - np.concatenate([p.omega_body + p.gyro_bias for p in pieces])
    sigma = pieces[0].errors.gyro_noise
    assert np.std(noise) == pytest.approx(sigma, rel=0.03)  # 30 k values: σ of the σ estimate ≈ 0.4 %
    assert not np.any(np.all(pieces[0].gyr == pieces[1].gyr, axis=1))


def test_sampled_steps_equal_on_any_range() -> None:
    plan = StepPlan()
    for start, duration, amplitude in [(0.2, 1.0, 3.0), (1.1, 0.5, -1.0), (1.6, 0.001, 2.0), (2.0, 3.0, 0.25)]:
        plan.add(start, duration, amplitude)
    value, rate = plan.evaluate(600, 100.0, initial=1.5)
    sampled = plan.sampled(100.0, initial=1.5)
    for lo, hi in [(0, 1), (0, 150), (150, 151), (119, 600), (599, 600)]:
        v, r = sampled.at(np.arange(lo, hi))
        np.testing.assert_array_equal(v, value[lo:hi])
        np.testing.assert_array_equal(r, rate[lo:hi])
    assert value[-1] == pytest.approx(1.5 + 3.0 - 1.0 + 2.0 + 0.25)


def test_the_noise_is_one_stream_drawn_sensor_after_sensor() -> None:
    # The definition the pieces read in parts: the gyro noise of every sample, then the accelerometer's (unit
    # normals, scaled by the speed-dependent σ), then the magnetometer's, from the noise stream.
    stream = simulate_stream("drive", duration_s=40.0, seed=8, rate_hz=50.0)
    d = stream.whole()
    e, n = d.errors, len(d)
    rng = np.random.default_rng(stream.spec.noise_seed)
    gyro, unit, mag = (rng.normal(0.0, sigma, size=(n, 3)) for sigma in (e.gyro_noise, 1.0, e.mag_noise_ut))
    sigma_acc = np.sqrt(e.acc_noise**2 + (e.acc_vibration * np.clip(d.speed_mps / 20.0, 0.0, 1.5)) ** 2)
    field = (d.field_body + d.disturbance_body) @ (e.soft_iron @ e.misalignment).T + d.hard_iron
    atol = 1e-12  # the models' own rounding (rad/s, m/s², µT); a wrong part of the stream is off by ~σ
    np.testing.assert_allclose(d.gyr - d.omega_body - d.gyro_bias, gyro, rtol=0, atol=atol)
    np.testing.assert_allclose(d.acc - d.specific_force_body - e.acc_bias, unit * sigma_acc[:, None], rtol=0, atol=atol)
    np.testing.assert_allclose(d.mag - field, mag, rtol=0, atol=atol)
