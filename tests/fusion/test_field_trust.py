"""The disturbance model on synthetic blocks: each state reached for the physical reason it names."""

from __future__ import annotations

import math

import numpy as np
import pytest

from headingkit.conventions import field_ned, quat_from_euler, quat_to_matrix
from headingkit.fusion.field_trust import (
    DelayFit,
    FieldMemory,
    FieldObservation,
    FieldState,
    FieldTrust,
    OffsetSums,
    TrustSettings,
)

H = 50.0
DIP = math.radians(66.0)
WORLD = field_ned(H, DIP)
SETTINGS = TrustSettings(
    norm_gate=0.12, dip_gate=math.radians(8.0), reference_tau=60.0, max_rejection=60.0,
    noise_var=math.radians(12.0) ** 2, max_delay=0.05,
)  # fmt: skip
BLOCK_S = 0.1


def _rotations(n: int, *, yaw_only: bool, rate_dps: float = 40.0, seed: int = 0) -> list[np.ndarray]:
    """Body → world rotations of a sensor turning at ``rate_dps`` (about every axis, or yaw only)."""
    rng = np.random.default_rng(seed)
    k = np.arange(n) * BLOCK_S * math.radians(rate_dps)
    if yaw_only:
        roll = pitch = np.zeros(n)
    else:
        roll, pitch = 1.2 * np.sin(0.7 * k + rng.uniform(0, 6)), 0.8 * np.sin(1.3 * k + rng.uniform(0, 6))
    return list(quat_to_matrix(quat_from_euler(roll, pitch, k)))


def _observation(rot: np.ndarray, world: np.ndarray = WORLD, offset: np.ndarray | None = None) -> FieldObservation:
    """What a block shows: the body field ``Rᵀ c + d`` rotated back with the (correct) attitude."""
    body = rot.T @ world + (np.zeros(3) if offset is None else offset)
    seen = rot @ body
    return FieldObservation(seen, rot, float(np.linalg.norm(body)), BLOCK_S)


def _memory() -> FieldMemory:
    return FieldMemory(window_s=30.0, norm=H, dip=DIP)


def _run(trust: FieldTrust, mem: FieldMemory, observations: list[FieldObservation]) -> list[FieldState]:
    states = []
    for obs in observations:
        decision = trust.assess(mem, obs)
        trust.learn(mem, decision, obs.duration, obs.norm, obs.world)
        states.append(decision.state)
    return states


def test_agreeing_field_is_trusted_and_a_deviation_is_not() -> None:
    trust, mem = FieldTrust(SETTINGS), _memory()
    rot = _rotations(1, yaw_only=True)[0]
    assert trust.assess(mem, _observation(rot)).state == FieldState.TRUSTED
    strong = trust.assess(mem, _observation(rot, world=1.3 * WORLD))
    assert strong.state == FieldState.DISTURBED and strong.world is None


@pytest.mark.parametrize("yaw_only", [False, True], ids=["any-rotation", "vehicle-yaw"])
def test_attached_magnet_is_fitted_and_removed(yaw_only: bool) -> None:
    """A body-fixed offset of 0.6 H: the raw field fails the gates; once the sensor has turned, the fitted offset
    is the true one (in the observable directions) and the corrected field is used."""
    trust, mem = FieldTrust(SETTINGS), _memory()
    offset = np.array([18.0, -21.0, 12.0])
    rotations = _rotations(80, yaw_only=yaw_only)
    decisions = []
    for rot in rotations:
        decisions.append(trust.assess(mem, _observation(rot, offset=offset)))
        trust.learn(mem, decisions[-1], BLOCK_S, 0.0, WORLD)
    assert decisions[0].state == FieldState.DISTURBED
    last = decisions[-1]
    assert last.state == FieldState.SENSOR_FIXED
    observed = slice(0, 3) if not yaw_only else slice(0, 2)  # a vehicle that yaws cannot see the vertical offset
    np.testing.assert_allclose(last.offset[observed], offset[observed], atol=0.05)
    assert last.world is not None
    azimuth = math.degrees(math.atan2(last.world[1], last.world[0]))
    assert abs(azimuth) < 0.05  # the corrected field points to (magnetic) north again


