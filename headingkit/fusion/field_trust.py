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
    last ``mag_window_s`` of blocks this is linear least squares in ``(c, d)``; centred on the window means,

        d = N⁺ ∑ (R̄_j − R̄̄)ᵀ (w_j − w̄),   N = ∑ (R̄_j − R̄̄)ᵀ (R̄_j − R̄̄),   Σ_d = σ² N⁺

    (``σ`` the fit's residual RMS; only the directions the window's rotations make observable are fitted). A fit that is
    consistent (residual RMS below half the |B| gate), with a significant offset (χ²₃ of ``d`` ≥ 16), whose
    corrected field ``w − R̄ d`` agrees with the reference, makes the field usable again: the heading update then
    uses the corrected field with its variance increased by what ``Σ_d`` implies for the field's azimuth. The
    offset is kept (and re-tested on each block) while the raw field stays off the reference; it is the
    hand-off to online recalibration (``HeadingResult.mag_offset``).
``new world reference``
    A consistent fit *without* a significant offset, over a window in which the sensor turned enough for the two
    cases to be told apart (at least two observable directions of ``d``), is a world field that differs from the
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
class FieldMemory:
    """What the disturbance model remembers between blocks."""

    window_blocks: int
    norm: float = math.nan  # reference |B|, field units
    dip: float = math.nan  # reference dip, rad (positive down)
    norm_scatter_var: float = 0.0  # variance of the relative |B| deviation over trusted blocks
    dip_scatter_var: float = 0.0  # rad²
    rejected_time: float = 0.0  # s since the field was last usable
    offset: FloatArray | None = None  # body offset of a sensor-fixed disturbance, field units
    offset_cov: FloatArray | None = None
    reacquire: bool = False  # a new calibration: the next usable field sets the heading whatever its innovation
    worlds: list[FloatArray] = field(default_factory=list)  # the window: w_j
    rotations: list[FloatArray] = field(default_factory=list)  # R̄_j
    delay: DelayFit = field(default_factory=DelayFit)

    def copy(self) -> FieldMemory:
        return FieldMemory(
            self.window_blocks,
            self.norm,
            self.dip,
            self.norm_scatter_var,
            self.dip_scatter_var,
            self.rejected_time,
            None if self.offset is None else self.offset.copy(),
            None if self.offset_cov is None else self.offset_cov.copy(),
            self.reacquire,
            list(self.worlds),
            list(self.rotations),
            DelayFit(self.delay.uu, self.delay.ue, self.delay.value),
        )

    def remember(self, obs: FieldObservation) -> None:
        self.worlds.append(obs.world)
        self.rotations.append(obs.rotation)
        if len(self.worlds) > self.window_blocks:
            del self.worlds[0], self.rotations[0]

    def forget_window(self) -> None:
        self.worlds.clear()
        self.rotations.clear()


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


def fit_offset(worlds: list[FloatArray], rotations: list[FloatArray], field_strength: float) -> OffsetFit:
    """The window fit ``w_j = c + R̄_j d`` (module docstring), ``worlds`` (3,) and ``rotations`` (3, 3) per block.

    Solved on the observable directions only: with ``N = V Λ Vᵀ``, the directions whose ``λ / n`` reach the
    rotation spread ``_OBSERVABLE_SPREAD`` (≈ 8° rms) are fitted, the others (e.g. the vertical axis of a vehicle
    that only yaws) are left at zero offset.
    """
    w = np.array(worlds)
    r = np.array(rotations)
    n = w.shape[0]
    dw = w - w.mean(axis=0)
    dr = r - r.mean(axis=0)
    normal = np.einsum("jki,jkl->il", dr, dr)  # N = ∑ ΔR̄ᵀ ΔR̄
    rhs = np.einsum("jki,jk->i", dr, dw)
    eigval, eigvec = np.linalg.eigh(normal)
    keep = eigval >= _OBSERVABLE_SPREAD * n
    v = eigvec[:, keep]
    inverse = v @ np.diag(1.0 / eigval[keep]) @ v.T  # N⁺ on the observable subspace
    d = inverse @ rhs
    residual = dw - np.einsum("jik,k->ji", dr, d)
    dof = max(3 * n - 3 - int(keep.sum()), 1)
    rms = max(math.sqrt(float(np.sum(residual * residual)) / dof), 1e-3 * field_strength)
    c = w.mean(axis=0) - r.mean(axis=0) @ d
    return OffsetFit(c, d, rms**2 * inverse, rms, int(keep.sum()))


