"""Operator paths in the left image: loading (CSV, SVG, mask image), programmed shapes, and the
smooth, evenly resampled point list the controller's curve is built from.

All coordinates are left-image pixels (u right, v down; pixel centres at integers).

File formats
------------
* CSV: two columns u, v (px), one point a line, in order; a header line and ``#`` comments are
  skipped.
* SVG: the first ``<polyline points=...>`` or ``<path d=...>`` (commands M, L, H, V, C, Z, absolute
  or relative; cubic Beziers are sampled), in user units = px (put the image size in the viewBox).
* Mask image (PNG, ...): a black stroke on white, the size of the left image. The dark pixels are
  clustered into cells of twice the stroke width and ordered along the longest path of their
  minimum spanning tree, from one end to the other (which end comes first is not defined); a
  stroke that crosses or touches itself needs CSV or SVG.
"""

from __future__ import annotations

import csv
import math
import re
import xml.etree.ElementTree as ET
from pathlib import Path

import cv2
import numpy as np
from scipy.ndimage import gaussian_filter1d
from scipy.sparse.csgraph import minimum_spanning_tree, shortest_path

from controllers.path import PathCurve, resample
from controllers.vision.images import VisionError, as_pixel_points

__all__ = ["line_path", "load_path", "operator_curve", "path_from_mask", "sine_path",
           "spiral_path", "write_csv", "write_mask", "write_svg"]


def line_path(start: tuple[float, float], end: tuple[float, float], count: int = 64) -> np.ndarray:
    """``count`` points (px) evenly along the segment ``start`` -> ``end``."""
    t = np.linspace(0.0, 1.0, count)[:, None]
    return np.asarray(start, float) + t * (np.asarray(end, float) - np.asarray(start, float))


def sine_path(start: tuple[float, float], end: tuple[float, float], amplitude: float,
              periods: float, count: int = 64) -> np.ndarray:
    """A sine of ``amplitude`` px and ``periods`` periods along the segment start -> end."""
    base = line_path(start, end, count)
    axis = np.asarray(end, float) - np.asarray(start, float)
    normal = np.array([-axis[1], axis[0]]) / np.linalg.norm(axis)
    t = np.linspace(0.0, 1.0, count)
    return base + np.outer(amplitude * np.sin(2 * math.pi * periods * t), normal)


def spiral_path(center: tuple[float, float], radius_start: float, radius_end: float,
                turns: float, count: int = 64) -> np.ndarray:
    """An Archimedean spiral (px) about ``center`` from ``radius_start`` to ``radius_end``."""
    t = np.linspace(0.0, 1.0, count)
    r, phi = radius_start + (radius_end - radius_start) * t, 2 * math.pi * turns * t
    return np.asarray(center, float) + np.column_stack([r * np.cos(phi), r * np.sin(phi)])


def operator_curve(points: np.ndarray, spacing: float = 4.0, smoothing: float = 1.0) -> np.ndarray:
    """The operator's points as the controller's curve wants them: resampled every ``spacing``
    px along the C2 spline through them, then smoothed by a Gaussian of ``smoothing`` samples
    (hand-drawn jitter; the ends are kept), ready for ``controllers.path.PathCurve``.

    Raises
    ------
    ValueError
        Fewer than 2 distinct points, or ``spacing`` not > 0.
    """
    pts = as_pixel_points(points, "path points", minimum=2)
    even = resample(PathCurve(pts), spacing)
    if smoothing > 0 and len(even) > 4:
        smooth = gaussian_filter1d(even, smoothing, axis=0, mode="nearest")
        smooth[0], smooth[-1] = even[0], even[-1]
        even = smooth
    return even


