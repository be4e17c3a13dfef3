"""The live stream of ``headingkit run --foxglove``: every recorded topic, as it is recorded, to the Foxglove app.

:class:`LiveStream` is a :class:`~headingkit.recording.sink.RecordSink` beside the recorder (the session hands
every call to both, :class:`~headingkit.recording.fanout.FanOut`). It runs the WebSocket server of the Foxglove SDK
(``foxglove-sdk``, the optional ``live`` extra) and publishes one channel per topic with the topic's name, schema
and encodings from :mod:`headingkit.recording.topics` and the message bytes of :mod:`headingkit.recording.wire` —
what the MCAP file holds, message for message — so a live session and its recording look the same in Foxglove.
Every message goes out (no decimation); a topic nobody watches costs one check per block.

Back-pressure
    The pipeline never waits for a viewer. ``write_block``/``write`` encode the block and append it to a bounded
    queue (``queue_messages``); a sender thread hands the queued messages to the SDK. When the queue is full the
    oldest block is dropped and counted (:meth:`LiveStream.status`: ``dropped``) — the live stream only: the
    recording is a separate sink and loses nothing. The SDK keeps a bounded queue per viewer too
    (``viewer_backlog``): a viewer that stops reading loses its oldest messages there and never slows the server
    nor the other viewers; the SDK does not report how many, so that loss is not in ``dropped``.

Viewers
    The server's listener notes a viewer's first subscription and its last unsubscription (a viewer that closes
    the connection unsubscribes from everything); :meth:`LiveStream.take_events` hands those notes to the session,
    which logs them on ``/log``. Neither is ever an error. What the SDK itself reports through Python logging
    (logger ``foxglove``, e.g. a write to a viewer that went away) is noted the same way while the stream runs,
    each distinct message once per block with its count, instead of going to stderr (where it would break into
    the live status display).
"""

from __future__ import annotations

import collections
import importlib
import logging
import threading
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from types import ModuleType, TracebackType
from typing import TYPE_CHECKING, Any

from numpy.typing import ArrayLike

from headingkit.errors import ConfigError
from headingkit.recording.messages import log_message
from headingkit.recording.settings import FoxgloveSettings
from headingkit.recording.sink import RecordSink
from headingkit.recording.topics import get_topic, schema_bytes
from headingkit.recording.wire import as_ns_array, encode_one, encode_rows

if TYPE_CHECKING:
    from foxglove import Channel
    from foxglove.websocket import ChannelView, Client, WebSocketServer

    from headingkit.recal.residual import CalibrationLike

__all__ = ["LiveStatus", "LiveStream", "MissingLiveExtraError", "require_foxglove"]

CLOSE_DRAIN_S = 2.0
"""On close, the sender gets this long to hand the queued messages to the server, s."""


class MissingLiveExtraError(ConfigError):
    """``--foxglove`` without the ``foxglove-sdk`` package."""


def require_foxglove() -> ModuleType:
    """The ``foxglove`` module of ``foxglove-sdk``, or a message saying how to install it."""
    try:
        return importlib.import_module("foxglove")
    except ImportError as err:
        raise MissingLiveExtraError(
            "--foxglove (and [foxglove] enabled = true) needs the optional package foxglove-sdk: "
            "pip install 'headingkit[live]'"
        ) from err


@dataclass(frozen=True, slots=True)
class LiveStatus:
    """What the live stream has done so far.

    Attributes:
        url: the address to open in Foxglove (``ws://host:port``).
        viewers: viewers subscribed to at least one topic now.
        viewers_seen: viewers that subscribed at some time.
        sent: messages handed to the server for the viewers subscribed to their topic.
        dropped: messages dropped from the full queue (oldest first), never sent.
        queued: messages waiting in the queue now; ``max_queued`` its high-water mark, ``queue_limit`` its bound.
        watched: the topics some viewer subscribed to now, sorted.
    """

    url: str
    viewers: int
    viewers_seen: int
    sent: int
    dropped: int
    queued: int
    max_queued: int
    queue_limit: int
    watched: tuple[str, ...] = ()

    def to_dict(self) -> dict[str, Any]:
        """Plain values for ``run --json``."""
        return {
            "url": self.url,
            "viewers": self.viewers,
            "viewers_seen": self.viewers_seen,
            "messages_sent": self.sent,
            "messages_dropped": self.dropped,
            "max_queued": self.max_queued,
            "queue_limit": self.queue_limit,
        }


@dataclass(frozen=True, slots=True)
class _Batch:
    """Messages of one topic waiting to be sent: log times (int ns) and their bytes."""

    channel: Channel
    times: list[int]
    data: list[bytes]


SDK_LOGGER = "foxglove"
"""The Python logger the Foxglove SDK reports through (its server: ``foxglove.websocket.server``)."""


