"""IMU sample sources: a live bus (python-can ``Notifier`` + :class:`ImuListener`), a log replay, or a simulation.

All three run frames through the same path — :class:`ImuDecoder` = :class:`~headingkit.canbus.decoder.FrameDecoder`
→ :class:`~headingkit.canbus.assembler.SampleAssembler` — and are consumed the same way::

    with open_source(settings) as source:          # or open_replay(path) / open_simulation(drive)
        for sample in source:                       # ImuSample(t, gyr, acc, mag, flags, speed_mps)
            ...
        source.status()                             # counters, stale sensors, bus state

Live: the notifier's thread only queues the frames (taken off the bus in bursts, see :class:`BurstReceiver`); the
consumer decodes them block by block in its own thread (oldest frame dropped and counted when it falls behind).
When the bus fails (``on_error``), the source reconnects with exponential back-off up to ``reconnect_max_s`` while
the iterator keeps waiting; ``status()["state"]`` shows ``reconnecting``.
"""

from __future__ import annotations

import collections
import dataclasses
import itertools
import math
import os
import socket
import threading
import time
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any

import can

from headingkit.canbus.assembler import GnssAssembler, ImuSample, SampleAssembler
from headingkit.canbus.clock import ClockBridge
from headingkit.canbus.decoder import GNSS_SENSORS, FrameDecoder, load_dbc
from headingkit.canbus.emitter import BusEmitter, SensorChunks, SensorSeries, drive_frames, open_virtual_sender
from headingkit.canbus.logfiles import read_log
from headingkit.canbus.settings import CanSettings
from headingkit.errors import SourceError
from headingkit.gnss import GnssFixes

if TYPE_CHECKING:
    from headingkit.canbus.faults import FaultSchedule


class ImuDecoder:
    """Frames → samples, single-threaded: decoder + assembler with their counters.

    GNSS fixes (when ``settings.gnss`` is configured) are collected on the side: :meth:`take_gnss`.
    """

    def __init__(self, settings: CanSettings, *, database: Any = None) -> None:
        self.settings = settings
        self.decoder = FrameDecoder(settings, database=database)
        self.clock = ClockBridge(self.decoder.counter_continues)
        self.assembler = SampleAssembler(settings)
        self.gnss = GnssAssembler(settings.gnss) if settings.gnss is not None else None

    def feed(self, msg: can.Message) -> ImuSample | None:
        """One frame in (its timestamp bridged over host clock steps, :mod:`headingkit.canbus.clock`); a sample
        out when the frame completes one (a gyro frame)."""
        self.clock.bridge(msg)
        reading = self.decoder.decode(msg)
        if reading is None:
            return None
        if reading.sensor in GNSS_SENSORS:
            if self.gnss is not None:
                self.gnss.push(reading)
            return None
        return self.assembler.push(reading)

    def take_gnss(self) -> GnssFixes:
        """The GNSS fixes decoded since the last call (empty without a GNSS receiver)."""
        return self.gnss.take() if self.gnss is not None else GnssFixes.empty()

    def feed_many(self, messages: Iterable[can.Message]) -> list[ImuSample]:
        """All samples of a batch of frames."""
        out = []
        for msg in messages:
            s = self.feed(msg)
            if s is not None:
                out.append(s)
        return out

    def status(self) -> dict[str, Any]:
        """Frame and sample counters plus the stale sensors (at the newest frame time)."""
        out: dict[str, Any] = {
            "frames": self.decoder.counters.as_dict(),
            "samples": self.assembler.counters.as_dict(),
            "stale": list(self.assembler.stale_sensors()),
            "frozen": list(self.assembler.frozen_sensors()),
            "clock_steps": self.clock.steps,
        }
        if self.gnss is not None:
            out["gnss"] = {"fixes": self.gnss.fixes, "last_fix_t": self.gnss.last_t}
        return out


