"""Turn a series of sensor samples (:class:`SensorSeries`, e.g. a simulated drive) into CAN frames (DBC or J1939).

Per sample ``k`` (vehicle time ``t_k``) the frames are emitted in the order accelerometer, magnetometer, speed,
gyro, all stamped ``t0 + t_k``, so the assembler (which emits on the gyro) pairs each gyro value with the same
sample's accelerometer, magnetometer and speed. ``accel_divider``/``mag_divider``/``speed_divider`` send those on
every n-th sample only (different rates, exercised by sample-and-hold). Speed frames (``drive.speed_mps``) are sent
only when ``settings.speed`` is configured: J1939 CCVS (PGN 65265) or the mapped DBC signal (``VEH_WheelSpeed``),
by default every 10th sample (20 Hz at 200 Hz; real CCVS runs at 10–20 Hz). Values are quantised by the frame's
scaling and clipped inside the valid raw range (never producing a not-available/error code; CCVS clips reverse
speeds to 0, having no sign).

A drive with a GNSS receiver (``drive.gnss``) also carries its fixes, at their own rate, before the IMU frames of
the sample they fall on: position first, then course and speed, in the protocol of ``settings.gnss`` (NMEA 2000
PGN 129025/129026 by default on the ``dbc`` profile, J1939 PGN 65267/65256 on ``j1939``, or the DBC messages of a
``dbc`` GNSS mapping). The bus carries them whether or not the receiving side decodes GNSS.

Sensor axes: the drive's sensor frame. For the J1939 profile the FRD sensor axes are converted to J1939's FLU
(``j1939_axes="flu"``) exactly as the decoder converts them back.
"""

from __future__ import annotations

import math
import threading
import time
from collections.abc import Iterable, Iterator
from typing import Any, Protocol

import can
import numpy as np

from headingkit.canbus import gnss, j1939
from headingkit.canbus.decoder import load_dbc
from headingkit.canbus.settings import CanSettings, GnssMapping, SignalMapping, SpeedMapping
from headingkit.conventions import FloatArray
from headingkit.errors import ConfigError

CHUNK = 4096
"""Samples converted per vectorised step."""


class GnssSeries(Protocol):
    """GNSS fixes to send: (M,) arrays of fix time (vehicle time, s), WGS 84 latitude and longitude (deg), course
    over ground (deg, clockwise from true north) and speed over ground (m/s)."""

    @property
    def t(self) -> FloatArray: ...
    @property
    def latitude_deg(self) -> FloatArray: ...
    @property
    def longitude_deg(self) -> FloatArray: ...
    @property
    def course_deg(self) -> FloatArray: ...
    @property
    def speed_mps(self) -> FloatArray: ...


class SensorSeries(Protocol):
    """N samples of IMU + magnetometer (+ speed, + GNSS fixes) in the sensor frame, canonical units — what goes on
    the bus. :class:`headingkit.simulation.SimulatedDrive` is one (the bus layer knows nothing else of the simulator).

    Attributes:
        t: (N,) vehicle time, s. gyr: (N, 3) rad/s. acc: (N, 3) specific force, m/s². mag: (N, 3) µT.
        speed_mps: (N,) forward speed, m/s (sent only when the CAN settings map a speed signal).
        rate_hz: the sample rate, Hz (places each GNSS fix on its sample).
        gnss: the receiver's fixes, or None without a receiver.
    """

    @property
    def t(self) -> FloatArray: ...
    @property
    def gyr(self) -> FloatArray: ...
    @property
    def acc(self) -> FloatArray: ...
    @property
    def mag(self) -> FloatArray: ...
    @property
    def speed_mps(self) -> FloatArray: ...
    @property
    def rate_hz(self) -> float: ...
    @property
    def gnss(self) -> GnssSeries | None: ...
    def __len__(self) -> int: ...


SensorChunks = Iterable[SensorSeries]
"""A series sent in consecutive pieces (e.g. a long simulated drive, made piece by piece): vehicle times continue
from piece to piece, each piece's ``gnss`` holds the fixes on its samples."""


