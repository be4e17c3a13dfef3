"""The optional ``fleet`` extra (dask, distributed, fsspec): imported on use, with a message naming the install."""

from __future__ import annotations

import importlib
from types import ModuleType

from headingkit.errors import ConfigError

__all__ = ["FLEET_PACKAGES", "require"]

FLEET_PACKAGES: tuple[str, ...] = ("dask", "distributed", "fsspec")
"""What ``pip install 'headingkit[fleet]'`` brings."""


class MissingExtraError(ConfigError):
    """A package of the ``fleet`` extra is not installed."""


def require(name: str) -> ModuleType:
    """Import ``name`` (a package of the ``fleet`` extra), or raise a message telling how to install it."""
    try:
        return importlib.import_module(name)
    except ImportError as err:
        raise MissingExtraError(
            f"headingkit fleet needs the optional package {name!r} ({', '.join(FLEET_PACKAGES)}): "
            "pip install 'headingkit[fleet]'"
        ) from err