def test_new_world_field_becomes_the_reference_once_the_sensor_has_turned() -> None:
    """A steel floor: a different but world-fixed field (|B| 25 % lower, dip 10° off), self-consistent while the
    sensor rotates, is adopted — after the turning that tells it from a sensor-fixed offset, not before."""
    trust, mem = FieldTrust(SETTINGS), _memory()
    floor = field_ned(0.75 * H, DIP - math.radians(10.0))
    still = [_observation(_rotations(1, yaw_only=False)[0], world=floor)] * 30
    assert set(_run(trust, mem, still)) == {FieldState.DISTURBED}  # no rotation: cannot tell, so not adopted
    moving = [_observation(r, world=floor) for r in _rotations(60, yaw_only=False)]
    states = _run(trust, mem, moving)
    assert states[-1] == FieldState.TRUSTED
    assert mem.norm == pytest.approx(0.75 * H, rel=1e-3)
    assert mem.dip == pytest.approx(DIP - math.radians(10.0), abs=1e-3)


def test_field_that_changes_with_place_stays_disturbed() -> None:
    """Passing a magnet: the world field itself changes from block to block; no offset explains it, nothing is
    adopted, and after the maximum rejection time it is used again with inflated noise."""
    trust, mem = FieldTrust(SETTINGS), _memory()
    rotations = _rotations(700, yaw_only=False)
    rng = np.random.default_rng(1)
    wander = rng.normal(0.0, 5.0, (len(rotations), 3))  # µT: the source's field changes from block to block
    obs = [_observation(r, world=1.6 * WORLD + w) for r, w in zip(rotations, wander, strict=True)]
    states = _run(trust, mem, obs)
    first = states[: int(SETTINGS.max_rejection / BLOCK_S) - 1]
    assert set(first) == {FieldState.DISTURBED}
    assert mem.norm == H  # the reference was never replaced
    assert FieldState.DEGRADED in states[int(SETTINGS.max_rejection / BLOCK_S) :]
    degraded = trust.assess(mem, obs[-1])
    if degraded.state == FieldState.DEGRADED:
        assert degraded.extra_variance > SETTINGS.noise_var


def test_offset_sums_are_the_least_squares_fit() -> None:
    """The accumulated normal equations give the batch least-squares solution of ``w = c + R̄ d``."""
    rotations = _rotations(200, yaw_only=False, rate_dps=90.0, seed=3)
    c, d = np.array([19.0, 1.0, 45.0]), np.array([3.0, -4.0, 5.0])
    rng = np.random.default_rng(0)
    worlds = [c + r @ d + rng.normal(0.0, 0.1, 3) for r in rotations]
    sums = OffsetSums()
    for w, r in zip(worlds, rotations, strict=True):
        sums.add(w, r, 1.0)
    fit = sums.fit(H)
    design = np.vstack([np.hstack([np.eye(3), r]) for r in rotations])
    solution = np.linalg.lstsq(design, np.concatenate(worlds), rcond=None)[0]
    np.testing.assert_allclose(np.concatenate([fit.world_field, fit.offset]), solution, atol=1e-9)
    assert fit.observable == 3 and fit.residual_rms == pytest.approx(0.1, rel=0.3)


def test_delay_fit_learns_the_lag() -> None:
    """Fields that lag by τ carry ``τ u``: the fit recovers τ from turning blocks and stays at 0 without turning."""
    fit, rng = DelayFit(), np.random.default_rng(2)
    for _ in range(3000):
        turn = rng.normal(0.0, 40.0, 3)  # ω × m of a sensor turning at ~1 rad/s in a 40 µT field
        fit.learn(turn, 0.012 * turn + rng.normal(0.0, 0.5, 3), 0.002, H, 0.05)
    assert fit.value == pytest.approx(0.012, abs=0.001)
    still = DelayFit()
    for _ in range(100):
        still.learn(np.zeros(3), rng.normal(0.0, 0.5, 3), 0.002, H, 0.05)
    assert still.value == 0.0


def test_a_field_known_to_be_off_is_never_trusted_as_it_is() -> None:
    """``raw_allowed=False`` (online recalibration says the calibration is stale): an agreeing field is not trusted,
    nothing is adopted or degraded-used, but a sensor-fixed offset fitted from the turning still corrects it."""
    trust, mem = FieldTrust(SETTINGS), _memory()
    rot = _rotations(1, yaw_only=True)[0]
    assert trust.assess(mem, _observation(rot), raw_allowed=False).state == FieldState.DISTURBED
    mem = _memory()
    offset = np.array([10.0, -8.0, 4.0])
    states = []
    for r in _rotations(80, yaw_only=False):
        decision = trust.assess(mem, _observation(r, offset=offset), raw_allowed=False)
        trust.learn(mem, decision, BLOCK_S, 0.0, WORLD)
        states.append(decision.state)
    assert states[-1] == FieldState.SENSOR_FIXED and FieldState.TRUSTED not in states
    mem.rejected_time = 10 * SETTINGS.max_rejection
    assert trust.assess(mem, _observation(rot, world=1.5 * WORLD), raw_allowed=False).state != FieldState.DEGRADED
