"""Where the logs are: directories (searched recursively), globs and fsspec URLs, expanded to one URL per file.

Local paths stay plain paths; anything with a protocol (``s3://``, ``gs://``, ``memory://``, ``file://``) goes
through fsspec, which reads ``s3://`` with the optional ``s3fs`` (``pip install 'headingkit[s3]'``). A worker reads a
remote log through a temporary local copy (headingkit's reader works on files), removed when it is done.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any

from headingkit.errors import InputError, SourceError
from headingkit.offline.fleet.extra import require

__all__ = ["LOG_SUFFIX", "expand_sources", "local_file"]

LOG_SUFFIX = ".mcap"
"""What the fleet reads: headingkit's MCAP recordings."""

_GLOB_CHARS = frozenset("*?[")


def _filesystem(source: str) -> tuple[Any, str]:
    fsspec = require("fsspec")
    try:
        return fsspec.core.url_to_fs(source)
    except ImportError as err:  # e.g. s3:// without s3fs
        raise InputError(f"{source}: {err} (for s3:// install the extra: pip install 'headingkit[s3]')") from err
    except ValueError as err:  # unknown protocol
        raise InputError(f"{source}: {err}") from err


def _is_local(fs: Any) -> bool:
    return "file" in (fs.protocol if isinstance(fs.protocol, tuple) else (fs.protocol,))


def _expand_one(source: str) -> list[str]:
    fs, path = _filesystem(source)
    try:
        if _GLOB_CHARS & set(path):
            matches = list(fs.glob(path))
        elif fs.isdir(path):
            matches = [path]
        elif fs.exists(path):
            return [path if _is_local(fs) else fs.unstrip_protocol(path)]  # named: kept whatever its suffix
        else:
            raise SourceError(f"{source}: no such file or directory")
        found = [f for m in matches for f in (fs.find(m) if fs.isdir(m) else [m])]
    except OSError as err:
        if isinstance(err, SourceError):
            raise
        raise SourceError(f"{source}: cannot list ({err})") from err
    logs = sorted(p for p in found if p.lower().endswith(LOG_SUFFIX))
    return [p if _is_local(fs) else fs.unstrip_protocol(p) for p in logs]


def expand_sources(sources: Sequence[str | os.PathLike[str]]) -> list[str]:
    """Every ``.mcap`` file the sources name, sorted, each once (files given by name are kept whatever their
    suffix: they are reported as unreadable if they are not recordings).

    Raises:
        InputError: no source given, a protocol fsspec does not know (or whose package is missing), or no log found.
        SourceError: a source that does not exist or cannot be listed.
    """
    if not sources:
        raise InputError("give at least one SOURCE: a directory, a glob or a URL of .mcap recordings")
    found: dict[str, None] = {}
    for source in sources:
        for url in _expand_one(os.fspath(source)):
            found[url] = None
    if not found:
        raise InputError(f"no {LOG_SUFFIX} recordings in {', '.join(os.fspath(s) for s in sources)}")
    return sorted(found)


@contextlib.contextmanager
def local_file(url: str) -> Iterator[Path]:
    """A local path to read ``url`` from: the file itself, or a temporary copy of a remote one (removed after).

    Raises:
        SourceError: the file cannot be fetched.
    """
    fs, path = _filesystem(url)
    if _is_local(fs):
        yield Path(path)
        return
    fd, tmp = tempfile.mkstemp(suffix=LOG_SUFFIX, prefix="headingkit-fleet-")
    os.close(fd)
    try:
        try:
            fs.get_file(path, tmp)
        except (OSError, ValueError) as err:
            raise SourceError(f"{url}: cannot fetch ({err})") from err
        yield Path(tmp)
    finally:
        with contextlib.suppress(OSError):
            os.unlink(tmp)