class ImuListener(can.Listener):
    """The python-can listener of a live source: hands every frame to the consumer, decoding nothing.

    The notifier's thread only appends the frame to ``inbox`` (a deque; the consumer decodes whole blocks of frames
    in its own thread, where the decoder runs warm instead of once per wake-up). A live bus cannot wait: when the
    consumer falls behind by ``max_frames``, the oldest frame is dropped and counted. With ``block=True``
    (simulation) the listener waits for room instead — lossless back-pressure on the emitter.
    """

    def __init__(self, *, max_frames: int, block: bool = False) -> None:
        self.inbox: collections.deque[can.Message] = collections.deque()
        self.max_frames = max_frames
        self.block = block
        self.dropped = 0
        self.max_queued = 0  # the most frames ever waiting for the consumer (the queue's high-water mark)
        self.bus_errors = 0
        self.listener_errors = 0
        self.last_error: str = ""
        self.failed = threading.Event()
        self.arrived = threading.Event()  # set when a frame lands in an empty inbox
        self.room = threading.Event()  # set by the consumer after draining (block mode)
        self._stopped = threading.Event()

    def on_message_received(self, msg: can.Message) -> None:
        inbox = self.inbox
        if len(inbox) >= self.max_frames:
            if self.block:
                while len(inbox) >= self.max_frames and not self._stopped.is_set():
                    self.room.clear()
                    self.room.wait(0.05)
            else:
                try:
                    inbox.popleft()
                    self.dropped += 1
                except IndexError:
                    pass
        was_empty = not inbox
        inbox.append(msg)
        if len(inbox) > self.max_queued:
            self.max_queued = len(inbox)
        if was_empty:
            self.arrived.set()

    def take(self) -> list[can.Message]:
        """Every frame received so far, in order (consumer side)."""
        inbox = self.inbox
        out = []
        try:
            while True:
                out.append(inbox.popleft())
        except IndexError:
            pass
        if self.block:
            self.room.set()
        return out

    def on_error(self, exc: Exception) -> None:
        """Called by the notifier when receiving failed: the bus is considered lost."""
        self.bus_errors += 1
        self.last_error = f"bus: {type(exc).__name__}: {exc}"
        self.failed.set()
        self.arrived.set()  # wake the consumer so that it reconnects now
        self._stopped.wait(0.05)  # the notifier retries recv immediately; do not spin

    def stop(self) -> None:
        self._stopped.set()
        self.room.set()


def bus_fix_hint(settings: CanSettings) -> str:
    """How to bring the interface up (socketcan), for error messages."""
    if settings.interface == "socketcan":
        ch = settings.channel
        return (
            f"bring the interface up with `sudo ip link set {ch} up type can bitrate {settings.bitrate}` "
            f"(or for a virtual test bus: `sudo modprobe vcan && sudo ip link add dev {ch} type vcan && "
            f"sudo ip link set {ch} up`)"
        )
    return f"check that the {settings.interface} adapter is connected and its driver is installed"


def open_bus(settings: CanSettings, **kwargs: Any) -> can.BusABC:
    """``can.Bus(interface=..., channel=...)`` with every failure turned into a :class:`SourceError` with the fix."""
    options: dict[str, Any] = dict(kwargs)
    if settings.interface not in ("socketcan", "virtual"):
        options.setdefault("bitrate", settings.bitrate)
    where = f"CAN interface {settings.interface!r} channel {settings.channel!r}"
    if settings.interface == "socketcan" and not hasattr(socket, "PF_CAN"):
        raise SourceError(f"cannot open {where}: SocketCAN needs Linux (this system has no PF_CAN sockets)")
    try:
        return can.Bus(interface=settings.interface, channel=settings.channel, **options)
    except can.CanInterfaceNotImplementedError as err:
        raise SourceError(f"cannot open {where}: {err}; install its python-can backend or pick another") from err
    except (OSError, can.CanError, ValueError) as err:
        raise SourceError(f"cannot open {where}: {err}; {bus_fix_hint(settings)}") from err
    except Exception as err:  # third-party backends raise anything
        raise SourceError(f"cannot open {where}: {type(err).__name__}: {err}; {bus_fix_hint(settings)}") from err


class BurstReceiver:
    """What the Notifier reads from: the bus, taken in bursts (one wake-up per ``interval_s``, not per frame).

    ``recv`` hands out the frames of the current burst; when it is used up, it waits for the rest of the interval
    (the driver — socketcan's socket buffer, the virtual bus's queue — keeps the frames meanwhile), drains every
    frame waiting without blocking, and blocks on the bus only when none came (an idle bus costs no wake-ups).
    Errors of the bus propagate to the Notifier as they would from the bus itself.
    """

    MAX_BURST = 4096

    def __init__(self, bus: can.BusABC, interval_s: float) -> None:
        self.bus = bus
        self.interval_s = interval_s
        self.channel_info = getattr(bus, "channel_info", "")
        self._pending: collections.deque[can.Message] = collections.deque()
        self._next = time.monotonic()

    def fileno(self) -> int:
        raise NotImplementedError  # the Notifier then uses its receive thread (asyncio would bypass the bursts)

    def recv(self, timeout: float | None = None) -> can.Message | None:
        pending = self._pending
        if pending:
            return pending.popleft()
        now = time.monotonic()
        wait = self._next - now
        if wait > 0.0:
            time.sleep(wait if timeout is None else min(wait, timeout))
        self._next = max(now, self._next) + self.interval_s
        bus = self.bus
        while len(pending) < self.MAX_BURST:
            msg = bus.recv(0.0)
            if msg is None:
                break
            pending.append(msg)
        if pending:
            return pending.popleft()
        return bus.recv(timeout)


