"""The one output policy: every file or directory headingkit writes goes through here.

1. **Check before any work.** A command calls :func:`check_output_file` (or :func:`check_output_dir`) on every
   output path as the first thing it does — before loading data, fitting or simulating — so a mistake costs
   nothing. Refused: an existing file without ``force`` (:class:`~headingkit.errors.OutputExistsError`, exit code
   6, the same in every command), a path that is a directory, a missing parent directory, a parent that cannot be
   written (:class:`~headingkit.errors.OutputError`, exit code 2).
2. **Write through a temporary file in the target directory, then rename** (:func:`replacing`): a reader never
   sees half a file, a failure (or Ctrl-C) leaves the old file untouched and no partial file behind.
3. **Keep the target's permissions**: a replaced file keeps its mode (a 0644 calibration stays 0644); a new file
   gets the umask's default (0666 & ~umask), as any program's would.
4. **Output directories** (e.g. a fleet report's ``--out DIR``) are created or reused (:func:`check_output_dir`):
   headingkit replaces its own files there (each through :func:`replacing`) and touches nothing else.

Exceptions: ``recalibrate --write`` replaces the vehicle's calibration on purpose and keeps the previous version
beside it (:mod:`headingkit.recal.persist`); recordings are new, timestamped files in a recording directory.

Light on purpose (standard library only): commands import it before anything heavy, so a bad path fails fast.
"""

from __future__ import annotations

import contextlib
import os
import stat
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path

from headingkit.errors import OutputError, OutputExistsError

__all__ = ["check_output_dir", "check_output_file", "new_file_mode", "replacing", "write_bytes", "write_text"]


def _nearest_existing(path: Path) -> Path:
    p = path
    while not p.exists() and p != p.parent:
        p = p.parent
    return p


def check_output_file(
    path: str | os.PathLike[str],
    *,
    force: bool = False,
    option: str = "--out",
    suffixes: Sequence[str] = (),
    kind: str = "output type",
) -> Path:
    """Refuse an output file that cannot (or must not) be written; returns it as a :class:`Path`.

    Args:
        path: the output file.
        force: replace an existing file (otherwise an existing file is refused).
        option: how the user named it, for the message (``"--out"``, ``"--plot"``, …).
        suffixes: allowed suffixes (lower case, with the dot), or empty for any.
        kind: what the suffix names, for the message (``"CAN log format"``).

    Raises:
        OutputExistsError: the file exists and ``force`` is false (exit code 6).
        OutputError: a wrong suffix, the path is a directory, its directory does not exist or cannot be written.
    """
    p = Path(path)
    if p.is_dir():
        raise OutputError(f"{option} {p} is a directory; give a file name")
    if suffixes and p.suffix.lower() not in suffixes:
        wanted = ", ".join(dict.fromkeys(suffixes))
        raise OutputError(f"{option} {p}: unsupported {kind} {p.suffix!r}; use one of {wanted}")
    parent = p.parent
    if not parent.exists():
        raise OutputError(f"{option} {p}: directory {parent} does not exist")
    if not parent.is_dir():
        raise OutputError(f"{option} {p}: {parent} is not a directory")
    if not os.access(parent, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {p}: directory {parent} is not writable")
    if p.exists() or p.is_symlink():
        if not force:
            raise OutputExistsError(f"{option} {p} already exists; refusing to overwrite it (use --force)")
        if not p.is_file():
            raise OutputError(f"{option} {p} exists and is not a regular file")
    return p


def check_output_dir(path: str | os.PathLike[str], *, option: str = "--out", create: bool = True) -> Path:
    """An output directory: reused when it exists, created (with its parents) when not; returns it.

    Raises:
        OutputError: the path is a file, or the directory cannot be created or written.
    """
    p = Path(path)
    if p.exists() and not p.is_dir():
        raise OutputError(f"{option} {p} exists and is not a directory")
    base = _nearest_existing(p)
    if not base.is_dir() or not os.access(base, os.W_OK | os.X_OK):
        raise OutputError(f"{option} {p}: {base} is not a writable directory")
    if create:
        try:
            p.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise OutputError(f"{option} {p}: cannot create the directory ({err.strerror or err})") from err
    return p


def new_file_mode() -> int:
    """The mode a new file gets from the process's umask (0666 & ~umask)."""
    mask = os.umask(0)
    os.umask(mask)
    return 0o666 & ~mask


@contextlib.contextmanager
def replacing(path: str | os.PathLike[str], *, sync: bool = True) -> Iterator[Path]:
    """Write ``path`` through a temporary file beside it: ``with replacing(p) as tmp: write(tmp)``.

    On a normal exit the temporary file gets the mode of the file it replaces (or the umask's default for a new
    file), is flushed to disk (``sync``) and renamed over ``path`` in one step. On an exception it is removed and
    ``path`` is untouched.

    Raises:
        OutputError: the temporary file cannot be created or renamed (the message names ``path``).
    """
    p = Path(path)
    try:
        mode = stat.S_IMODE(p.stat().st_mode) if p.exists() else new_file_mode()
        # the target's suffix last: writers that pick the format by name (CAN logs, PNG) see the right one
        fd, name = tempfile.mkstemp(prefix=f".{p.name}.", suffix=f".partial{p.suffix}", dir=p.parent)
    except OSError as err:
        raise OutputError(f"cannot write {p}: {err.strerror or err}") from err
    os.close(fd)
    tmp = Path(name)
    try:
        yield tmp
        os.chmod(tmp, mode)
        if sync:
            with open(tmp, "rb") as fh:
                os.fsync(fh.fileno())
        os.replace(tmp, p)
    except OSError as err:
        tmp.unlink(missing_ok=True)
        raise OutputError(f"cannot write {p}: {err.strerror or err}") from err
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_text(path: str | os.PathLike[str], text: str, *, sync: bool = True) -> Path:
    """Replace ``path`` with ``text`` (UTF-8) through :func:`replacing`; returns the path."""
    with replacing(path, sync=sync) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)


def write_bytes(path: str | os.PathLike[str], data: bytes, *, sync: bool = True) -> Path:
    """Replace ``path`` with ``data`` through :func:`replacing`; returns the path."""
    with replacing(path, sync=sync) as tmp:
        tmp.write_bytes(data)
    return Path(path)