class FieldTrust:
    """The disturbance model (module docstring) over a :class:`FieldMemory`."""

    def __init__(self, settings: TrustSettings) -> None:
        self.s = settings

    def gates(self, mem: FieldMemory) -> tuple[float, float]:
        """The |B| (relative) and dip (rad) gates: ``max(floor, 4 σ)`` of the trusted scatter."""
        norm_gate = max(self.s.norm_gate, _GATE_SIGMAS * math.sqrt(mem.norm_scatter_var))
        dip_gate = max(self.s.dip_gate, _GATE_SIGMAS * math.sqrt(mem.dip_scatter_var))
        return norm_gate, dip_gate

    def assess(self, mem: FieldMemory, obs: FieldObservation) -> FieldDecision:
        """Decide the block's :class:`FieldState` and the field to use; updates ``mem``."""
        mem.remember(obs)
        if math.isnan(mem.norm):
            mem.norm = obs.norm
        if math.isnan(mem.dip):
            mem.dip = dip_of(obs.world)
        norm_gate, dip_gate = self.gates(mem)
        nd, dd = self.deviations(mem, obs.norm, obs.world)
        if nd <= norm_gate and dd <= dip_gate:
            mem.offset = mem.offset_cov = None
            return FieldDecision(FieldState.TRUSTED, obs.world, 0.0, np.zeros(3), nd, dd)

        if len(mem.worlds) >= max(4, mem.window_blocks // 2):
            fit = fit_offset(mem.worlds, mem.rotations, mem.norm)
            if fit.residual_rms <= 0.5 * norm_gate * mem.norm:
                if fit.offset_chi2() >= _OFFSET_CHI2:
                    mem.offset, mem.offset_cov = fit.offset, fit.offset_cov
                elif fit.observable >= 2 and mem.offset is None:
                    return self._adopt(mem, fit, obs)
        if mem.offset is not None and mem.offset_cov is not None:
            corrected = obs.world - obs.rotation @ mem.offset
            nd_c, dd_c = self.deviations(mem, float(np.linalg.norm(corrected)), corrected)
            if nd_c <= norm_gate and dd_c <= dip_gate:
                extra = _azimuth_variance(corrected, obs.rotation @ mem.offset_cov @ obs.rotation.T)
                return FieldDecision(FieldState.SENSOR_FIXED, corrected, extra, mem.offset, nd_c, dd_c)

        if mem.rejected_time >= self.s.max_rejection:
            inflation = 1.0 + (nd / norm_gate) ** 2 + (dd / dip_gate) ** 2
            return FieldDecision(FieldState.DEGRADED, obs.world, inflation * self.s.noise_var, np.zeros(3), nd, dd)
        return FieldDecision(FieldState.DISTURBED, None, 0.0, np.zeros(3), nd, dd)

    def deviations(self, mem: FieldMemory, norm: float, world: FloatArray) -> tuple[float, float]:
        """Relative |B| and dip (rad) deviations of a field from the reference."""
        return abs(norm - mem.norm) / mem.norm, abs(dip_of(world) - mem.dip)

    def _adopt(self, mem: FieldMemory, fit: OffsetFit, obs: FieldObservation) -> FieldDecision:
        """A consistent world field off the reference: it becomes the reference (new place, steel floor)."""
        mem.norm = float(np.linalg.norm(fit.world_field))
        mem.dip = dip_of(fit.world_field)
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
