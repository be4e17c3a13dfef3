"""One measurement update at the end of a block: nominal propagation, covariance predict, accelerometer (inclination)
and rest (gyro bias) update, heading-only magnetometer update with disturbance gates, error injection.

Measurements are block means of vectors rotated sample by sample into the world frame (so they stay valid while the
vehicle turns). With ``f`` the mean specific force and ``m`` the mean field in the estimated (magnetic) NED frame and
``q_true = Exp(δθ) ⊗ q̂``:

    f ≈ [g δθ_y, −g δθ_x, −g] + J δa     → inclination innovation  z = [−f_y, f_x] / |f|,
                                            H = [I₂ 0 | [−J_E; J_N] / |f|]
    atan2(m_y, m_x) ≈ tan(I) δθ_x − δθ_z  → heading innovation      z = −atan2(m_y, m_x), H = [−tan I, 0, 1, 0, 0, 0]

with ``J`` (3×2) the world-frame image of the body x, y axes over the block (``R_s ∑ R(P_k) dt / T``),
low-passed together with ``f``. A body-fixed accelerometer bias turns with the vehicle while a tilt error stays
fixed in the world, so yaw rotation separates the two. The bias columns are used (and the bias learned) only on
blocks whose vehicle acceleration was removed with a known speed: otherwise the vehicle's own (body-fixed,
longitudinal and centripetal) acceleration would be learned as bias.

The heading gain is constrained to leave δθ_x, δθ_y (and the accelerometer bias) untouched, so a disturbed field
can never tilt the attitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from headingkit.conventions import STANDARD_GRAVITY, FloatArray
from headingkit.fusion import preint as pi
from headingkit.fusion.ekf import ErrorStateEKF, qexp, qmul, qnormalize, rotmat
from headingkit.fusion.settings import FusionSettings

_FROZEN_TILT = np.array([True, True, False, False, False, False, True, True])
_FROZEN_ACC_BIAS = np.array([False, False, False, False, False, False, True, True])
_NOTHING = np.zeros(8, dtype=bool)
# Measurement rows that do not depend on the data (read-only: shared by every update).
_H_ACC = np.array([[1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0], [0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0]])
_H_REST = np.array([[0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0, 0.0],
                    [0.0, 0.0, 0.0, 0.0, 0.0, 1.0, 0.0, 0.0]])  # fmt: skip
_H_ACC_REST = np.vstack([_H_ACC, _H_REST])
_H_HEADING = np.array([[0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 0.0]])  # −tan I goes into column 0 (a copy)
for _h in (_H_ACC, _H_REST, _H_ACC_REST, _H_HEADING):
    _h.flags.writeable = False
_TWO_PI = 2.0 * math.pi
_GYR0 = pi.GYR.start


@dataclass(frozen=True, slots=True)
class Coefficients:
    """Settings converted once to radians and variances."""

    rate_hz: float
    cap: int
    max_gap_s: float
    gap_var_rate: float  # (rad/s)², attitude variance per s² of gap
    gyro_var: float  # rad²/s
    scale_var: float  # (relative)²
    bias_walk_var: float  # (rad/s)²/s
    acc_var: float  # rad²
    acc_rest_var: float  # rad²
    acc_tau: float  # s, world-frame low-pass of the specific force
    acc_gate: float  # m/s²
    acc_scale: float  # m/s²
    manoeuvre: float  # rad/s
    acc_chi2: float
    acc_gate_var: float  # rad²
    gate_block: bool
    mag_var: float  # rad²
    norm_gate: float
    dip_gate: float  # rad
    soft_scale: float
    mag_chi2: float
    chi2_timeout: float
    acc_chi2_timeout: float
    ref_tau: float
    new_field: float
    rest_gyro: float  # rad/s
    rest_scatter: float  # rad/s
    rest_acc: float  # m/s²
    rest_min: float
    acc_speed_var: float  # rad², inclination noise of a speed-compensated block
    acc_speed_tau: float  # s, low-pass of speed-compensated blocks
    acc_bias_var: float  # (m/s²)², initial accelerometer bias variance (0: not estimated)
    acc_bias_walk_var: float  # (m/s²)²/s
    rest_speed: float  # m/s

    @classmethod
    def from_settings(cls, s: FusionSettings) -> Coefficients:
        r = math.radians
        return cls(
            rate_hz=s.update_rate_hz,
            cap=s.max_block_samples,
            max_gap_s=s.max_gap_s,
            gap_var_rate=r(s.gap_rate_sigma_dps) ** 2,
            gyro_var=r(s.gyro_noise_dps) ** 2,
            scale_var=s.gyro_scale_uncertainty**2,
            bias_walk_var=r(s.gyro_bias_walk_dps) ** 2,
            acc_var=r(s.acc_noise_deg) ** 2,
            acc_rest_var=r(s.acc_rest_noise_deg) ** 2,
            acc_tau=s.acc_lowpass_s,
            acc_gate=s.acc_norm_gate_mps2,
            acc_scale=s.acc_norm_scale_mps2,
            manoeuvre=r(s.manoeuvre_rate_dps),
            acc_chi2=s.acc_chi2_gate,
            acc_gate_var=r(s.acc_gate_deg) ** 2,
            gate_block=s.acc_gate_block,
            mag_var=r(s.mag_noise_deg) ** 2,
            norm_gate=s.mag_norm_gate,
            dip_gate=r(s.mag_dip_gate_deg),
            soft_scale=s.mag_soft_scale,
            mag_chi2=s.mag_chi2_gate,
            chi2_timeout=s.mag_chi2_timeout_s,
            acc_chi2_timeout=s.acc_chi2_timeout_s,
            ref_tau=s.mag_reference_tau_s,
            new_field=s.mag_new_field_s,
            rest_gyro=r(s.rest_gyro_dps),
            rest_scatter=r(s.rest_gyro_scatter_dps),
            rest_acc=s.rest_acc_mps2,
            rest_min=s.rest_min_s,
            acc_speed_var=r(s.acc_speed_noise_deg) ** 2,
            acc_speed_tau=s.acc_speed_lowpass_s,
            acc_bias_var=s.acc_bias_sigma_mps2**2,
            acc_bias_walk_var=s.acc_bias_walk_mps2**2,
            rest_speed=s.rest_speed_mps,
        )


@dataclass(slots=True)
class UpdateMemory:
    """What the updates remember between blocks: the learned reference |B| and dip (and the candidate for a new
    one), χ² rejection timers, the rest anchor and the previous block's mean speed."""

    norm: float = math.nan
    dip: float = math.nan
    cand_norm: float = math.nan
    cand_dip: float = math.nan
    cand_time: float = 0.0
    chi2_time: float = 0.0
    acc_chi2_time: float = 0.0  # continuous χ² rejection of the accelerometer, s
    rest_anchor: list[float] = field(default_factory=list)  # mean body specific force when the rest began, m/s²
    reacquire: bool = False  # a new calibration: accept the next consistent field whatever its innovation
    speed_prev: float = math.nan  # mean forward speed of the previous block, m/s
    speed_prev_dt: float = 0.0  # its integrated time, s

    def copy(self) -> UpdateMemory:
        return UpdateMemory(
            self.norm,
            self.dip,
            self.cand_norm,
            self.cand_dip,
            self.cand_time,
            self.chi2_time,
            self.acc_chi2_time,
            list(self.rest_anchor),
            self.reacquire,
            self.speed_prev,
            self.speed_prev_dt,
        )


