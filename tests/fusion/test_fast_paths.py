"""The call-overhead shortcuts of the filter core give bit-identical numbers to the plain numpy formulas they replace.

Every comparison is exact (``np.array_equal``): the shortcuts do the same IEEE products and sums in the same order,
only in fewer numpy calls, so no tolerance is justified.
"""

from __future__ import annotations

import numpy as np
import pytest

from headingkit.conventions import unit_quat_to_matrix
from headingkit.fusion import FusionSettings, HeadingFilter
from headingkit.fusion import preint as pi
from headingkit.fusion.ekf import rotmat
from headingkit.fusion.result import HeadingResult, _euler_deg
from headingkit.simulation import SimulatedDrive

SIZES = (1, 2, 7, 20, 129, 2000)


def _unit_quats(rng: np.random.Generator, n: int) -> np.ndarray:
    q = rng.normal(size=(n, 4))
    q /= np.linalg.norm(q, axis=1, keepdims=True)
    q[: n // 3, 1:] *= 1e-9  # near-identity quaternions as the per-sample increments are
    return q


def _plain_matvec(r: np.ndarray, v: np.ndarray) -> np.ndarray:
    return np.stack([r[:, i, 0] * v[:, 0] + r[:, i, 1] * v[:, 1] + r[:, i, 2] * v[:, 2] for i in range(3)], axis=1)


def _plain_qexp(v: np.ndarray) -> np.ndarray:
    x, y, z = v[:, 0], v[:, 1], v[:, 2]
    angle = np.sqrt(x * x + y * y + z * z)
    small = angle < 1e-8
    safe = np.where(small, 1.0, angle)
    k = np.where(small, 0.5 - angle * angle / 48.0, np.sin(0.5 * safe) / safe)
    out = np.empty((v.shape[0], 4))
    out[:, 0] = np.where(small, 1.0 - angle * angle / 8.0, np.cos(0.5 * safe))
    out[:, 1] = x * k
    out[:, 2] = y * k
    out[:, 3] = z * k
    return out


def _plain_euler_deg(q: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    roll = np.degrees(np.arctan2(2 * (w * x + y * z), 1 - 2 * (x * x + y * y)))
    pitch = np.degrees(np.arcsin(np.clip(2 * (w * y - z * x), -1.0, 1.0)))
    yaw = np.degrees(np.arctan2(2 * (w * z + x * y), 1 - 2 * (y * y + z * z))) % 360.0
    return roll, pitch, np.where(yaw >= 360.0, 0.0, yaw)


@pytest.mark.parametrize("n", SIZES)
def test_rotmat_v_equals_unit_quat_to_matrix(n: int) -> None:
    q = _unit_quats(np.random.default_rng(n), n)
    assert np.array_equal(pi.rotmat_v(q), unit_quat_to_matrix(q))


@pytest.mark.parametrize("n", SIZES)
def test_matvec_v_equals_written_out_sums(n: int) -> None:
    rng = np.random.default_rng(10 + n)
    r, v = rng.normal(size=(n, 3, 3)), rng.normal(size=(n, 3)) * 50.0
    assert np.array_equal(pi.matvec_v(r, v), _plain_matvec(r, v))


@pytest.mark.parametrize("n", SIZES)
@pytest.mark.parametrize("with_zeros", [False, True])
def test_qexp_v_equals_the_series_form(n: int, with_zeros: bool) -> None:
    rng = np.random.default_rng(20 + n)
    v = rng.normal(size=(n, 3)) * 0.01
    if with_zeros:
        v[::3] = 0.0  # dt = 0 samples take the series branch
        v[1::5] *= 1e-9
    assert np.array_equal(pi.qexp_v(v), _plain_qexp(v))


@pytest.mark.parametrize("n", SIZES)
def test_euler_deg_equals_written_out_formulas(n: int) -> None:
    q = _unit_quats(np.random.default_rng(30 + n), n)
    q[0] = [np.sqrt(0.5), 0.0, np.sqrt(0.5), 0.0]  # pitch at +90°: asin argument at the clip
    if n > 2:
        q[1] = np.nan  # NaN passes through
    for got, want in zip(_euler_deg(q), _plain_euler_deg(q), strict=True):
        assert np.array_equal(got, want, equal_nan=True)


def test_calibration_product_equals_written_out_sums() -> None:
    class Cal:
        rng = np.random.default_rng(40)
        soft_iron = np.eye(3) + 0.1 * rng.normal(size=(3, 3))
        hard_iron = rng.normal(size=3) * 10.0
        rotation = np.eye(3) + 0.01 * rng.normal(size=(3, 3))
        field_strength = 50.0

    filt = HeadingFilter(FusionSettings(), calibration=Cal())
    raw = np.random.default_rng(41).normal(size=(57, 3)) * 40.0
    m, d = Cal.rotation @ Cal.soft_iron, raw - Cal.hard_iron
    want = np.stack([m[i, 0] * d[:, 0] + m[i, 1] * d[:, 1] + m[i, 2] * d[:, 2] for i in range(3)], axis=1)
    assert np.array_equal(filt._calibrate(raw), want)


def _run(drive: SimulatedDrive, block: int, *, dirty: bool) -> HeadingResult:
    t, gyr, acc, mag = drive.t.copy(), drive.gyr.copy(), drive.acc.copy(), drive.mag.copy()
    if dirty:
        rng = np.random.default_rng(50)
        acc[rng.integers(0, t.size, 20), 1] = np.nan
        mag[rng.integers(0, t.size, 20), 2] = np.inf
        gyr[rng.integers(0, t.size, 10), 0] = np.nan  # skipped samples: outputs scattered and held
    filt = HeadingFilter(FusionSettings(), calibration=drive.calibration_truth())
    parts = [
        filt.process(t[i : i + block], gyr[i : i + block], acc[i : i + block], mag[i : i + block],
                     speed_mps=drive.speed_mps[i : i + block])
        for i in range(0, t.size, block)
    ]  # fmt: skip
    return HeadingResult.concatenate(parts)


def test_all_finite_shortcut_equals_the_cleaned_path(short_drive: SimulatedDrive) -> None:
    """Blocks without NaN/inf skip nan_to_num and the scatter into pre-filled outputs; blocks with them take the
    full path. Both are split-invariant, so 20-sample calls (most blocks clean) equal 2000-sample calls (every call
    dirty when the data are)."""
    names = [f for f in HeadingResult.__dataclass_fields__ if f != "final_state"]
    for dirty in (False, True):
        ref, got = _run(short_drive, 2000, dirty=dirty), _run(short_drive, 20, dirty=dirty)
        for k in names:
            assert np.array_equal(getattr(got, k), getattr(ref, k), equal_nan=True), (dirty, k)


@pytest.mark.parametrize("n", SIZES)
def test_float_rotmat_equals_rotmat_v(n: int) -> None:
    """_sample_outputs takes the block-start matrices from ekf.rotmat (Python floats) when there are few blocks."""
    q = _unit_quats(np.random.default_rng(60 + n), n)
    floats = np.array([rotmat(tuple(v)) for v in q.tolist()]).reshape(-1, 3, 3)
    assert np.array_equal(floats, pi.rotmat_v(q))


@pytest.mark.parametrize("n", SIZES)
def test_scalar_chain_equals_grid_chain(n: int) -> None:
    rng = np.random.default_rng(70 + n)
    increments = pi.qexp_v(rng.normal(size=(n, 3)) * 1e-3)
    increments[::4] = pi.IDENTITY  # dt = 0 samples
    row = np.unique(np.sort(rng.integers(0, max(1, n // 5), n)), return_inverse=True)[1]  # consecutive rows
    n_rows = int(row[-1]) + 1
    starts = np.flatnonzero(np.concatenate(([True], row[1:] != row[:-1])))
    pos = np.arange(n) - starts[row] + (row == 0)  # slot 0 of row 0 holds the carried prefix
    pos[row > 0] += 1
    width = int(pos.max()) + 1
    carried = _unit_quats(rng, 1)[0]
    scalar = pi._chain_scalar(increments, row, n_rows, carried)
    grid = pi._chain_grid(increments, row, pos, n_rows, width, carried)
    for got, want in zip(scalar, grid, strict=True):
        assert np.array_equal(got, want)


def test_concatenate_of_one_part_is_that_part_and_of_several_the_joined_arrays(short_drive: SimulatedDrive) -> None:
    d = short_drive
    filt = HeadingFilter(FusionSettings())
    a = filt.process(d.t[:300], d.gyr[:300], d.acc[:300], d.mag[:300])
    b = filt.process(d.t[300:320], d.gyr[300:320], d.acc[300:320], d.mag[300:320])
    assert HeadingResult.concatenate([b]) is b
    joined = HeadingResult.concatenate([a, b])
    for k in ("quat", "heading_deg", "mag_rejected", "acc_innovation"):
        assert np.array_equal(getattr(joined, k), np.concatenate([getattr(a, k), getattr(b, k)]), equal_nan=True)


@pytest.mark.parametrize("n", (1, 20, 200))
@pytest.mark.parametrize("with_speed", [False, True])
def test_stacked_features_equal_the_column_by_column_ones(
    n: int, with_speed: bool, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Small calls compute the feature norms and rotations stacked; large ones column by column."""
    rng = np.random.default_rng(80 + n)
    t = 100.0 + np.cumsum(rng.uniform(0.0, 0.01, n))
    t[n // 2 :: 7] = t[n // 2 - 1] if n > 2 else t[0]  # dt = 0: not integrated
    gyr, acc, mag = rng.normal(size=(n, 3)) * 0.3, rng.normal(size=(n, 3)) * 3.0, rng.normal(size=(n, 3)) * 40.0
    acc_ok, mag_ok, hint = rng.random(n) > 0.2, rng.random(n) > 0.2, rng.random(n) > 0.9
    speed = np.where(rng.random(n) > 0.1, rng.uniform(0.0, 30.0, n), np.nan) if with_speed else None
    carry = pi.BlockCarry(99.99, 999, 0, 3, _unit_quats(rng, 1)[0], rng.normal(size=pi.N_FEATURES))

    def run(stacked_max: int) -> pi.Preintegrated:
        monkeypatch.setattr(pi, "_STACKED_MAX", stacked_max)
        pre, _ = pi.preintegrate(t, gyr, acc, mag, acc_ok, mag_ok, hint, carry.copy(), rate_hz=10.0, cap=64,
                                 max_gap_s=0.5, speed=speed)  # fmt: skip
        return pre

    stacked, plain = run(10**9), run(0)
    for name in ("row", "prefix", "cumsum", "row_prefix", "row_sums", "time_error", "gap"):
        assert np.array_equal(getattr(stacked, name), getattr(plain, name)), name


def test_norm3_v_equals_written_out_sum() -> None:
    v = np.random.default_rng(90).normal(size=(500, 3)) * 30.0
    assert np.array_equal(pi.norm3_v(v), np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2]))


def test_held_outputs_are_every_field_not_listed_as_not_held(short_drive: SimulatedDrive) -> None:
    from headingkit.fusion.filter import _NOT_HELD
    from headingkit.fusion.result import FIELDS

    d = short_drive
    filt = HeadingFilter(FusionSettings())
    filt.process(d.t[:50], d.gyr[:50], d.acc[:50], d.mag[:50])
    held = filt.state.last_output
    assert held is not None and set(held) == set(FIELDS) - _NOT_HELD
    res = filt.process(d.t[50:53], np.full((3, 3), np.nan), d.acc[50:53], d.mag[50:53])  # skipped: held
    assert res.skipped.all() and np.array_equal(res.quat, np.repeat(held["quat"][None], 3, axis=0))
    assert res.mag_rejected.dtype == bool and res.at_rest.dtype == bool


# ------------------------------------------------------------------ the per-epoch update against its plain form
def _filter_run(
    drive: SimulatedDrive, settings: FusionSettings, *, speed: bool, dirty: bool, calibrated: bool = True
) -> list[HeadingResult]:
    t, gyr, acc, mag = drive.t.copy(), drive.gyr.copy(), drive.acc.copy(), drive.mag.copy()
    v = drive.speed_mps.copy()
    hint = np.zeros(t.size, bool)
    if dirty:
        rng = np.random.default_rng(100)
        k = t.size // 3
        t[k:] += 20.0  # gaps longer than max_gap_s (the attitude variance capped at π²) ...
        t[k + 1 :] += 20.0  # ... and a block of a single gap sample (no integrated time)
        t[t.size // 2 + 5] = t[t.size // 2 + 4]  # dt = 0
        gyr[rng.integers(0, t.size, 10), 1] = np.nan
        acc[rng.integers(0, t.size, 30), 0] = np.nan
        v[rng.integers(0, t.size, 300)] = np.nan  # partly known speed: blocks not fully compensated
        hint[t.size // 4 : t.size // 4 + 400] = True
    filt = HeadingFilter(settings, calibration=drive.calibration_truth() if calibrated else None)
    parts = []
    for i in range(0, t.size, 500):
        if dirty and calibrated and i == 2000:
            filt.set_calibration(drive.calibration_truth())  # re-acquire the heading from the next field
        sl = slice(i, i + 500)
        parts.append(filt.process(t[sl], gyr[sl], acc[sl], mag[sl], mag_rejected_hint=hint[sl],
                                  speed_mps=v[sl] if speed else None))  # fmt: skip
    return parts


_UPDATE_CASES = {
    "defaults+speed": ({}, True, False),
    "defaults": ({}, False, False),
    "dirty+speed": ({}, True, True),
    "raw-field+no-new-field": ({"mag_new_field_s": 0.0}, True, False),  # reference |B| learned from the data
    "no-acc-bias+block-gate": ({"acc_bias_sigma_mps2": 0.0, "acc_gate_block": True}, True, True),
    "tight-gates+timeouts": (
        {"acc_chi2_gate": 0.05, "acc_chi2_timeout_s": 0.3, "mag_chi2_gate": 0.05, "mag_chi2_timeout_s": 0.3,
         "mag_norm_gate": 0.02, "mag_new_field_s": 0.5, "acc_lowpass_s": 0.0, "manoeuvre_rate_dps": 20.0},
        True, True,
    ),
}  # fmt: skip


@pytest.mark.parametrize("case", sorted(_UPDATE_CASES))
def test_update_block_equals_its_plain_form(
    case: str, short_drive: SimulatedDrive, disturbance_drive: SimulatedDrive, monkeypatch: pytest.MonkeyPatch
) -> None:
    """update_block (written-out scalars, reused H rows) against the plain form it replaced (reference_update.py),
    through the whole filter, on clean and dirty data and settings that reach the gates' rarer branches."""
    from reference_update import reference_update_block

    import headingkit.fusion.filter as filter_module

    overrides, speed, dirty = _UPDATE_CASES[case]
    settings = FusionSettings(**overrides)
    drive = disturbance_drive.slice(11000, 17000) if "tight" in case else short_drive  # 55–85 s: the bridge
    calibrated = "raw" not in case
    fast = _filter_run(drive, settings, speed=speed, dirty=dirty, calibrated=calibrated)
    monkeypatch.setattr(filter_module, "update_block", reference_update_block)
    plain = _filter_run(drive, settings, speed=speed, dirty=dirty, calibrated=calibrated)
    names = [f for f in HeadingResult.__dataclass_fields__ if f != "final_state"]
    for got, want in zip(fast, plain, strict=True):
        for k in names:
            assert np.array_equal(getattr(got, k), getattr(want, k), equal_nan=True), (case, k)


def test_inverse_without_errstate_equals_numpy_inv() -> None:
    from headingkit.fusion.ekf import _inv

    rng = np.random.default_rng(110)
    for n in (1, 2, 3, 5):
        a = rng.normal(size=(n, n))
        s = a @ a.T + n * np.eye(n)
        assert np.array_equal(_inv(s), np.linalg.inv(s))


def test_predict_x_without_control_equals_filterpys() -> None:
    """ErrorStateEKF.predict_x (no control input: F x + 0.0) against filterpy's F x + B u with B = 0, u = 0, also
    for −0, NaN and inf entries (the integer 0 is added as 0.0 either way)."""
    from filterpy.kalman import ExtendedKalmanFilter

    from headingkit.fusion.ekf import ErrorStateEKF

    rng = np.random.default_rng(120)
    for trial in range(20):
        f = np.eye(8)
        f[0:3, 3:6] = rng.normal(size=(3, 3))
        x = np.zeros(8) if trial % 2 else rng.normal(size=8)
        if trial % 5 == 0:
            x[1], f[2, 3], f[4, 4] = -0.0, np.nan, np.inf
        ours, theirs = ErrorStateEKF(), ErrorStateEKF()
        for kf in (ours, theirs):
            kf.F, kf.x = f.copy(), x.copy()
        with np.errstate(invalid="ignore"):  # inf · 0 in the dot (both ways)
            ours.predict_x()
            ExtendedKalmanFilter.predict_x(theirs)
        assert ours.x.tobytes() == theirs.x.tobytes()
