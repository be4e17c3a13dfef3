"""A bounded, coverage-balanced pool of samples, and its merge — the part of a log summary a refit needs.

Each sample (body frame: raw field, gyro, specific force; the fit attitude; speed) falls into a bin of an
equal-area grid of the direction of the earth field seen from the body, ``R_nbᵀ [cos I, 0, sin I]`` from its
attitude (:func:`headingkit.recal.buffer.direction_bin`, as the online recalibration's buffer bins): a van that only
yaws fills one band of heading sectors. A bin keeps at most ``capacity`` samples, preferring the newest *log*
(samples of one log tie on that) and, within a log, a pseudo-random but fixed choice (a hash of the sample's time
and log). So an hour driving north cannot crowd out the minutes heading south, and a vehicle's pool holds its most
recent driving in every direction.

The merge is the union followed by that per-bin choice. Every sample has a unique key (log hash, time) and the
choice is a total order on keys, so the merge is exactly associative and commutative (tested): however Dask groups
and orders the logs of a vehicle, the pooled samples — and every fit made from them — are the same, bit for bit.
"""

from __future__ import annotations

import hashlib
from dataclasses import dataclass

import numpy as np

from headingkit.conventions import FloatArray
from headingkit.errors import InputError
from headingkit.offline.earth import body_field
from headingkit.recal.buffer import direction_bin

__all__ = ["POOL_DTYPE", "SamplePool", "log_hash", "merge_pools", "pool_samples"]

POOL_DTYPE = np.dtype(
    [
        ("t_ns", "<i8"),  # sample time, UNIX ns
        ("log", "<u8"),  # hash of the log's identity (:func:`log_hash`)
        ("log_start_ns", "<i8"),  # start of the sample's log, UNIX ns (newest log first)
        ("bin", "<i4"),  # direction bin
        ("priority", "<u8"),  # pseudo-random order within a log
        ("gyr", "<f8", (3,)),  # rad/s, body FRD
        ("acc", "<f8", (3,)),  # m/s², body FRD
        ("mag", "<f8", (3,)),  # raw field, µT, body FRD
        ("roll_deg", "<f8"),
        ("pitch_deg", "<f8"),
        ("heading_deg", "<f8"),  # magnetic
        ("true_heading_deg", "<f8"),
        ("speed_mps", "<f8"),  # NaN where unknown
    ]
)
"""One pooled sample."""

_MIX = (np.uint64(0x9E3779B97F4A7C15), np.uint64(0xBF58476D1CE4E5B9), np.uint64(0x94D049BB133111EB))


def log_hash(identity: str) -> int:
    """A stable 64-bit hash of a log's identity (vehicle and start time), the same in every process."""
    return int.from_bytes(hashlib.blake2b(identity.encode("utf-8"), digest_size=8).digest(), "little")


def _priority(t_ns: np.ndarray, log: int) -> np.ndarray:
    """splitmix64 of (time, log): a fixed pseudo-random order of a log's samples."""
    with np.errstate(over="ignore"):
        z = t_ns.astype(np.uint64) ^ np.uint64(log)
        z = z + _MIX[0]
        z = (z ^ (z >> np.uint64(30))) * _MIX[1]
        z = (z ^ (z >> np.uint64(27))) * _MIX[2]
        return z ^ (z >> np.uint64(31))


@dataclass(frozen=True, slots=True, eq=False)
class SamplePool:
    """Pooled samples (:data:`POOL_DTYPE` rows in (time, log) order) and the per-bin capacity they were chosen by."""

    rows: np.ndarray
    capacity: int

    def __len__(self) -> int:
        return int(self.rows.shape[0])

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, SamplePool):
            return NotImplemented
        return self.capacity == other.capacity and self.rows.tobytes() == other.rows.tobytes()

    def __hash__(self) -> int:
        return hash((self.capacity, self.rows.tobytes()))

    @staticmethod
    def empty(capacity: int) -> SamplePool:
        """A pool without samples."""
        return SamplePool(np.zeros(0, dtype=POOL_DTYPE), capacity)

    def since(self, t_ns: int | None) -> SamplePool:
        """The samples at or after ``t_ns`` (all for None)."""
        if t_ns is None:
            return self
        return SamplePool(self.rows[self.rows["t_ns"] >= t_ns], self.capacity)

    @property
    def logs(self) -> int:
        """Number of logs the samples come from."""
        return int(np.unique(self.rows["log"]).size)


