"""Check a scene before running it: are the path markers in both images for the whole run, how
many mm is a pixel, and how far does the beam stay from the plane through the mirror's pivot
and both camera centres (where the two view planes coincide and the trifocal law breaks)?

The target FMU is stepped through the run at the frame rate; markers are projected with the
cameras' OpenCV model (``cosim.run.metrics.project``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from cosim.run.metrics import project
from cosim.run.scenario import Scenario
from cosim.run.scene import build_scene
from fmu.loading import FmuBlock

__all__ = ["SceneCheck", "check_scene"]

SIDES = ("left", "right")


@dataclass(frozen=True)
class SceneCheck:
    """What :func:`check_scene` measured over the run (px, mm, degrees)."""

    frames: int
    markers_in_view: dict[str, int]                 # the fewest in view at any frame
    pixel_range: dict[str, tuple[float, float, float, float]]  # u min, u max, v min, v max
    margin_px: float                                # closest marker to an image edge
    mm_per_px: dict[str, tuple[float, float]]       # min and max over markers and frames
    trifocal_plane_deg: float                       # the beam's smallest angle to that plane
    camera_rotation_deg: dict[str, float]           # true camera vs the rough 0R

    @property
    def all_in_view(self) -> bool:
        return self.margin_px >= 0.0

    def lines(self) -> list[str]:
        out = [f"frames checked: {self.frames}"]
        for side in SIDES:
            u0, u1, v0, v1 = self.pixel_range[side]
            lo, hi = self.mm_per_px[side]
            out.append(f"{side}: markers in view >= {self.markers_in_view[side]}, u {u0:.0f}.."
                       f"{u1:.0f}, v {v0:.0f}..{v1:.0f} px; {lo:.3f}..{hi:.3f} mm/px; true "
                       f"camera {self.camera_rotation_deg[side]:.1f} deg from the rough 0R")
        out.append(f"closest marker to an image edge: {self.margin_px:.0f} px")
        out.append(f"beam to the pivot-camera plane: >= {self.trifocal_plane_deg:.1f} deg")
        return out


def check_scene(scenario: Scenario, fmu_paths: dict[str, Path]) -> SceneCheck:
    """Step the target through ``scenario``'s duration and measure its views (see module)."""
    scene = build_scene(scenario, fmu_paths)
    period = scene.frame_period
    frames = int(scenario["scenario"]["duration"] / period) + 1
    names = [f"marker_{i}_{a}" for i in range(1, scene.marker_count + 1) for a in "xyz"]
    cameras = {s: scene.parameters[s] for s in SIDES}
    seen = {s: [] for s in SIDES}
    pixels = {s: [] for s in SIDES}
    scales = {s: [] for s in SIDES}
    angles = []
    pivot = np.array([scene.parameters["mirror"].get(f"pivot_{a}", 0.0) for a in "xyz"])
    normal = _trifocal_normal(cameras, pivot)
    with FmuBlock(fmu_paths["DeformableTarget"], "check", scene.parameters["target"]) as target:
        target.initialize()
        for k in range(frames):
            markers = target.get(names).reshape(-1, 3)
            for side in SIDES:
                px, depth = project(markers, cameras[side])
                inside = _inside(px, cameras[side])
                seen[side].append(int(np.sum(inside)))
                pixels[side].append(px)
                scales[side].append(depth / cameras[side]["fx"] * 1e3)
            rays = markers - pivot
            unit = rays / np.linalg.norm(rays, axis=1)[:, None]
            angles.append(float(np.min(np.degrees(np.arcsin(np.abs(unit @ normal))))))
            target.do_step(k * period, period)
    return _summary(frames, seen, pixels, scales, angles, cameras, scene)


def _inside(px: np.ndarray, camera: dict) -> np.ndarray:
    return ((px[:, 0] >= 0) & (px[:, 0] <= camera["width"]) & (px[:, 1] >= 0)
            & (px[:, 1] <= camera["height"]))


def _centre(camera: dict) -> np.ndarray:
    rotation = cv2.Rodrigues(np.array([camera[f"rvec_{a}"] for a in "xyz"]))[0]
    return -rotation.T @ np.array([camera[f"tvec_{a}"] for a in "xyz"])


def _trifocal_normal(cameras: dict, pivot: np.ndarray) -> np.ndarray:
    """Unit normal of the plane through the pivot and both camera centres."""
    normal = np.cross(_centre(cameras["left"]) - pivot, _centre(cameras["right"]) - pivot)
    return normal / np.linalg.norm(normal)


def _summary(frames: int, seen: dict, pixels: dict, scales: dict, angles: list,
             cameras: dict, scene) -> SceneCheck:
    ranges, margins, mm = {}, [], {}
    for side in SIDES:
        px = np.concatenate(pixels[side])
        ranges[side] = (float(px[:, 0].min()), float(px[:, 0].max()),
                        float(px[:, 1].min()), float(px[:, 1].max()))
        w, h = cameras[side]["width"], cameras[side]["height"]
        margins.append(float(min(px[:, 0].min(), w - px[:, 0].max(), px[:, 1].min(),
                                 h - px[:, 1].max())))
        values = np.concatenate(scales[side])
        mm[side] = (float(values.min()), float(values.max()))
    return SceneCheck(frames, {s: min(seen[s]) for s in SIDES}, ranges, min(margins), mm,
                      min(angles), _rotation_errors(cameras, scene))


def _rotation_errors(cameras: dict, scene) -> dict[str, float]:
    """Angle (deg) between each true camera's axes and the rough calibration's 0R (in the
    default mount, the mirror frame R0 is the world frame)."""
    cal = scene.calibration
    out = {}
    for side, rough in (("left", cal.rotation_left), ("right", cal.rotation_right)):
        true = cv2.Rodrigues(np.array([cameras[side][f"rvec_{a}"] for a in "xyz"]))[0].T
        out[side] = math.degrees(float(np.linalg.norm(cv2.Rodrigues(true @ rough.T)[0])))
    return out