class _Viewers:
    """The server listener (the SDK calls it from its own threads): who watches what, and notes for ``/log``
    (with the SDK's own warnings, from :class:`_SdkLog`)."""

    def __init__(self) -> None:
        self.lock = threading.Lock()
        self.watching: dict[int, set[str]] = {}
        self.seen = 0
        self.notes: list[tuple[str, str]] = []
        self.sdk: dict[tuple[str, str], int] = {}

    def note_sdk(self, level: str, text: str) -> None:
        with self.lock:
            self.sdk[level, text] = self.sdk.get((level, text), 0) + 1

    def take(self) -> list[tuple[str, str]]:
        """The notes since the last call, then the SDK's messages (repeats counted), as (level, text)."""
        with self.lock:
            notes, self.notes = self.notes, []
            sdk, self.sdk = self.sdk, {}
        return notes + [(level, text if n == 1 else f"{text} (×{n})") for (level, text), n in sdk.items()]

    def on_subscribe(self, client: Client, channel: ChannelView) -> None:  # the SDK's ServerListener
        with self.lock:
            topics = self.watching.setdefault(client.id, set())
            if not topics:
                self.seen += 1
                self.notes.append(("info", f"Foxglove viewer {client.id} connected (first topic: {channel.topic})"))
            topics.add(channel.topic)

    def on_unsubscribe(self, client: Client, channel: ChannelView) -> None:
        with self.lock:
            topics = self.watching.get(client.id)
            if topics is None:
                return
            topics.discard(channel.topic)
            if not topics:
                del self.watching[client.id]
                self.notes.append(
                    ("info", f"Foxglove viewer {client.id} left (disconnected or unsubscribed from every topic); "
                     "the run and its recording go on")
                )  # fmt: skip


class _SdkLog(logging.Handler):
    """The SDK's warnings and errors (logger :data:`SDK_LOGGER`) as notes for ``/log``."""

    def __init__(self, viewers: _Viewers) -> None:
        super().__init__(level=logging.WARNING)
        self.viewers = viewers

    def emit(self, record: logging.LogRecord) -> None:
        level = "error" if record.levelno >= logging.ERROR else "warning"
        self.viewers.note_sdk(level, f"Foxglove server: {record.getMessage()}")


