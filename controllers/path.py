"""Path curves in an image for the 2D path-following law (paper Section II-A/B, DESIGN section 5).

A :class:`PathCurve` is a smooth interpolating spline ``r(sigma) = (x(sigma), y(sigma))`` through
N image points (the projections of the path markers, or an operator's points). The parameter
``sigma`` is the point index: ``r(i) = points[i]``. Because the markers correspond point by point
between the left and right images, ``sigma`` is a parameter common to the two images' curves.

For a spot position ``p`` the law needs the Frenet quantities at the closest point ``h_p`` of the
curve: arc length ``s``, unit tangent ``x_s``, unit normal ``y_s`` (the tangent rotated by
+90 degrees), signed distance ``d = (p - h_p) . y_s``, signed curvature ``C(s)`` and ``dC/ds``;
:meth:`PathCurve.closest` returns them as a :class:`ClosestPoint`.

Conventions (units are the caller's, e.g. px; ``L`` is that length unit):

* ``C = (x' y'' - y' x'') / |r'|^3`` (1/L), primes are d/dsigma. ``C > 0`` when the curve turns
  toward the normal, i.e. to the left of the tangent in a right-handed (x, y) frame.
* ``dC/ds = (dC/dsigma) / |r'|`` with
  ``dC/dsigma = ((x' y''' - y' x''') |r'|^2 - 3 (x' y'' - y' x'') (r' . r'')) / |r'|^5``,
  so ``dC/ds = ((x' y''' - y' x''') |r'|^2 - 3 (x' y'' - y' x'') (r' . r'')) / |r'|^6`` (1/L^2).
* At an exact cusp (``r' = 0``, only when the points double back) the tangent is the limit
  direction ``r''/|r''|`` and the curvature and its rate are reported as 0.

The default spline is the C2 cubic (``degree=3``): the spline of ``scipy.interpolate.CubicSpline``
(computed here with numpy, ``controllers.cubic_spline``) with the not-a-knot end condition for
open paths (it keeps the curvature at the ends instead of forcing it to 0 as the natural
condition would, and reproduces cubic curves exactly) and the periodic one for closed paths.
Its curvature has an O(h^2) ripple: on a circle sampled every ``theta`` radians the relative
error is ``+theta^2/12`` at the points and ``-theta^2/24`` between them (8e-4 for 64 points on a
full circle), and ``dC/ds`` jumps at the points (``r'''`` is piecewise constant).
``degree=5`` gives a C4 quintic interpolating spline (``scipy.interpolate.make_interp_spline``):
curvature error O(h^4) (1e-7 for the same circle) and a continuous ``dC/ds``, for about twice the
construction time.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields

import numpy as np
from numpy.typing import ArrayLike

from controllers.cubic_spline import cubic_coefficients

__all__ = ["ClosestPoint", "CurveFrame", "PathCurve", "resample", "turn_radius_min"]

_SAMPLES_PER_SEGMENT = 8  # sample intervals per spline segment for the closest-point search
_DUPLICATE_RTOL = 1e-12  # consecutive points closer than this times the curve size are merged
_ARC_RTOL = 1e-10  # accepted |GL8 - GL4| per interval, relative (GL8 is then far better)
_ARC_ATOL = 1e-14  # the same, relative to the curve size
_ARC_MAX_DEPTH = 50  # bisection levels of the adaptive arc-length quadrature
_CUSP_RTOL = 1e-12  # |r'| below this times the mean |r'| counts as a cusp
_STRAIGHT_RTOL = 1e-12  # turn_radius_min: max|C| * size below this counts as straight
_MAX_CANDIDATES = 16  # closest(): sample intervals refined at most per search
_GL8_X, _GL8_W = np.polynomial.legendre.leggauss(8)
_GL4_X, _GL4_W = np.polynomial.legendre.leggauss(4)
_GL_X = np.concatenate([_GL8_X, _GL4_X])
_GL_X_LIST, _GL8_W_LIST, _GL4_W_LIST = _GL_X.tolist(), _GL8_W.tolist(), _GL4_W.tolist()


@dataclass(frozen=True, eq=False, slots=True)
class ClosestPoint:
    """The closest point ``h_p`` of a :class:`PathCurve` to a point ``p`` and its Frenet frame.

    Attributes
    ----------
    sigma : float
        Curve parameter of ``h_p`` (point-index units), in ``[0, N-1]`` for an open curve and
        ``[0, period)`` for a closed one.
    s : float
        Arc length from ``sigma = 0`` to ``h_p`` (L).
    point : ndarray, shape (2,)
        ``h_p`` (L).
    tangent : ndarray, shape (2,)
        Unit tangent ``x_s``, pointing toward increasing ``sigma``.
    normal : ndarray, shape (2,)
        Unit normal ``y_s = (-t_y, t_x)``.
    distance : float
        Signed distance ``d = (p - h_p) . y_s`` (L), > 0 when ``p`` is on the normal's side. At an
        end of an open curve (``at_start``/``at_end``) this is only the normal component of
        ``p - h_p``; the Euclidean distance is ``|p - point|``.
    curvature : float
        Signed curvature ``C(s)`` at ``h_p`` (1/L), > 0 when the curve turns toward the normal.
    curvature_rate : float
        ``dC/ds`` at ``h_p`` (1/L^2).
    at_start, at_end : bool
        ``h_p`` is the first or last point of an open curve (``p`` lies beyond that end).
    ds_dsigma : float
        Speed ``|r'(sigma)|`` (L per point index).
    """

    sigma: float
    s: float
    point: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    distance: float
    curvature: float
    curvature_rate: float
    at_start: bool
    at_end: bool
    ds_dsigma: float


@dataclass(frozen=True, eq=False, slots=True)
class CurveFrame:
    """Frenet quantities of a :class:`PathCurve` at M parameters (see :meth:`PathCurve.evaluate`).

    For a scalar ``sigma`` the arrays lose their leading M axis (``point`` has shape (2,),
    ``curvature`` is 0-d).

    Attributes
    ----------
    sigma : ndarray, shape (M,)
        Parameters (wrapped into ``[0, period)`` for a closed curve).
    s : ndarray, shape (M,)
        Arc length from ``sigma = 0`` (L).
    point : ndarray, shape (M, 2)
        ``r(sigma)`` (L).
    tangent, normal : ndarray, shape (M, 2)
        Unit tangent and unit normal ``(-t_y, t_x)``.
    curvature : ndarray, shape (M,)
        Signed curvature (1/L).
    curvature_rate : ndarray, shape (M,)
        ``dC/ds`` (1/L^2).
    ds_dsigma : ndarray, shape (M,)
        ``|r'(sigma)|`` (L per point index).
    """

    sigma: np.ndarray
    s: np.ndarray
    point: np.ndarray
    tangent: np.ndarray
    normal: np.ndarray
    curvature: np.ndarray
    curvature_rate: np.ndarray
    ds_dsigma: np.ndarray


# ---------------------------------------------------------------- input normalization


def _as_points(points: ArrayLike) -> np.ndarray:
    """``points`` as a finite float array of shape (N, 2), or ValueError naming it."""
    try:
        arr = np.asarray(points, dtype=float)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"points must be a numeric array of shape (N, 2), got {exc}") from None
    if arr.ndim != 2 or arr.shape[1] != 2:
        raise ValueError(f"points must be an array of shape (N, 2), got shape {arr.shape}")
    bad = np.flatnonzero(~np.isfinite(arr).all(axis=1))
    if bad.size:
        raise ValueError(f"points must be finite, got NaN or inf in row(s) {bad[:10].tolist()}")
    return arr


def _distinct_points(
    arr: np.ndarray, closed: bool, minimum: int
) -> tuple[np.ndarray, np.ndarray, float]:
    """Merge consecutive duplicates; return (points, knots, sigma_end).

    Each run of duplicates keeps its first index as knot, except the last run of an open curve,
    which keeps the last index, so the domain stays ``[0, N-1]``. A closed curve whose last run
    repeats the first point drops it; its period is then that run's first index, else N.
    """
    n_in = arr.shape[0]
    if n_in == 0:
        raise ValueError(f"points must hold at least {minimum} distinct points, got none")
    size = float(np.hypot(*np.ptp(arr, axis=0)))
    tol = _DUPLICATE_RTOL * size
    keep = np.concatenate([[True], np.hypot(*np.diff(arr, axis=0).T) > tol])
    knots = np.flatnonzero(keep).astype(float)
    pts = arr[keep]
    sigma_end = float(n_in - 1)
    if closed:
        sigma_end = float(n_in)
        if pts.shape[0] > 1 and math.hypot(*(pts[-1] - pts[0])) <= tol:
            sigma_end, pts, knots = float(knots[-1]), pts[:-1], knots[:-1]
    elif pts.shape[0] > 1:
        knots[-1] = sigma_end
    if pts.shape[0] < minimum:
        kind = "a closed" if closed else "an open"
        raise ValueError(
            f"points must hold at least {minimum} distinct points for {kind} curve of this "
            f"degree (consecutive points within {tol:.3g} merged), got {pts.shape[0]} "
            f"distinct of {n_in}"
        )
    return pts, knots, sigma_end


def _as_point(p: ArrayLike) -> np.ndarray:
    """``p`` as a finite float array of shape (2,), or ValueError naming it."""
    arr = np.asarray(p, dtype=float)
    if arr.shape != (2,):
        raise ValueError(f"p must be a point of shape (2,), got shape {arr.shape}")
    if not (math.isfinite(arr[0]) and math.isfinite(arr[1])):
        raise ValueError(f"p must be finite, got {arr.tolist()}")
    return arr


def _positive(value: float, name: str, allow_zero: bool = False) -> float:
    value = float(value)
    if not math.isfinite(value) or value < 0 or (value == 0 and not allow_zero):
        bound = ">= 0" if allow_zero else "> 0"
        raise ValueError(f"{name} must be finite and {bound}, got {value!r}")
    return value


# ---------------------------------------------------------------- spline construction


def _spline_coefficients(
    pts: np.ndarray, knots: np.ndarray, sigma_end: float, closed: bool, degree: int
) -> tuple[np.ndarray, np.ndarray]:
    """Piecewise-polynomial form: (breaks (nseg+1,), coef (degree+1, nseg, 2)).

    ``coef`` holds descending powers of the local parameter ``t = sigma - breaks[i]`` (the
    ``scipy.interpolate.PPoly`` convention).
    """
    if closed:
        knots = np.append(knots, sigma_end)
        pts = np.vstack([pts, pts[:1]])
    if degree == 3:
        return np.asarray(knots, float), cubic_coefficients(knots, pts, periodic=closed)
    from scipy.interpolate import make_interp_spline  # the quintic only: not on the hot path

    bspline = make_interp_spline(knots, pts, k=5, axis=0, bc_type="periodic" if closed else None)
    t = bspline.t
    breaks = np.unique(t[(t >= knots[0]) & (t <= knots[-1])])
    coef = np.stack([bspline(breaks[:-1], nu=5 - m) / math.factorial(5 - m) for m in range(6)])
    return breaks, coef


def _derivative_coefficients(coef: np.ndarray, order: int) -> np.ndarray:
    """Coefficients of the ``order``-th derivative, shape (max(k+1-order, 1), nseg, 2)."""
    for _ in range(order):
        k = coef.shape[0] - 1
        if k == 0:
            return np.zeros_like(coef)
        coef = coef[:-1] * np.arange(k, 0, -1)[:, None, None]
    return coef


def _horner(coef: np.ndarray, seg: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Evaluate piecewise polynomials at local ``t``; seg (n,), t (n,) or (n, q) -> (..., 2)."""
    c = coef[:, seg]
    if t.ndim == 2:
        c = c[:, :, None, :]
    tt = t[..., None]
    out = c[0] + 0.0 * tt
    for cm in c[1:]:
        out = out * tt + cm
    return out


