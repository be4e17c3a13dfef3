"""What the pipeline and a session record through: the :class:`RecordSink` protocol.

The pipeline (:class:`headingkit.pipeline.Pipeline`) and the session loop (:mod:`headingkit.session`) hand every
block of samples, every event and every calibration change to a sink; what the sink does with them is its own
business. Implementations:

* :class:`headingkit.recording.Recorder` — MCAP files (rotation, crash safety, attachments);
* :class:`headingkit.offline.replay_files.RecorderCalls` — a replay's pipeline half, which queues the calls for the
  file half running beside it;
* a live stream (e.g. a Foxglove WebSocket server) implements the same five methods.

Topics and their fields are those of :mod:`headingkit.recording.topics`; times are MCAP log times, int ns.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import TYPE_CHECKING, Any, Protocol, runtime_checkable

from numpy.typing import ArrayLike

if TYPE_CHECKING:
    from headingkit.recal.residual import CalibrationLike

__all__ = ["RecordSink"]


@runtime_checkable
class RecordSink(Protocol):
    """The recording calls of the pipeline and the session loop."""

    def write_block(self, topic: str, t_ns: ArrayLike, columns: Mapping[str, ArrayLike]) -> None:
        """One message per entry of ``t_ns`` ((N,) int ns) on a binary topic, from field columns ((N,) or (N, k)
        arrays keyed by the topic layout's field names, dotted for nested fields, e.g. ``flags.at_rest``)."""
        ...

    def write(self, topic: str, t_ns: int, message: Mapping[str, Any]) -> None:
        """One JSON message (a plain mapping matching the topic's schema) on ``topic`` at log time ``t_ns``."""
        ...

    def log(self, level: int | str, text: str, t_ns: int) -> None:
        """A ``/log`` line (level: a name such as ``"warning"``, a foxglove level 0..5 or a Python logging level)."""
        ...

    def attach_calibration(self, calibration: CalibrationLike, t_ns: int) -> object:
        """The calibration live from ``t_ns`` on (attached to the recording; the result, if any, is not used)."""
        ...

    def end_block(self) -> None:
        """Every topic of one block of samples has been handed over (a recorder may close its chunk here, so that a
        chunk never ends between the topics of one block and the file stays in log-time order)."""
        ...
