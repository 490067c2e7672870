"""The plant of the laser-steering loop: mirror -> target -> left and right cameras.

Instance names, wiring and scene helpers shared by every scenario, the tests and the export.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from pathlib import Path

import cv2
import numpy as np

from cosim.run.master import Connection
from fmu.loading import FmuBlock, loaded_fmu

__all__ = [
    "PLANT_ORDER",
    "camera_parameters",
    "look_at",
    "marker_count_of",
    "marker_parameters",
    "open_plant",
    "plant_connections",
]

PLANT_ORDER = ("mirror", "target", "left", "right")
MODEL_OF = {"mirror": "MirrorS334", "target": "DeformableTarget",
            "left": "PinholeCamera", "right": "PinholeCamera"}
AXES = ("x", "y", "z")


def plant_connections(marker_count: int) -> list[Connection]:
    """Every coupling of the plant, in data-flow order."""
    links = [(f"mirror.beam_{part}_{a}", f"target.beam_{part}_{a}")
             for part in ("origin", "dir") for a in AXES]
    for camera in ("left", "right"):
        links += [(f"target.spot_{a}", f"{camera}.spot_{a}") for a in AXES]
        links.append(("target.spot_hit", f"{camera}.spot_present"))
        links += [(f"target.marker_{i}_{a}", f"{camera}.marker_{i}_{a}")
                  for i in range(1, marker_count + 1) for a in AXES]
    return [Connection(s, t) for s, t in links]


def marker_count_of(fmu_path: Path) -> int:
    """N, the number of markers compiled into a target or camera FMU."""
    names = loaded_fmu(fmu_path).variables
    return sum(1 for n in names if n.startswith("marker_") and n.endswith("_x"))


class FrameSchedule:
    """When a PinholeCamera uses its inputs: in the steps that take a frame, i.e. that contain
    a frame instant ``start + k / frame_rate`` (the FMU's own rule, tolerance included).

    Parameters
    ----------
    frame_rate : float
        The camera's frame rate (Hz).
    start_time : float
        The experiment's start time (s): frame 0, taken at initialization.
    """

    TOLERANCE = 1e-9  # of a frame period, as models/PinholeCamera/model.c

    def __init__(self, frame_rate: float, start_time: float = 0.0):
        self.rate, self.start = float(frame_rate), float(start_time)

    def _instant(self, k: int) -> float:
        return self.start + k / self.rate

    def __call__(self, t: float | np.ndarray, h: float) -> bool | np.ndarray:
        """Whether the step from ``t`` (s; or each of an array of times) by ``h`` takes a
        frame."""
        if np.ndim(t):
            return self._many(np.asarray(t, float), h)
        limit = t + h + self.TOLERANCE / self.rate
        k = math.floor((limit - self.start) * self.rate)
        while self._instant(k + 1) <= limit:  # the same double formula as the FMU's counter
            k += 1
        while k > 0 and self._instant(k) > limit:
            k -= 1
        return k >= 1 and self._instant(k) > t

    def _many(self, t: np.ndarray, h: float) -> np.ndarray:
        """The scalar rule on an array of step times, element by element the same doubles."""
        limit = t + h + self.TOLERANCE / self.rate
        k = np.floor((limit - self.start) * self.rate)
        while (up := self.start + (k + 1) / self.rate <= limit).any():
            k += up
        while (down := (k > 0) & (self.start + k / self.rate > limit)).any():
            k -= down
        return (k >= 1) & (self.start + k / self.rate > t)


def open_plant(fmu_paths: Mapping[str, Path],
               parameters: Mapping[str, Mapping[str, float | int | bool]]) -> list[FmuBlock]:
    """Instantiate the four plant blocks with their parameters, in data-flow order; the cameras
    read their inputs only at their frames (``FrameSchedule``)."""
    blocks = []
    try:
        for name in PLANT_ORDER:
            block = FmuBlock(fmu_paths[MODEL_OF[name]], name, parameters.get(name, {}))
            if MODEL_OF[name] == "PinholeCamera":
                rate = parameters.get(name, {}).get("frame_rate")
                if rate is None:
                    rate = float(block.variables["frame_rate"].start)
                block.reads_inputs = FrameSchedule(rate)
            blocks.append(block)
    except Exception:
        for block in blocks:
            block.close()
        raise
    return blocks


def look_at(position: np.ndarray, target: np.ndarray,
            up: tuple[float, float, float] = (0.0, -1.0, 0.0)) -> tuple[np.ndarray, np.ndarray]:
    """Extrinsics (rvec, tvec) of an OpenCV camera at ``position`` (m) looking at ``target``.

    ``up`` is the world direction that appears up in the image (-y of the camera).
    Returns the rotation vector (rad) and translation (m) with X_c = R X_w + t.
    """
    position, target, up = (np.asarray(v, dtype=float) for v in (position, target, up))
    forward = target - position
    forward /= np.linalg.norm(forward)
    down = -up - np.dot(-up, forward) * forward
    if np.linalg.norm(down) < 1e-9:
        raise ValueError("look_at: 'up' must not be parallel to the viewing direction")
    down /= np.linalg.norm(down)
    right = np.cross(down, forward)
    rotation = np.vstack([right, down, forward])
    rvec, _ = cv2.Rodrigues(rotation)
    return rvec.ravel(), -rotation @ position


def camera_parameters(rvec: np.ndarray, tvec: np.ndarray, **intrinsics: float) -> dict:
    """PinholeCamera parameters from extrinsics and intrinsic keywords (fx, cx, k1, ...)."""
    params = {f"rvec_{a}": float(v) for a, v in zip(AXES, rvec, strict=True)}
    params |= {f"tvec_{a}": float(v) for a, v in zip(AXES, tvec, strict=True)}
    return params | intrinsics


def marker_parameters(rho: np.ndarray, phi: np.ndarray) -> dict[str, float]:
    """DeformableTarget marker parameters for surface coordinates rho (0..1), phi (rad)."""
    params: dict[str, float] = {"marker_count": len(rho)}
    for i, (r, p) in enumerate(zip(rho, phi, strict=True), start=1):
        params[f"marker_{i}_rho"] = float(r)
        params[f"marker_{i}_phi"] = float(p)
    return params