def _frenet(d1: np.ndarray, d2: np.ndarray, d3: np.ndarray, cusp_speed: float) -> tuple:
    """(tangent, normal, curvature, curvature_rate, speed) from r', r'', r''' of shape (n, 2)."""
    speed = np.hypot(d1[:, 0], d1[:, 1])
    cusp = speed <= cusp_speed
    q = np.where(cusp, 1.0, speed * speed)
    cross = d1[:, 0] * d2[:, 1] - d1[:, 1] * d2[:, 0]
    cross1 = d1[:, 0] * d3[:, 1] - d1[:, 1] * d3[:, 0]
    dot = d1[:, 0] * d2[:, 0] + d1[:, 1] * d2[:, 1]
    curvature = np.where(cusp, 0.0, cross / (q * np.sqrt(q)))
    rate = np.where(cusp, 0.0, (cross1 - 3.0 * cross * dot / q) / (q * q))
    direction = d1
    if cusp.any():
        direction = d1.copy()
        direction[cusp] = _cusp_direction(d2[cusp], d3[cusp])
    tangent = direction / np.hypot(direction[:, 0], direction[:, 1])[:, None]
    normal = np.column_stack([-tangent[:, 1], tangent[:, 0]])
    return tangent, normal, curvature, rate, speed


def _cusp_direction(d2: np.ndarray, d3: np.ndarray) -> np.ndarray:
    """Limit tangent direction where r' = 0: r'', else r''', else +x."""
    out = np.where((np.abs(d2) > 0).any(axis=1)[:, None], d2, d3)
    out[~(np.abs(out) > 0).any(axis=1)] = (1.0, 0.0)
    return out