class CanSource:
    """An iterator of :class:`ImuSample` from a live bus, a replay or a simulation (use the ``open_*`` functions).

    Attributes:
        imu: the :class:`ImuDecoder` with all counters.
        bus: the receiving bus (live and simulation), e.g. to publish heading output on; ``None`` for replays.
    """

    def __init__(
        self,
        imu: ImuDecoder,
        *,
        bus_factory: Any = None,
        frames: Iterable[can.Message] | None = None,
        emitter: BusEmitter | None = None,
        block: bool = False,
        keep_frames: bool = False,
        name: str = "",
    ) -> None:
        self.imu = imu
        self.name = name
        self.bus: can.BusABC | None = None
        self.reconnects = 0
        self._bus_factory = bus_factory
        self._frames = iter(frames) if frames is not None else None
        self._emitter = emitter
        self._listener: ImuListener | None = None
        self._notifier: can.Notifier | None = None
        self._block = block
        self._raw: collections.deque[can.Message] | None = collections.deque() if keep_frames else None
        self._state = "replay" if frames is not None else "running"
        self._closed = False
        self._lost_since = math.nan
        self._next_attempt = 0.0
        self._backoff = min(0.5, imu.settings.reconnect_max_s)
        if bus_factory is not None:
            self._connect(first=True)

    # -------------------------------------------------------------------------------------------- life cycle
    def _connect(self, *, first: bool) -> None:
        bus = self._bus_factory()  # raises SourceError (first time: to the caller)
        self.bus = bus
        # queue_size samples of the busiest profile (gyro, accel, mag, speed frames per sample)
        self._listener = ImuListener(max_frames=4 * self.imu.settings.queue_size, block=self._block)
        batch_s = self.imu.settings.receive_batch_ms / 1000.0
        reader: Any = BurstReceiver(bus, batch_s) if batch_s > 0.0 else bus
        self._notifier = can.Notifier(reader, [self._listener], timeout=0.1)
        self._state = "running"
        if not first:
            self.reconnects += 1

    def _disconnect(self) -> None:
        if self._listener is not None:
            self._listener.stop()
        if self._notifier is not None:
            self._notifier.stop(timeout=1.0)
            self._notifier = None
        if self.bus is not None:
            try:
                self.bus.shutdown()
            except Exception:  # already broken; nothing more to do
                pass
            self.bus = None

    def close(self) -> None:
        """Stop threads and release the bus (idempotent)."""
        if self._closed:
            return
        self._closed = True
        if self._emitter is not None:
            self._emitter.stop()
        self._disconnect()
        if self._emitter is not None:
            self._emitter.join(timeout=2.0)
            sender = self._emitter.bus
            sender.shutdown()
        self._state = "closed"

    def __enter__(self) -> CanSource:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------------------------------------ reading
    def _supervise(self) -> None:
        listener = self._listener
        if self._bus_factory is None:
            return
        if listener is not None and listener.failed.is_set() and self._state == "running":
            self._state = "reconnecting"
            self._lost_since = time.monotonic()
            self._disconnect()
            self._listener = listener  # keep its counters visible
            self._next_attempt = time.monotonic()
            self._backoff = min(0.5, self.imu.settings.reconnect_max_s)
        if self._state == "reconnecting" and time.monotonic() >= self._next_attempt:
            try:
                old = self._listener
                self._connect(first=False)
                if old is not None and self._listener is not None:
                    self._listener.bus_errors = old.bus_errors
                    self._listener.dropped = old.dropped
                    self._listener.last_error = old.last_error
                    self._listener.listener_errors = old.listener_errors
            except SourceError as err:
                if self._listener is not None:
                    self._listener.last_error = str(err)
                self._next_attempt = time.monotonic() + self._backoff
                self._backoff = min(self._backoff * 2.0, self.imu.settings.reconnect_max_s)

    def _simulation_finished(self) -> bool:
        em = self._emitter
        if em is None or not em.done.is_set():
            return False
        if em.error is not None:
            raise SourceError(f"simulation emitter failed: {em.error}") from em.error
        last = self.imu.assembler.last_gyro_t
        # Every frame was sent; finished once the last gyro frame has been decoded (or the bus went quiet).
        queued = self._listener is not None and bool(self._listener.inbox)
        return not queued and (last >= em.last_timestamp or self.imu.decoder.counters.frames >= em.sent)

    def read(self, timeout_s: float = 0.1) -> list[ImuSample]:
        """Samples available now, waiting up to ``timeout_s`` for the first; ``[]`` on timeout.

        The end of a replay or simulation is signalled by :attr:`finished` (iteration stops by itself).
        """
        if self._frames is not None:
            out: list[ImuSample] = []
            consumed = 0
            for msg in itertools.islice(self._frames, 2000):
                consumed += 1
                if self._raw is not None:
                    self._raw.append(msg)
                s = self.imu.feed(msg)
                if s is not None:
                    out.append(s)
            if consumed < 2000:
                self._state = "ended"
            return out
        self._supervise()
        listener = self._listener
        if listener is None:
            time.sleep(timeout_s)
            return []
        if not listener.inbox and timeout_s > 0.0:
            listener.arrived.wait(timeout_s)
        listener.arrived.clear()
        frames = listener.take()
        if self._raw is not None:
            self._raw.extend(frames)
        out = []
        feed = self.imu.feed
        for msg in frames:
            try:
                sample = feed(msg)
            except Exception as err:  # a decoder bug must not stop the heading: count it, keep going
                listener.listener_errors += 1
                listener.last_error = f"decoder: {type(err).__name__}: {err}"
                continue
            if sample is not None:
                out.append(sample)
        if not out and self._simulation_finished():
            self._state = "ended"
        return out

    def take_gnss(self) -> GnssFixes:
        """GNSS fixes decoded since the last call (in the consumer's thread, like the samples)."""
        return self.imu.take_gnss()

    def take_frames(self) -> list[can.Message]:
        """Raw frames received since the last call, in arrival order (only with ``keep_frames=True``; for
        ``/can/rx``). Frames up to the newest returned sample are always included."""
        raw = self._raw
        if raw is None:
            return []
        out = []
        while True:
            try:
                out.append(raw.popleft())
            except IndexError:
                return out

    @property
    def finished(self) -> bool:
        """True once a replay or simulation has delivered its last sample."""
        return self._state in ("ended", "closed")

    def __iter__(self) -> Iterator[ImuSample]:
        if self._frames is not None:  # replay: decode in this thread, lazily
            for msg in self._frames:
                if self._raw is not None:
                    self._raw.append(msg)
                s = self.imu.feed(msg)
                if s is not None:
                    yield s
            self._state = "ended"
            return
        while not self.finished:
            yield from self.read(0.1)

    def status(self) -> dict[str, Any]:
        """State (``running``/``reconnecting``/``replay``/``ended``/``closed``), counters, stale sensors."""
        out = self.imu.status()
        listener = self._listener
        out.update(
            {
                "source": self.name,
                "state": self._state,
                "reconnects": self.reconnects,
                "queued_frames": 0 if listener is None else len(listener.inbox),
                "max_queued_frames": 0 if listener is None else listener.max_queued,
                "queue_limit": 0 if listener is None else listener.max_frames,
                "dropped_frames": 0 if listener is None else listener.dropped,
                "bus_errors": 0 if listener is None else listener.bus_errors,
                "listener_errors": 0 if listener is None else listener.listener_errors,
                "last_error": "" if listener is None else listener.last_error,
            }
        )
        if self._state == "reconnecting":
            out["lost_for_s"] = time.monotonic() - self._lost_since
        return out


