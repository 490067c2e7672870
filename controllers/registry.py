"""Controllers by name. A new law is one module (its settings dataclass and its class) plus one
line here; the scenario schema, defaults and docs follow from its declared settings."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from controllers.learned_jacobian import LearnedJacobianController, LearnedJacobianSettings
from controllers.paper import PaperController, PaperSettings
from controllers.protocol import Controller, ControllerContext
from controllers.settings import Setting, declared_settings, settings_from

__all__ = ["CONTROLLERS", "DEFAULT_CONTROLLER", "IMPLEMENTATIONS", "ControllerSpec",
           "controller_settings", "make_controller"]


IMPLEMENTATIONS = ("auto", "python", "native")


@dataclass(frozen=True)
class ControllerSpec:
    """A registered controller: its settings declaration and its constructor; ``native``, the
    FMU model of its compiled twin (``controllers.native``), if it has one."""

    settings: type
    build: Callable[[Any, ControllerContext], Controller]
    summary: str
    native: str | None = None


CONTROLLERS: dict[str, ControllerSpec] = {
    "learned-jacobian": ControllerSpec(
        LearnedJacobianSettings, LearnedJacobianController,
        "path following through image Jacobians learned online, seeded by the rough "
        "trifocal map", native="LearnedJacobian"),
    "paper": ControllerSpec(
        PaperSettings, PaperController,
        "the paper's law: 2D path following in each image, simplified trifocal constraint"),
}
DEFAULT_CONTROLLER = "learned-jacobian"


def controller_settings(name: str) -> dict[str, Setting]:
    """The declared settings of controller ``name``."""
    return declared_settings(CONTROLLERS[name].settings)


def make_controller(name: str, values: Mapping[str, Any], context: ControllerContext,
                    implementation: str = "python",
                    fmus: Mapping[str, Path] | None = None) -> tuple[Controller, str]:
    """Controller ``name`` with its settings from ``values`` (validated by the scenario), and
    the implementation it runs in.

    ``implementation``: ``python`` (the reference), ``native`` (the compiled twin: its FMU
    must be in ``fmus``, by model name) or ``auto`` (native where its FMU is in ``fmus``).
    The twin is verified frame by frame against the reference (tests/test_controller_fmu.py).

    Raises
    ------
    ValueError
        ``native`` for a controller without a twin, or without its FMU in ``fmus``.
    """
    spec = CONTROLLERS[name]
    settings = settings_from(spec.settings, values)
    fmu = (fmus or {}).get(spec.native) if spec.native else None
    if implementation == "native" and fmu is None:
        raise ValueError(f"controller.implementation = 'native': controller '{name}' "
                         + ("has no compiled twin" if spec.native is None else
                            f"needs its {spec.native} FMU, which was not built (no compiler?)"))
    if implementation == "python" or fmu is None:
        return spec.build(settings, context), "python"
    from controllers.native import FmuController

    return FmuController(Path(fmu), settings, context), "native"
