"""The error-state EKF container (filterpy) and the small quaternion helpers of the per-update loop.

Error state ``x = [δθ (3), δb (3), δa (2)]``: ``δθ`` is a rotation vector in the *world* (NED) frame,
``q_true = Exp(δθ) ⊗ q̂``, ``δb`` corrects the gyro bias, ``b_true = b̂ + δb``, and ``δa`` the horizontal
(body x, y) accelerometer bias, ``a_true = â + δa``, m/s². In this parametrisation the attitude error does not
depend on the rotation rate:

    δθ̇ = −R_nb δb − R_nb n_g,      δḃ = n_b,      δȧ = n_a

so over one update interval ``F = [[I, −∑ R_nb,k dt_k, 0], [0, I, 0], [0, 0, I]]`` and the yaw error is simply
``δθ_z`` (heading σ is ``√P[2, 2]``). After every update the error is injected into the nominal state and ``x`` is
reset to zero (the reset Jacobian is the identity to first order).

filterpy's :class:`~filterpy.kalman.ExtendedKalmanFilter` holds ``x``, ``P``, ``F``, ``Q`` and does ``predict()``
and the unconstrained ``update()``; :meth:`ErrorStateEKF.update_constrained` adds a Joseph-form update whose gain
may not touch chosen states (the heading-only magnetometer update never changes roll/pitch).
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np
from filterpy.kalman import ExtendedKalmanFilter

from headingkit.conventions import FloatArray

try:  # numpy's own inverse gufunc (what ``np.linalg.inv`` calls) without its per-call ``errstate`` wrapper
    from numpy.linalg import _umath_linalg

    def _inv(a: FloatArray) -> FloatArray:
        """``np.linalg.inv`` of a symmetric positive definite innovation covariance (same LAPACK routine; ``a`` is
        float64, so the ufunc's own type resolution picks the ``d->d`` loop that ``np.linalg.inv`` asks for)."""
        return _umath_linalg.inv(a)  # type: ignore[no-any-return]

except (ImportError, AttributeError):  # pragma: no cover - another numpy layout
    _inv = np.linalg.inv

DIM_X = 8
N_REPORTED = 6  # states whose variances are reported per sample (attitude and gyro bias)
_NOTHING_FROZEN = np.zeros(DIM_X, dtype=bool)
Quat = tuple[float, float, float, float]


class ErrorStateEKF(ExtendedKalmanFilter):  # type: ignore[misc]
    """filterpy EKF over the 8-state attitude / gyro-bias / accelerometer-bias error, with a gain-constrained update."""

    def __init__(self) -> None:
        super().__init__(dim_x=DIM_X, dim_z=1)
        self._eye = np.eye(DIM_X)
        self._q = np.zeros((DIM_X, DIM_X))
        self._diag_q = self._q.reshape(-1)[:: DIM_X + 1]  # view of its diagonal (the rest stays zero)

    def set_process_noise(self, q_att: float, q_bias: float, q_acc: float) -> None:
        """``Q = diag(q_att I₃, q_bias I₃, q_acc I₂)``, written into filterpy's ``Q`` in place."""
        self._diag_q[:] = (q_att, q_att, q_att, q_bias, q_bias, q_bias, q_acc, q_acc)
        self.Q = self._q

    def predict_x(self, u: Any = 0) -> None:
        """filterpy's state predict ``x⁻ = F x + B u``, the hook its ``predict()`` calls before the covariance predict.

        This filter has no control input (``B = 0``, ``u = 0``), so ``B u`` is an integer 0 and the sum is
        ``F x + 0.0``: the same numbers (the same ``dot``, and adding the integer 0 adds 0.0), without a numpy dot of
        two Python ints and the promotion of its integer result. A control input, if ever given, takes filterpy's way.
        """
        if type(self.B) is int and self.B == 0 and type(u) is int and u == 0:
            self.x = np.dot(self.F, self.x) + 0.0
        else:
            super().predict_x(u)

    def set_bias_coupling(
        self, g00: float, g01: float, g02: float, g10: float, g11: float, g12: float, g20: float, g21: float, g22: float
    ) -> None:
        """The attitude / gyro-bias block of ``F = [[I, −G, 0], [0, I, 0], [0, 0, I]]``: ``F[0:3, 3:6] = −G`` for
        ``G`` (3×3, row-major, s) given element by element, written into filterpy's ``F`` in place (nine item writes
        cost less than converting a nested list)."""
        f = self.F
        f[0, 3], f[0, 4], f[0, 5] = -g00, -g01, -g02
        f[1, 3], f[1, 4], f[1, 5] = -g10, -g11, -g12
        f[2, 3], f[2, 4], f[2, 5] = -g20, -g21, -g22

    def update_linear(self, innovation: FloatArray, h: FloatArray, r: FloatArray) -> None:
        """The standard EKF update of a linearised measurement given as its innovation ``z − h(x̂)``.

        Same equations as filterpy's ``update`` (Joseph form); done here with numpy's ``inv`` because filterpy's
        ``scipy.linalg.inv`` goes through scipy's batched, thread-pooled LAPACK wrapper, which for these 2×2…5×5
        matrices costs up to milliseconds per call on a loaded machine (measured: median 10 µs, mean 690 µs).
        """
        self.update_constrained(innovation, h, r, _NOTHING_FROZEN)

    def update_filterpy(self, innovation: FloatArray, h: FloatArray, r: FloatArray) -> None:
        """filterpy's own ``update`` on the same innovation form (kept for cross-checking in tests)."""
        zeros = np.zeros(innovation.shape[0])
        self.update(innovation, _jacobian, _zero_measurement, R=r, args=(h,), hx_args=(zeros,))

    def update_constrained(self, innovation: FloatArray, h: FloatArray, r: FloatArray, frozen: FloatArray) -> None:
        """Joseph-form update with the gain rows of ``frozen`` states (bool mask, (DIM_X,)) forced to zero.

        The Joseph form ``P = (I − KH) P (I − KH)ᵀ + K R Kᵀ`` is exact for any gain, so the covariance stays honest
        although ``K`` is no longer the optimal one.
        """
        p = self.P
        pht = p @ h.T
        s = h @ pht + r
        k = pht / s[0, 0] if s.shape[0] == 1 else pht @ _inv(s)
        for part in _runs(frozen):
            k[part] = 0.0
        self.x = self.x + k @ innovation
        i_kh = self._eye - k @ h
        self.P = i_kh @ p @ i_kh.T + k @ r @ k.T
        self.S, self.K, self.y = s, k, innovation

    def update_scalar(self, innovation: float, h: FloatArray, var: float, frozen: FloatArray) -> None:
        """:meth:`update_constrained` of one measurement (``h`` (1, DIM_X), variance ``var``), without the (1,)
        and (1, 1) arrays: the same products and sums, so the same numbers."""
        p = self.P
        pht = p @ h.T
        s = float((h @ pht)[0, 0]) + var
        k = pht / s
        for part in _runs(frozen):
            k[part] = 0.0
        col = k[:, 0]
        self.x = self.x + col * innovation
        i_kh = self._eye - k * h  # outer product k hᵀ
        self.P = i_kh @ p @ i_kh.T + (k * var) * col
        self.S, self.K, self.y = np.array([[s]]), k, np.array([innovation])


_RUNS: dict[bytes, tuple[slice, ...]] = {}


def _runs(mask: FloatArray) -> tuple[slice, ...]:
    """The True runs of a (DIM_X,) bool mask as slices (cached): slice assignment is cheaper than a mask."""
    key = mask.tobytes()
    runs = _RUNS.get(key)
    if runs is None:
        idx = [i for i, v in enumerate(mask.tolist()) if v]
        starts = [i for i in idx if i - 1 not in idx]
        runs = tuple(slice(a, next(j for j in range(a, DIM_X + 1) if j not in idx)) for a in starts)
        _RUNS[key] = runs
    return runs


def _jacobian(_x: FloatArray, h: FloatArray) -> FloatArray:
    return h


def _zero_measurement(_x: FloatArray, zeros: FloatArray) -> FloatArray:
    return zeros


# ------------------------------------------------------------------------------ scalar helpers (update loop)
def qmul(p: Quat, q: Quat) -> Quat:
    """Hamilton product of two w-first quaternions given as tuples."""
    pw, px, py, pz = p
    qw, qx, qy, qz = q
    return (
        pw * qw - px * qx - py * qy - pz * qz,
        pw * qx + px * qw + py * qz - pz * qy,
        pw * qy - px * qz + py * qw + pz * qx,
        pw * qz + px * qy - py * qx + pz * qw,
    )


def qexp(vx: float, vy: float, vz: float) -> Quat:
    """Quaternion of the rotation vector ``v`` (rad)."""
    angle = math.sqrt(vx * vx + vy * vy + vz * vz)
    if angle < 1e-8:
        k = 0.5 - angle * angle / 48.0
        return (1.0 - angle * angle / 8.0, vx * k, vy * k, vz * k)
    k = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), vx * k, vy * k, vz * k)


def qnormalize(q: Quat) -> Quat:
    """Unit quaternion with w ≥ 0."""
    w, x, y, z = q
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if w < 0.0:
        n = -n
    return (w / n, x / n, y / n, z / n)


def rotmat(q: Quat) -> tuple[float, float, float, float, float, float, float, float, float]:
    """Row-major rotation matrix of a unit quaternion (body → world)."""
    w, x, y, z = q
    # (float constants: the same numbers as with ints, but no int → float conversion per operation)
    return (
        1.0 - 2.0 * (y * y + z * z), 2.0 * (x * y - w * z), 2.0 * (x * z + w * y),
        2.0 * (x * y + w * z), 1.0 - 2.0 * (x * x + z * z), 2.0 * (y * z - w * x),
        2.0 * (x * z - w * y), 2.0 * (y * z + w * x), 1.0 - 2.0 * (x * x + y * y),
    )  # fmt: skip