# ---------------------------------------------------------------------------------------------------- openers
def open_source(settings: CanSettings, *, keep_frames: bool = False, **bus_kwargs: Any) -> CanSource:
    """Open the live bus of ``settings`` and start receiving (raises :class:`SourceError` with the fix).

    ``keep_frames=True`` keeps every raw frame for :meth:`CanSource.take_frames` (recording ``/can/rx``).
    """
    imu = ImuDecoder(settings)
    return CanSource(
        imu,
        bus_factory=lambda: open_bus(settings, **bus_kwargs),
        keep_frames=keep_frames,
        name=f"{settings.interface}:{settings.channel}",
    )


def open_replay(
    path: str | os.PathLike[str] | None,
    settings: CanSettings,
    *,
    realtime: bool = False,
    frames: Iterable[can.Message] | None = None,
    keep_frames: bool = False,
) -> CanSource:
    """Replay a CAN log (``.asc``/``.blf``/``.log``/…) or any frame iterable (e.g. ``/can/rx`` from MCAP).

    As fast as possible by default (decoded in the caller's thread, deterministic); ``realtime=True`` sleeps to
    reproduce the recorded timing (python-can ``MessageSync``).
    """
    imu = ImuDecoder(settings)
    if frames is None:
        if path is None:
            raise SourceError("open_replay needs a log file path or frames")
        frames = read_log(path)
    if realtime:
        frames = can.MessageSync(frames, timestamps=True, skip=60.0)
    return CanSource(imu, frames=frames, keep_frames=keep_frames, name=str(path) if path is not None else "frames")