@dataclass(slots=True)
class BlockOutcome:
    """What one update did (recorded per block)."""

    mag_rejected: bool
    acc_rejected: bool
    at_rest: bool
    acc_innovation: tuple[float, float]  # rad (NaN if no accelerometer data)
    mag_innovation: float  # rad (NaN if not evaluated)
    mag_norm: float  # mean |B| of the block, calibrated units
    mag_dip: float  # rad


def update_block(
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
    """Finish one block; returns the corrected block-end quaternion, bias, rest time and the outcome.

    ``kf.P``, ``acc_lp`` (the world-frame low-passed specific force and bias Jacobian ``J`` (3×2, row-major),
    9 values, empty before the first use) and ``acc_bias`` (the horizontal body accelerometer bias, m/s², (2,)) are
    updated in place (``kf.x`` is zero before and after).

    This runs once per filter epoch, so the scalar parts are written out on named floats (no per-element loops,
    comprehensions or nested lists); every sum keeps the order of the formula it implements.
    """
    # ---- nominal propagation: q_end = Exp(−R_s A b) ⊗ q_s ⊗ P
    rs = rotmat(q)
    r0, r1, r2, r3, r4, r5, r6, r7, r8 = rs
    a0, a1, a2, a3, a4, a5, a6, a7, a8 = sums[pi.A_MAT]
    # G = R_s A, G_ij = (R_i0 A_0j + R_i1 A_1j) + R_i2 A_2j
    g00, g01, g02 = r0 * a0 + r1 * a3 + r2 * a6, r0 * a1 + r1 * a4 + r2 * a7, r0 * a2 + r1 * a5 + r2 * a8
    g10, g11, g12 = r3 * a0 + r4 * a3 + r5 * a6, r3 * a1 + r4 * a4 + r5 * a7, r3 * a2 + r4 * a5 + r5 * a8
    g20, g21, g22 = r6 * a0 + r7 * a3 + r8 * a6, r6 * a1 + r7 * a4 + r8 * a7, r6 * a2 + r7 * a5 + r8 * a8
    bx, by, bz = bias
    gb0 = g00 * bx + g01 * by + g02 * bz
    gb1 = g10 * bx + g11 * by + g12 * bz
    gb2 = g20 * bx + g21 * by + g22 * bz
    q_end = qnormalize(qmul(qexp(-gb0, -gb1, -gb2), qmul(q, prefix)))

    # ---- covariance predict (filterpy): F = [[I, −G], [0, I]]
    t_int, gap = sums[pi.DT], sums[pi.GAP]
    kf.set_bias_coupling(g00, g01, g02, g10, g11, g12, g20, g21, g22)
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
        s0, s1, s2 = sums[pi.ACC_BODY]
        ab = [s0 / n_a, s1 / n_a, s2 / n_a]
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

    h_acc: FloatArray | None = None  # accelerometer rows of H (None: none accepted)
    z: list[float] = []
    r_diag: list[float] = []
    acc_rejected = True
    acc_innov = (math.nan, math.nan)
    compensated = False
    if n_a > 0:
        s0, s1, s2 = sums[pi.ACC_LOCAL]
        la0, la1, la2 = s0 / n_a, s1 / n_a, s2 / n_a
        if n_v > 0.0:
            # Speed compensation: the centripetal part used the raw rate, so add back v·[0, b_z, −b_y] ...
            _, v01, v02, _, v11, v12, _, v21, v22 = sums[pi.SPEED_ROT]
            sb1, sb2 = bz / n_a, -by / n_a
            la0, la1, la2 = la0 + v01 * sb1 + v02 * sb2, la1 + v11 * sb1 + v12 * sb2, la2 + v21 * sb1 + v22 * sb2
            # ... and remove the longitudinal acceleration v̇ along the forward axis, from block-mean speeds.
            if not math.isnan(ref.speed_prev) and gap == 0.0 and t_int > 0.0:
                v_dot = (v_mean - ref.speed_prev) / (0.5 * (ref.speed_prev_dt + t_int))
                e0, e1, e2 = sums[pi.FWD_ROT]
                la0, la1, la2 = la0 - v_dot * e0 / n_a, la1 - v_dot * e1 / n_a, la2 - v_dot * e2 / n_a
                compensated = n_v == n_a  # every sample's vehicle acceleration removed
            ref.speed_prev, ref.speed_prev_dt = v_mean, t_int
        else:
            ref.speed_prev = math.nan
        fx = r0 * la0 + r1 * la1 + r2 * la2
        fy = r3 * la0 + r4 * la1 + r5 * la2
        fz = r6 * la0 + r7 * la1 + r8 * la2
        # World image of the body x, y axes over the block, J = R_s A / T; remove the estimated bias J â.
        if t_int <= 0.0:
            j0, j1, j2, j3, j4, j5 = r0, r1, r3, r4, r6, r7
        else:  # (a NaN time gives G · 0)
            inv_t = 1.0 / t_int if t_int > 0.0 else 0.0
            j0, j1, j2, j3, j4, j5 = g00 * inv_t, g01 * inv_t, g10 * inv_t, g11 * inv_t, g20 * inv_t, g21 * inv_t
        ax_b, ay_b = acc_bias
        fx -= j0 * ax_b + j1 * ay_b
        fy -= j2 * ax_b + j3 * ay_b
        fz -= j4 * ax_b + j5 * ay_b
        # Low-pass in the world frame: linear accelerations (derivative of a bounded velocity) average out.
        if not acc_lp:
            acc_lp += [fx, fy, fz, j0, j1, j2, j3, j4, j5]
        else:
            # At rest there is no linear acceleration to average out: use the block itself (no low-pass lag).
            tau = c.acc_speed_tau if compensated else c.acc_tau
            alpha = min(1.0, t_int / tau) if tau > 0.0 and not at_rest else 1.0
            l0, l1, l2, l3, l4, l5, l6, l7, l8 = acc_lp
            acc_lp[:] = (
                l0 + alpha * (fx - l0), l1 + alpha * (fy - l1), l2 + alpha * (fz - l2),
                l3 + alpha * (j0 - l3), l4 + alpha * (j1 - l4), l5 + alpha * (j2 - l5),
                l6 + alpha * (j3 - l6), l7 + alpha * (j4 - l7), l8 + alpha * (j5 - l8),
            )  # fmt: skip
        lx, ly, lz = acc_lp[0], acc_lp[1], acc_lp[2]
        fn = math.sqrt(lx * lx + ly * ly + lz * lz)
        dev = abs(fn - STANDARD_GRAVITY)
        if fn > 0.0 and lz < 0.0:
            acc_innov = (-ly / fn, lx / fn)
            learn_bias = compensated and c.acc_bias_var > 0.0
            if dev <= c.acc_gate and rate <= c.manoeuvre:
                base = c.acc_rest_var if at_rest else (c.acc_speed_var if compensated else c.acc_var)
                var = base * (1.0 + (dev / c.acc_scale) ** 2)
                p = kf.P
                gv = c.acc_gate_var
                if learn_bias:
                    h2 = _acc_bias_rows(acc_lp, fn)
                    s2 = h2 @ p @ h2.T
                    s00, s01, s11 = s2[0, 0] + gv, s2[0, 1], s2[1, 1] + gv
                else:
                    h2 = _H_ACC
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
                    h_acc = h2
                    z += [y0, y1]
                    r_diag += [var, var]
    if at_rest:
        var_rest = c.gyro_var / max(t_int, 1e-6) + c.bias_walk_var
        z += [wx - bx, wy - by, wz - bz]
        r_diag += [var_rest, var_rest, var_rest]
    if z:
        # Without the vehicle acceleration removed the accelerometer bias is not learned (its gain is held at 0).
        frozen = _FROZEN_ACC_BIAS if not compensated and c.acc_bias_var > 0.0 else _NOTHING
        kf.update_constrained(np.array(z), _measurement_rows(h_acc, at_rest), _diag(r_diag), frozen)

    # ---- magnetometer: gates on |B| and dip, χ² gate, heading-only update
    mag_rejected, mag_innov, mag_norm, mag_dip = True, math.nan, math.nan, math.nan
    if n_m > 0 and sums[pi.MAG_HINT] == 0.0 and not force_mag_rejected:
        s0, s1, s2 = sums[pi.MAG_LOCAL]
        lm0, lm1, lm2 = s0 / n_m, s1 / n_m, s2 / n_m
        mx = r0 * lm0 + r1 * lm1 + r2 * lm2
        my = r3 * lm0 + r4 * lm1 + r5 * lm2
        mz = r6 * lm0 + r7 * lm1 + r8 * lm2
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
                h_row = _H_HEADING.copy()  # [−tan I, 0, 1, 0, 0, 0, 0, 0]
                h_row[0, 0] = -tan_i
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
        # The low-passed vectors were expressed with the old attitude: they move with the correction. They are the
        # force (elements 0, 1, 2) and the two columns of J (row-major 3×2: elements 3, 5, 7 and 4, 6, 8).
        c0, c1, c2, c3, c4, c5, c6, c7, c8 = rotmat(dq)
        f0, f1, f2, k0, k1, k2, k3, k4, k5 = acc_lp
        acc_lp[:] = (
            c0 * f0 + c1 * f1 + c2 * f2, c3 * f0 + c4 * f1 + c5 * f2, c6 * f0 + c7 * f1 + c8 * f2,
            c0 * k0 + c1 * k2 + c2 * k4, c0 * k1 + c1 * k3 + c2 * k5,
            c3 * k0 + c4 * k2 + c5 * k4, c3 * k1 + c4 * k3 + c5 * k5,
            c6 * k0 + c7 * k2 + c8 * k4, c6 * k1 + c7 * k3 + c8 * k5,
        )  # fmt: skip
    x[:] = 0.0
    p = kf.P
    sym = p + p.T
    sym *= 0.5  # P = ½ (P + Pᵀ), the halving in place
    kf.P = sym
    outcome = BlockOutcome(mag_rejected, acc_rejected, at_rest, acc_innov, mag_innov, mag_norm, mag_dip)
    return q_new, bias, rest_time, outcome


def _acc_bias_rows(acc_lp: list[float], fn: float) -> FloatArray:
    """The inclination rows of H with their accelerometer-bias columns, ``[I₂ 0 | [−J_E; J_N] / |f|]`` (2, 8), from
    the low-passed ``J`` (``acc_lp[3:9]``, row-major 3×2) and ``|f|``: the constant rows with four entries set."""
    h = _H_ACC.copy()
    h[0, 6], h[0, 7] = -acc_lp[5] / fn, -acc_lp[6] / fn
    h[1, 6], h[1, 7] = acc_lp[3] / fn, acc_lp[4] / fn
    return h


def _measurement_rows(h_acc: FloatArray | None, at_rest: bool) -> FloatArray:
    """H of the accelerometer / rest update: the accepted accelerometer rows ``h_acc`` (None: none), followed by the
    three rest rows when ``at_rest``."""
    if h_acc is None:
        return _H_REST
    if not at_rest:
        return h_acc
    return _H_ACC_REST if h_acc is _H_ACC else np.vstack([h_acc, _H_REST])


def _diag(values: list[float]) -> FloatArray:
    """``np.diag(values)`` (a fresh square matrix, zeros off the diagonal) without its generic machinery."""
    n = len(values)
    out = np.zeros((n, n))
    for i, v in enumerate(values):
        out[i, i] = v
    return out


def _track_candidate(ref: UpdateMemory, c: Coefficients, norm: float, dip: float, t_int: float) -> None:
    """Follow a field that disagrees with the reference; adopt it once it stayed self-consistent long enough."""
    if c.new_field <= 0.0:
        return
    same = (
        not math.isnan(ref.cand_norm)
        and abs(norm - ref.cand_norm) <= c.norm_gate * ref.cand_norm
        and abs(dip - ref.cand_dip) <= c.dip_gate
    )
    if not same:
        ref.cand_norm, ref.cand_dip, ref.cand_time = norm, dip, 0.0
        return
    ref.cand_time += t_int
    alpha = min(1.0, t_int / 2.0)  # 2 s low-pass of the candidate
    ref.cand_norm += alpha * (norm - ref.cand_norm)
    ref.cand_dip += alpha * (dip - ref.cand_dip)
    if ref.cand_time >= c.new_field:
        ref.norm, ref.dip = ref.cand_norm, ref.cand_dip
        ref.cand_norm, ref.cand_time = math.nan, 0.0


def _inflate(kf: ErrorStateEKF, i: int, variance: float) -> None:
    """Raise the variance of state ``i`` to at least ``variance``, keeping P positive semi-definite."""
    p = kf.P
    if p[i, i] < variance:
        k = math.sqrt(variance / p[i, i])
        p[i, :] *= k
        p[:, i] *= k


def _cap_attitude_variance(kf: ErrorStateEKF) -> None:
    """After a long gap limit each attitude variance to π² (an angle is never more uncertain than that)."""
    p: FloatArray = kf.P
    for i in range(3):
        if p[i, i] > math.pi**2:
            k = math.sqrt(math.pi**2 / p[i, i])
            p[i, :] *= k
            p[:, i] *= k
