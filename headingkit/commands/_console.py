"""Shared rich consoles for the CLI: results on stdout, messages, progress and one-line facts on stderr.

On a terminal the output is rich (colour, tables, live displays, wrapped to the window). Piped or redirected it is
plain: no line is wrapped (a log line stays one line, whatever its length) and tables become plain lines
(:func:`print_rows`, :func:`print_table`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from typing import Any

from rich.console import Console
from rich.table import Table
from rich.text import Text


class _Console(Console):
    """A rich console that never wraps when its output is not a terminal."""

    def print(self, *objects: Any, soft_wrap: bool | None = None, **kwargs: Any) -> None:
        super().print(*objects, soft_wrap=(not self.is_terminal) if soft_wrap is None else soft_wrap, **kwargs)


stdout = _Console()
stderr = _Console(stderr=True)


def print_fact(message: str) -> None:
    """A one-line fact for the user (``wrote …``, ``recorded …``, a live URL): always on stderr, never wrapped."""
    stderr.print(message, highlight=False, markup=False)


class Rows:
    """Collects ``(label, value)`` rows for :func:`print_rows` (``add_row`` like a rich table's)."""

    def __init__(self) -> None:
        self.rows: list[tuple[str, str]] = []

    def add_row(self, label: str, value: str) -> None:
        self.rows.append((label, value))


def print_rows(rows: Sequence[tuple[str, str]], *, console: Console | None = None) -> None:
    """``label  value`` rows: a borderless table on a terminal, ``label: value`` lines otherwise."""
    con = console or stdout
    if con.is_terminal:
        table = Table(show_header=False, box=None, pad_edge=False)
        table.add_column(style="bold")
        table.add_column()
        for label, value in rows:
            table.add_row(Text(label), Text(value))  # values are data, never markup
        con.print(table)
    else:
        for label, value in rows:
            con.print(f"{label}: {value}", markup=False, highlight=False)


def print_table(headers: Sequence[str], rows: Sequence[Sequence[str]], *, console: Console | None = None) -> None:
    """A table on a terminal; tab-separated lines (a header line first) otherwise."""
    con = console or stdout
    if con.is_terminal:
        table = Table(show_edge=False, pad_edge=False)
        for h in headers:
            table.add_column(h)
        for row in rows:
            table.add_row(*(Text(cell) for cell in row))
        con.print(table)
    else:
        for row in (headers, *rows):
            con.print("\t".join(row), markup=False, highlight=False)


def print_error(message: str) -> None:
    """Print a user-facing error (no traceback) on stderr."""
    stderr.print(Text.assemble(("error: ", "bold red"), message), highlight=False)


def print_warning(message: str) -> None:
    """Print a user-facing warning on stderr."""
    stderr.print(Text.assemble(("warning: ", "yellow"), message), highlight=False)


def print_json(payload: Any) -> None:
    """Print a machine-readable JSON document on stdout (plain, no colour; NaN/inf become null)."""
    print(json.dumps(_finite(payload), indent=2, sort_keys=True, default=_json_default, allow_nan=False))


def _finite(obj: Any) -> Any:
    """Strict JSON has no NaN/inf: replace them by None, recursively."""
    if isinstance(obj, float):
        return obj if math.isfinite(obj) else None
    if isinstance(obj, dict):
        return {k: _finite(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_finite(v) for v in obj]
    return obj


def _json_default(obj: Any) -> Any:
    import numpy as np

    if isinstance(obj, np.ndarray):
        return _finite(obj.tolist())
    if isinstance(obj, np.generic):
        return _finite(obj.item())
    raise TypeError(f"not JSON serialisable: {type(obj).__name__}")
