"""One :class:`~headingkit.recording.sink.RecordSink` that hands every call to several: the recorder and the live
stream of ``headingkit run --foxglove`` are fed from the same per-block outputs."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import TYPE_CHECKING, Any

from numpy.typing import ArrayLike

from headingkit.recording.sink import RecordSink

if TYPE_CHECKING:
    from headingkit.recal.residual import CalibrationLike

__all__ = ["FanOut", "fan_out"]


class FanOut(RecordSink):
    """Every call to each of ``sinks``, in their order (the recorder first: what it refuses raises before the live
    stream has sent anything)."""

    def __init__(self, sinks: Sequence[RecordSink]) -> None:
        self.sinks = tuple(sinks)

    def write_block(self, topic: str, t_ns: ArrayLike, columns: Mapping[str, ArrayLike]) -> None:
        for sink in self.sinks:
            sink.write_block(topic, t_ns, columns)

    def write(self, topic: str, t_ns: int, message: Mapping[str, Any]) -> None:
        for sink in self.sinks:
            sink.write(topic, t_ns, message)

    def log(self, level: int | str, text: str, t_ns: int) -> None:
        for sink in self.sinks:
            sink.log(level, text, t_ns)

    def attach_calibration(self, calibration: CalibrationLike, t_ns: int) -> object:
        return [sink.attach_calibration(calibration, t_ns) for sink in self.sinks]

    def end_block(self) -> None:
        for sink in self.sinks:
            sink.end_block()


def fan_out(*sinks: RecordSink | None) -> RecordSink | None:
    """The one sink to hand the pipeline: None without any, the sink itself when there is one, else a
    :class:`FanOut` (``None`` entries are left out)."""
    present = [s for s in sinks if s is not None]
    if not present:
        return None
    return present[0] if len(present) == 1 else FanOut(present)
