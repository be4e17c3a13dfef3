"""One measurement update at the end of a block, as named steps on a typed state.

:func:`update_block` runs, in order:

1. :func:`propagate` — the nominal attitude to the block end, ``q_end = Exp(−G b̂) ⊗ q_s ⊗ P`` with
   ``G = R_s ∑ R(P_k) dt_k``, the field direction's mean ``β̂ ← φ β̂``, and filterpy's covariance predict with
   ``F``, ``Q`` of :mod:`headingkit.fusion.ekf`;
2. :func:`detect_rest` — the vehicle stands still (gyro and accelerometer quiet for ``rest_min_s``);
3. :func:`accelerometer_update` — inclination from the low-passed world-frame specific force, and at rest the gyro
   bias (the mean rate is the bias);
4. :func:`magnetometer_update` — the heading from the field, as far as :mod:`headingkit.fusion.field_trust` trusts it;
5. :func:`~headingkit.fusion.course.course_update` — the true heading from the GNSS course fixes of the block
   (``gnss_course``; :mod:`headingkit.fusion.course`);
6. :func:`inject` — the error state into the nominal state, ``x`` back to zero.

Measurements are block means of vectors rotated sample by sample into the world frame (so they stay valid while the
vehicle turns). With ``f`` the mean specific force and ``w`` the mean field in the estimated (magnetic) NED frame:

    f ≈ [g δθ_y, −g δθ_x, −g] + J δa     → inclination innovation  y = [−f_y, f_x] / |f|,
                                            H = [I₂ 0 | [−J_E; J_N] / |f| | 0]
    atan2(w_E, w_N) ≈ β + tan(I) δθ_x − δθ_z → heading innovation  y = −(atan2(w_E, w_N) − β̂),
                                            H = [−tan I, 0, 1, 0, 0, 0, 0, 0, −1]

with ``J`` (3×2) the world-frame image of the body x, y axes over the block, low-passed together with ``f``, and
``β`` the local field direction (:mod:`headingkit.fusion.ekf`). A body-fixed accelerometer bias turns with the
vehicle while a tilt error stays fixed in the world, so yaw rotation separates the two; the bias is learned only on
blocks whose vehicle acceleration was removed with a known speed. The heading gain is constrained to leave roll,
pitch and the accelerometer bias untouched, so a disturbed field can never tilt the attitude.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from headingkit.conventions import (
    STANDARD_GRAVITY,
    FloatArray,
    field_ned,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    unit_quat_to_matrix,
)
from headingkit.fusion import ekf
from headingkit.fusion import preintegration as pi
from headingkit.fusion.course import CourseFix, CourseGate, CourseMemory, course_update
from headingkit.fusion.ekf import ErrorStateEKF
from headingkit.fusion.field_trust import (
    FieldDecision,
    FieldMemory,
    FieldObservation,
    FieldState,
    FieldTrust,
    dip_of,
)
from headingkit.fusion.settings import FusionSettings
from headingkit.gnss import GnssSettings

_H_ACC = np.zeros((2, ekf.DIM_X))
_H_ACC[0, 0] = _H_ACC[1, 1] = 1.0
_H_REST = np.zeros((3, ekf.DIM_X))
_H_REST[:, ekf.GYRO_BIAS] = np.eye(3)


@dataclass(frozen=True, slots=True)
class Coefficients:
    """The settings the updates use, converted once to radians and variances (SI units otherwise)."""

    rate_hz: float
    cap: int
    max_gap_s: float
    gap_var_rate: float  # (rad/s)², attitude variance per s² of gap
    gyro_var: float  # rad²/s
    scale_var: float  # (relative)²
    bias_walk_var: float  # (rad/s)²/s
    acc_var: float  # rad²
    acc_rest_var: float  # rad²
    acc_speed_var: float  # rad², inclination noise of a speed-compensated block
    acc_tau: float  # s, world-frame low-pass of the specific force
    acc_speed_tau: float  # s, the same for speed-compensated blocks
    acc_gate: float  # m/s²
    acc_scale: float  # m/s²
    manoeuvre: float  # rad/s
    acc_chi2: float
    acc_chi2_timeout: float  # s
    acc_bias_var: float  # (m/s²)², initial accelerometer bias variance (0: not estimated)
    acc_bias_walk_var: float  # (m/s²)²/s
    mag_var: float  # rad²
    mag_chi2: float
    direction_var: float  # rad², variance of the field direction β
    direction_tau: float  # s
    rest_gyro: float  # rad/s
    rest_scatter: float  # rad/s
    rest_acc: float  # m/s²
    rest_min: float  # s
    rest_speed: float  # m/s
    course: CourseGate  # the GNSS course update's gate

    @classmethod
    def from_settings(cls, s: FusionSettings, gnss: GnssSettings | None = None) -> Coefficients:
        """The coefficients of ``s``; ``gnss`` (defaults if None) gives the yaw-rate limit of the course update."""
        r = math.radians
        g = gnss if gnss is not None else GnssSettings()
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
            acc_speed_var=r(s.acc_speed_noise_deg) ** 2,
            acc_tau=s.acc_lowpass_s,
            acc_speed_tau=s.acc_speed_lowpass_s,
            acc_gate=s.acc_norm_gate_mps2,
            acc_scale=s.acc_norm_scale_mps2,
            manoeuvre=r(s.manoeuvre_rate_dps),
            acc_chi2=s.acc_chi2_gate,
            acc_chi2_timeout=s.acc_chi2_timeout_s,
            acc_bias_var=s.acc_bias_sigma_mps2**2,
            acc_bias_walk_var=s.acc_bias_walk_mps2**2,
            mag_var=r(s.mag_noise_deg) ** 2,
            mag_chi2=s.mag_chi2_gate,
            direction_var=r(s.mag_direction_sigma_deg) ** 2,
            direction_tau=s.mag_direction_tau_s,
            rest_gyro=r(s.rest_gyro_dps),
            rest_scatter=r(s.rest_gyro_scatter_dps),
            rest_acc=s.rest_acc_mps2,
            rest_min=s.rest_min_s,
            rest_speed=s.rest_speed_mps,
            course=CourseGate(s.gnss_chi2_gate, s.gnss_max_rejection_s, r(g.max_yaw_rate_dps)),
        )


@dataclass(slots=True)
class NavState:
    """The nominal state the error state corrects."""

    quat: FloatArray  # q_nb (4,), w-first, at the start of the open block
    gyro_bias: FloatArray  # (3,) rad/s, body
    acc_bias: FloatArray  # (2,) m/s², body x, y
    field_direction: float = 0.0  # β, rad, east of the reference north

    def copy(self) -> NavState:
        return NavState(self.quat.copy(), self.gyro_bias.copy(), self.acc_bias.copy(), self.field_direction)


@dataclass(slots=True)
class AccMemory:
    """What the accelerometer and rest updates remember between blocks."""

    force: FloatArray | None = None  # world-frame low-passed specific force (3,), m/s² (None before the first)
    jacobian: FloatArray | None = None  # its low-passed J (3, 2): world image of the body x, y axes
    rest_anchor: FloatArray | None = None  # mean body specific force when the rest began, m/s²
    rest_time: float = 0.0  # s of rest so far
    chi2_time: float = 0.0  # s of continuous χ² rejection
    speed_prev: float = math.nan  # mean forward speed of the previous block, m/s
    speed_prev_dt: float = 0.0  # its integrated time, s

    def copy(self) -> AccMemory:
        return AccMemory(
            None if self.force is None else self.force.copy(),
            None if self.jacobian is None else self.jacobian.copy(),
            None if self.rest_anchor is None else self.rest_anchor.copy(),
            self.rest_time,
            self.chi2_time,
            self.speed_prev,
            self.speed_prev_dt,
        )


@dataclass(frozen=True, slots=True)
class BlockOutcome:
    """What one update did (recorded per block)."""

    mag_rejected: bool
    acc_rejected: bool
    at_rest: bool
    acc_innovation: tuple[float, float] = (math.nan, math.nan)  # rad (NaN if no accelerometer data)
    mag_innovation: float = math.nan  # rad (NaN if not evaluated)
    mag_norm: float = math.nan  # mean |B| of the block, calibrated units
    mag_dip: float = math.nan  # rad
    field_state: FieldState = FieldState.UNAVAILABLE
    mag_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)  # body offset of a sensor-fixed disturbance
    course_innovation: float = math.nan  # rad, the last GNSS course evaluated (NaN if none)
    course_used: bool = False  # a GNSS course was applied


@dataclass(frozen=True, slots=True)
class Propagation:
    """:func:`propagate`'s result: the block-start rotation ``R_s``, ``G = R_s A`` (s), the block-end attitude, the
    integrated and gap time (s) and the block's sums."""

    rotation: FloatArray
    g_mat: FloatArray
    q_end: FloatArray
    duration: float
    gap: float
    sums: FloatArray

    def mean_rotation(self) -> FloatArray:
        """``R̄ = G / T``, the mean body → world rotation over the block (``R_s`` for an empty block)."""
        return self.g_mat / self.duration if self.duration > 0.0 else self.rotation


