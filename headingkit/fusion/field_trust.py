"""How far the magnetic field can be trusted: the disturbance model of the heading filter.

Every update block brings the mean field in the world frame, ``w = R_s · mean_k R(P_k) m_k`` (the estimated
attitude), and the mean body → world rotation over the block, ``R̄ = R_s ∑ R(P_k) dt_k / T``. The block is in one of
these states (:class:`FieldState`):

``TRUSTED``
    |B| and dip agree with the reference within the gates: ``|‖m‖ − H| / H ≤ g_B`` and ``|I − I_ref| ≤ g_I``. The
    gates are ``max(floor, 4 σ)`` with σ the scatter of the deviations over trusted blocks (the sensor's own noise
    and residual calibration error), the floors ``mag_norm_gate`` and ``mag_dip_gate_deg``. The reference follows
    trusted fields with the time constant ``mag_reference_tau_s``.
``SENSOR_FIXED``
    A disturbance that turns with the sensor (a magnet attached to it, a toolbox in the van) is a body-frame offset
    ``d``: ``m_k = R_kᵀ c + d``, i.e. in the world frame ``w_j = c + R̄_j d`` with ``c`` the world field. Over the
    blocks since the field stopped agreeing with the reference (forgotten with the time constant
    ``mag_window_s``) this is linear least squares in ``(c, d)``; with ``c`` eliminated,

        d = N⁺ ∑ (R̄_j − R̄̄)ᵀ (w_j − w̄),   N = ∑ (R̄_j − R̄̄)ᵀ (R̄_j − R̄̄),   Σ_d = σ² N⁺

    (``R̄̄``, ``w̄`` the means, ``σ`` the fit's residual RMS), accumulated as sums (:class:`OffsetSums`) and solved
    on the directions the sensor's turning makes observable only. A fit that stops being consistent (residual RMS
    above half the |B| gate) drops its offset and restarts from the current block. A consistent fit with a
    significant offset (χ² of ``d`` ≥ 16, two or more directions observed) whose corrected field ``w − R̄ d`` agrees
    with the reference makes the field usable again: the heading update then uses the corrected field with its
    variance increased by what ``Σ_d`` implies for the field's azimuth (for a sensor that turns about one axis only,
    a vehicle that yaws, only the horizontal field is tested: the unobservable offset along that axis shifts the
    vertical field, not its azimuth). The offset is kept (and re-tested on each block) while the raw field stays off
    the reference; it is the hand-off to online recalibration (``HeadingResult.mag_offset``).
``new world reference``
    A consistent fit *without* a significant offset, over blocks in which the sensor turned enough for the two
    cases to be told apart (at least two observable directions of ``d``) and the world field stayed steady (its
    scatter about the mean within half that bound), is a world field that differs from the
    reference (a new place, a steel floor): its |c| and dip become the reference. The time this takes is the time
    the data need to make the distinction, not a constant.
``DISTURBED``
    None of the above: the field is not used, the gyro carries the heading and its σ grows at the gyro's rate.
``DEGRADED``
    After ``mag_max_rejection_s`` without a usable field, the field is used again, its noise inflated by its
    deviations from the reference (a reference that no longer holds must not keep the heading blind for ever).
``UNAVAILABLE``
    No valid field samples in the block.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from headingkit.conventions import FloatArray

_GATE_SIGMAS = 4.0  # an adaptive gate is this many σ of the trusted scatter
_OFFSET_CHI2 = 16.0  # χ² (3 dof) above which a fitted offset is significant
_OBSERVABLE_SPREAD = 0.02  # rad²: eigenvalue of N / n above which a direction of d is observable (≈ 8° rms turn)
_MIN_BLOCKS = 10  # the offset fit needs at least this many blocks since the onset


class FieldState(IntEnum):
    """Trust in the magnetic field of one update block (module docstring)."""

    UNAVAILABLE = 0
    TRUSTED = 1
    DISTURBED = 2
    SENSOR_FIXED = 3
    DEGRADED = 4


@dataclass(frozen=True, slots=True)
class FieldObservation:
    """One block's field: ``world`` (3,) mean field in the estimated world frame, ``rotation`` (3, 3) mean body →
    world rotation over the block, ``norm`` mean |m| (field units), ``duration`` s."""

    world: FloatArray
    rotation: FloatArray
    norm: float
    duration: float


@dataclass(frozen=True, slots=True)
class FieldDecision:
    """What the magnetometer update may use: ``world`` (3,) the field to use (offset removed) or None, the
    ``extra_variance`` of its azimuth (rad²) on top of the measurement noise, the body ``offset`` (3,) removed."""

    state: FieldState
    world: FloatArray | None
    extra_variance: float
    offset: FloatArray
    norm_deviation: float  # |‖m‖ − H| / H of the field used (or of the raw field)
    dip_deviation: float  # rad


@dataclass(frozen=True, slots=True)
class OffsetFit:
    """Least-squares fit ``w_j = c + R̄_j d`` over the window (module docstring)."""

    world_field: FloatArray  # c (3,)
    offset: FloatArray  # d (3,), body
    offset_cov: FloatArray  # Σ_d (3, 3)
    residual_rms: float  # per component, field units
    observable: int  # directions of d the window's rotations make observable (0–3)

    def offset_chi2(self) -> float:
        """``dᵀ Σ_d⁺ d`` over the observable directions (0 when none is)."""
        return float(self.offset @ np.linalg.pinv(self.offset_cov) @ self.offset)


@dataclass(slots=True)
class DelayFit:
    """The magnetometer's delay behind the gyro, learned by least squares over trusted blocks.

    The field turns in the body as ``ṁ = −ω × m``, so a field that lags by τ reads ``m(t − τ) ≈ m + τ ω × m``: in
    the world frame each block's mean field carries ``τ u`` with ``u = R_s · mean_k R(P_k)(ω_k × m_k)``. Against
    the field the reference predicts, ``e = w − w_ref``,

        τ̂ = ∑ u·e / (∑ u·u + σ_e² / σ_τ²)

    with exponentially forgotten sums (time constant ``mag_reference_tau_s``) and a prior ``τ = 0 ± 20 ms``
    (``σ_e`` = 2 % of |B| per block): a sensor that does not turn learns nothing.
    """

    uu: float = 0.0
    ue: float = 0.0
    value: float = 0.0  # s

    def learn(self, turn: FloatArray, error: FloatArray, alpha: float, field_strength: float, limit: float) -> None:
        forget = 1.0 - alpha
        self.uu = forget * self.uu + float(turn @ turn)
        self.ue = forget * self.ue + float(turn @ error)
        sigma_error, sigma_delay = 0.02 * field_strength, 0.02  # field units per block; s
        prior = (sigma_error / sigma_delay) ** 2
        self.value = min(max(self.ue / (self.uu + prior), 0.0), limit)


@dataclass(slots=True)
class OffsetSums:
    """The normal equations of ``w_j = c + R̄_j d`` since the onset, exponentially forgotten: ``n``, ``∑ w``,
    ``∑ R̄``, ``∑ R̄ᵀ R̄``, ``∑ R̄ᵀ w`` and ``∑ |w|²``."""

    n: float = 0.0
    w: FloatArray = field(default_factory=lambda: np.zeros(3))
    r: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    rr: FloatArray = field(default_factory=lambda: np.zeros((3, 3)))
    rw: FloatArray = field(default_factory=lambda: np.zeros(3))
    ww: float = 0.0

    def copy(self) -> OffsetSums:
        return OffsetSums(self.n, self.w.copy(), self.r.copy(), self.rr.copy(), self.rw.copy(), self.ww)

    def add(self, world: FloatArray, rotation: FloatArray, keep: float) -> None:
        """Forget by the factor ``keep`` (0–1), then add one block."""
        self.n = keep * self.n + 1.0
        self.w = keep * self.w + world
        self.r = keep * self.r + rotation
        self.rr = keep * self.rr + rotation.T @ rotation
        self.rw = keep * self.rw + rotation.T @ world
        self.ww = keep * self.ww + float(world @ world)

    def static_rms(self) -> float:
        """RMS scatter of the world field about its mean (the fit with no offset), per component."""
        spread = self.ww - float(self.w @ self.w) / self.n
        return math.sqrt(max(spread, 0.0) / max(3.0 * self.n - 3.0, 1.0))

    def fit(self, field_strength: float) -> OffsetFit:
        """Least squares on the observable directions: with ``c = (∑ w − ∑ R̄ d) / n`` eliminated,

            N = ∑ R̄ᵀR̄ − (∑ R̄)ᵀ(∑ R̄) / n,   d = N⁺ (∑ R̄ᵀ w − (∑ R̄)ᵀ ∑ w / n),   N = V Λ Vᵀ,

        fitted along the eigenvectors whose ``λ / n`` reach ``_OBSERVABLE_SPREAD`` (≈ 8° rms of turning across
        them); the others (the vertical axis of a vehicle that only yaws) stay at zero offset."""
        n = self.n
        normal = self.rr - self.r.T @ self.r / n
        rhs = self.rw - self.r.T @ self.w / n
        eigval, eigvec = np.linalg.eigh(normal)
        keep = eigval >= _OBSERVABLE_SPREAD * n
        v = eigvec[:, keep]
        inverse = v @ np.diag(1.0 / eigval[keep]) @ v.T  # N⁺ on the observable subspace
        d = inverse @ rhs
        c = (self.w - self.r @ d) / n
        # ∑ |w_j − c − R̄_j d|² expanded in the sums
        rss = (
            self.ww + n * float(c @ c) + float(d @ self.rr @ d)
            - 2.0 * float(c @ self.w) - 2.0 * float(d @ self.rw) + 2.0 * float(c @ self.r @ d)
        )  # fmt: skip
        dof = max(3.0 * n - 3.0 - float(keep.sum()), 1.0)
        rms = max(math.sqrt(max(rss, 0.0) / dof), 1e-3 * field_strength)
        return OffsetFit(c, d, rms**2 * inverse, rms, int(keep.sum()))


@dataclass(slots=True)
class FieldMemory:
    """What the disturbance model remembers between blocks."""

    window_s: float  # forgetting time constant of the offset fit, s
    norm: float = math.nan  # reference |B|, field units
    dip: float = math.nan  # reference dip, rad (positive down)
    norm_scatter_var: float = 0.0  # variance of the relative |B| deviation over trusted blocks
    dip_scatter_var: float = 0.0  # rad²
    rejected_time: float = 0.0  # s since the field was last usable
    innovation_var: float = math.radians(2.0) ** 2  # rad², scatter of the heading innovation of trusted fields
    offset: FloatArray | None = None  # body offset of a sensor-fixed disturbance, field units
    offset_cov: FloatArray | None = None
    offset_observable: int = 0  # directions of the offset the fit could see
    reacquire: bool = False  # a new calibration: the next usable field sets the heading whatever its innovation
    sums: OffsetSums = field(default_factory=OffsetSums)  # the offset fit since the onset
    delay: DelayFit = field(default_factory=DelayFit)

    def copy(self) -> FieldMemory:
        return FieldMemory(
            self.window_s,
            self.norm,
            self.dip,
            self.norm_scatter_var,
            self.dip_scatter_var,
            self.rejected_time,
            self.innovation_var,
            None if self.offset is None else self.offset.copy(),
            None if self.offset_cov is None else self.offset_cov.copy(),
            self.offset_observable,
            self.reacquire,
            self.sums.copy(),
            DelayFit(self.delay.uu, self.delay.ue, self.delay.value),
        )

    def forget_offset(self) -> None:
        """No sensor-fixed offset any more; the next onset starts a new fit."""
        self.offset = self.offset_cov = None
        self.offset_observable = 0
        self.sums = OffsetSums()


@dataclass(frozen=True, slots=True)
class TrustSettings:
    """The disturbance model's settings in radians and fractions (from :class:`FusionSettings`)."""

    norm_gate: float  # floor of the relative |B| gate
    dip_gate: float  # floor of the dip gate, rad
    reference_tau: float  # s
    max_rejection: float  # s
    noise_var: float  # rad², the heading noise of one block (to scale the degraded noise)
    max_delay: float  # s, the learned delay's limit (0: not learned)


