"""Offline heading: the forward filter, then a backward Rauch–Tung–Striebel pass over the error state.

:func:`smooth` runs :func:`~headingkit.fusion.filter.estimate` (the same filter, disturbance model and outputs) with
a :class:`BlockTrace` that keeps, per measurement update k (not per sample), the prior covariance ``P⁻_k`` (after the
predict), the posterior ``P⁺_k``, the transition ``F_k`` (:func:`~headingkit.fusion.ekf.transition`, stored as its
``G`` block and β decay) and the error ``Δ_k`` the update injected into the nominal state.

The forward error after the injection is zero, so the RTS recursion over the error state is, backwards from the
last update (``δx_s = 0``, ``P_s = P⁺`` there):

    C_k      = P⁺_k F_{k+1}ᵀ (P⁻_{k+1})⁻¹
    δx_s(k)  = C_k (δx_s(k+1) + Δ_{k+1})
    P_s(k)   = P⁺_k + C_k (P_s(k+1) − P⁻_{k+1}) C_kᵀ

``δx_s(k+1) + Δ_{k+1}`` is the smoothed error at k+1 measured from the *predicted* nominal state (before the update
k+1 moved it by ``Δ_{k+1}``), which is what the prior ``P⁻_{k+1}`` describes (first order, the reset Jacobian is the
identity as in the filter). Every sample between update k and k+1 was integrated from the nominal state after
update k; it gets that block's correction: ``q_s = Exp(δθ_s) ⊗ q``, ``b_s = b + δb_s``, ``β_s = β + δβ_s``, and its
variances move by ``diag(P_s(k) − P⁺_k)`` (the within-block growth is kept). Samples before the first update keep
the forward values.

A span where the field was not trusted has no heading updates; the first trusted update after it corrects the
heading (``Δ``), and the recursion carries that correction back through the span in proportion to how the heading
variance grew there: the gyro bridges the span from both ends.

Where an update inflates a variance (a heading re-acquired after ``mag_max_rejection_s``, an inclination refused for
``acc_chi2_timeout_s``), ``P⁻`` is the variance before the inflation: the smoother then spreads that update's jump
back as a drift of the heading, not as a step at that update (on BROAD and the simulated scenarios of the tests no
update inflates ``P``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np
from numpy.typing import ArrayLike

from headingkit.conventions import FloatArray, quat_from_rotvec, quat_multiply, quat_normalize
from headingkit.fusion import ekf
from headingkit.fusion.filter import CalibrationLike, estimate
from headingkit.fusion.result import FIELDS, HeadingResult
from headingkit.fusion.settings import FusionSettings

_DIM = ekf.DIM_X


class BlockTrace:
    """What the backward pass needs of each update (a :class:`~headingkit.fusion.update.BlockRecorder`).

    Arrays grow by half when full: memory is ``(2·81 + 9 + 1 + 9) · 8`` bytes ≈ 1.5 kB per update.
    """

    def __init__(self, capacity: int = 1024) -> None:
        self.count = 0
        self.prior = np.empty((capacity, _DIM, _DIM))  # P⁻_k
        self.posterior = np.empty((capacity, _DIM, _DIM))  # P⁺_k
        self.g_mat = np.empty((capacity, 3, 3))  # G_k of F_k, s
        self.decay = np.empty(capacity)  # φ_k of F_k
        self.correction = np.empty((capacity, _DIM))  # Δ_k, the error injected by update k

    def record(self, prior: FloatArray, transition: FloatArray, correction: FloatArray, posterior: FloatArray) -> None:
        if self.count == self.prior.shape[0]:
            self._grow(max(16, self.count + self.count // 2))
        k = self.count
        self.prior[k] = prior
        self.posterior[k] = posterior
        self.g_mat[k] = -transition[ekf.ATTITUDE, ekf.GYRO_BIAS]
        self.decay[k] = transition[ekf.FIELD_DIRECTION, ekf.FIELD_DIRECTION]
        self.correction[k] = correction
        self.count += 1

    def _grow(self, capacity: int) -> None:
        for name in ("prior", "posterior", "g_mat", "decay", "correction"):
            old = getattr(self, name)
            new = np.empty((capacity, *old.shape[1:]))
            new[: self.count] = old[: self.count]
            setattr(self, name, new)

    def transition(self, k: int) -> FloatArray:
        """``F_k`` (9, 9)."""
        return ekf.transition(self.g_mat[k], float(self.decay[k]))


def backward_pass(trace: BlockTrace) -> tuple[FloatArray, FloatArray]:
    """The RTS recursion of the module docstring: smoothed corrections ``δx_s`` (K, 9) and variances
    ``diag P_s`` (K, 9) of the K updates."""
    n = trace.count
    dx = np.zeros((n, _DIM))
    var = np.zeros((n, _DIM))
    if n == 0:
        return dx, var
    p_s = trace.posterior[n - 1]
    var[n - 1] = p_s.diagonal()
    for k in range(n - 2, -1, -1):
        gain = smoother_gain(trace.posterior[k], trace.transition(k + 1), trace.prior[k + 1])
        dx[k] = gain @ (dx[k + 1] + trace.correction[k + 1])
        p_s = trace.posterior[k] + gain @ (p_s - trace.prior[k + 1]) @ gain.T
        var[k] = p_s.diagonal()
    return dx, var


def smoother_gain(posterior: FloatArray, transition: FloatArray, next_prior: FloatArray) -> FloatArray:
    """``C = P⁺ Fᵀ (P⁻)⁻¹`` as ``(P⁻⁻¹ F P⁺)ᵀ`` (both covariances symmetric).

    States the filter does not estimate (zero variance, e.g. the accelerometer bias with ``acc_bias_sigma_mps2 =
    0``) have zero rows and columns in both; a 1 on their diagonal keeps ``P⁻`` invertible and leaves ``C``
    unchanged (their columns of ``F P⁺`` are zero).
    """
    prior = next_prior.copy()
    fixed = np.flatnonzero(prior.diagonal() <= 0.0)
    prior[fixed, fixed] = 1.0
    return np.asarray(np.linalg.solve(prior, transition @ posterior).T, dtype=float)


def smooth(
    t: ArrayLike,
    gyr: ArrayLike,
    acc: ArrayLike,
    mag: ArrayLike,
    *,
    calibration: CalibrationLike | None = None,
    settings: FusionSettings | None = None,
    mag_rejected_hint: ArrayLike | None = None,
    speed_mps: ArrayLike | None = None,
) -> HeadingResult:
    """The smoothed heading over a whole recording: the arguments, outputs and conventions of
    :func:`~headingkit.fusion.filter.estimate`, with attitude, gyro bias, field direction and the variances (so
    ``heading_sigma_deg``) smoothed (module docstring). Flags, innovations and ``final_state`` are the forward
    filter's.

    Raises:
        InputError: arrays of the wrong shape (as :func:`~headingkit.fusion.filter.estimate`).
    """
    forward, trace, s = _forward_pass(t, gyr, acc, mag, calibration, settings, mag_rejected_hint, speed_mps)
    dx, var = backward_pass(trace)
    return apply_corrections(forward, trace, dx, var, s.declination_rad(), in_place=True)  # forward not returned


def forward_and_smoothed(
    t: ArrayLike,
    gyr: ArrayLike,
    acc: ArrayLike,
    mag: ArrayLike,
    *,
    calibration: CalibrationLike | None = None,
    settings: FusionSettings | None = None,
    mag_rejected_hint: ArrayLike | None = None,
    speed_mps: ArrayLike | None = None,
) -> tuple[HeadingResult, HeadingResult]:
    """:func:`smooth` that also returns the forward pass it ran (``estimate``'s result): ``(forward, smoothed)``."""
    forward, trace, s = _forward_pass(t, gyr, acc, mag, calibration, settings, mag_rejected_hint, speed_mps)
    dx, var = backward_pass(trace)
    return forward, apply_corrections(forward, trace, dx, var, s.declination_rad())


def _forward_pass(
    t: ArrayLike,
    gyr: ArrayLike,
    acc: ArrayLike,
    mag: ArrayLike,
    calibration: CalibrationLike | None,
    settings: FusionSettings | None,
    mag_rejected_hint: ArrayLike | None,
    speed_mps: ArrayLike | None,
) -> tuple[HeadingResult, BlockTrace, FusionSettings]:
    """``estimate`` with a :class:`BlockTrace` sized for the recording; returns its result, the trace, the settings."""
    s = settings if settings is not None else FusionSettings()
    trace = BlockTrace(capacity=int(_span_s(t) * s.update_rate_hz) + 16)
    forward = estimate(
        t, gyr, acc, mag, calibration=calibration, settings=s, mag_rejected_hint=mag_rejected_hint,
        speed_mps=speed_mps, recorder=trace,
    )  # fmt: skip
    return forward, trace, s


def _span_s(t: ArrayLike) -> float:
    """The recording's length, s (0 when it cannot be told: the trace then grows as needed)."""
    arr = np.asarray(t, dtype=float)
    if arr.ndim != 1 or arr.size < 2:
        return 0.0
    span = float(np.nanmax(arr) - np.nanmin(arr)) if np.isfinite(arr).any() else 0.0
    return span if math.isfinite(span) else 0.0


def apply_corrections(
    forward: HeadingResult,
    trace: BlockTrace,
    dx: FloatArray,
    var: FloatArray,
    declination_rad: float,
    *,
    in_place: bool = False,
) -> HeadingResult:
    """The forward samples with their block's smoothed correction (module docstring); ``in_place`` overwrites the
    forward result's attitude, bias, field direction and variances instead of copying them (saves memory)."""
    # Each update is followed by one sample flagged ``updated``: the samples after it (up to the next) were
    # integrated from its state. Skipped samples hold the outputs of the sample before them, and its block.
    block = np.cumsum(forward.updated) - 1
    seen = int(block[-1]) + 1 if block.size else 0
    if seen != trace.count:
        raise RuntimeError(f"smoother: {trace.count} updates recorded, {seen} seen in the outputs")
    arrays = {name: getattr(forward, name) for name in FIELDS}
    if not in_place:
        arrays |= {name: arrays[name].copy() for name in _CORRECTED}
    reported = slice(0, ekf.N_REPORTED)
    d_var = var[:, reported] - np.diagonal(trace.posterior[: trace.count], axis1=1, axis2=2)[:, reported]
    for start in range(0, block.size, _CHUNK):  # in pieces: the temporaries stay small
        piece = slice(start, start + _CHUNK)
        _correct(arrays, piece, block[piece], dx, d_var)
    result = HeadingResult.from_arrays(arrays, declination_rad)
    return dataclasses.replace(result, final_state=forward.final_state)


_CORRECTED = ("quat", "gyro_bias", "field_direction", "covariance_diag")
_CHUNK = 65_536


def _correct(arrays: dict[str, FloatArray], piece: slice, block: np.ndarray, dx: FloatArray, d_var: FloatArray) -> None:
    """Samples ``piece`` (of blocks ``block``, −1 before the first update: left as they are), in place:
    ``q_s = Exp(δθ_s) ⊗ q``, ``b_s = b + δb_s``, ``β_s = β + δβ_s``, variances moved by ``d_var``."""
    on = np.flatnonzero(block >= 0) + (piece.start or 0)
    k = block[block >= 0]
    quat = arrays["quat"]
    quat[on] = quat_normalize(quat_multiply(quat_from_rotvec(dx[k, ekf.ATTITUDE]), quat[on]))
    arrays["gyro_bias"][on] += dx[k, ekf.GYRO_BIAS]
    beta = arrays["field_direction"][on] + dx[k, ekf.FIELD_DIRECTION]
    arrays["field_direction"][on] = np.remainder(beta + math.pi, 2.0 * math.pi) - math.pi
    cov = arrays["covariance_diag"]
    cov[on] = np.maximum(cov[on] + d_var[k], 0.0)
