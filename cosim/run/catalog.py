"""The shipped scenarios by name, without loading anything heavy: what ``lasersteer list`` needs
(the standard library only, so that listing answers at once)."""

from __future__ import annotations

import tomllib
from pathlib import Path

__all__ = ["SCENARIO_DIR", "describe_scenarios", "list_scenarios"]

SCENARIO_DIR = Path(__file__).resolve().parents[2] / "scenarios"


def list_scenarios() -> dict[str, Path]:
    """Shipped scenarios by name."""
    return {p.stem: p for p in sorted(SCENARIO_DIR.glob("*.toml"))}


def describe_scenarios() -> dict[str, str]:
    """The shipped scenarios' names and one-line descriptions (``[scenario] description``, as
    written; a scenario is validated when it is run)."""
    out = {}
    for name, path in list_scenarios().items():
        try:
            section = tomllib.loads(path.read_text()).get("scenario", {})
        except (tomllib.TOMLDecodeError, UnicodeDecodeError, OSError) as error:
            out[name] = f"(cannot be read: {error})"
            continue
        description = section.get("description") if isinstance(section, dict) else None
        out[name] = description or "(no description)"
    return out