@dataclass(slots=True)
class UpdateContext:
    """Everything :func:`update_block` reads and writes besides the block's own data."""

    kf: ErrorStateEKF
    coef: Coefficients
    trust: FieldTrust
    nav: NavState
    acc: AccMemory
    magnetic: FieldMemory
    course: CourseMemory = field(default_factory=CourseMemory)


class BlockRecorder(Protocol):
    """Receives what each update did to the error state (the smoother's forward pass, :mod:`.smoother`)."""

    def record(self, prior: FloatArray, transition: FloatArray, correction: FloatArray, posterior: FloatArray) -> None:
        """``P⁻`` (after the predict, before the updates), ``F`` of the block, the error ``x`` injected into the
        nominal state and ``P⁺`` (after the updates); the arrays are the filter's own: copy what is kept."""


def update_block(
    ctx: UpdateContext,
    sums: FloatArray,
    prefix: FloatArray,
    force_mag_rejected: bool,
    recorder: BlockRecorder | None = None,
    course: list[CourseFix] | None = None,
) -> BlockOutcome:
    """Finish one block (module docstring); ``ctx.nav``, its memories and ``ctx.kf.P`` are updated in place.

    A ``recorder`` is told the block's prior and posterior covariance, transition and injected correction; it
    changes nothing, so the filter's numbers are the same with or without one. ``course``: the block's GNSS course
    fixes (:mod:`headingkit.fusion.course`), or None.
    """
    prop = propagate(ctx.kf, ctx.coef, ctx.nav, sums, prefix)
    prior = ctx.kf.P.copy() if recorder is not None else None
    at_rest = detect_rest(ctx, prop)
    acc_rejected, acc_innovation = accelerometer_update(ctx, prop, at_rest)
    mag = magnetometer_update(ctx, prop, force_mag_rejected)
    gnss = course_update(ctx.kf, ctx.nav, prop, course or [], ctx.course, ctx.coef.course)
    correction = ctx.kf.x.copy()
    inject(ctx, prop.q_end)
    if recorder is not None and prior is not None:
        recorder.record(prior, ctx.kf.F, correction, ctx.kf.P)
    return BlockOutcome(
        mag_rejected=mag.mag_rejected,
        acc_rejected=acc_rejected,
        at_rest=at_rest,
        acc_innovation=acc_innovation,
        mag_innovation=mag.mag_innovation,
        mag_norm=mag.mag_norm,
        mag_dip=mag.mag_dip,
        field_state=mag.field_state,
        mag_offset=mag.mag_offset,
        course_innovation=gnss.innovation,
        course_used=gnss.used,
    )