_SIM_COUNTER = itertools.count()


def open_simulation(
    drive: SensorSeries | SensorChunks,
    settings: CanSettings | None = None,
    *,
    realtime: bool = False,
    t0: float | None = None,
    accel_divider: int = 1,
    mag_divider: int = 1,
    speed_divider: int = 10,
    channel: str | None = None,
    keep_frames: bool = False,
    name: str = "simulation",
    background_load: float = 0.0,
    background_seed: int = 0,
    faults: FaultSchedule | None = None,
) -> CanSource:
    """Emit a drive (e.g. a simulated one) as CAN frames onto a python-can ``virtual`` bus, received through the
    full path.

    Args:
        drive: the samples to send (a :class:`~headingkit.canbus.emitter.SensorSeries`, e.g. a simulated drive), or
            consecutive pieces of them (:data:`~headingkit.canbus.emitter.SensorChunks`, made as they are sent).
        settings: decoding settings (profile, DBC); interface/channel are replaced by a private virtual channel.
            Default: the shipped DBC profile.
        realtime: pace frames at wall-clock speed (otherwise as fast as the consumer reads — lossless).
        t0: timestamp of vehicle time 0, s (default 0, or ``time.time()`` when ``realtime``).
        accel_divider, mag_divider: send those sensors every n-th sample only.
        speed_divider: send the speed (only when ``settings.speed`` is set) every n-th sample, default 10 (20 Hz at
            200 Hz); 0 = no speed frames.
        channel: virtual channel name (default: a fresh private one).
        keep_frames: keep raw frames for :meth:`CanSource.take_frames`.
        name: the source's name in its status (e.g. ``simulation:drive``).
        background_load: J1939-like traffic of the vehicle's other controllers on the same bus, frames/s (0: none;
            see :mod:`headingkit.canbus.background`); ``background_seed`` its identifiers, phases and payloads.
        faults: sensor and clock faults applied to the frames as they are sent (:mod:`headingkit.canbus.faults`).
    """
    base = settings or CanSettings(interface="virtual", channel="headingkit-sim")
    ch = channel or f"headingkit-sim-{os.getpid()}-{next(_SIM_COUNTER)}"
    sim_settings = dataclasses.replace(base, interface="virtual", channel=ch)
    db = load_dbc(sim_settings.dbc_file)
    imu = ImuDecoder(sim_settings, database=db)
    start = (time.time() if realtime else 0.0) if t0 is None else t0
    frames = drive_frames(
        drive,
        sim_settings,
        t0=start,
        accel_divider=accel_divider,
        mag_divider=mag_divider,
        speed_divider=speed_divider,
        database=db,
    )
    if background_load:
        from headingkit.canbus.background import BackgroundTraffic, with_background

        traffic = BackgroundTraffic.make(background_load, seed=background_seed)
        frames = with_background(frames, traffic, seed=background_seed)
    if faults is not None:
        from headingkit.canbus.faults import with_bus_faults

        frames = with_bus_faults(frames, faults, t0=start, settings=sim_settings, database=db)

    def factory() -> can.BusABC:
        return open_bus(sim_settings, rx_queue_size=4096)

    source = CanSource(imu, bus_factory=factory, block=True, keep_frames=keep_frames, name=name)
    sender = open_virtual_sender(ch)
    emitter = BusEmitter(sender, frames, realtime=realtime)
    source._emitter = emitter
    emitter.start()
    return source


def replay_samples(
    path: str | os.PathLike[str] | Path, settings: CanSettings
) -> tuple[list[ImuSample], dict[str, Any]]:
    """Convenience: every sample of a log file and the final status."""
    with open_replay(path, settings) as src:
        samples = list(src)
        return samples, src.status()
