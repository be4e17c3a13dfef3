"""The ``headingkit`` command: a typer app that parses, calls and reports — no logic lives here.

Each command is a small module in :mod:`headingkit.commands` with a ``register(app)`` function. User mistakes
surface as :class:`~headingkit.errors.HeadingkitError`, caught once in :func:`main`: message on stderr, exit code
non-zero, never a traceback.
"""

from __future__ import annotations

import importlib
import sys
from typing import Annotated

import typer

from headingkit import __version__
from headingkit.errors import HeadingkitError

#: Command modules under ``headingkit.commands``, each with ``register(app: typer.Typer) -> None``.
COMMAND_MODULES: tuple[str, ...] = ("calibrate", "config", "fleet", "logs", "recalibrate", "replay", "run", "simulate")

app = typer.Typer(
    name="headingkit",
    help="Vehicle heading from a CAN-bus IMU + magnetometer: calibrate, fuse, recalibrate, record.",
    no_args_is_help=True,
    pretty_exceptions_enable=False,
    add_completion=False,
)


def _print_version(value: bool) -> None:
    if value:
        print(f"headingkit {__version__}")
        raise typer.Exit()


@app.callback()
def _root(
    version: Annotated[
        bool, typer.Option("--version", callback=_print_version, is_eager=True, help="Print the version and exit.")
    ] = False,
) -> None:
    """Vehicle heading from a CAN-bus IMU + magnetometer: calibrate, fuse, recalibrate, record."""


for _name in COMMAND_MODULES:
    importlib.import_module(f"headingkit.commands.{_name}").register(app)


def main(argv: list[str] | None = None) -> None:
    """Console entry point: run the app, turn :class:`HeadingkitError` into a message and an exit code."""
    try:
        app(args=argv, prog_name="headingkit")
    except HeadingkitError as err:
        from headingkit.commands._console import print_error

        print_error(str(err))
        sys.exit(err.exit_code)
    except KeyboardInterrupt:
        sys.exit(130)


if __name__ == "__main__":
    main()