def propagate(kf: ErrorStateEKF, c: Coefficients, nav: NavState, sums: FloatArray, prefix: FloatArray) -> Propagation:
    """Nominal attitude to the block end and the covariance predict over the block."""
    rotation = unit_quat_to_matrix(nav.quat)
    g_mat = rotation @ sums[pi.A_MAT].reshape(3, 3)
    q_end = quat_multiply(quat_from_rotvec(-(g_mat @ nav.gyro_bias)), quat_multiply(nav.quat, prefix))
    q_end = quat_normalize(q_end)
    duration, gap = float(sums[pi.DT]), float(sums[pi.GAP])
    elapsed = duration + gap
    decay = math.exp(-elapsed / c.direction_tau)
    nav.field_direction *= decay  # the Gauss–Markov mean: β decays towards 0 between measurements
    q = ekf.process_noise(
        q_attitude=c.gyro_var * duration + c.scale_var * float(sums[pi.W2DT]) + c.gap_var_rate * gap * gap,
        q_bias=c.bias_walk_var * elapsed,
        q_acc_bias=c.acc_bias_walk_var * elapsed if c.acc_bias_var > 0.0 else 0.0,
        q_direction=c.direction_var * (1.0 - decay * decay),
    )
    kf.predict_interval(ekf.transition(g_mat, decay), q)
    if gap > 0.0:
        kf.cap_attitude_variance(math.pi**2)
    return Propagation(rotation, g_mat, q_end, duration, gap, sums)


