"""Reading logs into sample arrays: MCAP recordings (``/imu/raw`` plus logged attitude and truth) or CAN logs.

A drive may span several files (rotated recordings, the last one possibly truncated by a crash): they are read as
one time-ordered drive. CAN logs (``.asc``/``.blf``/candump ``.log``/...) are decoded through the vehicle's CAN
profile exactly as ``headingkit run --replay`` would.

Frames: ``gyr``/``acc``/``mag`` stay in the IMU *sensor* frame as logged; :meth:`DriveData.body` rotates them into
body FRD with the vehicle's mounting rotation (calibration files are expressed in the body frame).
"""

from __future__ import annotations

import dataclasses
import os
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from headingkit.canbus import ImuDecoder, read_log
from headingkit.canbus.logfiles import LOG_SUFFIXES
from headingkit.config import VehicleConfig
from headingkit.conventions import FloatArray
from headingkit.errors import InputError, RecordingError, SourceError
from headingkit.gnss import GnssFixes
from headingkit.recording import Table, read_tables

__all__ = ["Attitude", "DriveData", "gnss_fixes", "load_drive"]

MCAP_SUFFIX = ".mcap"


@dataclass(frozen=True, slots=True)
class Attitude:
    """Attitude per sample (N,), deg: roll, pitch, magnetic and true heading; NaN where unknown.

    ``source`` names where it came from: ``"/heading"`` (the logged EKF), ``"/truth/pose"`` (a reference: the
    simulator's truth or an external INS logged on that topic) or ``"ekf"`` (computed here).
    """

    roll_deg: FloatArray
    pitch_deg: FloatArray
    heading_deg: FloatArray
    true_heading_deg: FloatArray
    source: str

    def select(self, mask: np.ndarray) -> Attitude:
        """The samples where ``mask`` is true."""
        return Attitude(
            self.roll_deg[mask], self.pitch_deg[mask], self.heading_deg[mask], self.true_heading_deg[mask], self.source
        )


