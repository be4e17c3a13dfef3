"""CAN log files through python-can's readers and writers: Vector ``.asc``/``.blf``, candump ``.log`` and others.

Reading wraps every failure in :class:`~headingkit.errors.SourceError` naming the file; writing follows the output
policy (:mod:`headingkit.outputs`): a temporary file next to the target, renamed into place, so a crash never
leaves a half-written log under the user's name, and an existing file is only replaced when ``overwrite=True``.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path
from typing import TYPE_CHECKING

from headingkit.errors import SourceError
from headingkit.outputs import check_output_file, replacing

if TYPE_CHECKING:  # python-can is imported when a log is read or written: `headingkit --help` starts fast
    import can

LOG_SUFFIXES: tuple[str, ...] = (".asc", ".blf", ".log", ".trc", ".csv")
"""CAN log formats headingkit reads and writes (by file suffix)."""


def _check_suffix(path: Path) -> None:
    if path.suffix.lower() not in LOG_SUFFIXES:
        raise SourceError(f"{path}: unsupported CAN log format {path.suffix!r}; use one of {', '.join(LOG_SUFFIXES)}")


def read_log(path: str | os.PathLike[str]) -> Iterator[can.Message]:
    """Frames of a CAN log file in file order (timestamps as stored, relative for ``.asc``).

    Raises:
        SourceError: missing file, unknown format, or unreadable content (raised lazily while iterating).
    """
    p = Path(path)
    _check_suffix(p)
    if not p.is_file():
        raise SourceError(f"CAN log {p} not found")
    return _iterate(p)


def _iterate(p: Path) -> Iterator[can.Message]:
    if p.suffix.lower() == ".blf":
        # python-can's BLF reader leaks its file handle when the header is bad: check the signature first.
        with p.open("rb") as fh:
            if fh.read(4) != b"LOGG":
                raise SourceError(f"CAN log {p} is not a BLF file (no 'LOGG' signature)")
    import can

    try:
        reader = can.LogReader(p)
    except Exception as err:  # python-can raises ValueError/OSError/format errors
        raise SourceError(f"cannot open CAN log {p}: {err}") from err
    try:
        yield from reader
    except Exception as err:
        raise SourceError(f"CAN log {p} is unreadable: {err}") from err
    finally:
        stop = getattr(reader, "stop", None)
        if stop is not None:
            stop()


def write_log(path: str | os.PathLike[str], messages: Iterable[can.Message], *, overwrite: bool = False) -> int:
    """Write frames to a CAN log (format by suffix) under the output policy of :mod:`headingkit.outputs`
    (temporary file beside it, renamed when complete; permissions of a replaced file kept); returns the number of
    frames written.

    Raises:
        SourceError: unknown format.
        OutputExistsError: the file exists and ``overwrite`` is false.
        OutputError: its directory is missing or the write fails.
    """
    p = Path(path)
    _check_suffix(p)
    check_output_file(p, force=overwrite, option="CAN log")
    import can

    count = 0
    with replacing(p) as tmp:
        with can.Logger(tmp) as logger:
            for msg in messages:
                logger.on_message_received(msg)
                count += 1
    return count
