"""What the master and a controller exchange once per camera frame.

A controller is started on the first frame, then stepped on every frame: from an
:class:`Observation` (the two images' spots and path markers, the measured mirror tilts) to a
:class:`Command` (the E-727's ``MOV q`` at ``VEL |q_dot|`` for the next frame period, and what
happened). Any object with ``start`` and ``step`` is a controller (:class:`Controller`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

__all__ = ["SIDES", "Command", "Controller", "ControllerContext", "Observation"]

SIDES = ("left", "right")


@dataclass(frozen=True)
class Observation:
    """What the controller sees at a frame: spots and path markers (px), mirror angles (rad)."""

    time: float                           # s
    spots: dict[str, np.ndarray]          # side -> (2,) px
    visible: dict[str, bool]
    markers: dict[str, np.ndarray]        # side -> (N, 2) px
    angles: np.ndarray                    # (2,) measured mirror tilts (rad)


@dataclass
class Command:
    """The mirror command for the next frame period, and what happened.

    ``events`` name what the controller noticed at this frame (see docs/controllers.md):
    ``lost_left``/``lost_right`` (no spot seen), ``degenerate_left``/``degenerate_right``
    (motion along the mirror's epipolar line), ``saturated`` (command clamped to the travel),
    ``end_of_path``.
    """

    target: np.ndarray                    # (2,) rad, like MOV
    velocity: np.ndarray                  # (2,) rad/s >= 0, like VEL
    finished: bool = False
    events: list[str] = field(default_factory=list)
    diagnostics: dict[str, float] = field(default_factory=dict)


@dataclass(frozen=True)
class ControllerContext:
    """What every controller is built with besides its own settings.

    Attributes
    ----------
    calibration : controllers.trifocal.RoughCalibration
        The rough calibration (cameras, mirror mount, D^-1, working distance).
    frame_period : float
        T, the camera frame period (s).
    travel_limit : float
        The mirror's travel (rad); commands are clamped to it.
    """

    calibration: object
    frame_period: float
    travel_limit: float = 0.026


class Controller(Protocol):
    """A control law the master can run: ``start`` on the first frame, then ``step``."""

    def start(self, obs: Observation) -> Command: ...

    def step(self, obs: Observation) -> Command: ...
