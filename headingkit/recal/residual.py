"""Residuals of a calibration against the earth field, and robust running statistics of them.

For a calibrated field ``h = cal.apply(raw)`` (µT, sensor frame) and the calibration's field strength ``H``:

* norm residual   ``r = ‖h‖ / H − 1``                                (dimensionless, fraction of H)
* dip             ``I = asin(h · d̂ / ‖h‖)``, ``d̂ = −a / ‖a‖``         (rad; ``a`` is the specific force, which points
  up at rest, so ``d̂`` is "down" in the sensor frame; only meaningful when the accelerometer is trusted)
* dip residual    ``δI = I − I_ref``                                  (rad)

A stale calibration shows up as a persistent level in ``|r|`` and/or ``|δI|``; a transient disturbance as a short
burst. :class:`SlidingMedian` gives the robust level over a time window (a burst shorter than half the window can
never hold the median).
"""

from __future__ import annotations

import bisect
from collections import deque
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike

from headingkit.conventions import FloatArray


class CalibrationLike(Protocol):
    """What the recalibration needs of a :class:`headingkit.calibration.Calibration`."""

    @property
    def soft_iron(self) -> FloatArray: ...
    @property
    def hard_iron(self) -> FloatArray: ...
    @property
    def rotation(self) -> FloatArray: ...
    @property
    def field_strength(self) -> float: ...
    @property
    def residual_rms(self) -> float: ...
    def apply(self, mag: ArrayLike) -> FloatArray: ...


def norm_residual(h_cal: ArrayLike, field_strength: float) -> FloatArray:
    """``‖h‖ / H − 1`` per sample; ``h_cal`` (N, 3) or (3,) calibrated field, ``field_strength`` H (same unit)."""
    h = np.asarray(h_cal, dtype=float)
    return np.linalg.norm(h, axis=-1) / float(field_strength) - 1.0


def dip_angle(h_cal: ArrayLike, acc: ArrayLike) -> FloatArray:
    """Dip (inclination, rad, positive down) of calibrated field(s) ``h_cal`` given specific force(s) ``acc`` (m/s²).

    ``asin(h · d̂ / ‖h‖)`` with ``d̂ = −acc / ‖acc‖``; both (N, 3) or (3,) in the same (sensor/body) frame.
    """
    h = np.asarray(h_cal, dtype=float)
    a = np.asarray(acc, dtype=float)
    hn = np.linalg.norm(h, axis=-1)
    an = np.linalg.norm(a, axis=-1)
    s = -np.sum(h * a, axis=-1) / np.maximum(hn * an, 1e-12)
    return np.arcsin(np.clip(s, -1.0, 1.0))


def score(
    calibration: CalibrationLike,
    mag_raw: ArrayLike,
    acc: ArrayLike | None,
    acc_ok: ArrayLike | None,
    *,
    sigma_norm: float,
    sigma_dip_rad: float,
    dip_ref_rad: float | None,
    field_strength: float | None = None,
) -> float:
    """Dimensionless RMS residual of ``calibration`` on raw samples (lower is better).

    ``sqrt(mean(e²))`` over the norm residuals ``r / σ_r`` of every sample and, when ``dip_ref_rad`` is given,
    the dip residuals ``δI / σ_I`` of the samples with ``acc_ok``. ``field_strength`` overrides the calibration's H
    (to compare two calibrations against one reference). ``mag_raw`` (N, 3) raw field, ``acc`` (N, 3) m/s².
    """
    raw = np.atleast_2d(np.asarray(mag_raw, dtype=float))
    if raw.shape[0] == 0:
        return float("nan")
    h = np.atleast_2d(calibration.apply(raw))
    strength = float(field_strength if field_strength is not None else calibration.field_strength)
    terms = [(norm_residual(h, strength) / sigma_norm) ** 2]
    if dip_ref_rad is not None and acc is not None and acc_ok is not None:
        ok = np.asarray(acc_ok, dtype=bool)
        if ok.any():
            a = np.atleast_2d(np.asarray(acc, dtype=float))[ok]
            terms.append((np.asarray(dip_angle(h[ok], a)) - dip_ref_rad) ** 2 / sigma_dip_rad**2)
    return float(np.sqrt(np.mean(np.concatenate(terms))))


class SlidingMedian:
    """Median of the values seen in the last ``window_s`` seconds (sorted list + FIFO, O(n) per update, n small).

    A value pushed at ``t_i`` is retired by the push at ``t`` once ``t_i ≤ t − window_s``; the window therefore
    holds the values with ``t − window_s < t_i ≤ t``.
    """

    __slots__ = ("_fifo", "_sorted", "window_s")

    def __init__(self, window_s: float) -> None:
        self.window_s = float(window_s)
        self._fifo: deque[tuple[float, float]] = deque()
        self._sorted: list[float] = []

    def __len__(self) -> int:
        return len(self._sorted)

    def clear(self) -> None:
        """Forget every value."""
        self._fifo.clear()
        self._sorted.clear()

    def push(self, t: float, value: float) -> int:
        """Add ``value`` observed at time ``t`` (s, non-decreasing), retire values older than the window and return
        the number of values now in the window."""
        fifo, ordered = self._fifo, self._sorted
        fifo.append((t, value))
        bisect.insort(ordered, value)
        cutoff = t - self.window_s
        while fifo and fifo[0][0] <= cutoff:
            del ordered[bisect.bisect_left(ordered, fifo.popleft()[1])]
        return len(ordered)

    def values(self) -> list[float]:
        """The values in the window, sorted."""
        return list(self._sorted)

    def median(self) -> float:
        """Median of the window (nan when empty): the middle value, or the mean of the two middle ones."""
        ordered = self._sorted
        n = len(ordered)
        if n == 0:
            return float("nan")
        mid = n // 2
        return ordered[mid] if n % 2 else 0.5 * (ordered[mid - 1] + ordered[mid])

    def quantile(self, q: float) -> float:
        """Empirical ``q`` quantile (nearest rank): the ``round(q (n − 1))``-th smallest of the n values (nan when
        empty)."""
        ordered = self._sorted
        n = len(ordered)
        if n == 0:
            return float("nan")
        return ordered[min(n - 1, max(0, round(q * (n - 1))))]

    def copy(self) -> SlidingMedian:
        """Independent copy."""
        other = SlidingMedian(self.window_s)
        other._fifo = deque(self._fifo)
        other._sorted = list(self._sorted)
        return other
