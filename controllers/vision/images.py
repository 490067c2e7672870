"""Input checks and the exception shared by the vision modules."""

from __future__ import annotations

import numpy as np

from lasersteer.errors import LasersteerError

__all__ = ["VisionError", "as_gray_image", "as_pixel_points"]


class VisionError(LasersteerError, ValueError):
    """A vision step cannot give a result from its input: too few features to estimate F
    (e.g. a textureless scene), a degenerate rectification, a path off the image."""


def as_gray_image(image: object, name: str = "image") -> np.ndarray:
    """A 2D float64 grey image from a uint8/uint16/float (h, w) or (h, w, 3) BGR array.

    Raises
    ------
    TypeError
        Not a numpy array, or a dtype other than uint8, uint16, float32 or float64.
    ValueError
        Empty, or a shape other than (h, w) or (h, w, 3), or non-finite values.
    """
    if not isinstance(image, np.ndarray):
        raise TypeError(f"{name} must be a numpy array, got {type(image).__name__}")
    if image.dtype not in (np.uint8, np.uint16, np.float32, np.float64):
        raise TypeError(f"{name} must have dtype uint8, uint16, float32 or float64, "
                        f"got {image.dtype}")
    if image.size == 0:
        raise ValueError(f"{name} is empty (shape {image.shape})")
    if image.ndim == 3 and image.shape[2] == 3:
        image = image.astype(np.float64) @ np.array([0.114, 0.587, 0.299])   # BGR -> grey
    elif image.ndim != 2:
        raise ValueError(f"{name} must have shape (height, width) or (height, width, 3), "
                         f"got {image.shape}")
    out = np.asarray(image, dtype=np.float64)
    if not np.all(np.isfinite(out)):
        raise ValueError(f"{name} has non-finite values")
    return out


def as_pixel_points(points: object, name: str = "points", minimum: int = 1) -> np.ndarray:
    """Points as a float64 array of shape (n, 2) (px), n >= ``minimum``, all finite."""
    try:
        arr = np.asarray(points, dtype=np.float64)
    except (TypeError, ValueError):
        raise TypeError(f"{name} must be numeric of shape (n, 2), "
                        f"got {type(points).__name__}") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"{name} must have shape (n, 2), got {arr.shape}")
    if len(arr) < minimum:
        raise ValueError(f"{name} must hold at least {minimum} points, got {len(arr)}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name} has non-finite values")
    return arr