def load_path(path: str | Path, image_shape: tuple[int, int] | None = None) -> np.ndarray:
    """Left-image points (n, 2) px from a CSV, SVG or mask image file (see the module doc).

    Parameters
    ----------
    path : str or Path
        The file; its suffix chooses the format (.csv, .svg, or an image suffix).
    image_shape : (height, width), optional
        The left image's size; a mask must have it, and every point must lie inside it.

    Raises
    ------
    VisionError
        Unknown suffix, no points in the file, or points outside the image.
    OSError
        The file cannot be read.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix == ".csv":
        points = _read_csv(path)
    elif suffix == ".svg":
        points = _read_svg(path)
    elif suffix in (".png", ".bmp", ".jpg", ".jpeg", ".tif", ".tiff"):
        mask = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
        if mask is None:
            raise OSError(f"cannot read the mask image {path}")
        if image_shape is not None and mask.shape != tuple(image_shape):
            raise VisionError(f"mask {path} is {mask.shape[1]}x{mask.shape[0]}, expected the left "
                              f"image's {image_shape[1]}x{image_shape[0]}")
        points = path_from_mask(mask)
    else:
        raise VisionError(f"unknown path file type {path.suffix!r} ({path}); expected .csv, .svg "
                          "or a mask image (.png, ...)")
    if len(points) < 2:
        raise VisionError(f"{path} holds {len(points)} path points, expected at least 2")
    if image_shape is not None:
        _check_inside(points, image_shape, str(path))
    return points


def _check_inside(points: np.ndarray, image_shape: tuple[int, int], where: str) -> None:
    h, w = image_shape
    outside = ~((points[:, 0] >= -0.5) & (points[:, 0] < w - 0.5) & (points[:, 1] >= -0.5)
                & (points[:, 1] < h - 0.5))
    if outside.any():
        i = int(np.argmax(outside))
        raise VisionError(f"{where}: {int(outside.sum())} path points lie outside the {w}x{h} "
                          f"left image, the first is point {i} at ({points[i, 0]:.1f}, "
                          f"{points[i, 1]:.1f}) px")


def _read_csv(path: Path) -> np.ndarray:
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except UnicodeDecodeError as error:
        raise VisionError(f"{path} is not UTF-8 text: {error}") from None
    rows = []
    for number, row in enumerate(csv.reader(lines), start=1):
        if not row or row[0].lstrip().startswith("#"):
            continue
        try:
            rows.append((float(row[0]), float(row[1])))
        except (ValueError, IndexError):
            if rows:
                raise VisionError(f"{path}:{number}: expected two numbers u, v, got "
                                  f"{','.join(row)!r}") from None
    return np.array(rows, float).reshape(-1, 2)


_NUMBER = r"[-+]?(?:\d+\.?\d*|\.\d+)(?:[eE][-+]?\d+)?"


def _read_svg(path: Path) -> np.ndarray:
    try:
        root = ET.parse(path).getroot()
    except ET.ParseError as error:
        raise VisionError(f"{path} is not SVG (XML): {error}") from None
    for element in root.iter():
        tag = element.tag.rsplit("}", 1)[-1]
        if tag in ("polyline", "polygon") and element.get("points"):
            values = [float(x) for x in re.findall(_NUMBER, element.get("points"))]
            if len(values) % 2:
                raise VisionError(f"{path}: <{tag}> points must be x, y pairs, got "
                                  f"{len(values)} numbers")
            return np.array(values, float).reshape(-1, 2)
        if tag == "path" and element.get("d"):
            return _svg_path_points(element.get("d"))
    raise VisionError(f"{path} has no <polyline> or <path> element")


def _svg_path_points(d: str, samples: int = 16) -> np.ndarray:
    """Points of an SVG path (M, L, H, V, C, Z; relative in lower case)."""
    tokens = re.findall(rf"[MLHVCZmlhvcz]|{_NUMBER}", d)
    points, current, start, command, i = [], np.zeros(2), np.zeros(2), "M", 0
    while i < len(tokens):
        if re.fullmatch("[A-Za-z]", tokens[i]):
            command, i = tokens[i], i + 1
            if command in "Zz":
                points.append(start.copy())
                current = start.copy()
                continue
        relative, kind = command.islower(), command.upper()
        need = {"M": 2, "L": 2, "H": 1, "V": 1, "C": 6}.get(kind)
        if need is None:
            raise VisionError(f"SVG path command {command!r} is not supported (M L H V C Z)")
        if len(tokens[i:i + need]) < need or not all(re.fullmatch(_NUMBER, t)
                                                      for t in tokens[i:i + need]):
            raise VisionError(f"SVG path command {command!r} needs {need} numbers, got "
                              f"{' '.join(tokens[i:i + need])!r}")
        args = [float(t) for t in tokens[i:i + need]]
        i += need
        base = current if relative else np.zeros(2)
        if kind in "ML":
            current = base + args
            if kind == "M":
                start = current.copy()
                command = "l" if relative else "L"
            points.append(current.copy())
        elif kind == "H":
            current = np.array([(current[0] if relative else 0) + args[0], current[1]])
            points.append(current.copy())
        elif kind == "V":
            current = np.array([current[0], (current[1] if relative else 0) + args[0]])
            points.append(current.copy())
        else:
            c1, c2, end = (base + np.array(args[k:k + 2]) for k in (0, 2, 4))
            t = np.linspace(0, 1, samples + 1)[1:, None]
            points.extend((1 - t) ** 3 * current + 3 * (1 - t) ** 2 * t * c1
                          + 3 * (1 - t) * t**2 * c2 + t**3 * end)
            current = end
    return np.array(points, float).reshape(-1, 2)


def path_from_mask(mask: np.ndarray, threshold: int = 128) -> np.ndarray:
    """Ordered points (n, 2) px along a black stroke on white (see the module doc).

    Raises
    ------
    VisionError
        No dark pixels.
    """
    ys, xs = np.nonzero(np.asarray(mask) < threshold)
    if len(xs) == 0:
        raise VisionError("the mask has no dark pixels (expected a black stroke on white)")
    dark = np.column_stack([xs, ys]).astype(float)
    inside = (np.asarray(mask) < threshold).astype(np.uint8)
    half = float(cv2.distanceTransform(np.pad(inside, 1), cv2.DIST_L2, 5).max())
    width = max(2.0, 2 * half + 1)                       # stroke width (px)
    cells = np.floor(dark / (2 * width)).astype(int)
    _, index = np.unique(cells, axis=0, return_inverse=True)
    index = index.ravel()
    centres = np.array([dark[index == k].mean(axis=0) for k in range(index.max() + 1)])
    return _chain(centres)


def _chain(nodes: np.ndarray) -> np.ndarray:
    """Nodes in stroke order: the longest path of their Euclidean minimum spanning tree (its
    two ends are the stroke's ends; side branches of a thick stroke drop out)."""
    if len(nodes) < 3:
        return nodes
    gaps = np.hypot(*(nodes[:, None, :] - nodes[None, :, :]).transpose(2, 0, 1))
    tree = minimum_spanning_tree(gaps)
    tree = tree + tree.T
    first = shortest_path(tree, indices=0, directed=False)
    end = int(np.argmax(np.where(np.isfinite(first), first, -1)))
    distance, predecessors = shortest_path(tree, indices=end, directed=False,
                                           return_predecessors=True)
    node = int(np.argmax(np.where(np.isfinite(distance), distance, -1)))
    order = [node]
    while predecessors[node] >= 0:
        node = int(predecessors[node])
        order.append(node)
    return nodes[order]


def write_csv(path: str | Path, points: np.ndarray) -> None:
    """Points (n, 2) px as a CSV with a ``u,v`` header."""
    with Path(path).open("w", newline="") as handle:
        handle.write("u,v\n")
        for u, v in as_pixel_points(points):
            handle.write(f"{u:.3f},{v:.3f}\n")


def write_svg(path: str | Path, points: np.ndarray, size: tuple[int, int] = (640, 480)) -> None:
    """Points (n, 2) px as an SVG polyline over a ``size`` = (width, height) px viewBox."""
    text = " ".join(f"{u:.2f},{v:.2f}" for u, v in as_pixel_points(points))
    Path(path).write_text(
        f'<svg xmlns="http://www.w3.org/2000/svg" width="{size[0]}" height="{size[1]}" '
        f'viewBox="0 0 {size[0]} {size[1]}">\n  <polyline fill="none" stroke="black" '
        f'stroke-width="3" points="{text}"/>\n</svg>\n')


def write_mask(path: str | Path, points: np.ndarray, size: tuple[int, int] = (640, 480),
               thickness: int = 3) -> None:
    """Points (n, 2) px drawn as a black stroke on a white ``size`` = (width, height) image."""
    image = np.full((size[1], size[0]), 255, np.uint8)
    pts = np.rint(as_pixel_points(points) * 16).astype(np.int32).reshape(-1, 1, 2)
    cv2.polylines(image, [pts], False, 0, thickness, cv2.LINE_AA, shift=4)
    if not cv2.imwrite(str(path), image):
        raise OSError(f"cannot write {path}")
