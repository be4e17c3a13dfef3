"""``headingkit run --foxglove``: a live session seen by headless viewers, against the recording it made.

One paced simulated run (``--simulate --realtime --foxglove --foxglove-port 0``) in a subprocess, as a user starts
it, with two viewers speaking the Foxglove WebSocket protocol (tests/cli/ws_viewer.py): one subscribes to
``/heading`` and reads everything; the other subscribes to every topic and then stalls — connected, never reading —
for 20 s before it disconnects, while the run goes on.
"""

from __future__ import annotations

import json
import math
import re
import subprocess
import sys
import threading
from pathlib import Path
from typing import Any

import pytest
from mcap.reader import make_reader
from mcap.records import Schema
from mcap_ros2.decoder import DecoderFactory
from ws_viewer import Viewer

from headingkit.recording import read_messages, read_tables

pytest.importorskip("foxglove", reason="the live extra (foxglove-sdk) is part of the test extra")
pytestmark = pytest.mark.slow

RUN_S = 24.0
"""The paced run's length, s of vehicle (= wall) time: the 20 s stall, plus the start and some run after it."""
STALL_S = 20.0
BACKGROUND = 3200.0
"""Other controllers' frames on the bus, frames/s (a busy truck bus): with them the staller's 20 s of every topic
are more than the kernel's socket buffers hold (4 MB here), so the server itself has to cope with a full viewer."""
RATE_HZ = 200
URL_LINE = re.compile(r"^foxglove: live at (ws://\S+)")


def _start(log_dir: Path) -> tuple[subprocess.Popen[str], str]:
    """Start the run; return it and the URL it prints on stderr (waiting at most 60 s for it)."""
    cmd = [sys.executable, "-c", "from headingkit.cli import main; main()", "run", "--simulate", "--realtime",
           "--duration", str(RUN_S), "--seed", "4", "--background-load", str(BACKGROUND),
           "--foxglove", "--foxglove-port", "0", "--log-dir", str(log_dir), "--json"]  # fmt: skip
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert proc.stderr is not None
    found: list[str] = []
    first_line = threading.Event()

    def read_first() -> None:
        assert proc.stderr is not None
        found.append(proc.stderr.readline())
        first_line.set()

    threading.Thread(target=read_first, daemon=True).start()
    if not first_line.wait(60.0):
        proc.kill()
        pytest.fail("run --foxglove printed no URL within 60 s")
    match = URL_LINE.match(found[0])
    if match is None:
        proc.kill()
        pytest.fail(f"the first stderr line is not the URL: {found[0]!r}")
    return proc, match.group(1)


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    log_dir = tmp_path_factory.mktemp("live") / "logs"
    proc, url = _start(log_dir)
    watcher = Viewer(url, ["/heading"])
    staller = Viewer(url, None, stall_s=STALL_S)
    threads = [threading.Thread(target=v.run, daemon=True) for v in (watcher, staller)]
    for t in threads:
        t.start()
    stdout, stderr = proc.communicate(timeout=RUN_S + 120)
    for t in threads:
        t.join(30.0)
    summary = json.loads(stdout) if proc.returncode == 0 else {}
    return {"url": url, "code": proc.returncode, "stderr": stderr, "summary": summary, "watcher": watcher.received,
            "staller": staller.received, "recordings": [Path(p) for p in summary.get("recordings", [])]}  # fmt: skip


def _recorded_channels(paths: list[Path]) -> dict[str, tuple[str, str, str, bytes]]:
    """Each recorded topic's (message encoding, schema name, schema encoding, schema data)."""
    out = {}
    for path in paths:
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None
        for channel in summary.channels.values():
            schema = summary.schemas[channel.schema_id]
            out[channel.topic] = (channel.message_encoding, schema.name, schema.encoding, schema.data)
    return out


def _message_count(paths: list[Path]) -> int:
    total = 0
    for path in paths:
        with path.open("rb") as f:
            summary = make_reader(f).get_summary()
        assert summary is not None and summary.statistics is not None
        total += summary.statistics.message_count
    return total


def test_the_run_prints_its_url_once_and_finishes(session: dict[str, Any]) -> None:
    assert session["code"] == 0, session["stderr"]
    assert session["summary"]["foxglove"]["url"] == session["url"]
    assert session["stderr"].strip() == "", "the URL is printed once, at the start; the SDK's messages go to /log"
    assert session["summary"]["samples"] == round(RUN_S * RATE_HZ) + 1


