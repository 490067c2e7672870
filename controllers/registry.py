"""Controllers by name. A new law is one module (its settings dataclass and its class) plus one
line here; the scenario schema, defaults and docs follow from its declared settings."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any

from controllers.learned_jacobian import LearnedJacobianController, LearnedJacobianSettings
from controllers.paper import PaperController, PaperSettings
from controllers.protocol import Controller, ControllerContext
from controllers.settings import Setting, declared_settings, settings_from

__all__ = ["CONTROLLERS", "DEFAULT_CONTROLLER", "ControllerSpec", "controller_settings",
           "make_controller"]


@dataclass(frozen=True)
class ControllerSpec:
    """A registered controller: its settings declaration and its constructor."""

    settings: type
    build: Callable[[Any, ControllerContext], Controller]
    summary: str


CONTROLLERS: dict[str, ControllerSpec] = {
    "learned-jacobian": ControllerSpec(
        LearnedJacobianSettings, LearnedJacobianController,
        "path following through image Jacobians learned online, seeded by the rough "
        "trifocal map"),
    "paper": ControllerSpec(
        PaperSettings, PaperController,
        "the paper's law: 2D path following in each image, simplified trifocal constraint"),
}
DEFAULT_CONTROLLER = "learned-jacobian"


def controller_settings(name: str) -> dict[str, Setting]:
    """The declared settings of controller ``name``."""
    return declared_settings(CONTROLLERS[name].settings)


def make_controller(name: str, values: Mapping[str, Any],
                    context: ControllerContext) -> Controller:
    """Controller ``name`` with its settings from ``values`` (validated by the scenario)."""
    spec = CONTROLLERS[name]
    return spec.build(settings_from(spec.settings, values), context)