class LiveStream(RecordSink):
    """A Foxglove WebSocket server publishing every topic written to it (a
    :class:`~headingkit.recording.sink.RecordSink`).

    Args:
        settings: host, port and queue bounds (:class:`~headingkit.recording.settings.FoxgloveSettings`).
        topics: the topics of the run, advertised from the start (others are advertised on their first message).
        origin: where host and port came from, for error messages (e.g. ``"--foxglove-port / [foxglove]"``).

    Use ``with LiveStream(settings, topics) as live:`` (or :meth:`start` / :meth:`close`).
    """

    def __init__(self, settings: FoxgloveSettings, topics: Sequence[str] = (), *, origin: str = "") -> None:
        for topic in topics:
            get_topic(topic)  # an unknown name is refused before the server starts
        self.settings = settings
        self._topics = list(dict.fromkeys(topics))
        self._origin = origin or "--foxglove-host/--foxglove-port, or the vehicle config's [foxglove]"
        self._foxglove: ModuleType | None = None
        self._context: Any = None
        self._server: WebSocketServer | None = None
        self._channels: dict[str, Channel] = {}
        self._viewers = _Viewers()
        self._sdk_log = _SdkLog(self._viewers)
        self._cond = threading.Condition()
        self._queue: collections.deque[_Batch] = collections.deque()
        self._queued = 0
        self._max_queued = 0
        self._dropped = 0
        self._sent = 0
        self._stopping = False
        self._sender: threading.Thread | None = None
        self._sdk_propagates: bool | None = None
        self.port = settings.port

    # ---------------------------------------------------------------------------------------------- lifecycle
    def __enter__(self) -> LiveStream:
        self.start()
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def start(self) -> None:
        """Create the channels, start the server (listening when this returns) and the sender thread.

        Raises:
            MissingLiveExtraError: foxglove-sdk is not installed.
            ConfigError: the server cannot listen on host:port (port in use, unknown host, no permission).
        """
        fg = self._foxglove = require_foxglove()
        sdk_log = logging.getLogger(SDK_LOGGER)
        sdk_log.addHandler(self._sdk_log)
        self._sdk_propagates, sdk_log.propagate = sdk_log.propagate, False
        self._context = fg.Context()
        for topic in self._topics:
            self._channel(topic)
        s = self.settings
        try:
            self._server = fg.start_server(
                name="headingkit", host=s.host, port=s.port, context=self._context, server_listener=self._viewers,
                message_backlog_size=s.viewer_backlog,
            )  # fmt: skip
        except (RuntimeError, OSError, ValueError) as err:
            self._release_sdk_log()
            raise ConfigError(
                f"Foxglove live stream: cannot listen on {s.host}:{s.port} ({self._origin}): {_reason(err)}; "
                "choose another port (0: any free one) or host (127.0.0.1: this machine only)"
            ) from err
        self.port = self._server.port
        self._sender = threading.Thread(target=self._send_loop, name="headingkit-foxglove", daemon=True)
        self._sender.start()

    def close(self) -> None:
        """Send what is queued (at most :data:`CLOSE_DRAIN_S`), stop the sender and the server. Idempotent."""
        with self._cond:
            self._stopping = True
            self._cond.notify()
        if self._sender is not None:
            self._sender.join(CLOSE_DRAIN_S)
            self._sender = None
        if self._server is not None:
            self._server.stop()
            self._server = None
        self._release_sdk_log()

    def _release_sdk_log(self) -> None:
        """Give the SDK's logger back as it was before :meth:`start`."""
        if self._sdk_propagates is not None:
            sdk_log = logging.getLogger(SDK_LOGGER)
            sdk_log.removeHandler(self._sdk_log)
            sdk_log.propagate, self._sdk_propagates = self._sdk_propagates, None

    @property
    def url(self) -> str:
        """The address to open in the Foxglove app (Open connection → Foxglove WebSocket)."""
        host = f"[{self.settings.host}]" if ":" in self.settings.host else self.settings.host
        return f"ws://{host}:{self.port}"

    def status(self) -> LiveStatus:
        """Viewers, messages sent and dropped, the queue (see :class:`LiveStatus`)."""
        with self._viewers.lock:
            watching = self._viewers.watching
            viewers, seen = len(watching), self._viewers.seen
            watched = tuple(sorted(set().union(*watching.values()))) if watching else ()
        with self._cond:
            return LiveStatus(self.url, viewers, seen, self._sent, self._dropped, self._queued, self._max_queued,
                              self.settings.queue_messages, watched)  # fmt: skip

    def take_events(self) -> list[tuple[str, str]]:
        """What happened since the last call, for ``/log``, as (level, text): viewers connected and left (oldest
        first), then the SDK's warnings and errors (each once, with its count)."""
        return self._viewers.take()

    # -------------------------------------------------------------------------------------------------- the sink
    def write_block(self, topic: str, t_ns: ArrayLike, columns: Mapping[str, ArrayLike]) -> None:
        """Queue one message per entry of ``t_ns`` on a binary topic (nothing when no viewer subscribed to it)."""
        channel = self._channel(topic)
        if not channel.has_sinks():
            return
        times = as_ns_array(t_ns, topic)
        if times.size:
            rows = encode_rows(topic, times, columns)
            size = rows.shape[1]
            raw = rows.tobytes()
            self._put(_Batch(channel, times.tolist(), [raw[i : i + size] for i in range(0, len(raw), size)]))

    def write(self, topic: str, t_ns: int, message: Mapping[str, Any]) -> None:
        """Queue one message (nothing when no viewer subscribed to ``topic``)."""
        channel = self._channel(topic)
        if channel.has_sinks():
            self._put(_Batch(channel, [int(t_ns)], [encode_one(topic, int(t_ns), message)]))

    def log(self, level: int | str, text: str, t_ns: int) -> None:
        """A ``/log`` line (the recorder's message)."""
        self.write("/log", t_ns, log_message(level, text, t_ns))

    def attach_calibration(self, calibration: CalibrationLike, t_ns: int) -> object:
        """Nothing to send: a calibration change reaches the viewers as its ``/calibration/events`` message."""
        return None

    def end_block(self) -> None:
        """A block is complete: wake the sender."""
        with self._cond:
            self._cond.notify()

    # ------------------------------------------------------------------------------------------------ internals
    def _channel(self, topic: str) -> Channel:
        channel = self._channels.get(topic)
        if channel is None:
            fg = self._foxglove
            if fg is None:
                raise ConfigError("the live stream is not started (use LiveStream as a context manager)")
            spec = get_topic(topic)
            schema = fg.Schema(name=spec.mcap_schema_name, encoding=spec.schema_encoding, data=schema_bytes(topic))
            channel = fg.Channel(topic, schema=schema, message_encoding=spec.message_encoding, context=self._context)
            self._channels[topic] = channel
        return channel

    def _put(self, batch: _Batch) -> None:
        """Append to the queue; while it holds more than its bound, drop the oldest batch (counted)."""
        with self._cond:
            self._queue.append(batch)
            self._queued += len(batch.times)
            while self._queued > self.settings.queue_messages:
                old = self._queue.popleft()
                self._queued -= len(old.times)
                self._dropped += len(old.times)
            self._max_queued = max(self._max_queued, self._queued)

    def _send_loop(self) -> None:
        """The sender thread: hand queued batches to the server until :meth:`close`."""
        while True:
            with self._cond:
                while not self._queue and not self._stopping:
                    self._cond.wait(0.25)
                if not self._queue:
                    return
                batch = self._queue.popleft()
                self._queued -= len(batch.times)
            log = batch.channel.log
            for t, data in zip(batch.times, batch.data, strict=True):
                log(data, log_time=t)
            with self._cond:
                self._sent += len(batch.times)


def _reason(err: BaseException) -> str:
    """The SDK's message without its prefixes (``FoxgloveError: Failed to bind port: …``)."""
    text = str(err)
    for prefix in ("FoxgloveError:", "Failed to bind port:"):
        text = text.strip().removeprefix(prefix)
    return text.strip() or type(err).__name__