def detect_rest(ctx: UpdateContext, prop: Propagation) -> bool:
    """Rest: the bias-corrected mean rate below ``rest_gyro`` + 3σ of the bias, gyro and accelerometer scatter
    small, the mean specific force where it was when the rest began, (with a speed) standing; for ``rest_min``."""
    c, mem, sums = ctx.coef, ctx.acc, prop.sums
    n_g, n_a = float(sums[pi.GYR_N]), float(sums[pi.ACC_N])
    block_rest = False
    if n_g >= 3 and n_a >= 3:
        mean_rate = sums[pi.GYR] / n_g
        rate = float(np.linalg.norm(mean_rate - ctx.nav.gyro_bias))
        gyro_scatter2 = float(sums[pi.GYR_NORM2]) / n_g - float(mean_rate @ mean_rate)
        mean_force = sums[pi.ACC_BODY] / n_a
        acc_scatter2 = float(sums[pi.ACC_NORM2]) / n_a - float(mean_force @ mean_force)
        sigma_bias = math.sqrt(float(np.max(np.diag(ctx.kf.P)[ekf.GYRO_BIAS])))
        block_rest = (
            rate < c.rest_gyro + 3.0 * sigma_bias and gyro_scatter2 < c.rest_scatter**2 and acc_scatter2 < c.rest_acc**2
        )
        if block_rest and mem.rest_anchor is not None:
            block_rest = float(np.linalg.norm(mean_force - mem.rest_anchor)) < c.rest_acc
        n_v = float(sums[pi.SPEED_N])
        if block_rest and n_v > 0.0:
            block_rest = abs(float(sums[pi.SPEED_SUM]) / n_v) < c.rest_speed
        if block_rest and mem.rest_anchor is None:
            mem.rest_anchor = mean_force
    if not block_rest:
        mem.rest_anchor = None
    mem.rest_time = mem.rest_time + prop.duration if block_rest else 0.0
    return block_rest and mem.rest_time >= c.rest_min


