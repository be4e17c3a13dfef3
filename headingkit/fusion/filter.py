"""The heading filter: one implementation behind the live ``HeadingFilter.step`` and the batch ``estimate``.

:meth:`HeadingFilter.process` takes any number of samples and carries everything (the open block, the EKF
covariance, the learned field reference) in a copyable :class:`FilterState`. ``step`` is ``process`` on one sample,
``estimate`` is ``process`` over the recording in pieces, and since every operation is elementwise or accumulated in
sample order the numbers are the same however the data are split.

Per-sample outputs are causal: sample k is integrated from the state after the most recent update, the flags
(``mag_rejected``, ``acc_rejected``, ``at_rest``) are those of that update (at most ``1/update_rate_hz`` old) or'ed
with the sample's own validity.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
from numpy.typing import ArrayLike

from headingkit.conventions import (
    STANDARD_GRAVITY,
    FloatArray,
    quat_from_rotvec,
    quat_multiply,
    quat_normalize,
    unit_quat_to_matrix,
)
from headingkit.errors import ConfigError, InputError
from headingkit.fusion import preintegration as pi
from headingkit.fusion.course import CourseMemory, CourseQueue
from headingkit.fusion.ekf import DIM_X, N_REPORTED, ErrorStateEKF
from headingkit.fusion.field_trust import FieldMemory, FieldTrust, TrustSettings
from headingkit.fusion.result import FIELDS, HeadingResult, HeadingSample
from headingkit.fusion.settings import FusionSettings
from headingkit.fusion.tilt import tilt_heading
from headingkit.fusion.update import (
    AccMemory,
    BlockOutcome,
    BlockRecorder,
    Coefficients,
    NavState,
    UpdateContext,
    update_block,
)
from headingkit.gnss import GnssCourse, GnssFixes, GnssSettings, course_references

_BATCH_PIECE = 4096  # samples per process() call in estimate(): bounds the preintegration grid's memory


class CalibrationLike(Protocol):
    """What the filter needs of a calibration (``headingkit.calibration.Calibration`` satisfies it)."""

    @property
    def soft_iron(self) -> Any: ...
    @property
    def hard_iron(self) -> Any: ...
    @property
    def rotation(self) -> Any: ...
    @property
    def field_strength(self) -> float: ...


def _identity_nav() -> NavState:
    return NavState(pi.IDENTITY.copy(), np.zeros(3), np.zeros(2))


@dataclass(slots=True)
class FilterState:
    """Everything the filter carries between samples; ``copy()`` gives an independent snapshot."""

    initialized: bool = False
    carry: pi.BlockCarry = field(
        default_factory=lambda: pi.BlockCarry(math.nan, 0, 0, 0, pi.IDENTITY.copy(), np.zeros(pi.N_FEATURES))
    )
    nav: NavState = field(default_factory=_identity_nav)  # attitude at the open block's start, biases, β
    covariance: FloatArray = field(default_factory=lambda: np.eye(DIM_X))  # error-state P (see fusion.ekf)
    acc: AccMemory = field(default_factory=AccMemory)
    magnetic: FieldMemory = field(default_factory=lambda: FieldMemory(window_s=30.0))
    last_outcome: BlockOutcome = field(default_factory=lambda: BlockOutcome(True, True, False))
    last_output: dict[str, Any] | None = None  # outputs of the last processed sample (held over NaN samples)
    keep_learned: bool = False  # the next initialisation keeps the biases and β (HeadingFilter.restart_attitude)
    course_queue: CourseQueue = field(default_factory=CourseQueue)  # GNSS courses waiting for their block
    course: CourseMemory = field(default_factory=CourseMemory)

    @property
    def bias(self) -> FloatArray:
        """Gyro bias, rad/s, body."""
        return self.nav.gyro_bias

    @property
    def acc_bias(self) -> FloatArray:
        """Horizontal accelerometer bias (body x, y), m/s²."""
        return self.nav.acc_bias

    def copy(self) -> FilterState:
        return FilterState(
            initialized=self.initialized,
            carry=self.carry.copy(),
            nav=self.nav.copy(),
            covariance=self.covariance.copy(),
            acc=self.acc.copy(),
            magnetic=self.magnetic.copy(),
            last_outcome=self.last_outcome,
            last_output=None if self.last_output is None else _copy_held(self.last_output),
            keep_learned=self.keep_learned,
            course_queue=self.course_queue.copy(),
            course=self.course.copy(),
        )


def _copy_held(values: dict[str, Any]) -> dict[str, Any]:
    """Copy of held outputs: arrays copied, numpy scalars (immutable) shared."""
    return {k: v.copy() if isinstance(v, np.ndarray) else v for k, v in values.items()}


def _as_samples(name: str, value: ArrayLike, n: int | None, width: int | None) -> FloatArray:
    arr = np.asarray(value, dtype=float)
    expected = (n,) if width is None else (n, width)
    bad_width = width is not None and arr.shape[-1:] != (width,)
    if arr.ndim != len(expected) or bad_width or (n is not None and arr.shape[0] != n):
        shape = "(N,)" if width is None else f"(N, {width})"
        raise InputError(f"{name} must have shape {shape} with N = len(t) = {n}, got {arr.shape}")
    return arr


class HeadingFilter:
    """Live heading filter (error-state EKF on filterpy); also the engine behind :func:`estimate`.

    Args:
        settings: filter settings (defaults if None).
        calibration: magnetometer calibration; when given, ``mag`` passed in is raw and calibrated here.
        state: a :class:`FilterState` to continue from (e.g. ``other.state``).
        recorder: told every update's covariances, transition and correction (the smoother's forward pass; the
            filter's outputs are the same with or without one).
        gnss_settings: when a GNSS course is a heading reference (the vehicle's ``[gnss]``; defaults if None):
            the filter applies its ``max_yaw_rate_dps`` with its own bias-corrected rate (``gnss_course``).
    """

    def __init__(
        self,
        settings: FusionSettings | None = None,
        *,
        calibration: CalibrationLike | None = None,
        state: FilterState | None = None,
        recorder: BlockRecorder | None = None,
        gnss_settings: GnssSettings | None = None,
    ) -> None:
        self.settings = settings if settings is not None else FusionSettings()
        self.gnss_settings = gnss_settings if gnss_settings is not None else GnssSettings()
        self._coef = Coefficients.from_settings(self.settings, self.gnss_settings)
        self._trust = FieldTrust(_trust_settings(self.settings))
        self.declination_rad = self.settings.declination_rad()
        self._earth = self.settings.earth_field()
        self._kf = ErrorStateEKF()
        self.recorder = recorder
        self._state = state.copy() if state is not None else self._fresh_state()
        self._cal_matrix: FloatArray | None = None
        self._cal_offset: FloatArray | None = None
        self.calibration: CalibrationLike | None = None
        self.set_calibration(calibration, reset_reference=state is None)

    def _fresh_state(self) -> FilterState:
        return FilterState(magnetic=FieldMemory(window_s=self.settings.mag_window_s))

    # ------------------------------------------------------------------------------------------ state / config
    @property
    def state(self) -> FilterState:
        """A copy of the filter state (assign one back to restore it)."""
        return self._state.copy()

    @state.setter
    def state(self, value: FilterState) -> None:
        self._state = value.copy()

    def set_calibration(self, calibration: CalibrationLike | None, *, reset_reference: bool = True) -> None:
        """Use a new magnetometer calibration from the next sample on.

        With ``reset_reference`` the learned reference |B| and dip restart (from the calibration's
        ``field_strength`` and WMM, or re-learned) and the next consistent field re-acquires the heading whatever
        its innovation (the heading so far rested on the old calibration). Pass ``force_mag_rejected`` to
        :meth:`step` around the swap while the field is not trusted yet.
        """
        self.calibration = calibration
        if calibration is None:
            self._cal_matrix = self._cal_offset = None
        else:
            rot = np.asarray(getattr(calibration, "rotation", np.eye(3)), dtype=float)
            self._cal_matrix = rot @ np.asarray(calibration.soft_iron, dtype=float)
            self._cal_offset = np.asarray(calibration.hard_iron, dtype=float).reshape(3)
        if reset_reference:
            mem = self._state.magnetic
            strength = float(calibration.field_strength) if calibration is not None else math.nan
            mem.norm = strength if strength > 0 else math.nan
            mem.dip = math.nan if self._earth is None else self._earth.dip_rad
            mem.norm_scatter_var = mem.dip_scatter_var = mem.rejected_time = 0.0
            mem.forget_offset()
            mem.reacquire = self._state.initialized
            # Field samples of the open block were calibrated the old way: drop them from its update.
            sums = self._state.carry.sums
            sums[pi.MAG_LOCAL] = 0.0
            sums[pi.MAG_NORM] = sums[pi.MAG_N] = 0.0

    def restart_attitude(self) -> None:
        """Acquire the attitude afresh from the next samples (after the IMU was gone long enough for the vehicle to
        have moved), keeping what was learned about the sensors: gyro and accelerometer bias, the field reference."""
        old = self._state
        fresh = self._fresh_state()
        fresh.nav = old.nav.copy()  # its attitude is replaced at initialisation; biases and β are kept
        fresh.covariance = old.covariance.copy()
        fresh.keep_learned = True
        keep = old.magnetic.copy()
        keep.forget_offset()
        keep.rejected_time = 0.0
        keep.reacquire = False
        fresh.magnetic = keep
        self._state = fresh

    def _calibrate(self, mag: FloatArray) -> FloatArray:
        if self._cal_matrix is None or self._cal_offset is None:
            return mag
        t = self._cal_matrix * (mag - self._cal_offset)[:, None, :]  # t[k, i, j] = M_ij d_kj
        return (t[..., 0] + t[..., 1]) + t[..., 2]

    # ------------------------------------------------------------------------------------------------- live
    def step(
        self,
        t: float,
        gyr: ArrayLike,
        acc: ArrayLike,
        mag: ArrayLike,
        *,
        force_mag_rejected: bool = False,
        speed_mps: float | None = None,
        course: GnssCourse | None = None,
    ) -> HeadingSample:
        """Process one sample: time (s), gyro (3,) rad/s, specific force (3,) m/s², field (3,), all body FRD.

        ``force_mag_rejected``: this sample's field is known to be off (e.g. a stale calibration while online
        recalibration collects): never trusted as it is, though a fitted sensor-fixed offset may still correct it;
        ``speed_mps`` is the forward speed (wheel speed) if known, see :func:`estimate`; ``course`` GNSS fixes
        received since the last step (see :meth:`process`).
        """
        arrays = [np.asarray(v, dtype=float) for v in (gyr, acc, mag)]
        for name, arr in zip(("gyr", "acc", "mag"), arrays, strict=True):
            if arr.shape != (3,):
                raise InputError(f"{name} must have shape (3,), got {arr.shape}")
        res = self.process(
            np.array([float(t)]),
            *(a[None, :] for a in arrays),
            mag_rejected_hint=np.array([force_mag_rejected]),
            speed_mps=None if speed_mps is None else np.array([float(speed_mps)]),
            course=course,
        )
        return res.sample(0)

    # ------------------------------------------------------------------------------------------ the one core
    def process(
        self,
        t: ArrayLike,
        gyr: ArrayLike,
        acc: ArrayLike,
        mag: ArrayLike,
        *,
        mag_rejected_hint: ArrayLike | None = None,
        speed_mps: ArrayLike | None = None,
        course: GnssCourse | None = None,
    ) -> HeadingResult:
        """Process N samples in order (see :func:`estimate` for the arguments) and carry the state on.

        ``course``: GNSS fixes (true course, :func:`headingkit.gnss.course_references`) received with these samples,
        used where ``valid`` (``gnss_course`` must be on); each is applied at the block of the first sample at or
        after its time, however samples and fixes are split into calls, as long as no fix comes after the call
        that holds its sample (see :mod:`headingkit.fusion.course`).
        """
        if course is not None and len(course):
            if not self.settings.gnss_course:
                raise ConfigError("GNSS course given to the heading filter but [fusion] gnss_course is false")
            self._state.course_queue.add(course, self.declination_rad)
        t_arr = np.asarray(t, dtype=float)
        if t_arr.ndim != 1:
            raise InputError(f"t must have shape (N,), got {t_arr.shape}")
        n = t_arr.shape[0]
        g = _as_samples("gyr", gyr, n, 3)
        a = _as_samples("acc", acc, n, 3)
        m_raw = _as_samples("mag", mag, n, 3)
        hint = np.zeros(n, bool) if mag_rejected_hint is None else np.asarray(mag_rejected_hint, dtype=bool)
        if hint.shape != (n,):
            raise InputError(f"mag_rejected_hint must have shape (N,) = ({n},), got {hint.shape}")
        speed = None if speed_mps is None else _as_samples("speed_mps", speed_mps, n, None)

        st, s = self._state, self.settings
        valid = np.isfinite(t_arr) & np.isfinite(g).all(axis=1)
        with np.errstate(invalid="ignore", over="ignore"):  # inf input: |m|² overflows, the sample is rejected
            m = self._calibrate(m_raw)
            a_fin, m_fin = np.isfinite(a).all(axis=1), np.isfinite(m).all(axis=1)
            # NaN/inf cleaned once (also used by _run); all-finite inputs (the usual case) are used as they are.
            a_clean = a if a_fin.all() else np.nan_to_num(a)
            m_clean = m if m_fin.all() else np.nan_to_num(m)
            acc_ok = valid & a_fin & (pi.norm3_v(a_clean) > 0.0)
            mag_ok = valid & m_fin
            # |NaN| ≥ x is False, as is 0 ≥ x for the NaN→0 of nan_to_num; ±inf compares like its finite stand-in.
            mag_ok &= ~(np.abs(m_raw) >= 0.999 * s.mag_range).any(axis=1)
            mag_ok &= pi.norm3_v(m_clean) >= s.mag_min_norm

        idx = np.arange(n) if valid.all() else np.flatnonzero(valid)
        first_is_init = False
        if not st.initialized and idx.size:
            a_norm = pi.norm3_v(a_clean[idx])
            plausible = acc_ok[idx] & mag_ok[idx] & (np.abs(a_norm - STANDARD_GRAVITY) < 0.5 * STANDARD_GRAVITY)
            hits = np.flatnonzero(plausible)
            if hits.size == 0:
                idx = idx[:0]
            else:
                i0 = int(idx[hits[0]])
                self._initialise(t_arr[i0], a[i0], m[i0])
                idx = idx[idx >= i0]
                first_is_init = True
        prev_last = st.last_output
        done = None
        if idx.size:
            done = self._run(idx, t_arr, g, a_clean, m_clean, acc_ok, mag_ok, hint, first_is_init, speed)
        if done is not None and idx.size == n:  # every sample processed (the usual case): outputs as computed
            out = done
        else:
            out = {name: np.full((n, *shape), fill) for name, (shape, fill) in FIELDS.items()}
            if done is not None:
                for k, v in done.items():
                    out[k][idx] = v
            self._fill_skipped(out, idx, prev_last)
        out["t"] = t_arr.copy()
        return HeadingResult.from_arrays(out, self.declination_rad)

    def _initialise(self, t0: float, acc: FloatArray, mag: FloatArray) -> None:
        """Attitude from the first plausible sample (tilt-compensated heading), covariance from the settings."""
        st, s = self._state, self.settings
        st.initialized = True
        st.nav.quat = np.asarray(tilt_heading(acc, mag).quat, dtype=float)
        sigmas = [math.radians(s.init_tilt_sigma_deg)] * 2 + [math.radians(s.init_heading_sigma_deg)]
        sigmas += [math.radians(s.gyro_bias_sigma_dps)] * 3 + [s.acc_bias_sigma_mps2] * 2
        sigmas += [math.radians(s.mag_direction_sigma_deg)]
        fresh = np.diag(np.square(sigmas))
        if st.keep_learned:  # a restart: the sensor biases and β (and their covariance) carry on, the attitude not
            fresh[3:, 3:] = st.covariance[3:, 3:]
            st.keep_learned = False
        else:
            st.nav.gyro_bias = np.zeros(3)
            st.nav.acc_bias = np.array([s.acc_bias_x_mps2, s.acc_bias_y_mps2], dtype=float)
            st.nav.field_direction = 0.0
        st.covariance = fresh
        st.carry = pi.BlockCarry(
            float(t0), math.floor(t0 * self._coef.rate_hz), 0, 0, pi.IDENTITY.copy(), np.zeros(pi.N_FEATURES)
        )
        st.acc = AccMemory()

    def _run(
        self,
        idx: np.ndarray,
        t: FloatArray,
        g: FloatArray,
        a: FloatArray,
        m: FloatArray,
        acc_ok: np.ndarray,
        mag_ok: np.ndarray,
        hint: np.ndarray,
        first_is_init: bool,
        speed: FloatArray | None,
    ) -> dict[str, Any]:
        """Preintegrate the samples ``idx``, update at every completed block; outputs of those samples."""
        st, c = self._state, self._coef
        if idx.size != t.shape[0]:
            t, g, a, m, acc_ok, mag_ok, hint = (v[idx] for v in (t, g, a, m, acc_ok, mag_ok, hint))
            speed = None if speed is None else speed[idx]
        t_run = np.maximum.accumulate(np.concatenate(([st.carry.t_prev], t)))[1:]
        pre, carry = pi.preintegrate(
            t, g, a, m, acc_ok, mag_ok, hint, st.carry,
            rate_hz=c.rate_hz, cap=c.cap, max_gap_s=c.max_gap_s, first_is_init=first_is_init, speed=speed,
        )  # fmt: skip
        self._kf.x = np.zeros(DIM_X)
        self._kf.P = st.covariance.copy()
        ctx = UpdateContext(self._kf, c, self._trust, st.nav, st.acc, st.magnetic, st.course)
        fixes = st.course_queue.attach(t_run, pre, c.max_gap_s)
        # Row 0 is the block that was open before this call: its samples use the state as it was.
        blocks = [_BlockRow.of(st.nav, st.covariance, st.last_outcome, innovations=False)]
        for r in range(pre.row_sums.shape[0] - 1):
            outcome = update_block(ctx, pre.row_sums[r], pre.row_prefix[r], False, self.recorder, fixes[r])
            blocks.append(_BlockRow.of(ctx.nav, self._kf.P, outcome, innovations=True))
            st.last_outcome = outcome
        st.nav = ctx.nav
        st.covariance = self._kf.P.copy()
        st.carry = carry
        return self._sample_outputs(pre, blocks, acc_ok, mag_ok)

    def _sample_outputs(
        self, pre: pi.Preintegrated, blocks: list[_BlockRow], acc_ok: np.ndarray, mag_ok: np.ndarray
    ) -> dict[str, Any]:
        """The output fields (all but ``t``) of the processed samples: sample k of block r is the block-start
        attitude integrated to k, ``q_k = Exp(−R_s A_k b) ⊗ q_s ⊗ P_k``, with the covariance grown to k."""
        c, r = self._coef, pre.row
        quat_s = np.array([b.quat for b in blocks])[r]
        bias = np.array([b.gyro_bias for b in blocks])[r]
        rot_s = unit_quat_to_matrix(quat_s)
        a_k = pre.cumsum[:, pi.A_MAT].reshape(-1, 3, 3)
        # G_k = R_s A_k, summed in a fixed order (the same numbers however the samples were split into calls)
        g_k = rot_s[:, :, 0, None] * a_k[:, None, 0, :]
        g_k = g_k + rot_s[:, :, 1, None] * a_k[:, None, 1, :]
        g_k = g_k + rot_s[:, :, 2, None] * a_k[:, None, 2, :]
        delta = -pi.matvec_v(g_k, bias)
        qk = quat_normalize(quat_multiply(quat_from_rotvec(delta), quat_multiply(quat_s, pre.prefix)))
        tau, gap = pre.cumsum[:, pi.DT], pre.cumsum[:, pi.GAP]
        grow_att = c.gyro_var * tau + c.scale_var * pre.cumsum[:, pi.W2DT] + c.gap_var_rate * gap * gap
        cov = np.array([b.variances for b in blocks])[r]
        cov[:, :3] = np.minimum(cov[:, :3] + grow_att[:, None], math.pi**2)
        cov[:, 3:] += (c.bias_walk_var * (tau + gap))[:, None]
        first_in_row = np.zeros(r.shape, bool)
        first_in_row[1:] = r[1:] != r[:-1]
        if r.size:
            first_in_row[0] = r[0] > 0
        flags = np.array([b.flags for b in blocks], dtype=bool)[r]
        innov = np.where(first_in_row[:, None], np.array([b.innovations for b in blocks])[r], np.nan)
        out = {
            "quat": qk,
            "gyro_bias": bias,
            "covariance_diag": cov,
            "mag_rejected": flags[:, 0] | ~mag_ok,
            "acc_rejected": flags[:, 1] | ~acc_ok,
            "at_rest": flags[:, 2].copy(),
            "skipped": np.zeros(r.shape, bool),
            "time_gap": pre.time_error | pre.gap,
            "updated": first_in_row,
            "acc_innovation": innov[:, 0:2].copy(),
            "mag_innovation": innov[:, 2].copy(),
            "mag_norm": innov[:, 3].copy(),
            "mag_dip": innov[:, 4].copy(),
            "course_innovation": innov[:, 5].copy(),
            "course_used": first_in_row & flags[:, 3],
            "field_state": np.array([b.field_state for b in blocks], dtype=np.int8)[r],
            "mag_offset": np.array([b.mag_offset for b in blocks])[r],
            "field_direction": np.array([b.field_direction for b in blocks])[r],
        }
        self._state.last_output = {k: out[k][-1].copy() for k in _HELD}
        return out

    def _fill_skipped(self, out: dict[str, FloatArray], idx: np.ndarray, prev_last: dict[str, Any] | None) -> None:
        """NaN or pre-initialisation samples: outputs held from the last processed sample, flagged ``skipped``."""
        n = out["t"].shape[0]
        processed = np.zeros(n, bool)
        processed[idx] = True
        if processed.all():
            return
        src = np.maximum.accumulate(np.where(processed, np.arange(n), -1))
        held = ~processed & (src >= 0)
        carried = ~processed & (src < 0)
        for k, v in out.items():
            if k in _NOT_HELD:
                continue
            v[held] = v[src[held]]
            if prev_last is not None:
                v[carried] = prev_last[k]
        for k in ("skipped", "mag_rejected", "acc_rejected"):
            out[k][~processed] = True


_NOT_HELD = frozenset(
    {"t", "skipped", "updated", "time_gap", "acc_innovation", "mag_innovation", "mag_norm", "mag_dip"}
    | {"course_innovation", "course_used"}
)
#: Outputs held over samples that could not be processed (NaN input, before initialisation).
_HELD = tuple(k for k in FIELDS if k not in _NOT_HELD)


@dataclass(frozen=True, slots=True)
class _BlockRow:
    """The per-block values the samples of a block are computed from."""

    quat: FloatArray
    gyro_bias: FloatArray
    variances: FloatArray  # (N_REPORTED,)
    flags: tuple[bool, bool, bool, bool]  # mag_rejected, acc_rejected, at_rest, course_used
    innovations: tuple[float, float, float, float, float, float]  # acc x, acc y, mag, |B|, dip, course
    field_state: int
    mag_offset: tuple[float, float, float]
    field_direction: float

    @classmethod
    def of(cls, nav: NavState, covariance: FloatArray, outcome: BlockOutcome, *, innovations: bool) -> _BlockRow:
        values = (
            *outcome.acc_innovation, outcome.mag_innovation, outcome.mag_norm, outcome.mag_dip,
            outcome.course_innovation,
        )  # fmt: skip
        return cls(
            nav.quat.copy(),
            nav.gyro_bias.copy(),
            covariance.diagonal()[:N_REPORTED].copy(),
            (outcome.mag_rejected, outcome.acc_rejected, outcome.at_rest, outcome.course_used),
            values if innovations else (math.nan,) * 6,
            int(outcome.field_state),
            outcome.mag_offset,
            nav.field_direction,
        )


def _trust_settings(s: FusionSettings) -> TrustSettings:
    return TrustSettings(
        norm_gate=s.mag_norm_gate,
        dip_gate=math.radians(s.mag_dip_gate_deg),
        reference_tau=s.mag_reference_tau_s,
        max_rejection=s.mag_max_rejection_s,
        noise_var=math.radians(s.mag_noise_deg) ** 2,
        max_delay=s.mag_max_delay_s,
    )


def estimate(
    t: ArrayLike,
    gyr: ArrayLike,
    acc: ArrayLike,
    mag: ArrayLike,
    *,
    calibration: CalibrationLike | None = None,
    settings: FusionSettings | None = None,
    mag_rejected_hint: ArrayLike | None = None,
    speed_mps: ArrayLike | None = None,
    state: FilterState | None = None,
    recorder: BlockRecorder | None = None,
    gnss: GnssFixes | None = None,
    gnss_settings: GnssSettings | None = None,
) -> HeadingResult:
    """Heading over a whole recording (batch); the same numbers as :meth:`HeadingFilter.step` sample by sample.

    Args:
        t: (N,) sample times, s (increasing; dt ≤ 0 and gaps > ``max_gap_s`` are flagged and survived).
        gyr: (N, 3) angular rate, rad/s, body FRD.
        acc: (N, 3) specific force, m/s², body FRD (level at rest ≈ [0, 0, −9.81]).
        mag: (N, 3) magnetic field, body FRD: calibrated, or raw when ``calibration`` is given.
        calibration: applied to ``mag`` first (``rotation @ soft_iron @ (raw − hard_iron)``).
        settings: :class:`FusionSettings` (defaults if None).
        mag_rejected_hint: (N,) bool, the caller knows these samples' field is off the reference (e.g. the
            calibration is stale while online recalibration collects): a block with any of them is never trusted
            as it is; a sensor-fixed offset fitted from the sensor's turning may still correct it.
        speed_mps: (N,) forward speed along body x, m/s (e.g. wheel speed from CAN; NaN where unknown). A road
            vehicle's own acceleration ``[v̇, v ω_z, −v ω_y]`` is then removed from the accelerometer before it
            is used for inclination, which otherwise tilts by ~a/g during speed changes and turns. Blocks so
            compensated also learn the horizontal accelerometer bias (``state.acc_bias``), use the tighter
            ``acc_speed_noise_deg``/``acc_speed_lowpass_s``, and count as rest only below ``rest_speed_mps``.
        state: continue from a :class:`FilterState` (e.g. ``HeadingFilter.state`` of an earlier run).
        recorder: told what every update did (see :class:`HeadingFilter`; used by :func:`~.smoother.smooth`).
        gnss: GNSS fixes on the same clock (needs ``settings.gnss_course``): each course that is a heading reference
            (:func:`headingkit.gnss.course_references` with ``gnss_settings``; the yaw-rate test with the filter's
            bias-corrected rate) is a measurement of the true heading at its time (:mod:`headingkit.fusion.course`).
        gnss_settings: :class:`headingkit.gnss.GnssSettings` (defaults if None).

    Raises:
        InputError: arrays of the wrong shape.
        ConfigError: ``gnss`` given while ``settings.gnss_course`` is false.
    """
    filt = HeadingFilter(settings, calibration=calibration, state=state, recorder=recorder, gnss_settings=gnss_settings)
    course = None
    if gnss is not None and len(gnss):
        fixes = gnss.to_true(filt.declination_rad)
        course = course_references(fixes, np.full(len(fixes), np.nan), filt.gnss_settings)
    t_arr = np.asarray(t, dtype=float)
    if t_arr.ndim != 1:
        raise InputError(f"t must have shape (N,), got {t_arr.shape}")
    n = t_arr.shape[0]
    g, a, m = (_as_samples(k, v, n, 3) for k, v in (("gyr", gyr), ("acc", acc), ("mag", mag)))
    hint = np.zeros(n, bool) if mag_rejected_hint is None else np.asarray(mag_rejected_hint, dtype=bool)
    if hint.shape != (n,):
        raise InputError(f"mag_rejected_hint must have shape (N,) = ({n},), got {hint.shape}")
    speed = None if speed_mps is None else _as_samples("speed_mps", speed_mps, n, None)
    parts = (
        filt.process(t_arr[i : i + _BATCH_PIECE], g[i : i + _BATCH_PIECE], a[i : i + _BATCH_PIECE],
                     m[i : i + _BATCH_PIECE], mag_rejected_hint=hint[i : i + _BATCH_PIECE],
                     speed_mps=None if speed is None else speed[i : i + _BATCH_PIECE],
                     course=course if i == 0 else None)
        for i in range(0, max(n, 1), _BATCH_PIECE)
    )  # fmt: skip
    result = HeadingResult.assemble(n, parts)  # the pieces are processed as they are copied in
    return dataclasses.replace(result, final_state=filt.state)
