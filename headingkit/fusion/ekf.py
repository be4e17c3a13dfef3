"""The error-state EKF (filterpy): state layout, transition, process noise and a gain-constrained update.

Error state ``x = [δθ (3), δb (3), δa (2), δβ (1)]``:

* ``δθ``: attitude error, a rotation vector in the *world* (NED) frame, ``q_true = Exp(δθ) ⊗ q̂``, rad;
* ``δb``: gyro bias error, ``b_true = b̂ + δb``, rad/s (body);
* ``δa``: horizontal (body x, y) accelerometer bias error, m/s²;
* ``δβ``: error of the local field direction ``β`` — how far east of the reference (magnetic) north the field
  the sensor sees points, rad. ``β`` is a first-order Gauss–Markov process (σ ``mag_direction_sigma_deg``,
  correlation time ``mag_direction_tau_s``): the local field wanders a little from place to place (steel nearby,
  an imperfect calibration), so the heading can never be known better than that from the magnetometer alone.
  This is what keeps the heading σ honest on real data.

In this parametrisation the attitude error does not depend on the rotation rate:

    δθ̇ = −R_nb δb − R_nb n_g,   δḃ = n_b,   δȧ = n_a,   δβ̇ = −δβ / τ_β + n_β

so over one update interval of length T, with ``G = ∑ R_nb,k dt_k`` (s) and ``φ = exp(−T / τ_β)``:

    F = [[I₃, −G, 0, 0], [0, I₃, 0, 0], [0, 0, I₂, 0], [0, 0, 0, φ]]

The yaw error is ``δθ_z``: the heading σ is ``√P[2, 2]``. After every update the error is injected into the nominal
state and ``x`` is reset to zero (the reset Jacobian is the identity to first order).

filterpy's :class:`~filterpy.kalman.ExtendedKalmanFilter` holds ``x``, ``P``, ``F``, ``Q`` and does ``predict()``;
:meth:`ErrorStateEKF.update_constrained` is the Joseph-form update whose gain may not touch chosen states (the
heading-only magnetometer update never changes roll/pitch).
"""

from __future__ import annotations

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from headingkit.conventions import FloatArray

DIM_X = 9
ATTITUDE = slice(0, 3)
GYRO_BIAS = slice(3, 6)
ACC_BIAS = slice(6, 8)
FIELD_DIRECTION = 8
N_REPORTED = 6  # states whose variances are reported per sample (attitude and gyro bias)

#: Gain masks of :meth:`ErrorStateEKF.update_constrained`.
FREEZE_NOTHING = np.zeros(DIM_X, dtype=bool)
FREEZE_ACC_BIAS = np.isin(np.arange(DIM_X), [6, 7])
FREEZE_TILT = np.isin(np.arange(DIM_X), [0, 1, 6, 7])  # the heading update: roll, pitch and acc bias held


def transition(g_mat: FloatArray, direction_decay: float) -> FloatArray:
    """``F`` of one update interval (module docstring): ``g_mat`` = ``G`` (3, 3) s, ``direction_decay`` = φ."""
    f = np.eye(DIM_X)
    f[ATTITUDE, GYRO_BIAS] = -g_mat
    f[FIELD_DIRECTION, FIELD_DIRECTION] = direction_decay
    return f


def process_noise(q_attitude: float, q_bias: float, q_acc_bias: float, q_direction: float) -> FloatArray:
    """``Q = diag(q_att I₃, q_bias I₃, q_acc I₂, q_β)`` (rad², (rad/s)², (m/s²)², rad²)."""
    return np.diag([q_attitude] * 3 + [q_bias] * 3 + [q_acc_bias] * 2 + [q_direction])


class ErrorStateEKF(ExtendedKalmanFilter):
    """filterpy EKF over the 9-state error (module docstring), with a gain-constrained Joseph update."""

    def __init__(self) -> None:
        super().__init__(dim_x=DIM_X, dim_z=1)
        self.x: FloatArray = np.zeros(DIM_X)  # a flat error state (filterpy's default is a column)
        self.P: FloatArray = np.eye(DIM_X)

    def predict_interval(self, f: FloatArray, q: FloatArray) -> None:
        """filterpy's predict with this interval's ``F`` and ``Q``: ``x = F x``, ``P = F P Fᵀ + Q``."""
        self.F, self.Q = f, q
        self.predict()

    def update_constrained(self, innovation: FloatArray, h: FloatArray, r: FloatArray, frozen: np.ndarray) -> None:
        """Joseph-form update of a linearised measurement given as its innovation ``y = z − h(x̂)``.

        ``K = P Hᵀ S⁻¹`` with ``S = H P Hᵀ + R``, then the gain rows of the ``frozen`` states (bool mask (DIM_X,))
        are set to zero. The Joseph form ``P = (I − K H) P (I − K H)ᵀ + K R Kᵀ`` is exact for any gain, so the
        covariance stays honest although ``K`` is then no longer the optimal one.
        """
        p = self.P
        pht = p @ h.T
        s = h @ pht + r
        k = pht @ np.linalg.inv(s)
        k[frozen] = 0.0
        self.x = self.x + k @ innovation
        i_kh = np.eye(DIM_X) - k @ h
        self.P = i_kh @ p @ i_kh.T + k @ r @ k.T
        self.S, self.K, self.y = s, k, innovation

    def innovation_covariance(self, h: FloatArray, r: FloatArray) -> FloatArray:
        """``S = H P Hᵀ + R`` of a measurement (for χ² gates before the update)."""
        return h @ self.P @ h.T + r

    def inflate(self, i: int, variance: float) -> None:
        """Raise the variance of state ``i`` to at least ``variance`` by scaling its row and column (keeps P ≥ 0)."""
        p = self.P
        if p[i, i] < variance:
            k = np.sqrt(variance / p[i, i])
            p[i, :] *= k
            p[:, i] *= k

    def cap_attitude_variance(self, limit: float) -> None:
        """Limit each attitude variance to ``limit`` (rad²; an angle is never more uncertain than π)."""
        p = self.P
        for i in range(3):
            if p[i, i] > limit:
                k = np.sqrt(limit / p[i, i])
                p[i, :] *= k
                p[:, i] *= k

    def symmetrise(self) -> None:
        """``P = ½ (P + Pᵀ)`` (round-off of the products)."""
        self.P = 0.5 * (self.P + self.P.T)