def series_pieces(drive: SensorSeries | SensorChunks) -> Iterable[SensorSeries]:
    """``drive`` as consecutive pieces: a single series is one piece."""
    return drive if isinstance(drive, Iterable) else (drive,)


class _DbcEncoder:
    """Vectorised raw values + cantools encoding for one sensor (or speed) message."""

    def __init__(self, db: Any, mapping: SignalMapping | SpeedMapping, *, frame_id: int | None = None) -> None:
        self.message = db.get_message_by_name(mapping.message)
        self.frame_id = self.message.frame_id if frame_id is None else frame_id
        self.extended = bool(self.message.is_extended_frame)
        if isinstance(mapping, SpeedMapping):
            names: tuple[str, ...] = (mapping.signal,)
            self.factors = np.array([mapping.factor()])
        else:
            names = tuple(mapping.signals)
            self.factors = np.array(mapping.factors())
        self.axes = [self.message.get_signal_by_name(n) for n in names]
        others = [s for s in self.message.signals if s.name not in names]
        self.counter = next((s for s in others if s.name.endswith("Counter")), None)
        self.rest = {s.name: 0 for s in others if s is not self.counter}
        self.bounds = []
        for s in self.axes:
            n = s.length
            lo, hi = (-(1 << (n - 1)) + 1, (1 << (n - 1)) - 2) if s.is_signed else (0, (1 << n) - 3)
            if s.minimum is not None:
                lo = max(lo, math.ceil((s.minimum - s.offset) / s.scale))
            if s.maximum is not None:
                hi = min(hi, math.floor((s.maximum - s.offset) / s.scale))
            self.bounds.append((lo, hi))

    def raw(self, values: np.ndarray) -> np.ndarray:
        """(n, axes) canonical values → (n, axes) raw integers."""
        out = np.empty(values.shape, dtype=np.int64)
        for i, s in enumerate(self.axes):
            scaled = values[:, i] / self.factors[i]
            out[:, i] = np.clip(np.round((scaled - s.offset) / s.scale), *self.bounds[i]).astype(np.int64)
        return out

    def encode(self, raw_row: np.ndarray, k: int) -> bytes:
        data = dict(self.rest)
        for s, r in zip(self.axes, raw_row, strict=True):
            data[s.name] = int(r)
        if self.counter is not None:
            data[self.counter.name] = k % (1 << self.counter.length)
        return self.message.encode(data, scaling=False, strict=False)


def drive_frames(
    drive: SensorSeries | SensorChunks,
    settings: CanSettings,
    *,
    t0: float = 0.0,
    accel_divider: int = 1,
    mag_divider: int = 1,
    speed_divider: int = 10,
    source_address: int = 0x80,
    speed_source_address: int = 0x00,
    database: Any = None,
) -> Iterator[can.Message]:
    """Frames of the whole drive in time order (lazy), per ``settings.profile`` and its DBC/mappings.

    Args:
        drive: the samples (sensor axes, canonical units; ``speed_mps`` for the speed frames), e.g. a simulation,
            or consecutive pieces of them (:data:`SensorChunks`: read one at a time, as the frames are taken).
        settings: profile, DBC and mappings; speed frames only when ``settings.speed`` is set.
        t0: timestamp of vehicle time 0, s.
        accel_divider, mag_divider, speed_divider: send that input every n-th sample (≥ 1; ``speed_divider=0``
            sends no speed frames even when ``settings.speed`` is set).
        source_address: J1939 source address of the IMU frames (ARI, ACCS, J1939 magnetometer).
        speed_source_address: J1939 source address of CCVS, default 0x00 (engine #1, a usual CCVS sender).
        database: the parsed DBC (default: loaded from ``settings.dbc_file``).
    """
    if accel_divider < 1 or mag_divider < 1:
        raise ConfigError(f"accel_divider (={accel_divider}) and mag_divider (={mag_divider}) must be ≥ 1")
    if speed_divider < 0:
        raise ConfigError(f"speed_divider (={speed_divider}) must be ≥ 1 (or 0 for no speed frames)")
    db = database if database is not None else load_dbc(settings.dbc_file)
    speed = _speed_encoder(db, settings, speed_divider, speed_source_address)
    mag_map = settings.mag_mapping
    mag_msg = db.get_message_by_name(mag_map.message)
    mag_id = None
    if settings.profile == "j1939" and mag_msg.is_extended_frame:
        mag_id = j1939.make_id(j1939.pgn_from_id(mag_msg.frame_id), source_address, (mag_msg.frame_id >> 26) & 0x7)
    mag_enc = _DbcEncoder(db, mag_map, frame_id=mag_id)
    receiver: _GnssEncoder | None = None
    if settings.profile == "dbc":
        gyro_enc, acc_enc = _DbcEncoder(db, settings.gyro), _DbcEncoder(db, settings.accel)
    offset = 0  # index of the piece's first sample in the drive
    for piece in series_pieces(drive):
        if piece.gnss is not None and receiver is None:
            receiver = _GnssEncoder(settings, db, t0)
        if settings.profile == "dbc":
            yield from _dbc_frames(piece, offset, t0, accel_divider, mag_divider, mag_enc, gyro_enc, acc_enc, speed,
                                   receiver)  # fmt: skip
        else:
            yield from _j1939_frames(piece, offset, settings, t0, accel_divider, mag_divider, mag_enc, source_address,
                                     speed, receiver)  # fmt: skip
        offset += len(piece)


