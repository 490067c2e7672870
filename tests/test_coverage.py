"""Coverage of the path and honest run statuses: paths that end early, skip a lobe or are
followed backwards must not count as followed."""

from __future__ import annotations

import math

import numpy as np
import pytest

from cosim.run.metrics import path_coverage, path_position


def circle_markers(count: int = 41, radius: float = 0.01) -> np.ndarray:
    """A quarter-free half circle in 3D (m), markers equally spaced."""
    t = np.linspace(0.0, math.pi, count)
    return np.column_stack([radius * np.cos(t), radius * np.sin(t), np.full(count, 0.1)])


def figure_eight_markers(count: int = 81, size: float = 0.01) -> np.ndarray:
    """A figure-eight starting at its crossing: x = sin t, y = sin 2t / 2."""
    t = np.linspace(0.0, 2 * math.pi, count)
    return np.column_stack([size * np.sin(t), size * np.sin(2 * t) / 2, np.full(count, 0.1)])


def test_a_path_followed_to_its_end_is_covered() -> None:
    markers = circle_markers()
    sigma = np.linspace(0.0, 40.0, 100)
    assert path_coverage(sigma, np.zeros(100), markers, tolerance_mm=1.0) == pytest.approx(1.0)


def test_a_path_that_ends_early_is_covered_only_as_far_as_it_went() -> None:
    markers = circle_markers()
    sigma = np.linspace(0.0, 20.0, 50)      # half the markers: half the (uniform) length
    assert path_coverage(sigma, np.zeros(50), markers, 1.0) == pytest.approx(0.5, abs=0.01)


def test_a_jump_over_a_lobe_is_not_following() -> None:
    markers = figure_eight_markers()
    # along the first lobe to the crossing at the middle, then straight to the end
    sigma = np.concatenate([np.linspace(0.0, 40.0, 60), [80.0]])
    coverage = path_coverage(sigma, np.zeros(61), markers, 1.0, max_jump=3.0)
    assert coverage == pytest.approx(0.5, abs=0.02)


def test_steps_away_from_the_path_or_backwards_do_not_count() -> None:
    markers = circle_markers()
    sigma = np.linspace(0.0, 40.0, 81)
    far = np.where((sigma > 10) & (sigma < 20), 2.0, 0.1)       # mm from the path there
    assert path_coverage(sigma, far, markers, 1.0) == pytest.approx(0.75, abs=0.02)
    assert path_coverage(sigma[::-1], np.zeros(81), markers, 1.0) == 0.0
    # going back and forth over the first half counts it once
    there_and_back = np.concatenate([np.linspace(0, 20, 40), np.linspace(20, 0, 40),
                                     np.linspace(0, 20, 40)])
    assert path_coverage(there_and_back, np.zeros(120), markers, 1.0) == pytest.approx(
        0.5, abs=0.02)


def test_the_followed_branch_is_tracked_through_a_crossing() -> None:
    markers = figure_eight_markers()
    crossing = markers[40]                          # the middle of the path is the crossing
    e_w, sigma, distance = path_position(crossing, markers, hint=39.5, window=3.0)
    assert sigma == pytest.approx(40.0, abs=0.2) and distance < 1e-6
    _, from_start, _ = path_position(markers[0] + [0, 1e-5, 0], markers, hint=0.0, window=3.0)
    assert from_start < 3.0                          # not the end, which is the same point
    assert e_w < 1e-6