def _choose(rows: np.ndarray, capacity: int) -> SamplePool:
    """Per bin the ``capacity`` first samples by (newest log, priority, time, log); then in (time, log) order."""
    if rows.size == 0:
        return SamplePool(rows, capacity)
    order = np.lexsort((rows["log"], rows["t_ns"], rows["priority"], -rows["log_start_ns"], rows["bin"]))
    ranked = rows[order]
    # the same sample twice (one log reached twice): identical rows, adjacent in this order; keep one
    again = (ranked["log"][1:] == ranked["log"][:-1]) & (ranked["t_ns"][1:] == ranked["t_ns"][:-1])
    ranked = ranked[np.r_[True, ~again]]
    bins = ranked["bin"]
    first = np.flatnonzero(np.r_[True, bins[1:] != bins[:-1]])
    rank = np.arange(bins.size) - np.repeat(first, np.diff(np.r_[first, bins.size]))
    kept = ranked[rank < capacity]
    return SamplePool(kept[np.lexsort((kept["log"], kept["t_ns"]))], capacity)


def merge_pools(a: SamplePool, b: SamplePool) -> SamplePool:
    """The pool of the union of two pools' samples (associative, commutative; see module docstring)."""
    if a.capacity != b.capacity:
        raise InputError(f"cannot merge sample pools of bin capacity {a.capacity} and {b.capacity}")
    return _choose(np.concatenate([a.rows, b.rows]), a.capacity)


def pool_samples(
    t_ns: np.ndarray,
    gyr: FloatArray,
    acc: FloatArray,
    mag: FloatArray,
    attitude: tuple[FloatArray, FloatArray, FloatArray, FloatArray],
    speed_mps: FloatArray | None,
    *,
    log: int,
    log_start_ns: int,
    dip_deg: float,
    bands: int,
    sectors: int,
    capacity: int,
) -> SamplePool:
    """The pool of one log's samples (body frame; ``attitude`` = roll, pitch, magnetic and true heading, deg).

    Samples without a finite field, specific force or attitude are left out.
    """
    roll, pitch, heading, true_heading = attitude
    speed = np.full(t_ns.shape[0], np.nan) if speed_mps is None else np.asarray(speed_mps, dtype=float)
    values = np.column_stack([gyr, acc, mag, roll, pitch, heading, true_heading])
    ok = np.all(np.isfinite(values), axis=1)
    rows = np.zeros(int(ok.sum()), dtype=POOL_DTYPE)
    rows["t_ns"] = t_ns[ok]
    rows["log"] = log
    rows["log_start_ns"] = log_start_ns
    rows["priority"] = _priority(rows["t_ns"], log)
    for name, column in (("gyr", gyr), ("acc", acc), ("mag", mag)):
        rows[name] = column[ok]
    for name, column in (
        ("roll_deg", roll),
        ("pitch_deg", pitch),
        ("heading_deg", heading),
        ("true_heading_deg", true_heading),
        ("speed_mps", speed),
    ):
        rows[name] = column[ok]
    dip = np.radians(dip_deg)
    towards = np.array([np.cos(dip), 0.0, np.sin(dip)])  # the field's direction in magnetic NED
    seen = body_field(rows["roll_deg"], rows["pitch_deg"], rows["heading_deg"], towards)
    rows["bin"] = [direction_bin(u, bands, sectors) for u in seen]
    return _choose(rows, capacity)