# ---------------------------------------------------------------- the curve


class PathCurve:
    """Smooth interpolating curve through 2D points, parameterized by the point index sigma.

    Parameters
    ----------
    points : array_like, shape (N, 2)
        Points in order along the path (L, e.g. px). Consecutive points closer than 1e-12 times
        the curve size (the diagonal of their bounding box) are merged: the knot of a merged run
        is its first index (its last for the final run of an open curve), so ``sigma`` stays the
        input point index and the domain stays ``[0, N-1]``. N >= 2 distinct points (open, a
        straight segment for 2 and a parabola for 3), >= 3 (closed); >= 6 for ``degree=5``.
    closed : bool
        Closed path: periodic spline, the last point joins the first. If the last point repeats
        the first, it is dropped and the period is N-1 (sigma = N-1 is the first point again),
        otherwise the period is N (the closing segment spans sigma in [N-1, N]).
    degree : {3, 5}
        3: C2 cubic spline (not-a-knot for open, periodic for closed); 5: C4 quintic
        interpolating spline (see the module docstring for the accuracy of each).

    Raises
    ------
    ValueError
        ``points`` is not numeric of shape (N, 2), not finite or has too few distinct points;
        ``degree`` is not 3 or 5.

    Notes
    -----
    Cost for N = 64 (one core of the development machine): construction about 0.4 ms (cubic;
    a third of it in ``CubicSpline``) and 0.5-0.8 ms (quintic); :meth:`closest` about 0.06 ms,
    0.09 ms with a hint (the window search comes on top of the global bound check).

    The parameter is the point index, not the chord length, so that it is common to the two
    images. With very uneven point spacing (ratios of 10 or more between neighbouring intervals)
    the spline slows down and overshoots in the short intervals, which shows in the curvature;
    :func:`resample` operator paths to equal spacing first.

    Examples
    --------
    >>> theta = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    >>> curve = PathCurve(np.column_stack([np.cos(theta), np.sin(theta)]) * 50.0, closed=True)
    >>> round(curve.length, 3)
    314.159
    >>> hit = curve.closest([60.0, 0.0])
    >>> round(hit.distance, 6), round(hit.curvature * 50.0, 2)
    (-10.0, 1.0)
    """

    def __init__(self, points: ArrayLike, closed: bool = False, degree: int = 3) -> None:
        if degree not in (3, 5):
            raise ValueError(f"degree must be 3 or 5, got {degree!r}")
        arr = _as_points(points)
        minimum = 6 if degree == 5 else (3 if closed else 2)
        pts, knots, sigma_end = _distinct_points(arr, bool(closed), minimum)
        self._closed = bool(closed)
        self._degree = degree
        self._points, self._knots = pts, knots
        self._size = float(np.hypot(*np.ptp(pts, axis=0)))
        self._breaks, coef = _spline_coefficients(pts, knots, sigma_end, self._closed, degree)
        self._widths = np.diff(self._breaks)
        orders = range(max(4, degree + 1))
        self._coef = [_derivative_coefficients(coef, order) for order in orders]
        self._build_samples()

    # ------------------------------------------------------------ construction helpers

    def _build_samples(self) -> None:
        """Sample intervals (K per segment): chords, sagitta bounds and the arc-length table."""
        k = _SAMPLES_PER_SEGMENT
        nseg = self._widths.size
        frac = np.arange(k + 1) / k
        self._iv_seg = np.repeat(np.arange(nseg), k)
        self._iv_ta = (frac[:-1][None, :] * self._widths[:, None]).ravel()
        self._iv_tb = (frac[1:][None, :] * self._widths[:, None]).ravel()
        self._iv_sigma = np.append(self._breaks[self._iv_seg] + self._iv_ta, self._breaks[-1])
        samples = self._grid(0, frac)
        self._sx = np.append(samples[:, 0, :-1].ravel(), samples[-1, 0, -1])
        self._sy = np.append(samples[:, 1, :-1].ravel(), samples[-1, 1, -1])
        self._dx, self._dy = np.diff(self._sx), np.diff(self._sy)
        dd = self._dx**2 + self._dy**2
        self._inv_dd = np.where(dd > 0, 1.0 / np.where(dd > 0, dd, 1.0), 0.0)
        self._sagitta = self._sagitta_bounds()
        self._s_table = np.concatenate([[0.0], np.cumsum(self._interval_arcs())])
        self._length = float(self._s_table[-1])
        span = self._breaks[-1] - self._breaks[0]
        self._cusp_speed = _CUSP_RTOL * self._length / span
        self._coef_stack = self._stack_coefficients()
        self._py_coef: dict[int, list[list[float]]] = {}

    def _grid(self, order: int, u: np.ndarray) -> np.ndarray:
        """r^(order) at local t = width * u in every segment, shape (nseg, 2, len(u))."""
        coef = self._coef[order]
        powers = np.arange(coef.shape[0] - 1, -1, -1)
        scaled = coef * self._widths[None, :, None] ** powers[:, None, None]
        return scaled.transpose(1, 2, 0) @ (u[None, :] ** powers[:, None])

    def _sagitta_bounds(self) -> np.ndarray:
        """Per interval, h^2/8 max|r''|: a bound on the distance between the curve and its chord.

        max|r''| over the interval is bounded by the Taylor series of r'' about the midpoint,
        which is finite (exact) for a polynomial.
        """
        k = _SAMPLES_PER_SEGMENT
        mid = (np.arange(k) + 0.5) / k
        half = (0.5 / k * self._widths)[:, None]
        bound = np.zeros((self._widths.size, k))
        for m, order in enumerate(range(2, self._degree + 1)):
            value = self._grid(order, mid)
            bound += np.hypot(value[:, 0], value[:, 1]) * half**m / math.factorial(m)
        return (bound * half**2 / 2.0).ravel()

    def _interval_arcs(self) -> np.ndarray:
        """Arc length of each sample interval: Gauss-Legendre on the grid, adaptive if needed."""
        k = _SAMPLES_PER_SEGMENT
        nodes = (np.arange(k)[:, None] + 0.5 + 0.5 * _GL_X[None, :]) / k
        d1 = self._grid(1, nodes.ravel())
        speed = np.hypot(d1[:, 0], d1[:, 1]).reshape(-1, _GL_X.size)
        half = np.repeat(0.5 / k * self._widths, k)
        i8 = speed[:, :8] @ _GL8_W * half
        i4 = speed[:, 8:] @ _GL4_W * half
        rough = np.flatnonzero(np.abs(i8 - i4) > _ARC_RTOL * i8 + _ARC_ATOL * self._size)
        if rough.size:
            i8[rough] = self._arc(self._iv_seg[rough], self._iv_ta[rough], self._iv_tb[rough])
        return i8

    def _stack_coefficients(self) -> np.ndarray:
        """Per segment [x, y, x', y', x'', y'', x''', y'''] coefficients, (nseg, 8, degree+1).

        Lower-degree derivatives are padded with leading zeros (harmless in Horner's scheme).
        """
        width = self._degree + 1
        padded = [np.concatenate([np.zeros((width - c.shape[0],) + c.shape[1:]), c])
                  for c in self._coef[:4]]
        return np.concatenate(padded, axis=2).transpose(1, 2, 0)

    def _segment_coefficients(self, seg: int) -> list[list[float]]:
        """The eight coefficient lists of one segment as floats (cached) for scalar Newton."""
        coef = self._py_coef.get(seg)
        if coef is None:
            coef = self._py_coef[seg] = self._coef_stack[seg].tolist()
        return coef

    # ------------------------------------------------------------ properties

    @property
    def points(self) -> np.ndarray:
        """The distinct points interpolated, shape (N', 2) (a copy, L)."""
        return self._points.copy()

    @property
    def knots(self) -> np.ndarray:
        """Parameter of each of :attr:`points`, shape (N',) (input point indices)."""
        return self._knots.copy()

    @property
    def breaks(self) -> np.ndarray:
        """Parameters where the polynomial pieces meet, shape (nseg+1,) (a copy): the knots for
        ``degree=3`` (where its ``dC/ds`` jumps), fewer for ``degree=5``."""
        return self._breaks.copy()

    @property
    def closed(self) -> bool:
        """Whether the curve is closed (periodic)."""
        return self._closed

    @property
    def degree(self) -> int:
        """Spline degree, 3 or 5."""
        return self._degree

    @property
    def length(self) -> float:
        """Total arc length (L); for a closed curve the length of one loop."""
        return self._length

    @property
    def sigma_range(self) -> tuple[float, float]:
        """``(0, N-1)`` for an open curve, ``(0, period)`` for a closed one."""
        return float(self._breaks[0]), float(self._breaks[-1])

    @property
    def period(self) -> float | None:
        """Parameter period of a closed curve (N or N-1, see the class), None when open."""
        return float(self._breaks[-1]) if self._closed else None

    # ------------------------------------------------------------ parameter handling

    def _check_sigma(self, sigma: ArrayLike, name: str = "sigma") -> tuple[np.ndarray, bool]:
        """(sigma as a 1-D array wrapped or clipped into the domain, was-scalar)."""
        arr = np.asarray(sigma, dtype=float)
        scalar = arr.ndim == 0
        arr = np.atleast_1d(arr)
        if arr.ndim != 1 or not np.isfinite(arr).all():
            raise ValueError(f"{name} must be a finite scalar or 1-D array, got {arr!r}")
        lo, hi = self.sigma_range
        if self._closed:
            return np.mod(arr, hi), scalar
        slack = 1e-12 * max(hi, 1.0)
        if arr.size and (arr.min() < lo - slack or arr.max() > hi + slack):
            raise ValueError(
                f"{name} must lie in [{lo:g}, {hi:g}], got values in "
                f"[{arr.min():.16g}, {arr.max():.16g}]"
            )
        return np.clip(arr, lo, hi), scalar

    def _check_s(self, s: ArrayLike) -> tuple[np.ndarray, bool]:
        """(s as a 1-D array wrapped or clipped into [0, length], was-scalar)."""
        arr = np.asarray(s, dtype=float)
        scalar = arr.ndim == 0
        arr = np.atleast_1d(arr)
        if arr.ndim != 1 or not np.isfinite(arr).all():
            raise ValueError(f"s must be a finite scalar or 1-D array, got {arr!r}")
        if self._closed:
            return np.mod(arr, self._length), scalar
        slack = 1e-12 * max(self._length, 1.0)
        if arr.size and (arr.min() < -slack or arr.max() > self._length + slack):
            raise ValueError(
                f"s must lie in [0, length = {self._length:.16g}], got values in "
                f"[{arr.min():.16g}, {arr.max():.16g}]"
            )
        return np.clip(arr, 0.0, self._length), scalar

    def _locate(self, sigma: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(segment, local t, sample interval) of each sigma in the domain."""
        nseg = self._breaks.size - 1
        seg = np.clip(np.searchsorted(self._breaks, sigma, side="right") - 1, 0, nseg - 1)
        t = sigma - self._breaks[seg]
        width = self._breaks[seg + 1] - self._breaks[seg]
        k = np.clip((t / width * _SAMPLES_PER_SEGMENT).astype(int), 0, _SAMPLES_PER_SEGMENT - 1)
        return seg, t, seg * _SAMPLES_PER_SEGMENT + k

    # ------------------------------------------------------------ arc length

    def _speed(self, seg: np.ndarray, t: np.ndarray) -> np.ndarray:
        d1 = _horner(self._coef[1], seg, t)
        return np.hypot(d1[..., 0], d1[..., 1])

    def _arc(self, seg: np.ndarray, ta: np.ndarray, tb: np.ndarray) -> np.ndarray:
        """Signed arc length from local ``ta`` to ``tb`` in segments ``seg`` (all shape (n,)).

        Adaptive Gauss-Legendre: an interval is accepted when its 8- and 4-point rules agree to
        ``_ARC_RTOL`` (relative) or ``_ARC_ATOL`` times the curve size, else it is bisected.
        """
        total = np.zeros(seg.shape)
        owner = np.arange(seg.size)
        atol = _ARC_ATOL * self._size
        for depth in range(_ARC_MAX_DEPTH):
            half = 0.5 * (tb - ta)
            nodes = (ta + half)[:, None] + half[:, None] * _GL_X
            speed = self._speed(seg, nodes)
            i8 = speed[:, :8] @ _GL8_W * half
            i4 = speed[:, 8:] @ _GL4_W * half
            ok = np.abs(i8 - i4) <= _ARC_RTOL * np.abs(i8) + atol
            if depth == _ARC_MAX_DEPTH - 1:
                ok[:] = True
            if ok.all() and depth == 0:
                return i8
            np.add.at(total, owner[ok], i8[ok])
            if ok.all():
                return total
            bad = ~ok
            mid = (ta + half)[bad]
            seg = np.tile(seg[bad], 2)
            owner = np.tile(owner[bad], 2)
            ta, tb = np.concatenate([ta[bad], mid]), np.concatenate([mid, tb[bad]])
        return total

    def _s_at(self, seg: np.ndarray, t: np.ndarray, interval: np.ndarray) -> np.ndarray:
        """Arc length at local t of segment seg, in sample interval ``interval`` (exactly the
        table value at an interval end)."""
        s = self._s_table[interval] + self._arc(seg, self._iv_ta[interval], t)
        return np.where(t == self._iv_tb[interval], self._s_table[interval + 1], s)

    def s_at_sigma(self, sigma: ArrayLike) -> np.ndarray:
        """Arc length s(sigma) from sigma = 0 (L), same shape as ``sigma``.

        ``sigma`` must lie in ``sigma_range`` (open curve) or is wrapped (closed curve).
        """
        sig, scalar = self._check_sigma(sigma)
        seg, t, interval = self._locate(sig)
        out = self._s_at(seg, t, interval)
        return out[0] if scalar else out

    def sigma_at_s(self, s: ArrayLike) -> np.ndarray:
        """Parameter sigma(s) at arc length ``s`` (L), same shape as ``s``.

        Inverts :meth:`s_at_sigma` by safeguarded Newton (bisection fallback) inside the sample
        interval bracketing ``s``; stopped when the step is below 1e-12 of the
        interval (the error is then its square). ``s`` must lie in
        ``[0, length]`` (open) or is wrapped modulo ``length`` (closed).
        """
        arr, scalar = self._check_s(s)
        j = np.clip(np.searchsorted(self._s_table, arr, side="right") - 1, 0,
                    self._iv_seg.size - 1)
        sigma = self._invert_arc(arr, j)
        return sigma[0] if scalar else sigma

    def _invert_arc(self, s: np.ndarray, j: np.ndarray) -> np.ndarray:
        seg, ta = self._iv_seg[j], self._iv_ta[j]
        lo, hi = ta.copy(), self._iv_tb[j].copy()
        target = s - self._s_table[j]
        seg_len = self._s_table[j + 1] - self._s_table[j]
        t = lo + (hi - lo) * np.where(seg_len > 0, target / np.where(seg_len > 0, seg_len, 1), 0)
        tol = 1e-12 * (hi - lo)
        for _ in range(100):
            f = self._arc(seg, ta, t) - target
            lo, hi = np.where(f < 0, t, lo), np.where(f < 0, hi, t)
            step = f / np.maximum(self._speed(seg, t), 1e-300)
            t_new = t - step
            outside = ~((t_new >= lo) & (t_new <= hi))
            t_new = np.where(outside, 0.5 * (lo + hi), t_new)
            done = np.abs(t_new - t) <= tol
            t = t_new
            if done.all():
                break
        sigma = np.clip(self._breaks[seg] + t, *self.sigma_range)
        return np.where(s == self._s_table[j + 1], self._iv_sigma[j + 1], sigma)

    def point_at_s(self, s: ArrayLike) -> np.ndarray:
        """Curve point at arc length ``s`` (L): shape (2,) for a scalar, (M, 2) for (M,)."""
        sigma = np.atleast_1d(self.sigma_at_s(s))
        seg, t, _ = self._locate(sigma)
        out = _horner(self._coef[0], seg, t)
        return out[0] if np.ndim(s) == 0 else out

    # ------------------------------------------------------------ evaluation

    def evaluate(self, sigma: ArrayLike) -> CurveFrame:
        """Points and Frenet quantities at parameters ``sigma`` (scalar or shape (M,)).

        See :class:`CurveFrame` for the fields and shapes. At a knot the derivatives of the
        segment starting there are used (``dC/ds`` of the cubic jumps at knots).

        Raises
        ------
        ValueError
            ``sigma`` is not finite, or (open curve) outside ``sigma_range``.
        """
        sig, scalar = self._check_sigma(sigma)
        seg, t, interval = self._locate(sig)
        frame = self._frame(seg, t, interval, sig)
        if not scalar:
            return frame
        return CurveFrame(*(np.asarray(getattr(frame, f.name))[0] for f in fields(frame)))

    def point(self, sigma: float) -> np.ndarray:
        """The curve point (2,) at one parameter ``sigma`` (L): :meth:`evaluate`'s ``point``
        without the Frenet quantities and arc length, for trackers that need only the point."""
        (sig,), _ = self._check_sigma(sigma)
        seg = min(max(int(np.searchsorted(self._breaks, sig, side="right")) - 1, 0),
                  self._breaks.size - 2)
        t = float(sig - self._breaks[seg])
        cx, cy = self._segment_coefficients(seg)[:2]
        return np.array([_poly(cx, t), _poly(cy, t)])

    def _frame(self, seg: np.ndarray, t: np.ndarray, interval: np.ndarray,
               sigma: np.ndarray) -> CurveFrame:
        r, d1, d2, d3 = (_horner(coef, seg, t) for coef in self._coef[:4])
        tangent, normal, curvature, rate, speed = _frenet(d1, d2, d3, self._cusp_speed)
        s = self._s_at(seg, t, interval)
        return CurveFrame(sigma, s, r, tangent, normal, curvature, rate, speed)

    # ------------------------------------------------------------ closest point

    def closest(self, p: ArrayLike, hint: float | None = None, *, window: float = 2.0,
                margin: float | None = None) -> ClosestPoint:
        """Closest point ``h_p`` of the curve to ``p`` and the Frenet quantities there.

        The curve is cut into sample intervals (8 per spline segment). A lower bound of the
        distance from ``p`` to the curve over each interval (distance to its chord minus a bound
        on the curve's deviation from the chord) selects the intervals that can hold the
        minimum; these are refined, best bound first, by a safeguarded Newton iteration on
        ``(r(sigma) - p) . r'(sigma) = 0`` bracketed by the interval (bisection fallback), the
        interval ends being candidates too, until no remaining bound beats the best distance.
        The result is the global minimum unless p is almost equidistant from more than 16
        intervals (p near a center of curvature), where it is within the bound gap of it.

        Parameters
        ----------
        p : array_like, shape (2,)
            The point, e.g. the laser spot (L).
        hint : float, optional
            Previous sigma of a tracker (a scalar in ``sigma_range``, wrapped if closed). The
            intervals within ``window`` of it are searched first; that local minimum is kept
            unless a point elsewhere on the curve is closer to ``p`` by more than ``margin``, in
            which case the global search result is returned. The result is thus the global
            minimum up to ``margin``, and the hint keeps a tracker on its branch where the path
            crosses itself (where the two distances tie to rounding). If the local minimum is
            cut by the window edge (not a stationary point), the margin does not apply.
        window : float
            Half width of the hint's search window (point-index units), > 0.
        margin : float, optional
            Distance (L) by which another branch must be closer to leave the hint's, >= 0;
            default 1e-9 times the curve size (bounding-box diagonal of the points). A larger
            value adds hysteresis against jumping between nearby branches.

        Returns
        -------
        ClosestPoint

        Raises
        ------
        ValueError
            ``p`` is not a finite point of shape (2,); ``hint``, ``window`` or ``margin`` is
            out of range.
        """
        p = _as_point(p)
        gaps, bounds = self._distance_bounds(p)
        everywhere = np.ones(bounds.size, dtype=bool)
        if hint is None:
            best = self._search(p, gaps, bounds, everywhere, math.inf)
        else:
            margin = 1e-9 * self._size if margin is None else margin
            margin = _positive(margin, "margin", allow_zero=True)
            inside = self._window_mask(hint, _positive(window, "window"))
            best = self._search(p, gaps, bounds, inside, math.inf)
            cut = self._at_window_edge(inside, *best[2:])
            upper = best[0] - (0.0 if cut else margin)
            other = self._search(p, gaps, bounds, ~inside, upper)
            if other is not None:
                best = other
        return self._closest_point(p, *best[1:])

    def closest_distances(self, points: ArrayLike) -> np.ndarray:
        """``closest(p).distance`` (signed, L) for each of many points (M, 2), without hints:
        the same bounds and safeguarded Newton as :meth:`closest`, vectorized over the points
        and every interval whose bound admits the minimum (not only the 16 best), for ground
        truth over a whole run."""
        p = np.asarray(points, dtype=float).reshape(-1, 2)
        if not np.isfinite(p).all():
            raise ValueError("points must be finite, shape (M, 2)")
        gx, gy = p[:, :1] - self._sx, p[:, 1:] - self._sy               # (M, samples)
        gaps = np.hypot(gx, gy)
        u = np.clip((gx[:, :-1] * self._dx + gy[:, :-1] * self._dy) * self._inv_dd, 0.0, 1.0)
        bounds = np.hypot(gx[:, :-1] - u * self._dx, gy[:, :-1] - u * self._dy) - self._sagitta
        owner, interval = np.nonzero(bounds <= gaps.min(axis=1, keepdims=True))
        seg, ta, tb = self._iv_seg[interval], self._iv_ta[interval], self._iv_tb[interval]
        px, py = p[owner, 0], p[owner, 1]
        fa, da = self._stationarity_many(seg, ta, px, py)
        fb, db = self._stationarity_many(seg, tb, px, py)
        t, d = np.where(da <= db, ta, tb), np.minimum(da, db)
        inner = np.flatnonzero((fa < 0.0) & (fb > 0.0))
        if inner.size:
            root = self._newton_many(seg[inner], ta[inner], tb[inner], px[inner], py[inner])
            d_root = self._stationarity_many(seg[inner], root, px[inner], py[inner])[1]
            better = d_root < d[inner]
            t[inner[better]], d[inner[better]] = root[better], d_root[better]
        order = np.lexsort((d, owner))
        first = order[np.r_[True, owner[order][1:] != owner[order][:-1]]]
        return self._signed_distances(p, seg[first], t[first])

    def _signed_distances(self, p: np.ndarray, seg: np.ndarray, t: np.ndarray) -> np.ndarray:
        """``ClosestPoint.distance`` at local t of segments seg for points p (M, 2)."""
        if self._closed:  # the end of a closed curve is its start, as in _closest_point
            wrap = self._breaks[seg] + t >= self._breaks[-1]
            seg, t = np.where(wrap, 0, seg), np.where(wrap, 0.0, t)
        x, y, x1, y1 = self._values_many(seg, t)[:4]
        speed = np.hypot(x1, y1)
        cusp = speed <= self._cusp_speed
        speed = np.where(cusp, 1.0, speed)
        out = ((p[:, 1] - y) * x1 - (p[:, 0] - x) * y1) / speed
        for k in np.flatnonzero(cusp):  # the limit tangent: rare, the scalar path has it
            out[k] = self.closest(p[k]).distance
        return out

    def _values_many(self, seg: np.ndarray, t: np.ndarray) -> np.ndarray:
        """r, r', r'' and r''' (x and y each, 8 rows) at local t of segments seg, (8, n)."""
        c = self._coef_stack[seg]                       # (n, 8, degree + 1)
        value = c[:, :, 0] + 0.0 * t[:, None]
        for m in range(1, c.shape[2]):
            value = value * t[:, None] + c[:, :, m]
        return value.T

    def _stationarity_many(self, seg: np.ndarray, t: np.ndarray, px: np.ndarray,
                           py: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """f = (r - p).r' and |r - p|^2 at each (segment, local t, point)."""
        x, y, x1, y1 = self._values_many(seg, t)[:4]
        ex, ey = x - px, y - py
        return ex * x1 + ey * y1, ex * ex + ey * ey

    def _newton_many(self, seg: np.ndarray, lo: np.ndarray, hi: np.ndarray, px: np.ndarray,
                     py: np.ndarray) -> np.ndarray:
        """:meth:`_newton` on many brackets at once (f(lo) < 0 < f(hi) each)."""
        t = 0.5 * (lo + hi)
        tol = 1e-12 * (hi - lo)
        step_old = hi - lo
        done = np.zeros(t.size, dtype=bool)
        for _ in range(100):
            x, y, x1, y1, x2, y2 = self._values_many(seg, t)[:6]
            ex, ey = x - px, y - py
            f = ex * x1 + ey * y1
            df = x1 * x1 + y1 * y1 + ex * x2 + ey * y2
            root = f == 0.0
            lo, hi = np.where(f < 0.0, t, lo), np.where(f > 0.0, t, hi)
            newton = t - f / np.where(df > 0.0, df, 1.0)
            t_new = np.where(df > 0.0, newton, lo - 1.0)
            bisect = ~((lo <= t_new) & (t_new <= hi)) | (np.abs(2.0 * f) > np.abs(step_old * df))
            t_new = np.where(bisect, 0.5 * (lo + hi), t_new)
            keep = done | root
            step_old = np.where(keep, step_old, np.abs(t_new - t))
            t = np.where(keep, t, t_new)
            done = keep | (step_old <= tol)
            if done.all():
                break
        return t

    def _at_window_edge(self, inside: np.ndarray, t: float, interval: int) -> bool:
        """Whether local t at the start or end of a sample interval is where the window cuts
        the curve (the neighbouring interval is outside the window; ends of an open curve and
        interior points do not count)."""
        last = inside.size - 1
        if t == self._iv_ta[interval]:
            before = interval - 1 if interval > 0 else (last if self._closed else None)
            return before is not None and not inside[before]
        if t == self._iv_tb[interval]:
            after = interval + 1 if interval < last else (0 if self._closed else None)
            return after is not None and not inside[after]
        return False

    def _distance_bounds(self, p: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(|p - sample| (M+1,), lower bound of the distance over each interval (M,))."""
        ex, ey = p[0] - self._sx, p[1] - self._sy
        gaps = np.hypot(ex, ey)
        ex, ey = ex[:-1], ey[:-1]
        u = np.clip((ex * self._dx + ey * self._dy) * self._inv_dd, 0.0, 1.0)
        chord = np.hypot(ex - u * self._dx, ey - u * self._dy)
        return gaps, chord - self._sagitta

    def _window_mask(self, hint: float, window: float) -> np.ndarray:
        """Sample intervals overlapping ``[hint - window, hint + window]`` (wrapped if closed)."""
        if np.ndim(hint) != 0:
            raise ValueError(f"hint must be a scalar sigma, got shape {np.shape(hint)}")
        (h,), _ = self._check_sigma(hint, "hint")
        a, b = self._iv_sigma[:-1], self._iv_sigma[1:]
        if not self._closed:
            return (b >= h - window) & (a <= h + window)
        period = self._breaks[-1]
        mid, half = 0.5 * (a + b), 0.5 * (b - a)
        offset = np.mod(mid - h + 0.5 * period, period) - 0.5 * period
        return np.abs(offset) <= window + half

    def _search(self, p: np.ndarray, gaps: np.ndarray, bounds: np.ndarray, mask: np.ndarray,
                upper: float) -> tuple[float, int, float, int] | None:
        """Best (distance, segment, local t, interval) over the masked intervals, if closer
        than ``upper``; else None."""
        idx = np.flatnonzero(mask)
        if idx.size == 0:
            return None
        threshold = min(upper, float(np.minimum(gaps[idx], gaps[idx + 1]).min()))
        idx = idx[bounds[idx] <= threshold]
        order = idx[np.argsort(bounds[idx])][:_MAX_CANDIDATES]
        px, py = float(p[0]), float(p[1])
        best, best_distance = None, upper
        for j in order.tolist():
            if bounds[j] >= best_distance:
                break
            seg = int(self._iv_seg[j])
            ta, tb = float(self._iv_ta[j]), float(self._iv_tb[j])
            t, distance = self._refine(seg, ta, tb, px, py)
            if distance < best_distance:
                best, best_distance = (distance, seg, t, j), distance
        return best

    def _refine(self, seg: int, ta: float, tb: float, px: float,
                py: float) -> tuple[float, float]:
        """(local t, distance) of the closest point of one sample interval to (px, py)."""
        fa, da = self._stationarity(seg, ta, px, py)
        fb, db = self._stationarity(seg, tb, px, py)
        best_t, best_d = (ta, da) if da <= db else (tb, db)
        if fa < 0.0 < fb:
            t = self._newton(seg, ta, tb, px, py)
            d = self._stationarity(seg, t, px, py)[1]
            if d < best_d:
                best_t, best_d = t, d
        return best_t, math.sqrt(best_d)

    def _stationarity(self, seg: int, t: float, px: float, py: float,
                      with_slope: bool = False) -> tuple[float, ...]:
        """f = (r - p).r', |r - p|^2 (and f' = |r'|^2 + (r - p).r'') at local t, in floats."""
        cx, cy, c1x, c1y, c2x, c2y = self._segment_coefficients(seg)[:6]
        ex, ey = _poly(cx, t) - px, _poly(cy, t) - py
        x1, y1 = _poly(c1x, t), _poly(c1y, t)
        f = ex * x1 + ey * y1
        if not with_slope:
            return f, ex * ex + ey * ey
        return f, x1 * x1 + y1 * y1 + ex * _poly(c2x, t) + ey * _poly(c2y, t)

    def _newton(self, seg: int, lo: float, hi: float, px: float, py: float) -> float:
        """Root of f in (lo, hi) with f(lo) < 0 < f(hi): Newton with a bisection safeguard."""
        t = 0.5 * (lo + hi)
        tol = 1e-12 * (hi - lo)
        step_old = hi - lo
        for _ in range(100):
            f, df = self._stationarity(seg, t, px, py, with_slope=True)
            if f == 0.0:
                return t
            if f < 0.0:
                lo = t
            else:
                hi = t
            t_new = t - f / df if df > 0.0 else lo - 1.0
            if not (lo <= t_new <= hi) or abs(2.0 * f) > abs(step_old * df):
                t_new = 0.5 * (lo + hi)
            step_old = abs(t_new - t)
            t = t_new
            if step_old <= tol:
                break
        return t

    def _closest_point(self, p: np.ndarray, seg: int, t: float, interval: int) -> ClosestPoint:
        t = float(t)
        sigma = float(self._breaks[seg]) + t
        if self._closed and sigma >= self._breaks[-1]:
            seg, t, interval, sigma = 0, 0.0, 0, 0.0
        px, py = float(p[0]), float(p[1])
        coef = self._segment_coefficients(seg)
        x, y, x1, y1, x2, y2, x3, y3 = (_poly(c, t) for c in coef)
        (tx, ty), curvature, rate, speed = self._frenet_scalar(x1, y1, x2, y2, x3, y3)
        ta, tb = float(self._iv_ta[interval]), float(self._iv_tb[interval])
        if t == tb:
            s = float(self._s_table[interval + 1])
        else:
            s = float(self._s_table[interval]) + self._arc_scalar(seg, coef[2:4], ta, t)
        return ClosestPoint(
            sigma=sigma, s=s, point=np.array([x, y]), tangent=np.array([tx, ty]),
            normal=np.array([-ty, tx]), distance=(py - y) * tx - (px - x) * ty,
            curvature=curvature, curvature_rate=rate,
            at_start=not self._closed and sigma == self._breaks[0],
            at_end=not self._closed and sigma == self._breaks[-1], ds_dsigma=speed,
        )

    def _frenet_scalar(self, x1: float, y1: float, x2: float, y2: float, x3: float,
                       y3: float) -> tuple[tuple[float, float], float, float, float]:
        """Scalar twin of :func:`_frenet`: ((t_x, t_y), C, dC/ds, |r'|)."""
        speed = math.hypot(x1, y1)
        if speed <= self._cusp_speed:
            tangent, _, _, _, speed_arr = _frenet(
                np.array([[x1, y1]]), np.array([[x2, y2]]), np.array([[x3, y3]]),
                self._cusp_speed)
            return (float(tangent[0, 0]), float(tangent[0, 1])), 0.0, 0.0, float(speed_arr[0])
        q = speed * speed
        cross = x1 * y2 - y1 * x2
        dot = x1 * x2 + y1 * y2
        rate = ((x1 * y3 - y1 * x3) - 3.0 * cross * dot / q) / (q * q)
        return (x1 / speed, y1 / speed), cross / (q * speed), rate, speed

    def _arc_scalar(self, seg: int, d1: list[list[float]], ta: float, tb: float) -> float:
        """Scalar twin of :meth:`_arc` for one interval (falls back to it if not converged)."""
        c1x, c1y = d1
        half = 0.5 * (tb - ta)
        mid = ta + half
        speed = [math.hypot(_poly(c1x, mid + half * x), _poly(c1y, mid + half * x))
                 for x in _GL_X_LIST]
        i8 = half * sum(w * v for w, v in zip(_GL8_W_LIST, speed[:8], strict=True))
        i4 = half * sum(w * v for w, v in zip(_GL4_W_LIST, speed[8:], strict=True))
        if abs(i8 - i4) <= _ARC_RTOL * abs(i8) + _ARC_ATOL * self._size:
            return i8
        return float(self._arc(np.array([seg]), np.array([ta]), np.array([tb]))[0])


def _poly(coef: list[float], t: float) -> float:
    """Horner evaluation of descending-power coefficients at a float t."""
    value = 0.0
    for c in coef:
        value = value * t + c
    return value


# ---------------------------------------------------------------- module functions


def resample(points: ArrayLike | PathCurve, spacing: float, *, closed: bool = False,
             degree: int = 3) -> np.ndarray:
    """Points equally spaced in arc length along the curve through ``points``.

    Parameters
    ----------
    points : array_like, shape (N, 2), or PathCurve
        The points (L), or an already built curve (then ``closed`` and ``degree`` are ignored).
    spacing : float
        Requested arc-length spacing (L), > 0. The spacing used is ``length / n`` with
        ``n = round(length / spacing)`` (at least 1 open, 3 closed), so that both ends are kept.
    closed, degree : bool, int
        As for :class:`PathCurve`.

    Returns
    -------
    ndarray, shape (n + 1, 2) for an open curve (first and last input points included), or
    (n, 2) for a closed one (starting at the first point, not repeated at the end).

    Raises
    ------
    ValueError
        ``spacing`` is not finite and > 0, or ``points`` is invalid (see :class:`PathCurve`).
    """
    spacing = _positive(spacing, "spacing")
    curve = points if isinstance(points, PathCurve) else PathCurve(points, closed, degree)
    n = round(curve.length / spacing)
    if curve.closed:
        n = max(n, 3)
        return curve.point_at_s(np.arange(n) * (curve.length / n))
    n = max(n, 1)
    s = np.linspace(0.0, curve.length, n + 1)
    return curve.point_at_s(s)


def turn_radius_min(curve: PathCurve | ArrayLike) -> float:
    """Minimum radius of curvature ``1 / max|C|`` over the curve (L); inf for a straight one.

    ``max|C|`` is taken over the sample grid (8 points per spline segment), then refined in the
    sample intervals around the 8 largest values, where ``dC/dsigma`` changes sign, by Brent's
    method. A curve with ``max|C| * size < 1e-12`` (size: bounding-box diagonal of its points)
    counts as straight.

    Parameters
    ----------
    curve : PathCurve or array_like, shape (N, 2)
        The curve, or points to build an open cubic one from.
    """
    if not isinstance(curve, PathCurve):
        curve = PathCurve(curve)
    grid = curve._iv_sigma
    frame = curve.evaluate(grid)
    magnitude = np.abs(frame.curvature)
    best = float(magnitude.max())
    for j in np.argsort(magnitude)[-8:]:
        for a, b in ((j - 1, j), (j, j + 1)):
            if a >= 0 and b < grid.size:
                best = max(best, _refine_curvature(curve, grid[a], grid[b]))
    if best * curve._size < _STRAIGHT_RTOL:
        return math.inf
    return 1.0 / best


def _refine_curvature(curve: PathCurve, a: float, b: float) -> float:
    """max|C| at an interior extremum of C on (a, b), or 0 if dC/dsigma keeps its sign."""
    def rate(sigma: float) -> float:
        return float(curve.evaluate(sigma).curvature_rate)

    # stay inside one segment: evaluate() uses the segment to the right of a knot
    b_in = b - 1e-12 * max(1.0, abs(b))
    ra, rb = rate(a), rate(b_in)
    if not ra * rb < 0.0:
        return 0.0
    from scipy.optimize import brentq

    root = brentq(rate, a, b_in, xtol=1e-14, rtol=1e-14)
    return float(abs(curve.evaluate(root).curvature))
