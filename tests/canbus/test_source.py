"""Sources: live virtual bus, simulation over the virtual bus, log replay, socketcan, reconnection."""

from __future__ import annotations

import itertools
import socket
import time
from pathlib import Path

import can
import jsonschema
import numpy as np
import pytest
from can.interfaces.virtual import VirtualBus

from headingkit.canbus import (
    CanSettings,
    ImuDecoder,
    ImuSample,
    drive_frames,
    open_replay,
    open_simulation,
    open_source,
    write_log,
)
from headingkit.canbus.source import CanSource, open_bus
from headingkit.errors import SourceError
from headingkit.recording.topics import get_topic
from headingkit.simulation import SimulatedDrive, simulate

_channels = itertools.count()


def _channel() -> str:
    return f"hk-test-{next(_channels)}"


def _same_samples(a: list[ImuSample], b: list[ImuSample], *, t_tol: float = 0.0) -> None:
    assert len(a) == len(b)
    for x, y in zip(a, b, strict=True):
        assert abs(x.t - y.t) <= t_tol
        assert np.array_equal(x.gyr, y.gyr) and np.array_equal(x.acc, y.acc) and np.array_equal(x.mag, y.mag)
        assert x.flags == y.flags


def _drain(source: CanSource, n: int, timeout_s: float = 5.0) -> list[ImuSample]:
    out: list[ImuSample] = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        out.extend(source.read(0.05))
    return out


def test_virtual_bus_round_trip(drive: SimulatedDrive, dbc_frames, dbc_samples) -> None:
    ch = _channel()
    settings = CanSettings(interface="virtual", channel=ch)
    frames = dbc_frames[:600]  # 1 s: 200 samples
    with open_source(settings) as source, can.Bus(interface="virtual", channel=ch, preserve_timestamps=True) as tx:
        for msg in frames:
            tx.send(msg)
        tx.send(can.Message(timestamp=frames[-1].timestamp, is_error_frame=True))
        tx.send(can.Message(timestamp=frames[-1].timestamp, arbitration_id=0x555, data=b"\x01"))
        got = _drain(source, 200)
        time.sleep(0.05)  # let the receive thread count the two trailing frames
        status = source.status()
    _same_samples(got, dbc_samples[:200])
    assert status["state"] == "running"
    assert status["frames"]["accepted"] == 600
    assert status["frames"]["rejected"]["error_frame"] == 1 and status["frames"]["rejected"]["unknown_id"] == 1
    assert status["dropped_frames"] == 0 and status["bus_errors"] == 0


@pytest.mark.parametrize("profile", ["dbc", "j1939"])
def test_simulation_over_virtual_bus_equals_direct_decode(drive: SimulatedDrive, profile: str) -> None:
    settings = CanSettings(interface="virtual", channel="unused", profile=profile)
    direct = ImuDecoder(settings).feed_many(drive_frames(drive, settings))
    with open_simulation(drive, settings) as source:
        got = list(source)
        status = source.status()
    _same_samples(got, direct)
    assert status["state"] in ("ended", "closed") and status["frames"]["rejected"]["unknown_id"] == 0


def test_simulation_realtime_is_paced() -> None:
    short = simulate("drive", duration_s=0.5, seed=2)
    start = time.perf_counter()
    with open_simulation(short, realtime=True) as source:
        got = list(source)
    elapsed = time.perf_counter() - start
    assert len(got) == len(short)
    assert elapsed >= 0.45  # 0.5 s of vehicle time at wall-clock speed (sleep granularity ~ms)
    assert got[0].t > 1e9  # realtime stamps look like a live bus (epoch seconds)


@pytest.mark.parametrize("suffix", [".asc", ".log", ".blf"])
def test_replay_of_written_log_gives_the_same_samples(
    tmp_path: Path,
    dbc_frames,
    dbc_samples,
    dbc_settings: CanSettings,
    suffix: str,
) -> None:
    path = tmp_path / f"drive{suffix}"
    assert write_log(path, dbc_frames) == len(dbc_frames)
    with open_replay(path, dbc_settings) as source:
        got = list(source)
        assert source.finished and source.status()["state"] == "ended"
    # Text logs store microseconds (.asc, candump .log); values are exact.
    _same_samples(got, dbc_samples, t_tol=1e-6)


