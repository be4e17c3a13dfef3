"""The exception hierarchy.

Every error a user can cause is a :class:`HeadingkitError`; the CLI catches it once, prints its message and exits
non-zero. Builtin mix-ins let callers catch ``ValueError`` / ``OSError`` as usual. Bad data *inside* a stream (a
disturbed field, a bad CAN frame) is never an exception: it is a flag with a reason, counted and recorded.
"""

from __future__ import annotations


class HeadingkitError(Exception):
    """Base of every error headingkit raises on purpose."""

    exit_code: int = 1


class ConfigError(HeadingkitError, ValueError):
    """A vehicle config, settings object or calibration file is invalid (names file, key, expectation)."""

    exit_code = 2


class InputError(HeadingkitError, ValueError):
    """Input data is unusable: wrong shape, no valid samples, unreadable file content."""

    exit_code = 2


class CalibrationError(HeadingkitError):
    """A calibration was refused. ``reason`` is a short machine-readable name (e.g. ``"planar_data"``)."""

    exit_code = 3

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{message} [reason: {reason}]")
        self.reason = reason
        self.detail = message


class SourceError(HeadingkitError, OSError):
    """A data source (CAN bus, log file) cannot be opened or read."""

    exit_code = 4


class RecordingError(HeadingkitError, OSError):
    """An MCAP recording cannot be written, read or repaired."""

    exit_code = 5


class OutputError(HeadingkitError, OSError):
    """An output path cannot be written: its directory is missing or read-only, it is a directory, a wrong suffix
    (see :mod:`headingkit.outputs`)."""

    exit_code = 2


class OutputExistsError(OutputError, FileExistsError):
    """An output file already exists and ``--force`` was not given — the same exit code in every command."""

    exit_code = 6


EXIT_CODES: dict[int, str] = {
    0: "done",
    1: "unexpected failure",
    2: "bad input, config or output path (the message names it)",
    3: "calibration refused (the message names the reason)",
    4: "data source cannot be opened or read (CAN bus, log file), or no usable data in it",
    5: "recording cannot be written, read or repaired",
    6: "an output file already exists (use --force to replace it)",
    130: "interrupted (Ctrl-C)",
    143: "terminated (SIGTERM); the recording is finished",
}
"""Exit codes of the ``headingkit`` command (README, ``headingkit --help``)."""
