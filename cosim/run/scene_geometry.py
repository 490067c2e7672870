"""Can the scene be run at all? At t = 0 every path marker must lie in front of the mirror
(the beam can reach it) and in front of both cameras, and each image must show the path;
otherwise the scenario is refused with what is wrong and which fields place it, instead of
failing later in the controller ("points must hold at least 2 distinct points").

Part of the path may lie outside an image: the controllers ride through a spot that leaves one
image (the markers' projections off the sensor are still valid), so only an image that shows
none of the path is refused. ``lasersteer check-scene`` measures the views over the whole run;
this is the t = 0 check that every run, export and vision check passes first.
"""

from __future__ import annotations

import numpy as np

from cosim.run.metrics import project
from cosim.run.scenario import ScenarioError

__all__ = ["check_in_front_of_mirror", "check_in_view"]

SIDES = ("left", "right")


def check_in_front_of_mirror(markers: np.ndarray, pivot: np.ndarray,
                             beam: np.ndarray) -> None:
    """Every marker (n, 3) (m, world) ahead of the pivot along the beam at zero tilt ``beam``
    (unit vector), or ScenarioError naming the marker and the fields that place it."""
    depth = (markers - pivot) @ beam
    behind = np.flatnonzero(depth <= 0.0)
    if behind.size:
        k = int(behind[0])
        raise ScenarioError(
            f"scenario target: {_count(behind, markers)} behind the mirror at t = 0 (marker "
            f"{k + 1} at {depth[k]:.3g} m along the beam at zero tilt); expected the target in "
            f"front of the mirror: check target.center_x/y/z, target.rotation_x/y/z and the "
            f"mirror's pose (mirror.pivot_x/y/z, mirror.mirror_rx/ry/rz)")


def check_in_view(markers: np.ndarray, cameras: dict[str, dict], given: dict) -> None:
    """Every marker (n, 3) in front of both cameras and some inside each image (FMU parameters
    ``cameras[side]``), or ScenarioError naming the camera, the marker and the fields that
    place it (``given``: the scenario's ``[cameras]``)."""
    for side in SIDES:
        pixels, depth = project(markers, cameras[side])
        behind = np.flatnonzero(depth <= 0.0)
        if behind.size:
            k = int(behind[0])
            raise ScenarioError(
                f"scenario cameras: {_count(behind, markers)} behind the {side} camera at t = 0 "
                f"(marker {k + 1} at depth {depth[k]:.3g} m); expected the path in front of "
                f"both cameras: check {_pose_fields(side, given)}")
        _check_inside(side, pixels, cameras[side], markers, given)


def _check_inside(side: str, pixels: np.ndarray, camera: dict, markers: np.ndarray,
                  given: dict) -> None:
    width, height = camera["width"], camera["height"]
    outside = np.flatnonzero((pixels[:, 0] < 0) | (pixels[:, 0] > width) | (pixels[:, 1] < 0)
                             | (pixels[:, 1] > height))
    if outside.size == len(markers):
        k = int(outside[0])
        u, v = pixels[k]
        raise ScenarioError(
            f"scenario cameras: {_count(outside, markers)} outside the {side} image at t = 0 "
            f"(marker {k + 1} at ({u:.0f}, {v:.0f}) px); expected the path in the {width} x "
            f"{height} px image: check {_pose_fields(side, given)}, cameras.focal_length "
            f"(lasersteer check-scene shows the views)")


def _count(which: np.ndarray, markers: np.ndarray) -> str:
    n = len(markers)
    return (f"all {n} path markers are" if which.size == n
            else f"{which.size} of {n} path markers {'is' if which.size == 1 else 'are'}")


def _pose_fields(side: str, given: dict) -> str:
    aim = f"cameras.{side}_rotation" if given.get(f"{side}_rotation") else "cameras.look_at"
    return f"cameras.{side}_position, {aim}"
