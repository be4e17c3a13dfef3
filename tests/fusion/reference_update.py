"""The fusion's per-epoch update in its plain, pre-optimisation form: the oracle that
``headingkit.fusion.update.update_block`` must match bit for bit (see test_fast_paths.py).

Kept verbatim (only renamed) from the version before the scalar code was unrolled, so a change to the fast form that
alters any floating-point operation shows up as a difference. When the *model* changes on purpose, change both.
"""

from __future__ import annotations

import math

import numpy as np

from headingkit.conventions import STANDARD_GRAVITY, FloatArray
from headingkit.fusion import preint as pi
from headingkit.fusion.ekf import ErrorStateEKF, qexp, qmul, qnormalize
from headingkit.fusion.update import (
    _FROZEN_ACC_BIAS,
    _FROZEN_TILT,
    _GYR0,
    _H_ACC,
    _H_ACC_REST,
    _H_REST,
    _NOTHING,
    BlockOutcome,
    Coefficients,
    UpdateMemory,
    _cap_attitude_variance,
    _inflate,
    _track_candidate,
)


def _rotmat_int(q: tuple[float, float, float, float]) -> tuple[float, ...]:
    """``ekf.rotmat`` as first written (int constants)."""
    w, x, y, z = q
    return (
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    )  # fmt: skip