def accelerometer_update(ctx: UpdateContext, prop: Propagation, at_rest: bool) -> tuple[bool, tuple[float, float]]:
    """Inclination (and at rest gyro bias) update; returns (accelerometer rejected, inclination innovation)."""
    kf, c, sums = ctx.kf, ctx.coef, prop.sums
    rows: list[FloatArray] = []
    innovations: list[float] = []
    variances: list[float] = []
    rejected, innovation = True, (math.nan, math.nan)
    compensated = False
    if float(sums[pi.ACC_N]) > 0.0:
        force, jacobian, compensated = _world_force(ctx, prop)
        lp_force, lp_jac = _lowpass(ctx.acc, force, jacobian, prop.duration, c, compensated, at_rest)
        fn = float(np.linalg.norm(lp_force))
        if fn > 0.0 and lp_force[2] < 0.0:
            innovation = (-float(lp_force[1]) / fn, float(lp_force[0]) / fn)
            rate = float(np.linalg.norm(sums[pi.GYR] / max(float(sums[pi.GYR_N]), 1.0) - ctx.nav.gyro_bias))
            deviation = abs(fn - STANDARD_GRAVITY)
            if deviation <= c.acc_gate and rate <= c.manoeuvre:
                h = _H_ACC.copy()
                if compensated and c.acc_bias_var > 0.0:
                    h[0, ekf.ACC_BIAS] = -lp_jac[1] / fn
                    h[1, ekf.ACC_BIAS] = lp_jac[0] / fn
                base = c.acc_rest_var if at_rest else (c.acc_speed_var if compensated else c.acc_var)
                variance = base * (1.0 + (deviation / c.acc_scale) ** 2)
                if _accept_inclination(ctx, h, np.array(innovation), variance, prop.duration):
                    rejected = False
                    rows.append(h)
                    innovations += innovation
                    variances += [variance, variance]
    if at_rest:
        rate_bias = sums[pi.GYR] / float(sums[pi.GYR_N]) - ctx.nav.gyro_bias
        rows.append(_H_REST)
        innovations += rate_bias.tolist()
        variances += [c.gyro_var / max(prop.duration, 1e-6) + c.bias_walk_var] * 3
    if rows:
        frozen = ekf.FREEZE_ACC_BIAS if not compensated and c.acc_bias_var > 0.0 else ekf.FREEZE_NOTHING
        kf.update_constrained(np.array(innovations), np.vstack(rows), np.diag(variances), frozen)
    return rejected, innovation


def _world_force(ctx: UpdateContext, prop: Propagation) -> tuple[FloatArray, FloatArray, bool]:
    """The block's mean specific force in the world frame with the known vehicle acceleration and the estimated
    accelerometer bias removed, ``J`` (3, 2), and whether every sample's vehicle acceleration was removed."""
    sums, mem, nav = prop.sums, ctx.acc, ctx.nav
    n_a = float(sums[pi.ACC_N])
    local = sums[pi.ACC_LOCAL] / n_a
    n_v = float(sums[pi.SPEED_N])
    compensated = False
    if n_v > 0.0:
        # Speed compensation: the centripetal part used the raw rate, so add back v·[0, b_z, −b_y] ...
        b = nav.gyro_bias
        local = local + sums[pi.SPEED_ROT].reshape(3, 3) @ np.array([0.0, b[2], -b[1]]) / n_a
        v_mean = float(sums[pi.SPEED_SUM]) / n_v
        # ... and remove the longitudinal acceleration v̇ along the forward axis, from block-mean speeds.
        if not math.isnan(mem.speed_prev) and prop.gap == 0.0 and prop.duration > 0.0:
            v_dot = (v_mean - mem.speed_prev) / (0.5 * (mem.speed_prev_dt + prop.duration))
            local = local - v_dot * sums[pi.FWD_ROT] / n_a
            compensated = n_v == n_a
        mem.speed_prev, mem.speed_prev_dt = v_mean, prop.duration
    else:
        mem.speed_prev = math.nan
    jacobian = prop.mean_rotation()[:, :2]
    force = prop.rotation @ local - jacobian @ nav.acc_bias
    return force, jacobian, compensated


