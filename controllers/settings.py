"""Declared settings: each controller states its settings once, as a frozen dataclass whose
fields carry their allowed range, unit and meaning. The scenario schema, its defaults and the
scenario reference are read from that declaration, so nothing is copied field by field.

Example
-------
>>> @dataclass(frozen=True)
... class MySettings:
...     speed: float = setting(0.025, low=0.0, low_open=True, unit="m/s", doc="v0")
>>> declared_settings(MySettings)["speed"].default
0.025
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

__all__ = ["Setting", "declared_settings", "setting", "settings_from"]


@dataclass(frozen=True)
class Setting:
    """One declared setting: its type, default, allowed values, unit and meaning."""

    kind: type
    default: Any
    low: float | None = None          # inclusive unless low_open
    high: float | None = None         # inclusive
    choices: tuple | None = None
    low_open: bool = False
    length: int | None = None         # lists: required length
    unit: str = ""
    doc: str = ""


def setting(default: Any, *, low: float | None = None, high: float | None = None,
            choices: tuple | None = None, low_open: bool = False, length: int | None = None,
            unit: str = "", doc: str = "") -> Any:
    """A dataclass field with its declaration (use as the default of a settings field)."""
    kind = type(default)
    meta = Setting(kind, default, low, high, choices, low_open, length, unit, doc)
    if isinstance(default, list | dict):
        return dataclasses.field(default_factory=lambda: list(default) if isinstance(
            default, list) else dict(default), metadata={"setting": meta})
    return dataclasses.field(default=default, metadata={"setting": meta})


def declared_settings(settings_class: type) -> dict[str, Setting]:
    """The declarations of a settings dataclass, by field name, in declaration order."""
    return {f.name: f.metadata["setting"] for f in dataclasses.fields(settings_class)
            if "setting" in f.metadata}


def settings_from(settings_class: type, values: Mapping[str, Any]) -> Any:
    """An instance of ``settings_class`` from validated values (unknown keys are an error)."""
    known = declared_settings(settings_class)
    extra = set(values) - set(known)
    if extra:
        raise TypeError(f"{settings_class.__name__} has no setting(s) {sorted(extra)}")
    return settings_class(**values)
