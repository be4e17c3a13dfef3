"""The live stream (recording/live.py) beside the recorder: the file's bytes on the wire, the bounded queue, errors."""

from __future__ import annotations

import logging
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from mcap.reader import make_reader
from ws_viewer import Viewer

from headingkit.errors import ConfigError
from headingkit.recording import Recorder, RecordingSettings, stamp
from headingkit.recording.fanout import FanOut
from headingkit.recording.live import LiveStream, MissingLiveExtraError
from headingkit.recording.settings import FoxgloveSettings

pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is part of the test extra")

T0 = 1_767_225_600_000_000_000
STEP = 5_000_000  # 200 Hz


def _heading_columns(n: int, rng: np.random.Generator) -> dict[str, np.ndarray]:
    return {
        "heading_deg": rng.uniform(0, 360, n),
        "true_heading_deg": rng.uniform(0, 360, n),
        "heading_sigma_deg": rng.uniform(0.1, 2, n),
        "roll_deg": rng.normal(size=n),
        "pitch_deg": rng.normal(size=n),
        "flags.mag_rejected": rng.random(n) < 0.3,
    }


@pytest.fixture
def watched(tmp_path: Path) -> Iterator[tuple[LiveStream, Viewer, threading.Thread]]:
    """A started live stream (port 0, small queue) and a viewer subscribed to /heading and /log."""
    live = LiveStream(FoxgloveSettings(port=0, queue_messages=100), ["/heading", "/log"])
    live.start()
    viewer = Viewer(live.url, ["/heading", "/log"])
    thread = threading.Thread(target=viewer.run, daemon=True)
    thread.start()
    deadline = time.monotonic() + 10.0
    while live.status().watched != ("/heading", "/log"):
        assert time.monotonic() < deadline, "the viewer did not subscribe within 10 s"
        time.sleep(0.02)
    try:
        yield live, viewer, thread
    finally:
        live.close()
        thread.join(10.0)


def _settle(live: LiveStream) -> None:
    """Wait until the sender has handed everything to the server, and the server a moment to send it."""
    live.end_block()
    deadline = time.monotonic() + 10.0
    while live.status().queued and time.monotonic() < deadline:
        time.sleep(0.02)
    time.sleep(0.3)


def _recorded_bytes(paths: list[Path], topic: str) -> list[tuple[int, bytes]]:
    out = []
    for path in paths:
        with path.open("rb") as f:
            for _schema, _channel, message in make_reader(f).iter_messages(topics=[topic]):
                out.append((message.log_time, bytes(message.data)))
    return out


def test_the_viewer_gets_the_recordings_bytes(watched: Any, tmp_path: Path) -> None:
    """Fed through one FanOut, the live stream sends each message with exactly the bytes the file holds."""
    live, viewer, thread = watched
    rng = np.random.default_rng(11)
    settings = RecordingSettings(directory=str(tmp_path), fsync="never")
    with Recorder(vehicle="van", settings=settings, topics=["/heading", "/log"]) as rec:
        sink = FanOut([rec, live])
        for k in range(4):
            t_ns = T0 + STEP * np.arange(k * 20, (k + 1) * 20)
            sink.write_block("/heading", t_ns, _heading_columns(20, rng))
            sink.log("warning", f"block {k}", int(t_ns[-1]))
            sink.end_block()
        paths = rec.paths
    _settle(live)
    live.close()
    thread.join(10.0)
    for topic in ("/heading", "/log"):
        assert viewer.received.messages[topic] == _recorded_bytes(paths, topic), topic
    assert live.status().sent == 4 * 20 + 4 and live.status().dropped == 0


def test_a_full_queue_drops_the_oldest_and_counts_them(watched: Any, tmp_path: Path) -> None:
    """Blocks arriving faster than the sender runs (it sleeps until end_block) overflow the 100-message queue: the
    oldest go, counted; the recording beside it keeps every message."""
    live, viewer, thread = watched
    rng = np.random.default_rng(12)
    blocks = [T0 + STEP * np.arange(k * 50, (k + 1) * 50) for k in range(10)]
    settings = RecordingSettings(directory=str(tmp_path), fsync="never")
    with Recorder(vehicle="van", settings=settings) as rec:
        sink = FanOut([rec, live])
        for t_ns in blocks:
            sink.write_block("/heading", t_ns, _heading_columns(50, rng))
        paths = rec.paths
    _settle(live)
    st = live.status()
    live.close()
    thread.join(10.0)
    assert len(_recorded_bytes(paths, "/heading")) == 500
    assert st.sent + st.dropped == 500
    assert st.dropped >= 500 - 100 - 50  # at most the bound plus one block in flight survive
    assert st.max_queued <= 100
    got = [t for t, _ in viewer.received.messages["/heading"]]
    assert got[-50:] == blocks[-1].tolist(), "the newest block is never the one dropped"
    assert len(got) == st.sent


def test_nobody_watching_costs_no_queue(tmp_path: Path) -> None:
    with LiveStream(FoxgloveSettings(port=0), ["/heading"]) as live:
        live.write_block("/heading", T0 + STEP * np.arange(10), _heading_columns(10, np.random.default_rng(1)))
        live.write("/calibration/residual", T0, {"timestamp": stamp(T0), "field_strength": 50.0})
        st = live.status()
    assert (st.sent, st.dropped, st.max_queued, st.viewers_seen) == (0, 0, 0, 0)


def test_a_port_in_use_is_a_clear_error() -> None:
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        live = LiveStream(FoxgloveSettings(port=port))
        with pytest.raises(ConfigError, match=rf"cannot listen on 127\.0\.0\.1:{port}.*in use"):
            live.start()
        live.close()


def test_an_unknown_host_is_a_clear_error() -> None:
    with pytest.raises(ConfigError, match=r"cannot listen on no-such-host\.invalid:0"):
        LiveStream(FoxgloveSettings(host="no-such-host.invalid", port=0)).start()


def test_without_foxglove_sdk_the_message_says_how_to_install(monkeypatch: pytest.MonkeyPatch) -> None:
    import headingkit.recording.live as live_module

    def missing(name: str) -> Any:
        raise ImportError(f"No module named {name!r}")

    monkeypatch.setattr(live_module.importlib, "import_module", missing)
    with pytest.raises(MissingLiveExtraError, match=r"pip install 'headingkit\[live\]'"):
        LiveStream(FoxgloveSettings(port=0)).start()


def test_the_sdks_own_messages_go_to_the_notes_not_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    """A client that is no WebSocket viewer makes the SDK log an error: it becomes a /log note (repeats counted),
    and nothing reaches stderr, where it would break into the live status."""
    with LiveStream(FoxgloveSettings(port=0)) as live:
        for _ in range(2):
            with socket.create_connection(("127.0.0.1", live.port)) as sock:
                sock.sendall(b"GET / HTTP/1.1\r\nHost: x\r\n\r\n")  # no WebSocket upgrade
                sock.recv(1024)
        deadline = time.monotonic() + 5.0
        notes: list[tuple[str, str]] = []
        while not notes and time.monotonic() < deadline:
            time.sleep(0.05)
            notes = live.take_events()
    assert notes and all(text.startswith("Foxglove server: ") for _, text in notes), notes
    assert {level for level, _ in notes} <= {"warning", "error"}
    assert capsys.readouterr().err == ""
    assert logging.getLogger("foxglove").propagate, "the SDK's logger is given back as it was"