def _lowpass(
    mem: AccMemory,
    force: FloatArray,
    jacobian: FloatArray,
    duration: float,
    c: Coefficients,
    compensated: bool,
    at_rest: bool,
) -> tuple[FloatArray, FloatArray]:
    """World-frame low-pass of the force and J: linear accelerations (derivatives of a bounded velocity) average
    out; at rest there is none, so the block is used as it is (no lag)."""
    if mem.force is None or mem.jacobian is None:
        mem.force, mem.jacobian = force.copy(), jacobian.copy()
    else:
        tau = c.acc_speed_tau if compensated else c.acc_tau
        alpha = min(1.0, duration / tau) if tau > 0.0 and not at_rest else 1.0
        mem.force = mem.force + alpha * (force - mem.force)
        mem.jacobian = mem.jacobian + alpha * (jacobian - mem.jacobian)
    return mem.force, mem.jacobian


def _accept_inclination(
    ctx: UpdateContext, h: FloatArray, innovation: FloatArray, variance: float, duration: float
) -> bool:
    """χ² gate (2 dof) of the inclination innovation against its covariance ``H P Hᵀ + R``; after
    ``acc_chi2_timeout_s`` of rejection the tilt itself is the suspect: its variance is widened and it is used."""
    c, mem, kf = ctx.coef, ctx.acc, ctx.kf
    s = kf.innovation_covariance(h, variance * np.eye(2))
    chi2 = float(innovation @ np.linalg.solve(s, innovation))
    if chi2 <= c.acc_chi2:
        mem.chi2_time = 0.0
        return True
    mem.chi2_time += duration
    if mem.chi2_time < c.acc_chi2_timeout:
        return False
    kf.inflate(0, float(innovation[0]) ** 2)
    kf.inflate(1, float(innovation[1]) ** 2)
    mem.chi2_time = 0.0
    return True


@dataclass(frozen=True, slots=True)
class _MagResult:
    mag_rejected: bool = True
    mag_innovation: float = math.nan
    mag_norm: float = math.nan
    mag_dip: float = math.nan
    field_state: FieldState = FieldState.UNAVAILABLE
    mag_offset: tuple[float, float, float] = (0.0, 0.0, 0.0)


def magnetometer_update(ctx: UpdateContext, prop: Propagation, force_mag_rejected: bool) -> _MagResult:
    """Heading update from the block's field as far as the disturbance model trusts it (:mod:`.field_trust`)."""
    sums, mem = prop.sums, ctx.magnetic
    n_m = float(sums[pi.MAG_N])
    if n_m <= 0.0:
        ctx.trust.learn(mem, _UNAVAILABLE, prop.duration, math.nan, np.zeros(3))
        return _MagResult()
    # The field with the learned delay removed (field_trust.DelayFit): w = w_measured − τ̂ u.
    turn = prop.rotation @ (sums[pi.MAG_TURN] / n_m)
    measured = prop.rotation @ (sums[pi.MAG_LOCAL] / n_m)
    world = measured - mem.delay.value * turn
    norm = float(sums[pi.MAG_NORM]) / n_m
    dip = dip_of(world)
    # The caller's hint (online recalibration: the calibration is off) forbids trusting the field as it is; a
    # sensor-fixed offset fitted from the sensor's turning may still correct it.
    raw_allowed = not (force_mag_rejected or float(sums[pi.MAG_HINT]) > 0.0)
    decision = ctx.trust.assess(mem, FieldObservation(world, prop.mean_rotation(), norm, prop.duration), raw_allowed)
    used = decision.world is not None and _heading_update(ctx, decision, prop.duration)
    if not used and decision.state != FieldState.DISTURBED:
        decision = _DISTURBED
    ctx.trust.learn(mem, decision, prop.duration, norm, world)
    if decision.state == FieldState.TRUSTED and used and ctx.trust.s.max_delay > 0.0:
        expected = field_ned(mem.norm, mem.dip, ctx.nav.field_direction)
        alpha = min(1.0, prop.duration / ctx.trust.s.reference_tau)
        mem.delay.learn(turn, measured - expected, alpha, mem.norm, ctx.trust.s.max_delay)
    innovation = _heading_innovation(decision.world, ctx.nav) if decision.world is not None else math.nan
    offset = (float(decision.offset[0]), float(decision.offset[1]), float(decision.offset[2]))
    return _MagResult(not used, innovation, norm, dip, decision.state, offset)