class _SpeedEncoder:
    """Speed frames every ``divider``-th sample: J1939 CCVS or a DBC signal."""

    def __init__(self, db: Any, mapping: SpeedMapping, divider: int, source_address: int) -> None:
        self.divider = divider
        self.dbc = None if mapping.is_ccvs else _DbcEncoder(db, mapping)
        self.factor = mapping.factor()  # m/s per km/h (CCVS) or per DBC unit, times scale
        if self.dbc is None:
            self.frame_id, self.extended = j1939.make_id(j1939.PGN_CCVS, source_address, 6), True
        else:
            self.frame_id, self.extended = self.dbc.frame_id, self.dbc.extended

    def raw(self, speed_mps: np.ndarray) -> np.ndarray:
        """(n,) speeds, m/s → per-sample values ready for :meth:`frame` (raw ints for DBC, km/h for CCVS)."""
        if self.dbc is None:
            return speed_mps / self.factor
        return self.dbc.raw(speed_mps[:, None])

    def frame(self, t: float, value: Any, k: int) -> can.Message:
        if self.dbc is None:
            return _msg(t, self.frame_id, True, j1939.encode_ccvs(float(value)))
        return _msg(t, self.frame_id, self.extended, self.dbc.encode(value, k // self.divider))


class _GnssEncoder:
    """The GNSS receiver's frames, by the sample index they are sent before (built a chunk at a time)."""

    SOURCE_ADDRESS = 0x1C
    """Source address of the simulated receiver (28)."""

    def __init__(self, settings: CanSettings, db: Any, t0: float) -> None:
        default = "j1939" if settings.profile == "j1939" else "nmea2000"
        self.mapping = settings.gnss or GnssMapping(protocol=default)
        self.t0 = t0
        self.db = db
        self._sid = 0

    def frames(self, piece: SensorSeries, offset: int, start: int, stop: int) -> dict[int, list[can.Message]]:
        """``{sample index: [position frame, course frame]}`` for the fixes of ``piece`` (whose first sample is
        sample ``offset`` of the drive) on samples ``start:stop`` of the drive."""
        out: dict[int, list[can.Message]] = {}
        f = piece.gnss
        if f is None:
            return out
        index = np.clip(np.rint(f.t * piece.rate_hz).astype(np.int64), offset, max(offset + len(piece) - 1, 0))
        lo, hi = np.searchsorted(index, [start, stop])
        for j in range(int(lo), int(hi)):
            t = self.t0 + float(f.t[j])
            course = math.radians(float(f.course_deg[j]))
            out[int(index[j])] = self._encode(t, float(f.latitude_deg[j]), float(f.longitude_deg[j]), course,
                                                   float(f.speed_mps[j]))  # fmt: skip
        return out

    def _encode(self, t: float, lat: float, lon: float, course: float, speed: float) -> list[can.Message]:
        m = self.mapping
        sa = self.SOURCE_ADDRESS
        if m.protocol == "nmea2000":
            self._sid = (self._sid + 1) % 253
            return [
                _msg(t, j1939.make_id(gnss.PGN_POSITION_RAPID, sa, 2), True, gnss.encode_position_rapid(lat, lon)),
                _msg(t, j1939.make_id(gnss.PGN_COG_SOG_RAPID, sa, 2), True,
                     gnss.encode_cog_sog(course, speed, sid=self._sid)),
            ]  # fmt: skip
        if m.protocol == "j1939":
            return [
                _msg(t, j1939.make_id(gnss.PGN_VEHICLE_POSITION, sa, 6), True, gnss.encode_vehicle_position(lat, lon)),
                _msg(t, j1939.make_id(gnss.PGN_VEHICLE_DIRECTION_SPEED, sa, 6), True,
                     gnss.encode_vehicle_direction_speed(course, speed)),
            ]  # fmt: skip
        out = []
        if m.position_message:
            out.append(self._dbc(t, m.position_message, {m.latitude_signal: lat, m.longitude_signal: lon}))
        course_value = course / m.course_factor()
        out.append(
            self._dbc(t, m.course_message, {m.course_signal: course_value, m.speed_signal: speed / m.speed_factor()})
        )
        return out

    def _dbc(self, t: float, name: str, values: dict[str, float]) -> can.Message:
        message = self.db.get_message_by_name(name)
        data = {s.name: values.get(s.name, 0) for s in message.signals}
        payload = message.encode(data, scaling=True, strict=False)
        return _msg(t, message.frame_id, bool(message.is_extended_frame), payload)


def _speed_encoder(db: Any, settings: CanSettings, divider: int, source_address: int) -> _SpeedEncoder | None:
    if settings.speed is None or divider == 0:
        return None
    return _SpeedEncoder(db, settings.speed, divider, source_address)


def _dbc_frames(
    drive: SensorSeries,
    offset: int,
    t0: float,
    accel_divider: int,
    mag_divider: int,
    mag_enc: _DbcEncoder,
    gyro_enc: _DbcEncoder,
    acc_enc: _DbcEncoder,
    speed: _SpeedEncoder | None,
    receiver: _GnssEncoder | None,
) -> Iterator[can.Message]:
    for start in range(0, len(drive), CHUNK):
        stop = min(start + CHUNK, len(drive))
        gnss_frames = receiver.frames(drive, offset, offset + start, offset + stop) if receiver is not None else {}
        times = (t0 + drive.t[start:stop]).tolist()
        mag_raw = mag_enc.raw(drive.mag[start:stop])
        gyr_raw = gyro_enc.raw(drive.gyr[start:stop])
        acc_raw = acc_enc.raw(drive.acc[start:stop])
        speed_raw = None if speed is None else speed.raw(drive.speed_mps[start:stop])
        for i, k in enumerate(range(offset + start, offset + stop)):
            t = times[i]
            if gnss_frames and k in gnss_frames:
                yield from gnss_frames[k]
            if k % accel_divider == 0:
                yield _msg(t, acc_enc.frame_id, acc_enc.extended, acc_enc.encode(acc_raw[i], k // accel_divider))
            if k % mag_divider == 0:
                yield _msg(t, mag_enc.frame_id, mag_enc.extended, mag_enc.encode(mag_raw[i], k // mag_divider))
            if speed is not None and speed_raw is not None and k % speed.divider == 0:
                yield speed.frame(t, speed_raw[i], k)
            yield _msg(t, gyro_enc.frame_id, gyro_enc.extended, gyro_enc.encode(gyr_raw[i], k))


def _j1939_frames(
    drive: SensorSeries,
    offset: int,
    settings: CanSettings,
    t0: float,
    accel_divider: int,
    mag_divider: int,
    mag_enc: _DbcEncoder,
    source_address: int,
    speed: _SpeedEncoder | None,
    receiver: _GnssEncoder | None,
) -> Iterator[can.Message]:
    ari_id = j1939.make_id(j1939.PGN_ARI, source_address, 3)
    accs_id = j1939.make_id(j1939.PGN_ACCS, source_address, 3)
    flu = np.array([1.0, -1.0, -1.0]) if settings.j1939_axes == "flu" else np.ones(3)
    gyro_scale = np.asarray(settings.gyro.scale)
    acc_scale = np.asarray(settings.accel.scale)
    for start in range(0, len(drive), CHUNK):
        stop = min(start + CHUNK, len(drive))
        times = (t0 + drive.t[start:stop]).tolist()
        mag_raw = mag_enc.raw(drive.mag[start:stop])
        gyr_j = np.degrees(drive.gyr[start:stop] * flu / gyro_scale)  # (roll, pitch, yaw) rate in FLU, deg/s
        acc_j = drive.acc[start:stop] * flu / acc_scale  # (longitudinal, lateral, vertical), m/s²
        speed_raw = None if speed is None else speed.raw(drive.speed_mps[start:stop])
        gnss_frames = receiver.frames(drive, offset, offset + start, offset + stop) if receiver is not None else {}
        for i, k in enumerate(range(offset + start, offset + stop)):
            t = times[i]
            if gnss_frames and k in gnss_frames:
                yield from gnss_frames[k]
            if k % accel_divider == 0:
                a = acc_j[i]
                yield _msg(t, accs_id, True, j1939.encode_accs(a[1], a[0], a[2]))
            if k % mag_divider == 0:
                yield _msg(t, mag_enc.frame_id, mag_enc.extended, mag_enc.encode(mag_raw[i], k // mag_divider))
            if speed is not None and speed_raw is not None and k % speed.divider == 0:
                yield speed.frame(t, speed_raw[i], k)
            g = gyr_j[i]
            yield _msg(t, ari_id, True, j1939.encode_ari(g[1], g[0], g[2]))


def _msg(t: float, arbitration_id: int, extended: bool, data: bytes) -> can.Message:
    return can.Message(timestamp=t, arbitration_id=arbitration_id, is_extended_id=extended, data=data, check=False)


class BusEmitter(threading.Thread):
    """Send a drive's frames onto a python-can bus from a background thread.

    As fast as the receiver takes them by default (a bounded receive queue on a ``virtual`` bus gives
    back-pressure); ``realtime=True`` paces them at wall-clock speed. Frame timestamps are vehicle time plus
    ``t0`` (pass ``t0=time.time()`` to look like a live bus); the sending bus must preserve them (the ``virtual``
    interface with ``preserve_timestamps=True``, as :func:`open_virtual_sender` opens it).

    Attributes:
        sent: frames sent so far; ``last_timestamp``: timestamp of the last frame; ``error``: exception that
        stopped the thread, if any; ``done``: set when finished (or stopped).
    """

    def __init__(
        self,
        bus: can.BusABC,
        frames: Iterator[can.Message],
        *,
        realtime: bool = False,
        speed: float = 1.0,
    ) -> None:
        super().__init__(name="headingkit-emitter", daemon=True)
        self.bus = bus
        self.frames = frames
        self.realtime = realtime
        self.speed = speed
        self.sent = 0
        self.last_timestamp = -math.inf
        self.error: BaseException | None = None
        self.done = threading.Event()
        self._halt = threading.Event()

    def stop(self) -> None:
        """Ask the thread to finish after the current frame."""
        self._halt.set()

    def run(self) -> None:
        try:
            wall0 = time.perf_counter()
            first: float | None = None
            for msg in self.frames:
                if self._halt.is_set():
                    break
                if self.realtime:
                    first = msg.timestamp if first is None else first
                    delay = (msg.timestamp - first) / self.speed - (time.perf_counter() - wall0)
                    if delay > 0.0:
                        self._halt.wait(delay)
                while not self._halt.is_set():
                    try:
                        self.bus.send(msg, timeout=0.2)
                        break
                    except can.CanOperationError:  # receiver queue full: wait for it
                        continue
                self.sent += 1
                self.last_timestamp = msg.timestamp
        except BaseException as err:  # reported to the consumer through .error
            self.error = err
        finally:
            self.done.set()


def open_virtual_sender(channel: str) -> can.BusABC:
    """A ``virtual`` bus that keeps the frames' own timestamps (for simulation and tests)."""
    return can.Bus(interface="virtual", channel=channel, preserve_timestamps=True)