def test_replay_read_in_chunks_and_realtime(tmp_path: Path, dbc_frames, dbc_samples, dbc_settings) -> None:
    path = tmp_path / "short.log"
    write_log(path, dbc_frames[:120])  # 40 samples = 0.195 s
    src = open_replay(path, dbc_settings)
    chunks: list[ImuSample] = []
    while not src.finished:
        chunks.extend(src.read())
    _same_samples(chunks, dbc_samples[:40], t_tol=1e-6)
    start = time.perf_counter()
    with open_replay(path, dbc_settings, realtime=True) as source:
        got = list(source)
    assert time.perf_counter() - start >= 0.18
    _same_samples(got, dbc_samples[:40], t_tol=1e-6)


def test_replay_from_frames_iterable(dbc_frames, dbc_samples, dbc_settings) -> None:
    with open_replay(None, dbc_settings, frames=iter(dbc_frames)) as source:
        got = list(source)
    assert len(got) == len(dbc_samples)
    _same_samples(got, dbc_samples)


def test_unknown_interface_is_a_source_error() -> None:
    with pytest.raises(SourceError, match="nope"):
        open_source(CanSettings(interface="nope", channel="x"))


@pytest.mark.skipif(not hasattr(socket, "PF_CAN"), reason="SocketCAN needs Linux PF_CAN sockets")
def test_socketcan_path() -> None:
    vcan = Path("/sys/class/net/vcan0")
    if vcan.exists():  # a real virtual CAN interface: full round trip through the kernel
        settings = CanSettings(interface="socketcan", channel="vcan0")
        drive = simulate("drive", duration_s=0.2, seed=1)
        frames = list(drive_frames(drive, settings))
        with open_source(settings) as source, can.Bus(interface="socketcan", channel="vcan0") as tx:
            for msg in frames:
                tx.send(msg)
            got = _drain(source, len(drive))
        assert len(got) == len(drive)
    else:  # no such interface (or no CAN in this kernel): the error names the fix
        with pytest.raises(SourceError) as info:
            open_source(CanSettings(interface="socketcan", channel="can0", bitrate=250_000))
        msg = str(info.value)
        assert "socketcan" in msg and "can0" in msg
        assert "ip link set can0 up type can bitrate 250000" in msg


class _FlakyBus(VirtualBus):
    """A virtual bus whose first receive calls fail like a lost link."""

    def __init__(self, *args, failures: int = 3, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.failures = failures

    def recv(self, timeout: float | None = None) -> can.Message | None:
        if self.failures > 0:
            self.failures -= 1
            raise can.CanOperationError("link down")
        return super().recv(timeout)


def test_bus_lost_reconnects_with_backoff(dbc_frames, dbc_samples) -> None:
    ch = _channel()
    settings = CanSettings(interface="virtual", channel=ch, reconnect_max_s=0.2)
    attempts = {"n": 0}

    def factory() -> can.BusABC:
        attempts["n"] += 1
        if attempts["n"] == 1:
            return _FlakyBus(channel=ch)
        if attempts["n"] == 2:
            raise SourceError("adapter unplugged")  # the first reconnection attempt fails too
        return open_bus(settings)

    source = CanSource(ImuDecoder(settings), bus_factory=factory, name="flaky")
    try:
        deadline = time.monotonic() + 5.0
        states = set()
        while source.reconnects == 0 and time.monotonic() < deadline:
            source.read(0.02)
            states.add(source.status()["state"])
        assert source.reconnects == 1 and "reconnecting" in states
        with can.Bus(interface="virtual", channel=ch, preserve_timestamps=True) as tx:
            for msg in dbc_frames[:30]:
                tx.send(msg)
            got = _drain(source, 10)
        _same_samples(got, dbc_samples[:10])
        status = source.status()
        assert (status["bus_errors"] >= 1 and "link down" in status["last_error"]) or status["reconnects"] == 1
    finally:
        source.close()
    assert attempts["n"] == 3


def test_keep_frames_and_records_round_trip(drive: SimulatedDrive, dbc_settings: CanSettings) -> None:
    from headingkit.canbus import frame_to_record, frames_from_records

    with open_simulation(drive, dbc_settings, keep_frames=True) as source:
        samples: list[ImuSample] = []
        frames: list[can.Message] = []
        while not source.finished:
            samples.extend(source.read(0.05))
            frames.extend(source.take_frames())
        frames.extend(source.take_frames())
    assert len(samples) == len(drive) and len(frames) == 3 * len(drive)
    records = [frame_to_record(m) for m in frames]
    schema = get_topic("/can/rx").schema
    for t_ns, record in records[:50]:  # the recording stage's /can/rx contract (the Recorder adds the timestamp)
        jsonschema.validate({"timestamp": {"sec": t_ns // 10**9, "nsec": t_ns % 10**9}, **record}, schema)
    with open_replay(None, dbc_settings, frames=frames_from_records(records)) as replay:
        _same_samples(list(replay), samples, t_tol=1e-9)
