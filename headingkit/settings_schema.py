"""Turn a stage's frozen settings dataclass into a strict pydantic model for the TOML edge.

The stages own their settings (``FusionSettings``, ``RecalSettings``, …) as plain frozen dataclasses with
validation in ``__post_init__``. The vehicle config needs the same fields with unknown keys refused and type errors
that name the key; :func:`section_model` builds that pydantic model from the dataclass so the two never drift
apart, and :func:`build_settings` turns a validated section back into the dataclass.
"""

from __future__ import annotations

import dataclasses
import typing
from functools import cache
from typing import Any, TypeVar

from pydantic import BaseModel, ConfigDict, create_model

T = TypeVar("T")


@cache
def section_model(settings_cls: type, exclude: frozenset[str] = frozenset()) -> type[BaseModel]:
    """A pydantic model with the dataclass's fields, types and defaults, unknown keys forbidden.

    ``exclude`` names fields that the TOML section must not carry because another section is their source of
    truth (e.g. the fusion stage's location comes from ``[location]``).
    """
    if not dataclasses.is_dataclass(settings_cls):
        raise TypeError(f"{settings_cls!r} is not a dataclass")
    hints = typing.get_type_hints(settings_cls)
    fields: dict[str, Any] = {}
    for field in dataclasses.fields(settings_cls):
        if not field.init or field.name in exclude:
            continue
        if field.default is not dataclasses.MISSING:
            default: Any = field.default
        elif field.default_factory is not dataclasses.MISSING:
            default = field.default_factory()
        else:
            default = ...
        fields[field.name] = (hints[field.name], default)
    return create_model(
        settings_cls.__name__ + "Section",
        __config__=ConfigDict(extra="forbid", frozen=True),
        __doc__=settings_cls.__doc__,
        **fields,
    )


def build_settings(settings_cls: type[T], section: BaseModel | dict[str, Any] | None, **overrides: Any) -> T:
    """Instantiate ``settings_cls`` from a validated section (or a raw dict, validated here) plus overrides."""
    if section is None:
        return settings_cls(**overrides)
    if isinstance(section, dict):
        model: type = settings_cls  # a class is hashable (the cache key); mypy cannot tell for a bare type[T]
        section = section_model(model).model_validate(section)
    return settings_cls(**{**dict(section), **overrides})


def settings_to_dict(settings: Any, exclude: frozenset[str] = frozenset()) -> dict[str, Any]:
    """A settings dataclass as a TOML-ready dict (tuples → lists, ``None`` dropped: TOML has no null)."""

    def plain(value: Any) -> Any:
        if isinstance(value, tuple | list):
            return [plain(v) for v in value]
        if dataclasses.is_dataclass(value) and not isinstance(value, type):
            return settings_to_dict(value)
        return value

    return {
        f.name: plain(getattr(settings, f.name))
        for f in dataclasses.fields(settings)
        if f.init and f.name not in exclude and getattr(settings, f.name) is not None
    }