def _heading_innovation(world: FloatArray, nav: NavState) -> float:
    """``y = −(atan2(w_E, w_N) − β̂)``, wrapped to (−π, π]."""
    y = -(math.atan2(float(world[1]), float(world[0])) - nav.field_direction)
    return math.remainder(y, 2.0 * math.pi)


def _heading_update(ctx: UpdateContext, decision: FieldDecision, duration: float) -> bool:
    """The heading-only update with its χ² gate; returns whether it was applied.

    The gate compares the innovation with what trusted fields actually show, ``H P Hᵀ + s²`` with ``s²`` the
    learned scatter of their innovations (plus the decision's own extra variance), not with the deliberately large
    measurement noise ``mag_noise_deg`` (which sets how slowly the field pulls the heading): the onset of a
    disturbance that |B| and dip do not see yet is caught here. A field the gate refuses for
    ``mag_max_rejection_s`` (``DEGRADED``) re-acquires the heading: the heading itself is then the suspect.
    """
    kf, c, mem = ctx.kf, ctx.coef, ctx.magnetic
    world = decision.world
    assert world is not None
    horizontal = math.hypot(float(world[0]), float(world[1]))
    if horizontal <= 1e-3 * float(np.linalg.norm(world)):
        return False
    h = np.zeros((1, ekf.DIM_X))
    h[0, 0], h[0, 2], h[0, ekf.FIELD_DIRECTION] = -float(world[2]) / horizontal, 1.0, -1.0
    y = _heading_innovation(world, ctx.nav)
    predicted = float(kf.innovation_covariance(h, np.zeros((1, 1)))[0, 0])
    gate = c.mag_chi2 * (predicted + mem.innovation_var + decision.extra_variance)
    if mem.reacquire or (y * y > gate and decision.state == FieldState.DEGRADED):
        kf.inflate(2, y * y)
        mem.reacquire = False
    elif y * y > gate:
        return False
    elif decision.state == FieldState.TRUSTED:
        alpha = min(1.0, duration / ctx.trust.s.reference_tau)
        mem.innovation_var += alpha * (max(y * y - predicted, 0.0) - mem.innovation_var)
    variance = c.mag_var + decision.extra_variance
    kf.update_constrained(np.array([y]), h, np.array([[variance]]), ekf.FREEZE_TILT)
    return True


_UNAVAILABLE = FieldDecision(FieldState.UNAVAILABLE, None, 0.0, np.zeros(3), math.nan, math.nan)
_DISTURBED = FieldDecision(FieldState.DISTURBED, None, 0.0, np.zeros(3), math.nan, math.nan)


def inject(ctx: UpdateContext, q_end: FloatArray) -> None:
    """``q = Exp(δθ) ⊗ q_end``, ``b += δb``, ``a += δa``, ``β += δβ``; the low-passed force and J (expressed with the
    old attitude and bias) move with the correction; ``x = 0``."""
    kf, nav, mem = ctx.kf, ctx.nav, ctx.acc
    x = kf.x
    d_theta = x[ekf.ATTITUDE].copy()
    d_acc_bias = x[ekf.ACC_BIAS].copy()
    nav.quat = quat_normalize(quat_multiply(quat_from_rotvec(d_theta), q_end))
    nav.gyro_bias = nav.gyro_bias + x[ekf.GYRO_BIAS]
    nav.acc_bias = nav.acc_bias + d_acc_bias
    nav.field_direction = math.remainder(nav.field_direction + float(x[ekf.FIELD_DIRECTION]), 2.0 * math.pi)
    if mem.force is not None and mem.jacobian is not None:
        correction = unit_quat_to_matrix(quat_from_rotvec(d_theta))
        mem.force = correction @ (mem.force - mem.jacobian @ d_acc_bias)
        mem.jacobian = correction @ mem.jacobian
    kf.x = np.zeros_like(kf.x)
    kf.symmetrise()