def test_every_live_topic_is_advertised_with_the_recordings_schema(session: dict[str, Any]) -> None:
    received = session["watcher"]
    assert received.subprotocol in ("foxglove.sdk.v1", "foxglove.websocket.v1")
    assert received.server_info.get("name") == "headingkit"
    live = {
        topic: (c["encoding"], c["schemaName"], c["schemaEncoding"], c["schema"].encode("utf-8"))
        for topic, c in received.channels.items()
    }
    recorded = _recorded_channels(session["recordings"])
    assert {"/heading", "/can/rx", "/tf", "/ekf/state", "/mag/calibrated", "/truth/pose"} <= set(live)
    assert live == recorded


def test_the_heading_stream_holds_the_recordings_messages(session: dict[str, Any]) -> None:
    """≥ 90 % of the /heading messages the recording holds over the viewer's interval, decoded with the advertised
    schema by an independent CDR decoder, with the recorded values."""
    received = session["watcher"]
    live = received.messages.get("/heading", [])
    assert live, f"the viewer got no /heading message ({received.errors})"
    channel = received.channels["/heading"]
    schema = Schema(id=1, name=channel["schemaName"], encoding=channel["schemaEncoding"],
                    data=channel["schema"].encode("utf-8"))  # fmt: skip
    decode = DecoderFactory().decoder_for(channel["encoding"], schema)
    assert decode is not None
    first, last = live[0][0], live[-1][0]
    # the viewer must have watched most of the run, so that 90 % of its interval means something
    assert (last - first) / 1e9 >= RUN_S - 6.0
    recorded = {m.t_ns: m.data for m in read_messages(session["recordings"], topics=["/heading"])}
    in_interval = [t for t in recorded if first <= t <= last]
    matched = [(t, data) for t, data in live if t in recorded]
    assert len(matched) == len(live), "every live message is one of the recording's"
    assert len(matched) >= 0.9 * len(in_interval)
    for t, data in matched:
        msg, want = decode(data), recorded[t]
        assert msg.timestamp.sec * 1_000_000_000 + msg.timestamp.nanosec == t
        for name in ("heading_deg", "true_heading_deg", "heading_sigma_deg", "roll_deg", "pitch_deg"):
            got = getattr(msg, name)
            assert got == want[name] or (math.isnan(got) and math.isnan(want[name])), (t, name)
        assert bool(msg.flags.mag_rejected) == want["flags"]["mag_rejected"]
        assert bool(msg.flags.at_rest) == want["flags"]["at_rest"]


def test_a_stalled_viewer_costs_the_recording_nothing(session: dict[str, Any]) -> None:
    """The staller subscribed to every topic and read nothing for 20 s: the recording holds every sample and every
    frame, no block took longer than its budget, and the staller really fell behind (it got a fraction of what was
    published: the server dropped the rest for it, not for the recording or the other viewer)."""
    summary = session["summary"]
    staller = session["staller"]
    assert set(staller.channels) >= {"/heading", "/can/rx"}, staller.errors
    tables = read_tables(session["recordings"], ["/imu/raw", "/heading", "/can/rx"])
    assert len(tables["/imu/raw"]) == len(tables["/heading"]) == summary["samples"] == round(RUN_S * RATE_HZ) + 1
    assert len(tables["/can/rx"]) == summary["frames"]
    latency = summary["block_latency"]
    assert latency["blocks"] >= RUN_S / 0.1 * 0.8
    assert latency["over_budget"] == 0 and latency["max_ms"] < latency["budget_ms"], latency
    got = sum(len(v) for v in staller.messages.values())
    published = _message_count(session["recordings"])
    assert got < 0.7 * published, f"the stalled viewer was not stalled: it got {got} of {published} messages"


def test_viewers_coming_and_going_are_logged_not_fatal(session: dict[str, Any]) -> None:
    logs = [m.data["message"] for m in read_messages(session["recordings"], topics=["/log"])]
    connected = [text for text in logs if re.match(r"Foxglove viewer \d+ connected", text)]
    left = [text for text in logs if re.match(r"Foxglove viewer \d+ left", text)]
    assert len(connected) == 2, logs
    assert len(left) >= 1, "the staller disconnected mid-run"
    assert session["summary"]["foxglove"]["viewers_seen"] == 2
    assert session["summary"]["stopped_by"] == "end of data"


def test_the_live_status_of_the_summary_counts_what_was_sent(session: dict[str, Any]) -> None:
    fox = session["summary"]["foxglove"]
    assert fox["messages_sent"] >= len(session["watcher"].messages["/heading"])
    assert fox["messages_dropped"] == 0, "a paced run never fills the live queue"
    assert 0 <= fox["max_queued"] <= fox["queue_limit"]
