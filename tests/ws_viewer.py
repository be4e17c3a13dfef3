"""A headless Foxglove viewer for the tests: the WebSocket protocol the Foxglove SDK's server speaks.

The client offers the SDK's subprotocol (``foxglove.sdk.v1``; older servers: ``foxglove.websocket.v1``), reads the
server's JSON ``serverInfo`` and ``advertise`` messages, sends ``subscribe`` for the topics it wants and decodes the
binary message-data frames: opcode ``0x01``, the subscription id (uint32 LE), the log time (uint64 LE ns), then
the message exactly as the channel encodes it.

The WebSocket framing is websockets' sans-I/O protocol over a plain socket that this module reads itself, so a
stalled viewer is exactly that: nobody takes data off its socket (a library with a reader thread would keep
draining the socket into memory).
"""

from __future__ import annotations

import json
import math
import socket
import struct
import threading
import time
from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any

from websockets.client import ClientProtocol
from websockets.frames import Frame, Opcode
from websockets.http11 import Response
from websockets.typing import Subprotocol
from websockets.uri import parse_uri

SUBPROTOCOLS = ("foxglove.sdk.v1", "foxglove.websocket.v1")
MESSAGE_DATA = 0x01
_HEADER = struct.Struct("<BIQ")


@dataclass
class Received:
    """What a viewer saw: the advertised channels by topic, and each topic's messages as (log time ns, bytes)."""

    subprotocol: str | None = None
    server_info: dict[str, Any] = field(default_factory=dict)
    channels: dict[str, dict[str, Any]] = field(default_factory=dict)
    messages: dict[str, list[tuple[int, bytes]]] = field(default_factory=dict)
    errors: list[str] = field(default_factory=list)


class Viewer:
    """Connect to ``url`` and subscribe to ``topics`` (None: every advertised topic) as they are advertised.

    ``stall_s``: once subscribed, stop reading the socket for this long (its receive buffer is kept small, so the
    server sees a viewer that does not keep up), then read for 1 s and close the connection; its messages are then
    what the server had kept for it. Otherwise read until the server closes the connection. Run :meth:`run` in a
    thread; :attr:`received` holds the result.
    """

    def __init__(self, url: str, topics: Iterable[str] | None = None, *, stall_s: float = 0.0) -> None:
        self.url = url
        self.wanted = None if topics is None else set(topics)
        self.stall_s = stall_s
        self.received = Received()
        self.subscribed = threading.Event()
        self._by_subscription: dict[int, str] = {}
        self._ws = ClientProtocol(parse_uri(url), subprotocols=[Subprotocol(p) for p in SUBPROTOCOLS], max_size=None)
        self._sock: socket.socket | None = None

    def run(self) -> None:
        try:
            self._connect()
            if self.stall_s:
                self._read(until=self.subscribed.is_set, for_s=10.0)
                time.sleep(self.stall_s)  # connected, subscribed, never reading
                self._read(for_s=1.0)
            else:
                self._read()
        except OSError as err:
            self.received.errors.append(repr(err))
        finally:
            if self._sock is not None:
                self._sock.close()

    def _connect(self) -> None:
        uri = parse_uri(self.url)
        sock = self._sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        if self.stall_s:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        sock.settimeout(10.0)
        sock.connect((uri.host, uri.port))
        self._ws.send_request(self._ws.connect())
        self._flush()

    def _flush(self) -> None:
        assert self._sock is not None
        for data in self._ws.data_to_send():
            if data:
                self._sock.sendall(data)

    def _read(self, until: Any = None, for_s: float = math.inf) -> None:
        """Read and handle frames until the connection closes, ``until()`` is true or ``for_s`` passed."""
        assert self._sock is not None
        deadline = time.monotonic() + for_s
        self._sock.settimeout(0.5)
        while time.monotonic() < deadline and not (until is not None and until()):
            try:
                data = self._sock.recv(1 << 16)
            except TimeoutError:
                continue
            if not data:
                return
            self._ws.receive_data(data)
            for event in self._ws.events_received():
                self._handle(event)
            self._flush()

    def _handle(self, event: Response | Frame) -> None:
        if isinstance(event, Response):
            if self._ws.handshake_exc is not None:
                raise OSError(f"handshake refused: {self._ws.handshake_exc}")
            self.received.subprotocol = event.headers.get("Sec-WebSocket-Protocol")
            return
        if event.opcode == Opcode.BINARY and event.data and event.data[0] == MESSAGE_DATA:
            _, sub_id, log_time = _HEADER.unpack_from(event.data)
            topic = self._by_subscription[sub_id]
            self.received.messages.setdefault(topic, []).append((log_time, bytes(event.data[_HEADER.size :])))
        elif event.opcode == Opcode.TEXT:
            self._on_json(json.loads(bytes(event.data)))

    def _on_json(self, msg: dict[str, Any]) -> None:
        if msg.get("op") == "serverInfo":
            self.received.server_info = msg
        elif msg.get("op") == "advertise":
            wanted = []
            for channel in msg["channels"]:
                self.received.channels[channel["topic"]] = channel
                if self.wanted is None or channel["topic"] in self.wanted:
                    wanted.append(channel)
            self._subscribe(wanted)
        elif msg.get("op") == "status" and msg.get("level", 0) >= 2:
            self.received.errors.append(msg.get("message", ""))

    def _subscribe(self, channels: list[dict[str, Any]]) -> None:
        subscriptions = []
        for channel in channels:
            sub_id = len(self._by_subscription) + 1
            self._by_subscription[sub_id] = channel["topic"]
            subscriptions.append({"id": sub_id, "channelId": channel["id"]})
        if subscriptions:
            self._ws.send_text(json.dumps({"op": "subscribe", "subscriptions": subscriptions}).encode("utf-8"))
            self._flush()
        if (self.wanted is None and subscriptions) or (
            self.wanted is not None and self.wanted <= set(self._by_subscription.values())
        ):
            self.subscribed.set()


def main(argv: list[str] | None = None) -> None:
    """``python tests/ws_viewer.py URL [TOPIC ...]``: watch ``URL`` (every topic when none is named) until the server
    closes the connection, then print the messages received per topic as JSON (benchmarks/bench_run.py uses it as
    the viewer of its ``--foxglove`` runs, in a process of its own). Retries the connection for 60 s."""
    import sys

    args = sys.argv[1:] if argv is None else argv
    deadline = time.monotonic() + 60.0
    while True:
        viewer = Viewer(args[0], args[1:] or None)
        viewer.run()
        if viewer.received.subprotocol is not None or time.monotonic() > deadline:
            break
        time.sleep(0.2)
    print(json.dumps({topic: len(msgs) for topic, msgs in viewer.received.messages.items()}))


if __name__ == "__main__":
    main()