@dataclass(slots=True)
class DriveData:
    """One drive as arrays of N samples (sensor frame).

    Attributes:
        t: (N,) sample time, s (UNIX time for MCAP recordings; as stored for CAN logs).
        gyr: (N, 3) angular rate, rad/s. acc: (N, 3) specific force, m/s². mag: (N, 3) raw field, µT (NaN when the
            magnetometer was stale).
        attitude: the logged EKF attitude (``/heading``), or None.
        truth: reference attitude (``/truth/pose``), or None.
        speed_mps: (N,) forward speed, m/s: the wheel speed recorded on ``/imu/raw`` (NaN where unknown), else the
            ``/truth/pose`` speed, else None.
        at_rest: (N,) the EKF's at-rest flag when logged, else None.
        paths: the files read. kind: ``"mcap"`` or ``"can"``; ``"pooled"`` for samples pooled from many logs
            (:mod:`headingkit.offline.fleet`), which are not contiguous in time.
        notes: what a person should know about the reading (salvaged files, skipped frames).
        gnss: the GNSS fixes (``/gnss``, or decoded from a CAN log's GNSS frames), or None without a receiver.
    """

    t: FloatArray
    gyr: FloatArray
    acc: FloatArray
    mag: FloatArray
    attitude: Attitude | None = None
    truth: Attitude | None = None
    speed_mps: FloatArray | None = None
    at_rest: np.ndarray | None = None
    paths: tuple[Path, ...] = ()
    kind: str = "mcap"
    notes: list[str] = field(default_factory=list)
    gnss: GnssFixes | None = None

    def __len__(self) -> int:
        return int(self.t.size)

    @property
    def duration_s(self) -> float:
        """Time covered, s."""
        return float(self.t[-1] - self.t[0]) if self.t.size else 0.0

    def body(self, mounting: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
        """``(gyr, acc, mag)`` rotated into body FRD by ``R_bs`` (3 × 3)."""
        r = np.asarray(mounting, dtype=float)
        if np.allclose(r, np.eye(3)):
            return self.gyr, self.acc, self.mag
        return self.gyr @ r.T, self.acc @ r.T, self.mag @ r.T

    def select(self, mask: np.ndarray) -> DriveData:
        """A new drive with the samples where ``mask`` (N,) is true."""
        return dataclasses.replace(
            self,
            t=self.t[mask],
            gyr=self.gyr[mask],
            acc=self.acc[mask],
            mag=self.mag[mask],
            attitude=None if self.attitude is None else self.attitude.select(mask),
            truth=None if self.truth is None else self.truth.select(mask),
            speed_mps=None if self.speed_mps is None else self.speed_mps[mask],
            at_rest=None if self.at_rest is None else self.at_rest[mask],
            notes=list(self.notes),
            gnss=self._gnss_within(mask),
        )

    def _gnss_within(self, mask: np.ndarray) -> GnssFixes | None:
        """The fixes inside the time span of the selected samples (a selection keeps the receiver's fixes of the
        stretches it keeps: each fix belongs to the sample at or after it)."""
        if self.gnss is None or not len(self.gnss) or not np.any(mask):
            return None if self.gnss is None else GnssFixes.empty()
        k = np.minimum(np.searchsorted(self.t, self.gnss.t, side="left"), self.t.size - 1)
        return self.gnss.select(np.asarray(mask, dtype=bool)[k] & (self.gnss.t <= self.t[-1]))


def _classify(paths: Sequence[Path]) -> str:
    kinds = set()
    for p in paths:
        if not p.exists():
            raise SourceError(f"log {p} not found")
        if p.is_dir():
            kinds.add("mcap")
            continue
        suffix = p.suffix.lower()
        if suffix == MCAP_SUFFIX:
            kinds.add("mcap")
        elif suffix in LOG_SUFFIXES:
            kinds.add("can")
        else:
            raise SourceError(
                f"{p}: unknown log format {p.suffix!r}; give MCAP recordings (.mcap) or CAN logs "
                f"({', '.join(LOG_SUFFIXES)})"
            )
    if len(kinds) != 1:
        raise InputError("give either MCAP recordings or CAN logs, not a mix of both")
    return kinds.pop()


def load_drive(paths: Iterable[str | os.PathLike[str]], config: VehicleConfig) -> DriveData:
    """Read one drive from several files (MCAP recordings or CAN logs, not mixed).

    Raises:
        SourceError: a file is missing, of an unknown format or unreadable.
        InputError: no IMU samples, or no magnetometer data in them.
    """
    files = [Path(p) for p in paths]
    if not files:
        raise InputError("no log given")
    kind = _classify(files)
    drive = _read_mcap(files) if kind == "mcap" else _read_can(files, config)
    if len(drive) == 0:
        raise InputError(f"no IMU samples in {', '.join(map(str, files))}")
    finite_mag = np.all(np.isfinite(drive.mag), axis=1)
    if not finite_mag.any():
        raise InputError(
            f"no magnetometer data in {', '.join(map(str, files))}: every sample's magnetometer is missing or stale"
        )
    return drive


# ------------------------------------------------------------------------------------------------ MCAP
def _read_mcap(files: list[Path]) -> DriveData:
    salvaged: list[str] = []
    try:
        tables = read_tables(
            files, ["/imu/raw", "/heading", "/truth/pose", "/gnss"], on_salvage=lambda rep: salvaged.append(rep.note())
        )
    except RecordingError as err:
        raise SourceError(f"cannot read {', '.join(map(str, files))}: {err}") from err
    imu = tables["/imu/raw"]
    if len(imu) == 0:
        raise InputError(
            f"no /imu/raw samples in {', '.join(map(str, files))} (record with `headingkit run`, or give the CAN log)"
        )
    tn = imu.t_ns
    keep = np.ones(tn.shape[0], dtype=bool)
    keep[1:] = np.diff(tn) > 0  # overlapping files: one sample per time
    tn = tn[keep]
    head = tables["/heading"]
    attitude, at_rest = _attitude(tn, head, "/heading", "flags.at_rest")
    truth = tables["/truth/pose"]
    ref, speed = _attitude(tn, truth, "/truth/pose", "speed_mps")
    wheel = np.asarray(imu["speed_mps"][keep], dtype=float)
    return DriveData(
        t=tn / 1e9,
        gyr=np.asarray(imu["gyr"][keep], dtype=float),
        acc=np.asarray(imu["acc"][keep], dtype=float),
        mag=np.asarray(imu["mag"][keep], dtype=float),
        attitude=attitude,
        truth=ref,
        speed_mps=_speed(wheel, speed),
        at_rest=at_rest,
        paths=tuple(files),
        kind="mcap",
        notes=salvaged,
        gnss=gnss_fixes(tables["/gnss"]) if len(tables["/gnss"]) else None,
    )


def gnss_fixes(table: Table) -> GnssFixes:
    """The fixes of a ``/gnss`` table (one per log time: overlapping files' repeats dropped)."""
    keep = np.ones(len(table), dtype=bool)
    keep[1:] = np.diff(table.t_ns) > 0
    rows = table.rows[keep]
    return GnssFixes(
        table.t_ns[keep] / 1e9,
        np.radians(np.asarray(rows["course_deg"], dtype=float)),
        np.asarray(rows["speed_mps"], dtype=float),
        np.asarray(rows["latitude_deg"], dtype=float),
        np.asarray(rows["longitude_deg"], dtype=float),
    )


def _speed(wheel: np.ndarray, truth: np.ndarray | None) -> np.ndarray | None:
    """Forward speed per sample: the recorded wheel speed (``/imu/raw``), else the truth's, else None."""
    if np.isfinite(wheel).any():
        return wheel
    if truth is not None and np.isfinite(truth).any():
        return truth
    return None


def _attitude(tn: np.ndarray, table: Table, source: str, extra: str) -> tuple[Attitude | None, np.ndarray | None]:
    """Attitude of ``table`` at the sample times (NaN where it has no message at that time), plus field ``extra``
    at the same times (``flags.at_rest`` for ``/heading``, ``speed_mps`` for ``/truth/pose``)."""
    if len(table) == 0:
        return None, None
    roll, pitch, heading, true_heading = (
        table.at(k, tn) for k in ("roll_deg", "pitch_deg", "heading_deg", "true_heading_deg")
    )
    att = Attitude(roll, pitch, heading, true_heading, source)
    values = table.at(extra, tn)
    if source == "/heading":
        return att, np.where(np.isfinite(values), values, 0.0).astype(bool)
    return att, values


# ------------------------------------------------------------------------------------------------ CAN
def _read_can(files: list[Path], config: VehicleConfig) -> DriveData:
    decoder = ImuDecoder(config.can)
    samples = []
    for p in files:
        try:
            samples.extend(decoder.feed_many(read_log(p)))
        except SourceError:
            raise
        except Exception as err:  # python-can readers raise many types on corrupt content
            raise SourceError(f"CAN log {p} is unreadable: {err}") from err
    status = decoder.status()
    frames = status["frames"]
    notes = []
    rejected = {k: v for k, v in frames.get("rejected", {}).items() if v}
    if rejected:
        notes.append(f"CAN frames rejected: {rejected}")
    if not samples:
        raise InputError(
            f"no IMU samples decoded from {', '.join(map(str, files))} (frames {frames.get('frames', 0)}, rejected "
            f"{rejected or 'none'}); check the vehicle's [can] profile"
        )
    t = np.fromiter((s.t for s in samples), float, len(samples))
    order = np.argsort(t, kind="stable")
    gyr = np.array([s.gyr for s in samples], dtype=float)[order]
    acc = np.array([s.acc for s in samples], dtype=float)[order]
    mag = np.array([s.mag for s in samples], dtype=float)[order]
    speed = np.fromiter((getattr(s, "speed_mps", np.nan) for s in samples), float, len(samples))[order]
    fixes = decoder.take_gnss()
    if len(fixes):
        fixes = fixes.select(np.argsort(fixes.t, kind="stable"))
    return DriveData(
        t=t[order],
        gyr=gyr,
        acc=acc,
        mag=mag,
        speed_mps=speed if np.isfinite(speed).any() else None,
        paths=tuple(files),
        kind="can",
        notes=notes,
        gnss=fixes if len(fixes) else None,
    )
