"""Vectorised gyro preintegration between measurement updates.

Samples are grouped into *blocks*: all samples whose (running-maximum) time falls in the same update epoch
``floor(t · update_rate_hz)``, at most ``max_block_samples`` each. Within a block the raw gyro increments are chained
into a prefix quaternion ``P_k = P_{k−1} ⊗ Exp(ω_k dt_k)`` and every per-sample quantity the update needs is summed
(``A = ∑ R(P_k) dt_k``, the accelerometer and magnetometer vectors rotated into the block-start frame, norms, counts,
…). The bias enters only at the block end, to first order: ``q_k = Exp(−R_s A_k b) ⊗ q_s ⊗ P_k``.

All arithmetic is elementwise and every sum is accumulated strictly in sample order, carried over from the previous
call, so the result does not depend on how the data are split into calls: one sample at a time (live) gives the
same floating-point numbers as a whole recording at once (batch).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from headingkit.conventions import FloatArray, quat_from_rotvec, quat_multiply, unit_quat_to_matrix

# Columns of the per-sample feature matrix that is summed over a block.
ACC_LOCAL = slice(0, 3)  # R(P_k) a_k, accelerometer in the block-start frame, m/s²
ACC_BODY = slice(3, 6)  # a_k as measured (no speed compensation), body frame
ACC_NORM, ACC_NORM2, ACC_N = 6, 7, 8  # |a| (compensated), |a|² (as measured), count of valid samples
GYR = slice(9, 12)  # raw ω_k, rad/s
GYR_NORM2, GYR_N = 12, 13  # |ω|², count of gyro samples
MAG_LOCAL = slice(14, 17)  # R(P_k) m_k, field in the block-start frame
MAG_NORM, MAG_N, MAG_HINT = 17, 18, 19  # |m|, count of valid field samples, count of "the field is off" hints
DT, GAP, W2DT = 20, 21, 22  # integrated time, s; gap time, s; ∑ |ω|² dt (scale-factor process noise)
A_MAT = slice(23, 32)  # ∑ R(P_k) dt_k, row-major 3×3, s
SPEED_ROT = slice(32, 41)  # ∑ v_k R(P_k) over valid accelerometer samples (bias term of the speed compensation)
SPEED_SUM, SPEED_N = 41, 42  # ∑ v_k, count (valid accelerometer samples with a known speed)
FWD_ROT = slice(43, 46)  # ∑ R(P_k) e_x: the forward axis in the block-start frame (longitudinal acceleration)
MAG_TURN = slice(46, 49)  # R(P_k) (ω_k × m_k): how the field turns in the body, block-start frame (delay model)
N_FEATURES = 49

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def matvec_v(r: FloatArray, v: FloatArray) -> FloatArray:
    """``r_k @ v_k`` for (n, 3, 3) and (n, 3), summed in a fixed order (the same numbers for any n)."""
    return np.stack([r[:, i, 0] * v[:, 0] + r[:, i, 1] * v[:, 1] + r[:, i, 2] * v[:, 2] for i in range(3)], axis=1)


def norm3_v(v: FloatArray) -> FloatArray:
    """Euclidean norms of (n, 3) vectors, summed in a fixed order."""
    return np.sqrt(v[:, 0] * v[:, 0] + v[:, 1] * v[:, 1] + v[:, 2] * v[:, 2])


def chain_prefixes(
    increments: FloatArray, row: np.ndarray, pos: np.ndarray, n_rows: int, width: int, carried: FloatArray
) -> tuple[FloatArray, FloatArray]:
    """Prefix quaternions ``P_k = P_{k−1} ⊗ Q_k`` within each block (n, 4), and each block's last prefix.

    The samples are laid out on a (block, slot) grid, padding slots are identities (exact), slot 0 of block 0
    holds the prefix carried from the previous call; the chain then advances one slot at a time for all blocks
    at once, so every product happens in sample order whatever the call boundaries were.
    """
    grid = np.tile(IDENTITY, (n_rows, width, 1))
    grid[0, 0] = carried
    grid[row, pos] = increments
    for m in range(1, width):
        grid[:, m] = quat_multiply(grid[:, m - 1], grid[:, m])
    return grid[row, pos], grid[:, -1].copy()


@dataclass(slots=True)
class BlockCarry:
    """The open (not yet updated) block carried between calls."""

    t_prev: float  # running maximum of processed sample times, s
    epoch: int  # update epoch of the open block
    sub: int  # sub-block index inside the epoch (blocks capped at max_block_samples)
    n_in_epoch: int  # samples already seen in this epoch
    prefix: FloatArray  # (4,) prefix quaternion P of the open block
    sums: FloatArray  # (N_FEATURES,) running sums of the open block

    def copy(self) -> BlockCarry:
        return BlockCarry(self.t_prev, self.epoch, self.sub, self.n_in_epoch, self.prefix.copy(), self.sums.copy())


@dataclass(slots=True)
class Preintegrated:
    """Per-sample and per-block results of :func:`preintegrate` for n samples in ``n_rows`` blocks.

    Row 0 is always the block that was open before the call; rows ``0 … n_rows−2`` are completed by this call,
    the last row stays open.
    """

    row: np.ndarray  # (n,) block row of each sample
    prefix: FloatArray  # (n, 4) P_k
    cumsum: FloatArray  # (n, N_FEATURES) block sums up to and including sample k
    row_prefix: FloatArray  # (n_rows, 4) P at the end of each block
    row_sums: FloatArray  # (n_rows, N_FEATURES) sums over each block
    time_error: np.ndarray  # (n,) bool: dt ≤ 0 (sample not integrated)
    gap: np.ndarray  # (n,) bool: dt > max_gap_s (not integrated, covariance grown)


def preintegrate(
    t: FloatArray,
    gyr: FloatArray,
    acc: FloatArray,
    mag: FloatArray,
    acc_ok: np.ndarray,
    mag_ok: np.ndarray,
    hint: np.ndarray,
    carry: BlockCarry,
    *,
    rate_hz: float,
    cap: int,
    max_gap_s: float,
    first_is_init: bool = False,
    speed: FloatArray | None = None,
) -> tuple[Preintegrated, BlockCarry]:
    """Group n valid samples into blocks and accumulate them (see the module docstring).

    Args:
        t: (n,) sample times, s. gyr: (n, 3) rad/s. acc: (n, 3) m/s². mag: (n, 3) calibrated field; all body FRD,
            all finite where used (rows where ``acc_ok``/``mag_ok`` are False are ignored for that sensor).
        hint: (n,) bool, the caller marks the field as disturbed.
        carry: the open block from the previous call (updated copy returned).
        first_is_init: the first sample is the initialisation sample (dt = 0 without a time-error flag).
        speed: (n,) forward speed along body x, m/s (NaN where unknown), or None. The centripetal part of a road
            vehicle's own acceleration, ``v [0, ω_z, −ω_y]`` (body), is removed here; its gyro-bias share
            ``v [0, b_z, −b_y]`` is added back at the update through the ``SPEED_ROT`` sums, and the longitudinal
            ``v̇`` is removed there from the difference of block-mean speeds (``SPEED_SUM``, ``FWD_ROT``).
    """
    n = t.shape[0]
    t_run = np.maximum.accumulate(np.concatenate(([carry.t_prev], t)))
    dt = t - t_run[:-1]
    t_run = t_run[1:]
    gap = dt > max_gap_s
    time_error = dt <= 0.0
    if first_is_init and n:
        time_error[0] = False
    not_used = gap | time_error
    dt_used = np.where(not_used, 0.0, dt) if not_used.any() else dt

    epoch = np.floor(t_run * rate_hz).astype(np.int64)
    idx = np.arange(n)
    new_epoch = epoch != np.concatenate(([carry.epoch], epoch[:-1]))
    # Integer selections as exact integer arithmetic (cheaper than np.where): (i + 1) · c − 1 is i where c, else −1.
    start = np.maximum.accumulate((idx + 1) * new_epoch - 1)
    started = start >= 0
    count = idx - start * started + carry.n_in_epoch * ~started
    sub = count // cap
    new_block = new_epoch | (sub != np.concatenate(([carry.sub], sub[:-1])))
    row = new_block.cumsum()
    row_start = np.maximum.accumulate(idx * new_block)
    pos = idx - row_start * (row != 0) + 1  # slot 0 holds the carried value of row 0
    n_rows = int(row[-1]) + 1 if n else 1
    width = int(pos.max()) + 1 if n else 1

    # Prefix quaternions, chained strictly in sample order.
    increments = quat_from_rotvec(gyr * dt_used[:, None])
    prefix, row_prefix = chain_prefixes(increments, row, pos, n_rows, width, carry.prefix)
    r = unit_quat_to_matrix(prefix)

    x = np.zeros((n, N_FEATURES))
    acc_all, mag_all = acc_ok.all(), mag_ok.all()
    raw = acc if acc_all else np.where(acc_ok[:, None], acc, 0.0)  # rest detection: the accelerometer as measured
    if speed is not None and n:
        known = np.isfinite(speed) & acc_ok
        v = np.where(known, speed, 0.0)
        # Centripetal part now (no derivative, so no noise); the longitudinal v̇ is taken between block means.
        acc = acc.copy()  # acc − [0, v ω_z, −v ω_y] (x − 0 is x, so column 0 is left as it is)
        acc[:, 1] -= v * gyr[:, 2]
        acc[:, 2] -= -v * gyr[:, 1]
        x[:, SPEED_ROT] = (r * v[:, None, None]).reshape(n, 9)
        x[:, SPEED_SUM] = v
        x[:, SPEED_N] = known
        x[:, FWD_ROT] = r[:, :, 0] * known[:, None]
    a = acc if acc_all else np.where(acc_ok[:, None], acc, 0.0)  # compensated
    m_ = mag if mag_all else np.where(mag_ok[:, None], mag, 0.0)
    a_norm = norm3_v(a)
    raw_norm = norm3_v(raw)
    w2 = gyr[:, 0] * gyr[:, 0] + gyr[:, 1] * gyr[:, 1] + gyr[:, 2] * gyr[:, 2]
    x[:, ACC_LOCAL] = matvec_v(r, a)
    x[:, MAG_LOCAL] = matvec_v(r, m_)
    x[:, MAG_NORM] = norm3_v(m_)
    x[:, ACC_BODY] = raw
    x[:, ACC_NORM] = a_norm
    x[:, ACC_NORM2] = raw_norm * raw_norm
    x[:, ACC_N] = acc_ok
    x[:, GYR] = gyr
    x[:, GYR_NORM2] = w2
    x[:, GYR_N] = 1.0
    x[:, MAG_N] = mag_ok
    x[:, MAG_TURN] = matvec_v(r, np.cross(gyr, m_))
    x[:, MAG_HINT] = hint
    x[:, DT] = dt_used
    x[:, GAP] = np.where(gap, dt, 0.0) if not_used.any() else 0.0
    x[:, W2DT] = w2 * dt_used
    x[:, A_MAT] = (r * dt_used[:, None, None]).reshape(n, 9)

    grid_x = np.zeros((n_rows, width, N_FEATURES))
    grid_x[0, 0] = carry.sums
    grid_x[row, pos] = x
    # Cumulative sums along each block, slot by slot in sample order (the same additions whatever the call
    # boundaries: slot 0 of block 0 holds the sums carried from the previous call).
    prev = grid_x[:, 0]
    for m in range(1, width):
        cur = grid_x[:, m]
        cur += prev
        prev = cur

    result = Preintegrated(
        row=row,
        prefix=prefix,
        cumsum=grid_x[row, pos],
        row_prefix=row_prefix,
        row_sums=grid_x[:, -1].copy(),
        time_error=time_error,
        gap=gap,
    )
    if n:
        new_carry = BlockCarry(
            t_prev=float(t_run[-1]),
            epoch=int(epoch[-1]),
            sub=int(sub[-1]),
            n_in_epoch=int(count[-1]) + 1,
            prefix=result.row_prefix[-1].copy(),
            sums=result.row_sums[-1].copy(),
        )
    else:
        new_carry = carry.copy()
    return result, new_carry