def reference_update_block(
    kf: ErrorStateEKF,
    c: Coefficients,
    q: tuple[float, float, float, float],
    bias: list[float],
    ref: UpdateMemory,
    rest_time: float,
    acc_lp: list[float],
    acc_bias: list[float],
    sums: list[float],
    prefix: tuple[float, float, float, float],
    force_mag_rejected: bool,
) -> tuple[tuple[float, float, float, float], list[float], float, BlockOutcome]:
    """``update_block`` as it was written before its scalar parts were unrolled (nested lists, loops, one numpy
    array per measurement row, ``np.diag``): the oracle of the fast form."""
    # ---- nominal propagation: q_end = Exp(−R_s A b) ⊗ q_s ⊗ P
    rs = _rotmat_int(q)
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = rs
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = sums[pi.A_MAT]
    g0 = [r0 * a0 + r1 * a3 + r2 * a6, r0 * a1 + r1 * a4 + r2 * a7, r0 * a2 + r1 * a5 + r2 * a8]
    g1 = [r3 * a0 + r4 * a3 + r5 * a6, r3 * a1 + r4 * a4 + r5 * a7, r3 * a2 + r4 * a5 + r5 * a8]
    g2 = [r6 * a0 + r7 * a3 + r8 * a6, r6 * a1 + r7 * a4 + r8 * a7, r6 * a2 + r7 * a5 + r8 * a8]
    g = [g0, g1, g2]  # G = R_s A (row-major rows)
    bx, by, bz = bias
    gb0 = g0[0] * bx + g0[1] * by + g0[2] * bz
    gb1 = g1[0] * bx + g1[1] * by + g1[2] * bz
    gb2 = g2[0] * bx + g2[1] * by + g2[2] * bz
    q_end = qnormalize(qmul(qexp(-gb0, -gb1, -gb2), qmul(q, prefix)))

    # ---- covariance predict (filterpy): F = [[I, −G], [0, I]]
    t_int, gap = sums[pi.DT], sums[pi.GAP]
    kf.F[0:3, 3:6] = [[-g0[0], -g0[1], -g0[2]], [-g1[0], -g1[1], -g1[2]], [-g2[0], -g2[1], -g2[2]]]
    q_att = c.gyro_var * t_int + c.scale_var * sums[pi.W2DT] + c.gap_var_rate * gap * gap
    q_bias = c.bias_walk_var * (t_int + gap)
    q_acc = c.acc_bias_walk_var * (t_int + gap) if c.acc_bias_var > 0.0 else 0.0
    kf.set_process_noise(q_att, q_bias, q_acc)
    kf.predict()
    if gap > 0.0:
        _cap_attitude_variance(kf)

    # ---- rest detection and accelerometer
    n_g, n_a, n_m = sums[pi.GYR_N], sums[pi.ACC_N], sums[pi.MAG_N]
    n_v = sums[pi.SPEED_N]
    v_mean = sums[pi.SPEED_SUM] / n_v if n_v > 0.0 else math.nan
    wx, wy, wz = sums[_GYR0] / n_g, sums[_GYR0 + 1] / n_g, sums[_GYR0 + 2] / n_g
    rate = math.sqrt((wx - bx) ** 2 + (wy - by) ** 2 + (wz - bz) ** 2)
    block_rest = False
    if n_g >= 3 and n_a >= 3:
        var_w = sums[pi.GYR_NORM2] / n_g - (wx * wx + wy * wy + wz * wz)
        ab = [v / n_a for v in sums[pi.ACC_BODY]]
        var_a = sums[pi.ACC_NORM2] / n_a - (ab[0] ** 2 + ab[1] ** 2 + ab[2] ** 2)
        # The mean rate at rest is the bias: allow for its uncertainty (3σ of the largest bias variance).
        p = kf.P
        sigma_b = math.sqrt(max(p[3, 3], p[4, 4], p[5, 5]))
        block_rest = rate < c.rest_gyro + 3.0 * sigma_b and var_w < c.rest_scatter**2 and var_a < c.rest_acc**2
        # ... and the mean specific force stays where it was when the rest began (catches smooth acceleration).
        if block_rest and ref.rest_anchor:
            drift = math.dist(ab, ref.rest_anchor)
            block_rest = drift < c.rest_acc
        # ... and, with a known speed, the vehicle stands (cruising straight on a smooth road looks like rest).
        if block_rest and n_v > 0.0:
            block_rest = abs(v_mean) < c.rest_speed
        if block_rest and not ref.rest_anchor:
            ref.rest_anchor = ab
    if not block_rest:
        ref.rest_anchor = []
    rest_time = rest_time + t_int if block_rest else 0.0
    at_rest = block_rest and rest_time >= c.rest_min

    rows: list[list[float]] | None = []  # None: the constant acc rows _H_ACC
    z: list[float] = []
    r_diag: list[float] = []
    acc_rejected = True
    acc_innov = (math.nan, math.nan)
    compensated = False
    if n_a > 0:
        la = [v / n_a for v in sums[pi.ACC_LOCAL]]
        if n_v > 0.0:
            # Speed compensation: the centripetal part used the raw rate, so add back v·[0, b_z, −b_y] ...
            vr = sums[pi.SPEED_ROT]
            sb1, sb2 = bz / n_a, -by / n_a
            la = [la[i] + vr[3 * i + 1] * sb1 + vr[3 * i + 2] * sb2 for i in range(3)]
            # ... and remove the longitudinal acceleration v̇ along the forward axis, from block-mean speeds.
            if not math.isnan(ref.speed_prev) and gap == 0.0 and t_int > 0.0:
                v_dot = (v_mean - ref.speed_prev) / (0.5 * (ref.speed_prev_dt + t_int))
                fwd = sums[pi.FWD_ROT]
                la = [la[i] - v_dot * fwd[i] / n_a for i in range(3)]
                compensated = n_v == n_a  # every sample's vehicle acceleration removed
            ref.speed_prev, ref.speed_prev_dt = v_mean, t_int
        else:
            ref.speed_prev = math.nan
        fx = rs[0] * la[0] + rs[1] * la[1] + rs[2] * la[2]
        fy = rs[3] * la[0] + rs[4] * la[1] + rs[5] * la[2]
        fz = rs[6] * la[0] + rs[7] * la[1] + rs[8] * la[2]
        # World image of the body x, y axes over the block, J = R_s A / T; remove the estimated bias J â.
        inv_t = 1.0 / t_int if t_int > 0.0 else 0.0
        jac = [g[0][0] * inv_t, g[0][1] * inv_t, g[1][0] * inv_t, g[1][1] * inv_t, g[2][0] * inv_t, g[2][1] * inv_t]
        if t_int <= 0.0:
            jac = [rs[0], rs[1], rs[3], rs[4], rs[6], rs[7]]
        ax_b, ay_b = acc_bias
        fx -= jac[0] * ax_b + jac[1] * ay_b
        fy -= jac[2] * ax_b + jac[3] * ay_b
        fz -= jac[4] * ax_b + jac[5] * ay_b
        # Low-pass in the world frame: linear accelerations (derivative of a bounded velocity) average out.
        if not acc_lp:
            acc_lp += [fx, fy, fz, *jac]
        else:
            # At rest there is no linear acceleration to average out: use the block itself (no low-pass lag).
            tau = c.acc_speed_tau if compensated else c.acc_tau
            alpha = min(1.0, t_int / tau) if tau > 0.0 and not at_rest else 1.0
            for i, v in enumerate((fx, fy, fz, *jac)):
                acc_lp[i] += alpha * (v - acc_lp[i])
        lx, ly, lz = acc_lp[0], acc_lp[1], acc_lp[2]
        fn = math.sqrt(lx * lx + ly * ly + lz * lz)
        dev = abs(fn - STANDARD_GRAVITY)
        if fn > 0.0 and lz < 0.0:
            acc_innov = (-ly / fn, lx / fn)
            learn_bias = compensated and c.acc_bias_var > 0.0
            if learn_bias:
                jl = acc_lp
                acc_rows = [[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, -jl[5] / fn, -jl[6] / fn],
                            [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, jl[3] / fn, jl[4] / fn]]  # fmt: skip
            else:
                acc_rows = None
            if dev <= c.acc_gate and rate <= c.manoeuvre:
                base = c.acc_rest_var if at_rest else (c.acc_speed_var if compensated else c.acc_var)
                var = base * (1.0 + (dev / c.acc_scale) ** 2)
                p = kf.P
                gv = c.acc_gate_var
                if learn_bias:
                    h2 = np.array(acc_rows)
                    s2 = h2 @ p @ h2.T
                    s00, s01, s11 = s2[0, 0] + gv, s2[0, 1], s2[1, 1] + gv
                else:
                    s00, s01, s11 = p[0, 0] + gv, p[0, 1], p[1, 1] + gv
                det = s00 * s11 - s01 * s01
                y0, y1 = acc_innov
                chi2 = (s11 * y0 * y0 - 2.0 * s01 * y0 * y1 + s00 * y1 * y1) / det
                if c.gate_block:
                    # Manoeuvre detection on this block alone: the low-pass must not hide the onset of a sustained
                    # acceleration (a vehicle speeding up or turning) from the gate.
                    bn = math.sqrt(fx * fx + fy * fy + fz * fz)
                    b0, b1 = -fy / bn, fx / bn
                    chi2 = max(chi2, (s11 * b0 * b0 - 2.0 * s01 * b0 * b1 + s00 * b1 * b1) / det)
                accept = chi2 <= c.acc_chi2
                if accept:
                    ref.acc_chi2_time = 0.0
                else:
                    ref.acc_chi2_time += t_int
                    if ref.acc_chi2_time >= c.acc_chi2_timeout:
                        # Rejected for long: the attitude is the suspect; widen the tilt uncertainty and listen.
                        _inflate(kf, 0, y0 * y0)
                        _inflate(kf, 1, y1 * y1)
                        ref.acc_chi2_time, accept = 0.0, True
                if accept:
                    acc_rejected = False
                    rows = acc_rows
                    z += [y0, y1]
                    r_diag += [var, var]
    if at_rest:
        var_rest = c.gyro_var / max(t_int, 1e-6) + c.bias_walk_var
        z += [wx - bx, wy - by, wz - bz]
        r_diag += [var_rest, var_rest, var_rest]
    if z:
        # Without the vehicle acceleration removed the accelerometer bias is not learned (its gain is held at 0).
        frozen = _FROZEN_ACC_BIAS if not compensated and c.acc_bias_var > 0.0 else _NOTHING
        kf.update_constrained(np.array(z), _reference_rows(rows, at_rest), np.diag(r_diag), frozen)

    # ---- magnetometer: gates on |B| and dip, χ² gate, heading-only update
    mag_rejected, mag_innov, mag_norm, mag_dip = True, math.nan, math.nan, math.nan
    if n_m > 0 and sums[pi.MAG_HINT] == 0.0 and not force_mag_rejected:
        lm = [v / n_m for v in sums[pi.MAG_LOCAL]]
        mx = rs[0] * lm[0] + rs[1] * lm[1] + rs[2] * lm[2]
        my = rs[3] * lm[0] + rs[4] * lm[1] + rs[5] * lm[2]
        mz = rs[6] * lm[0] + rs[7] * lm[1] + rs[8] * lm[2]
        mag_norm = sums[pi.MAG_NORM] / n_m
        h = math.hypot(mx, my)
        mag_dip = math.atan2(mz, h)
        if math.isnan(ref.norm):
            ref.norm = mag_norm
        if math.isnan(ref.dip):
            ref.dip = mag_dip
        nd = abs(mag_norm - ref.norm) / ref.norm
        dd = abs(mag_dip - ref.dip)
        mag_innov = -math.atan2(my, mx)
        if nd <= c.norm_gate and dd <= c.dip_gate and h > 1e-3 * mag_norm:
            ref.cand_norm, ref.cand_time = math.nan, 0.0
            soft = 1.0 + (nd / (c.soft_scale * c.norm_gate)) ** 2 + (dd / (c.soft_scale * c.dip_gate)) ** 2
            var = c.mag_var * soft
            tan_i = mz / h
            p = kf.P
            s = p[2, 2] - 2.0 * tan_i * p[0, 2] + tan_i * tan_i * p[0, 0] + var
            accept = mag_innov * mag_innov <= c.mag_chi2 * s
            if ref.reacquire:
                # New calibration: the heading so far rests on the old one, so re-acquire it from this field.
                _inflate(kf, 2, mag_innov * mag_innov)
                accept, ref.reacquire = True, False
            if accept:
                ref.chi2_time = 0.0
            else:
                ref.chi2_time += t_int
                if ref.chi2_time >= c.chi2_timeout:
                    # The field is consistent but the heading disagrees for long: our heading is the suspect.
                    _inflate(kf, 2, mag_innov * mag_innov)
                    ref.chi2_time, accept = 0.0, True
            if accept:
                mag_rejected = False
                h_row = np.array([[-tan_i, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
                kf.update_scalar(mag_innov, h_row, var, _FROZEN_TILT)
                alpha = min(1.0, t_int / c.ref_tau)
                ref.norm += alpha * (mag_norm - ref.norm)
                ref.dip += alpha * (mag_dip - ref.dip)
        else:
            _track_candidate(ref, c, mag_norm, mag_dip, t_int)

    # ---- inject the error state into the nominal state
    x = kf.x
    x0, x1, x2, x3, x4, x5, da_x, da_y = x.tolist()
    dq = qexp(x0, x1, x2)
    q_new = qnormalize(qmul(dq, q_end))
    bias = [bx + x3, by + x4, bz + x5]
    if da_x or da_y:
        acc_bias[0] += da_x
        acc_bias[1] += da_y
        if acc_lp:
            # The low-passed force had the old bias removed: remove the correction too.
            acc_lp[0] -= acc_lp[3] * da_x + acc_lp[4] * da_y
            acc_lp[1] -= acc_lp[5] * da_x + acc_lp[6] * da_y
            acc_lp[2] -= acc_lp[7] * da_x + acc_lp[8] * da_y
    if acc_lp and (x0 or x1 or x2):
        # The low-passed vectors were expressed with the old attitude: they move with the correction.
        rc = _rotmat_int(dq)
        for k in (0, 3, 4):  # the force and the two columns of J (row-major 3×2: stride 2)
            step = 1 if k == 0 else 2
            lx, ly, lz = acc_lp[k], acc_lp[k + step], acc_lp[k + 2 * step]
            acc_lp[k] = rc[0] * lx + rc[1] * ly + rc[2] * lz
            acc_lp[k + step] = rc[3] * lx + rc[4] * ly + rc[5] * lz
            acc_lp[k + 2 * step] = rc[6] * lx + rc[7] * ly + rc[8] * lz
    x[:] = 0.0
    p = kf.P
    kf.P = 0.5 * (p + p.T)
    outcome = BlockOutcome(mag_rejected, acc_rejected, at_rest, acc_innov, mag_innov, mag_norm, mag_dip)
    return q_new, bias, rest_time, outcome


def _reference_rows(rows: list[list[float]] | None, at_rest: bool) -> FloatArray:
    """H of the accelerometer / rest update: ``rows`` are the accelerometer rows (None: the constant ones, []: no
    accelerometer rows), followed by the three rest rows when ``at_rest``."""
    if rows is None:
        return _H_ACC_REST if at_rest else _H_ACC
    if not rows:
        return _H_REST
    return np.vstack([np.array(rows), _H_REST]) if at_rest else np.array(rows)
