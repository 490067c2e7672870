"""C2 cubic interpolating splines in piecewise-polynomial form, with numpy alone.

The same splines as ``scipy.interpolate.CubicSpline`` with ``bc_type="not-a-knot"`` (open) and
``"periodic"`` (closed), whose coefficients they reproduce to rounding: the knot slopes solve
the C2 conditions, a tridiagonal system (cyclic when periodic). Here so that building a path
curve needs no SciPy import (a fifth of a second at start-up) and no per-call overhead.

The form is scipy's ``PPoly``: ``coef[m, i]`` multiplies ``(x - x[i])**(3 - m)`` on segment i.
"""

from __future__ import annotations

import numpy as np

__all__ = ["cubic_coefficients", "evaluate"]


DENSE_LIMIT = 256  # knots up to which one LAPACK solve beats the Python loop of Thomas


def _solve_tridiagonal(lower: np.ndarray, diag: np.ndarray, upper: np.ndarray,
                       rhs: np.ndarray) -> np.ndarray:
    """Solve a tridiagonal system; rhs (n, d). Small systems in one LAPACK call (LU with
    partial pivoting), larger ones by Thomas' algorithm (linear, no dense matrix)."""
    n = diag.size
    if n <= DENSE_LIMIT:
        matrix = np.diag(diag) + np.diag(lower[1:], -1) + np.diag(upper[:-1], 1)
        return np.linalg.solve(matrix, rhs)
    c, d = np.empty(n), np.empty_like(rhs)
    c[0], d[0] = upper[0] / diag[0], rhs[0] / diag[0]
    for i in range(1, n):
        denominator = diag[i] - lower[i] * c[i - 1]
        c[i] = upper[i] / denominator if i < n - 1 else 0.0
        d[i] = (rhs[i] - lower[i] * d[i - 1]) / denominator
    out = np.empty_like(rhs)
    out[-1] = d[-1]
    for i in range(n - 2, -1, -1):
        out[i] = d[i] - c[i] * out[i + 1]
    return out


def _not_a_knot_slopes(x: np.ndarray, dx: np.ndarray, slope: np.ndarray) -> np.ndarray:
    n = x.size
    lower, diag, upper = np.zeros(n), np.empty(n), np.zeros(n)
    rhs = np.empty((n, slope.shape[1]))
    diag[1:-1] = 2.0 * (dx[:-1] + dx[1:])
    lower[1:-1], upper[1:-1] = dx[1:], dx[:-1]
    rhs[1:-1] = 3.0 * (dx[1:, None] * slope[:-1] + dx[:-1, None] * slope[1:])
    first, last = x[2] - x[0], x[-1] - x[-3]
    diag[0], upper[0] = dx[1], first
    rhs[0] = ((dx[0] + 2 * first) * dx[1] * slope[0] + dx[0]**2 * slope[1]) / first
    diag[-1], lower[-1] = dx[-2], last
    rhs[-1] = (dx[-1]**2 * slope[-2] + (2 * last + dx[-1]) * dx[-2] * slope[-1]) / last
    return _solve_tridiagonal(lower, diag, upper, rhs)


def _periodic_slopes(dx: np.ndarray, slope: np.ndarray) -> np.ndarray:
    """Knot slopes of the periodic spline (the last knot repeats the first)."""
    m = dx.size                                   # distinct knots
    matrix = np.zeros((m, m))
    rhs = np.empty((m, slope.shape[1]))
    for i in range(m):
        before, after = dx[i - 1], dx[i]          # the intervals on either side of knot i
        matrix[i, i - 1] += after
        matrix[i, i] += 2.0 * (before + after)
        matrix[i, (i + 1) % m] += before
        rhs[i] = 3.0 * (after * slope[i - 1] + before * slope[i])
    slopes = np.linalg.solve(matrix, rhs)
    return np.vstack([slopes, slopes[:1]])


def cubic_coefficients(x: np.ndarray, y: np.ndarray, periodic: bool = False) -> np.ndarray:
    """Coefficients (4, n-1, d) of the C2 cubic through (x, y): x (n,) increasing, y (n, d);
    not-a-knot ends, or periodic (``y[-1]`` must equal ``y[0]``). Two points give a line and
    three a parabola, as SciPy does."""
    x = np.asarray(x, float)
    y = np.asarray(y, float)
    dx = np.diff(x)
    slope = np.diff(y, axis=0) / dx[:, None]
    n = x.size
    if n == 2:
        slopes = np.vstack([slope, slope])
    elif periodic:
        slopes = _periodic_slopes(dx, slope)
    elif n == 3:  # not-a-knot with three points: the parabola through them
        curvature = (slope[1] - slope[0]) / (x[2] - x[0])
        slopes = np.vstack([slope[0] - curvature * dx[0], slope[0] + curvature * dx[0],
                            slope[1] + curvature * dx[1]])
    else:
        slopes = _not_a_knot_slopes(x, dx, slope)
    t = (slopes[:-1] + slopes[1:] - 2.0 * slope) / dx[:, None]
    coef = np.empty((4, n - 1, y.shape[1]))
    coef[0] = t / dx[:, None]
    coef[1] = (slope - slopes[:-1]) / dx[:, None] - t
    coef[2] = slopes[:-1]
    coef[3] = y[:-1]
    return coef


def evaluate(x: np.ndarray, coef: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Values (len(at), d) of the spline at ``at`` (within [x[0], x[-1]])."""
    segment = np.clip(np.searchsorted(x, at, side="right") - 1, 0, x.size - 2)
    t = (at - x[segment])[:, None]
    c = coef[:, segment]
    return ((c[0] * t + c[1]) * t + c[2]) * t + c[3]