def dip_of(world: FloatArray) -> float:
    """Dip (inclination) of a world NED field vector, rad, positive down."""
    return math.atan2(float(world[2]), math.hypot(float(world[0]), float(world[1])))


class FieldTrust:
    """The disturbance model (module docstring) over a :class:`FieldMemory`."""

    def __init__(self, settings: TrustSettings) -> None:
        self.s = settings

    def gates(self, mem: FieldMemory) -> tuple[float, float]:
        """The |B| (relative) and dip (rad) gates: ``max(floor, 4 σ)`` of the trusted scatter."""
        norm_gate = max(self.s.norm_gate, _GATE_SIGMAS * math.sqrt(mem.norm_scatter_var))
        dip_gate = max(self.s.dip_gate, _GATE_SIGMAS * math.sqrt(mem.dip_scatter_var))
        return norm_gate, dip_gate

    def assess(self, mem: FieldMemory, obs: FieldObservation, raw_allowed: bool = True) -> FieldDecision:
        """Decide the block's :class:`FieldState` and the field to use; updates ``mem``.

        ``raw_allowed=False``: the caller knows the field is off (a stale calibration during recalibration): it is
        not trusted as it is, not adopted and not degraded-used; only a fitted sensor-fixed offset may correct it.
        """
        if math.isnan(mem.norm):
            mem.norm = obs.norm
        if math.isnan(mem.dip):
            mem.dip = dip_of(obs.world)
        norm_gate, dip_gate = self.gates(mem)
        nd, dd = self.deviations(mem, obs.norm, obs.world)
        if raw_allowed and nd <= norm_gate and dd <= dip_gate:
            mem.forget_offset()
            return FieldDecision(FieldState.TRUSTED, obs.world, 0.0, np.zeros(3), nd, dd)

        mem.sums.add(obs.world, obs.rotation, math.exp(-obs.duration / mem.window_s))
        if mem.sums.n >= _MIN_BLOCKS:
            fit = mem.sums.fit(mem.norm)
            consistent = 0.5 * norm_gate * mem.norm  # residual RMS of a fit that holds, field units
            if fit.residual_rms > consistent:
                # Not one field and one offset since the onset: no offset holds; start again from this block.
                mem.forget_offset()
                mem.sums.add(obs.world, obs.rotation, 0.0)
            elif fit.offset_chi2() >= _OFFSET_CHI2 and fit.observable >= 2:
                mem.offset, mem.offset_cov, mem.offset_observable = fit.offset, fit.offset_cov, fit.observable
            elif (
                raw_allowed and fit.observable >= 2 and mem.offset is None and mem.sums.static_rms() <= 0.5 * consistent
            ):
                return self._adopt(mem, fit, obs)
        if mem.offset is not None and mem.offset_cov is not None:
            corrected = obs.world - obs.rotation @ mem.offset
            if mem.offset_observable == 3:
                nd_c, dd_c = self.deviations(mem, float(np.linalg.norm(corrected)), corrected)
            else:
                # A sensor that turns about one axis only (a vehicle that yaws) cannot see the offset along that
                # axis; it shifts the field's vertical part, not its azimuth: only the horizontal field is tested.
                nd_c, dd_c = self.horizontal_deviation(mem, corrected), 0.0
            if nd_c <= norm_gate and dd_c <= dip_gate:
                extra = _azimuth_variance(corrected, obs.rotation @ mem.offset_cov @ obs.rotation.T)
                return FieldDecision(FieldState.SENSOR_FIXED, corrected, extra, mem.offset, nd_c, dd_c)

        if raw_allowed and mem.rejected_time >= self.s.max_rejection:
            inflation = 1.0 + (nd / norm_gate) ** 2 + (dd / dip_gate) ** 2
            return FieldDecision(FieldState.DEGRADED, obs.world, inflation * self.s.noise_var, np.zeros(3), nd, dd)
        return FieldDecision(FieldState.DISTURBED, None, 0.0, np.zeros(3), nd, dd)

    def deviations(self, mem: FieldMemory, norm: float, world: FloatArray) -> tuple[float, float]:
        """Relative |B| and dip (rad) deviations of a field from the reference."""
        return abs(norm - mem.norm) / mem.norm, abs(dip_of(world) - mem.dip)

    def horizontal_deviation(self, mem: FieldMemory, world: FloatArray) -> float:
        """Relative deviation of a field's horizontal magnitude from the reference's, ``H cos I``."""
        expected = mem.norm * math.cos(mem.dip)
        return abs(math.hypot(float(world[0]), float(world[1])) - expected) / expected

    def _adopt(self, mem: FieldMemory, fit: OffsetFit, obs: FieldObservation) -> FieldDecision:
        """A consistent world field off the reference: it becomes the reference (new place, steel floor)."""
        mem.norm = float(np.linalg.norm(fit.world_field))
        mem.dip = dip_of(fit.world_field)
        mem.forget_offset()
        nd, dd = self.deviations(mem, obs.norm, obs.world)
        return FieldDecision(FieldState.TRUSTED, obs.world, 0.0, np.zeros(3), nd, dd)

    def learn(self, mem: FieldMemory, decision: FieldDecision, duration: float, norm: float, world: FloatArray) -> None:
        """After a block whose field was used: the reference and the scatter follow trusted fields, the rejection
        timer restarts; after a block whose field was not used, the timer runs."""
        if decision.state in (FieldState.DISTURBED, FieldState.UNAVAILABLE):
            mem.rejected_time += duration
            return
        mem.rejected_time = 0.0
        if decision.state != FieldState.TRUSTED:
            return
        alpha = min(1.0, duration / self.s.reference_tau)
        rel = (norm - mem.norm) / mem.norm
        ddip = dip_of(world) - mem.dip
        mem.norm_scatter_var += alpha * (rel * rel - mem.norm_scatter_var)
        mem.dip_scatter_var += alpha * (ddip * ddip - mem.dip_scatter_var)
        mem.norm += alpha * (norm - mem.norm)
        mem.dip += alpha * ddip


def _azimuth_variance(world: FloatArray, cov_world: FloatArray) -> float:
    """Variance of ``atan2(w_E, w_N)`` (rad²) for a world field with covariance ``cov_world`` (3, 3)."""
    n, e = float(world[0]), float(world[1])
    h2 = n * n + e * e
    grad = np.array([-e / h2, n / h2, 0.0])
    return float(grad @ cov_world @ grad)
