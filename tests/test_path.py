"""PathCurve against independent oracles: circles (analytic projection, and the exact knot values
of the periodic cubic spline of a sampled circle), straight lines, curves the splines reproduce
exactly (polynomials: curvature, dC/ds, arc length and closest points against scipy quadrature
and brute-force minimization on the analytic curve), an ellipse against its analytic curvature,
finite differences of the spline's own curvature along s, resampling, the hint, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from numpy.polynomial import Polynomial
from scipy.integrate import quad
from scipy.optimize import minimize_scalar

from controllers.path import ClosestPoint, CurveFrame, PathCurve, resample, turn_radius_min

R = 80.0  # px
CENTER = np.array([320.0, 240.0])
N = 64
THETA = 2.0 * math.pi / N  # turning angle per point interval of the full circle


def circle(n: int = N, arc: float = 2.0 * math.pi, closed: bool = True) -> np.ndarray:
    """n points on the circle of radius R about CENTER, counter-clockwise from angle 0."""
    angles = np.arange(n) * (arc / n if closed else arc / (n - 1))
    return CENTER + R * np.column_stack([np.cos(angles), np.sin(angles)])


def cubic_spline_circle_knot_curvature(theta: float) -> float:
    """Exact curvature times R at the knots of the periodic cubic spline of a sampled circle.

    For samples of a Fourier mode the spline's knot slopes and second derivatives are the exact
    ones times mu = 6 sin(theta) / (theta (4 + 2 cos(theta))) and
    nu = 6 (2 - 2 cos(theta)) / (theta^2 (4 + 2 cos(theta))) (from the tridiagonal systems), so
    C R = nu / mu^2 at the knots.
    """
    mu = 6.0 * math.sin(theta) / (theta * (4.0 + 2.0 * math.cos(theta)))
    nu = 6.0 * (2.0 - 2.0 * math.cos(theta)) / (theta**2 * (4.0 + 2.0 * math.cos(theta)))
    return nu / mu**2


def random_points_around(rng: np.random.Generator, count: int, low: float, high: float):
    """(points, angles, radii) at radii in [low, high] * R about CENTER."""
    angles = rng.uniform(0.0, 2.0 * math.pi, count)
    radii = rng.uniform(low, high, count) * R
    unit = np.column_stack([np.cos(angles), np.sin(angles)])
    return CENTER + radii[:, None] * unit, angles, radii


# ---- circles

@pytest.mark.parametrize("degree", [3, 5])
@pytest.mark.parametrize("closed", [True, False])
def test_interpolates_the_points_at_their_index(closed, degree):
    pts = circle() if closed else circle(arc=1.5 * math.pi, closed=False)
    curve = PathCurve(pts, closed=closed, degree=degree)
    np.testing.assert_allclose(curve.evaluate(np.arange(N)).point, pts, rtol=0, atol=1e-10 * R)
    assert curve.sigma_range == ((0.0, float(N)) if closed else (0.0, N - 1.0))


@pytest.mark.parametrize(("degree", "rtol"), [(3, 2e-7), (5, 1e-10)])
def test_closed_circle_length(degree, rtol):
    curve = PathCurve(circle(), closed=True, degree=degree)
    assert curve.length == pytest.approx(2.0 * math.pi * R, rel=rtol)


def test_closed_circle_cubic_curvature_is_the_spline_of_the_circle():
    """The cubic's curvature at the knots is the exact spline value nu/mu^2/R (about
    1 + theta^2/12), and stays within [1 - theta^2/24, that] / R in between (the O(h^2)
    ripple of a cubic spline)."""
    curve = PathCurve(circle(), closed=True)
    knot_value = cubic_spline_circle_knot_curvature(THETA)
    assert knot_value - 1.0 == pytest.approx(THETA**2 / 12, rel=0.01)
    at_knots = curve.evaluate(np.arange(N)).curvature * R
    np.testing.assert_allclose(at_knots, knot_value, rtol=1e-10)
    dense = curve.evaluate(np.linspace(0.0, N, 6401)[:-1])
    assert dense.curvature.max() * R <= knot_value + 1e-10
    assert dense.curvature.min() * R >= 1.0 - 1.01 * THETA**2 / 24
    # the ripple of amplitude theta^2/8 / R over half a segment (R theta / 2): dC/ds ~ theta / R^2
    assert np.abs(dense.curvature_rate).max() * R**2 <= 0.6 * THETA


def test_closed_circle_quintic_curvature_and_rate():
    curve = PathCurve(circle(), closed=True, degree=5)
    dense = curve.evaluate(np.linspace(0.0, N, 6401)[:-1])
    np.testing.assert_allclose(dense.curvature * R, 1.0, rtol=0, atol=1e-6)
    assert np.abs(dense.curvature_rate).max() * R**2 < 1e-4


@pytest.mark.parametrize(("degree", "tol"), [(3, 1.05 * (1.5 * math.pi / (N - 1)) ** 2 / 12),
                                             (5, 1e-4)])
def test_open_arc_curvature_away_from_the_ends(degree, tol):
    curve = PathCurve(circle(arc=1.5 * math.pi, closed=False), degree=degree)
    frame = curve.evaluate(np.linspace(3.0, N - 4.0, 3000))
    np.testing.assert_allclose(frame.curvature * R, 1.0, rtol=0, atol=tol)
    whole = curve.evaluate(np.linspace(0.0, N - 1.0, 3000))
    assert np.abs(whole.curvature * R - 1.0).max() < 5e-3  # not-a-knot ends
    assert curve.length == pytest.approx(1.5 * math.pi * R, rel=1e-7)


@pytest.mark.parametrize("degree", [3, 5])
def test_circle_closest_is_the_radial_projection(degree):
    curve = PathCurve(circle(), closed=True, degree=degree)
    rng = np.random.default_rng(7)
    points, angles, radii = random_points_around(rng, 300, 0.2, 2.0)
    for p, angle, radius in zip(points, angles, radii, strict=True):
        hit = curve.closest(p)
        radial = np.array([math.cos(angle), math.sin(angle)])
        assert isinstance(hit, ClosestPoint)
        # counter-clockwise circle: the normal points inward, d = R - |p - c| (> 0 inside)
        assert hit.distance == pytest.approx(R - radius, abs=1e-5 * R)
        np.testing.assert_allclose(hit.point, CENTER + R * radial, rtol=0, atol=1e-4 * R)
        np.testing.assert_allclose(hit.tangent, [-radial[1], radial[0]], rtol=0, atol=1e-4)
        np.testing.assert_allclose(hit.normal, -radial, rtol=0, atol=1e-4)
        assert hit.s == pytest.approx(np.mod(angle, 2 * math.pi) * R, abs=1e-4 * R)
        assert hit.sigma == pytest.approx(np.mod(angle, 2 * math.pi) / THETA, abs=1e-4 / THETA)
        assert not (hit.at_start or hit.at_end)


@pytest.mark.parametrize("degree", [3, 5])
def test_circle_center_is_equidistant(degree):
    """Every point of the circle is a minimizer: any is fine, but finite and at distance R."""
    hit = PathCurve(circle(), closed=True, degree=degree).closest(CENTER)
    assert hit.distance == pytest.approx(R, rel=1e-5)
    assert math.hypot(*(hit.point - CENTER)) == pytest.approx(R, rel=1e-5)


def test_signed_distance_and_curvature_follow_the_normal():
    """Counter-clockwise: the normal points inward, C > 0; clockwise: outward, C < 0. Inside
    points have d > 0 in the first case and d < 0 in the second."""
    inside, outside = CENTER + [10.0, 5.0], CENTER + [1.5 * R, 0.3 * R]
    ccw = PathCurve(circle(), closed=True)
    cw = PathCurve(circle()[::-1], closed=True)
    for curve, sign in ((ccw, 1.0), (cw, -1.0)):
        hit_in, hit_out = curve.closest(inside), curve.closest(outside)
        assert sign * hit_in.distance > 0 and sign * hit_out.distance < 0
        assert sign * hit_in.curvature > 0 and sign * hit_out.curvature > 0
        to_center = CENTER - hit_in.point
        assert sign * (hit_in.normal @ to_center) > 0
        assert hit_in.distance == pytest.approx((inside - hit_in.point) @ hit_in.normal)


@pytest.mark.parametrize("closed", [True, False])
def test_tangent_follows_increasing_sigma(closed):
    pts = circle() if closed else circle(arc=1.5 * math.pi, closed=False)
    curve = PathCurve(pts, closed=closed)
    sigma = np.linspace(0.01, N - 1.01, 500)
    ahead = curve.evaluate(sigma + 1e-4).point - curve.evaluate(sigma - 1e-4).point
    frame = curve.evaluate(sigma)
    chord = ahead / np.linalg.norm(ahead, axis=1)[:, None]
    np.testing.assert_allclose(np.einsum("ij,ij->i", frame.tangent, chord), 1.0, atol=1e-8)
    np.testing.assert_allclose(np.linalg.norm(frame.tangent, axis=1), 1.0, atol=1e-14)
    np.testing.assert_allclose(frame.normal, np.column_stack([-frame.tangent[:, 1],
                                                              frame.tangent[:, 0]]))


def test_closed_curve_with_the_first_point_repeated():
    pts = circle()
    repeated = PathCurve(np.vstack([pts, pts[:1]]), closed=True)
    plain = PathCurve(pts, closed=True)
    assert repeated.period == plain.period == float(N)
    sigma = np.linspace(0.0, N, 333, endpoint=False)
    np.testing.assert_allclose(repeated.evaluate(sigma).point, plain.evaluate(sigma).point,
                               atol=1e-12 * R)
    np.testing.assert_allclose(plain.evaluate(N + 0.25).point, plain.evaluate(0.25).point,
                               atol=1e-12 * R)
    assert PathCurve(pts).period is None


def test_closed_hint_window_wraps():
    curve = PathCurve(circle(), closed=True)
    target = curve.evaluate(0.3).point * 1.0
    p = CENTER + 1.1 * (target - CENTER)
    hit = curve.closest(p, hint=N - 0.5)
    assert hit.sigma == pytest.approx(0.3, abs=1e-4)
    assert curve.closest(p, hint=-0.5).sigma == pytest.approx(hit.sigma, abs=1e-12)


# ---- straight lines

def line_oracle(a: np.ndarray, b: np.ndarray, p: np.ndarray) -> tuple[float, float]:
    """(signed distance with the normal rot90(b - a), parameter of the projection in [0, 1])."""
    direction = (b - a) / np.linalg.norm(b - a)
    normal = np.array([-direction[1], direction[0]])
    return float((p - a) @ normal), float((p - a) @ direction / np.linalg.norm(b - a))


@pytest.mark.parametrize("spacing", ["two", "uneven", "horizontal"])
def test_straight_line(spacing):
    a, b = np.array([12.0, 400.0]), np.array([610.0, 35.0])
    if spacing == "horizontal":
        b = np.array([610.0, 400.0])
    fractions = [0.0, 1.0] if spacing == "two" else [0.0, 0.1, 0.25, 0.35, 0.5, 0.7, 0.85, 1.0]
    pts = a + np.outer(fractions, b - a)
    curve = PathCurve(pts)
    frame = curve.evaluate(np.linspace(0.0, len(pts) - 1.0, 1001))
    assert np.isfinite(frame.curvature).all() and np.isfinite(frame.curvature_rate).all()
    assert np.abs(frame.curvature).max() < 1e-12
    assert np.abs(frame.curvature_rate).max() < 1e-12
    if spacing != "uneven":
        assert (frame.curvature == 0.0).all() and (frame.curvature_rate == 0.0).all()
    assert curve.length == pytest.approx(np.linalg.norm(b - a), rel=1e-12)
    assert turn_radius_min(curve) == math.inf
    rng = np.random.default_rng(3)
    for p in rng.uniform([-200.0, -200.0], [800.0, 600.0], (200, 2)):
        hit = curve.closest(p)
        distance, u = line_oracle(a, b, p)
        assert hit.distance == pytest.approx(distance, abs=1e-9)
        assert hit.at_start == (u < 0) and hit.at_end == (u > 1)
        if hit.at_start or hit.at_end:
            np.testing.assert_allclose(hit.point, a if u < 0 else b, atol=1e-12 * 700)
            assert hit.s == (0.0 if u < 0 else curve.length)
        else:
            np.testing.assert_allclose(hit.point, a + u * (b - a), atol=1e-9)
            assert hit.s == pytest.approx(u * np.linalg.norm(b - a), abs=1e-9)


def test_collinear_points_doubling_back_give_no_nan():
    """Collinear points that reverse: the spline stops (r' = 0, a cusp) on the line."""
    pts = np.array([[0.0, 0.0], [10.0, 10.0], [20.0, 20.0], [10.0, 10.0], [0.0, 0.0]])
    curve = PathCurve(pts)
    frame = curve.evaluate(np.linspace(0.0, 4.0, 4001))  # includes the cusp at sigma = 2
    for name in ("tangent", "normal", "curvature", "curvature_rate", "ds_dsigma"):
        assert np.isfinite(getattr(frame, name)).all(), name
    np.testing.assert_allclose(np.linalg.norm(frame.tangent, axis=1), 1.0, atol=1e-12)
    cusp = curve.evaluate(2.0)
    assert cusp.ds_dsigma == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(cusp.tangent, [-math.sqrt(0.5), -math.sqrt(0.5)], atol=1e-12)
    # the length integrand |r'| has a kink at the cusp: the adaptive quadrature still gets it
    assert curve.length == pytest.approx(40.0 * math.sqrt(2.0), rel=1e-12)
    assert curve.s_at_sigma(2.0) == pytest.approx(20.0 * math.sqrt(2.0), rel=1e-12)
    for p in ([25.0, 20.0], [5.0, 9.0], [-3.0, 2.0]):
        hit = curve.closest(p)
        assert np.isfinite([hit.distance, hit.curvature, hit.curvature_rate, hit.s]).all()


# ---- curves the splines reproduce exactly: polynomials of the spline's degree

POLY_X = Polynomial([5.0, 22.0, -0.9, 0.04])  # x(sigma), px
POLY_Y = Polynomial([300.0, -8.0, 3.1, -0.21])  # y(sigma), px
POLY_N = 12


def poly_curvature(sigma):
    x1, y1, x2, y2 = POLY_X.deriv(1), POLY_Y.deriv(1), POLY_X.deriv(2), POLY_Y.deriv(2)
    return (x1(sigma) * y2(sigma) - y1(sigma) * x2(sigma)) / np.hypot(x1(sigma), y1(sigma)) ** 3


def poly_speed(sigma):
    return np.hypot(POLY_X.deriv(1)(sigma), POLY_Y.deriv(1)(sigma))


def poly_curvature_rate(sigma, step=1e-3):
    """dC/ds by a 4th-order central difference of the analytic curvature (error ~1e-12)."""
    c = [poly_curvature(sigma + k * step) for k in (-2, -1, 1, 2)]
    return (c[0] - 8 * c[1] + 8 * c[2] - c[3]) / (12 * step) / poly_speed(sigma)


def poly_arc(a, b):
    return quad(poly_speed, a, b, epsabs=0.0, epsrel=2e-14, limit=200)[0]


@pytest.fixture(scope="module", params=[3, 5])
def poly_curve(request) -> PathCurve:
    sigma = np.arange(POLY_N, dtype=float)
    return PathCurve(np.column_stack([POLY_X(sigma), POLY_Y(sigma)]), degree=request.param)


def test_polynomial_curve_is_reproduced(poly_curve):
    sigma = np.linspace(0.0, POLY_N - 1.0, 777)
    frame = poly_curve.evaluate(sigma)
    np.testing.assert_allclose(frame.point, np.column_stack([POLY_X(sigma), POLY_Y(sigma)]),
                               rtol=0, atol=1e-9)
    np.testing.assert_allclose(frame.ds_dsigma, poly_speed(sigma), rtol=1e-10)
    np.testing.assert_allclose(frame.curvature, poly_curvature(sigma), rtol=1e-9, atol=1e-14)
    rate = poly_curvature_rate(sigma)
    np.testing.assert_allclose(frame.curvature_rate, rate, rtol=0,
                               atol=1e-7 * np.abs(rate).max())


def test_polynomial_arc_length_against_quadrature(poly_curve):
    assert poly_curve.length == pytest.approx(poly_arc(0.0, POLY_N - 1.0), rel=1e-12)
    sigma = np.random.default_rng(11).uniform(0.0, POLY_N - 1.0, 25)
    expected = [poly_arc(0.0, value) for value in sigma]
    np.testing.assert_allclose(poly_curve.s_at_sigma(sigma), expected, rtol=1e-12, atol=1e-10)


def test_polynomial_closest_against_brute_force(poly_curve):
    """Global minimum of |r(sigma) - p| on the analytic curve: dense grid, then bounded Brent
    around the best grid point, or an end of the curve."""
    grid = np.linspace(0.0, POLY_N - 1.0, 20001)
    curve_xy = np.column_stack([POLY_X(grid), POLY_Y(grid)])
    rng = np.random.default_rng(5)
    lo, hi = curve_xy.min(axis=0) - 60.0, curve_xy.max(axis=0) + 60.0
    for p in rng.uniform(lo, hi, (120, 2)):
        k = int(np.argmin(np.hypot(*(curve_xy - p).T)))
        result = minimize_scalar(
            lambda s, p=p: math.hypot(POLY_X(s) - p[0], POLY_Y(s) - p[1]),
            bounds=(grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]), method="bounded",
            options={"xatol": 1e-12})
        best = min(result.fun, *np.hypot(*(curve_xy[[0, -1]] - p).T))
        hit = poly_curve.closest(p)
        assert abs(hit.distance) <= np.hypot(*(hit.point - p)) + 1e-12
        assert np.hypot(*(hit.point - p)) == pytest.approx(best, abs=1e-8)
        if not (hit.at_start or hit.at_end):
            assert abs(hit.distance) == pytest.approx(best, abs=1e-8)
            # stationarity: p - h_p is along the normal
            assert abs((p - hit.point) @ hit.tangent) < 1e-8


def test_parabola_from_three_points_has_the_analytic_length():
    curve = PathCurve([[-1.0, 1.0], [0.0, 0.0], [1.0, 1.0]])
    assert curve.length == pytest.approx(math.sqrt(5.0) + math.asinh(2.0) / 2.0, rel=1e-13)
    assert curve.evaluate(1.0).curvature == pytest.approx(2.0, rel=1e-12)  # y = x^2 at 0


# ---- smooth curves the splines only approximate

ELLIPSE_A, ELLIPSE_B = 120.0, 70.0


def ellipse(n: int) -> np.ndarray:
    t = np.arange(n) * 2.0 * math.pi / n
    return np.column_stack([ELLIPSE_A * np.cos(t), ELLIPSE_B * np.sin(t)])


def ellipse_curvature(t):
    q = ELLIPSE_A**2 * np.sin(t) ** 2 + ELLIPSE_B**2 * np.cos(t) ** 2
    return ELLIPSE_A * ELLIPSE_B / q**1.5


def ellipse_curvature_rate(t):
    q = ELLIPSE_A**2 * np.sin(t) ** 2 + ELLIPSE_B**2 * np.cos(t) ** 2
    dq = (ELLIPSE_A**2 - ELLIPSE_B**2) * np.sin(2.0 * t)
    return -1.5 * ELLIPSE_A * ELLIPSE_B * dq / q**2.5 / np.sqrt(q)


@pytest.mark.parametrize(
    ("n", "degree", "c_tol", "rate_tol"),
    # tolerances: measured error times ~3; the cubic's C converges as h^2, its dC/ds as h
    # (r''' is piecewise constant), the quintic's as h^4 and h^3
    [(1024, 3, 1e-5, 1e-2), (256, 5, 2e-9, 5e-7)],
)
def test_ellipse_curvature_against_analytic(n, degree, c_tol, rate_tol):
    curve = PathCurve(ellipse(n), closed=True, degree=degree)
    sigma = np.linspace(0.0, n, 12001)[:-1] + 1e-7
    t = 2.0 * math.pi * sigma / n  # the spline's sigma follows the sampling parameter
    frame = curve.evaluate(sigma)
    np.testing.assert_allclose(frame.curvature, ellipse_curvature(t), rtol=c_tol)
    rate = ellipse_curvature_rate(t)
    np.testing.assert_allclose(frame.curvature_rate, rate, rtol=0,
                               atol=rate_tol * np.abs(rate).max())
    assert turn_radius_min(curve) == pytest.approx(ELLIPSE_B**2 / ELLIPSE_A, rel=c_tol)


def sine_points(n: int = N) -> np.ndarray:
    x = np.linspace(0.0, 400.0, n)
    return np.column_stack([x, 200.0 + 40.0 * np.sin(x / 30.0)])


def operator_points() -> np.ndarray:
    """An irregular hand-drawn-like path: uneven spacing, turns of both signs."""
    rng = np.random.default_rng(2)
    headings = np.cumsum(rng.normal(0.0, 0.35, 40))
    steps = rng.uniform(4.0, 15.0, 40)
    return np.cumsum(np.column_stack([steps * np.cos(headings), steps * np.sin(headings)]),
                     axis=0) + [100.0, 100.0]


@pytest.mark.parametrize("degree", [3, 5])
@pytest.mark.parametrize("make", [sine_points, operator_points])
def test_curvature_rate_is_the_derivative_of_curvature_along_s(make, degree):
    """Central differences of the spline's own C along s, inside segments (the cubic's dC/ds
    jumps at knots); this also exercises sigma_at_s."""
    curve = PathCurve(make(), degree=degree)
    breaks = curve.breaks  # segment ends: the knots for the cubic, fewer for the quintic
    rng = np.random.default_rng(9)
    seg = rng.integers(0, breaks.size - 1, 60)
    sigma = breaks[seg] + rng.uniform(0.2, 0.8, 60) * np.diff(breaks)[seg]
    frame = curve.evaluate(sigma)
    ds = 1e-4 * frame.ds_dsigma
    c_plus = curve.evaluate(curve.sigma_at_s(frame.s + ds)).curvature
    c_minus = curve.evaluate(curve.sigma_at_s(frame.s - ds)).curvature
    finite = (c_plus - c_minus) / (2.0 * ds)
    np.testing.assert_allclose(frame.curvature_rate, finite, rtol=0,
                               atol=1e-6 * np.abs(frame.curvature_rate).max())


# ---- arc length inversion, resampling, turn radius

@pytest.mark.parametrize("closed", [False, True])
def test_sigma_at_s_inverts_s_at_sigma(closed):
    curve = PathCurve(circle() if closed else operator_points(), closed=closed)
    hi = curve.sigma_range[1]
    sigma = np.random.default_rng(4).uniform(0.0, hi, 200)
    s = curve.s_at_sigma(sigma)
    np.testing.assert_allclose(curve.sigma_at_s(s), sigma, rtol=0, atol=1e-10 * hi)
    s_grid = np.linspace(0.0, curve.length, 101)[:-1]
    np.testing.assert_allclose(curve.s_at_sigma(curve.sigma_at_s(s_grid)), s_grid, rtol=0,
                               atol=1e-9 * curve.length)
    np.testing.assert_allclose(curve.point_at_s(s_grid),
                               curve.evaluate(curve.sigma_at_s(s_grid)).point, atol=1e-12 * hi)
    assert curve.point_at_s(s_grid[3]).shape == (2,)
    assert np.ndim(curve.sigma_at_s(1.0)) == 0
    if closed:
        np.testing.assert_allclose(curve.sigma_at_s(s_grid + curve.length),
                                   curve.sigma_at_s(s_grid), atol=1e-9)
    else:
        assert curve.sigma_at_s(curve.length) == hi
        assert curve.sigma_at_s(0.0) == 0.0


def test_resample_open_gives_equal_arc_spacing():
    curve = PathCurve(sine_points())
    points = resample(curve, 7.0)
    n = round(curve.length / 7.0)
    assert points.shape == (n + 1, 2)
    np.testing.assert_allclose(points[[0, -1]], sine_points()[[0, -1]], atol=1e-9)
    s = np.array([curve.closest(q, hint=h).s for q, h in zip(
        points, np.linspace(0.0, N - 1.0, n + 1), strict=True)])
    np.testing.assert_allclose(np.diff(s), curve.length / n, rtol=0, atol=1e-8 * curve.length)
    np.testing.assert_allclose(resample(sine_points(), 7.0), points)


def test_resample_closed_circle():
    points = resample(circle(), 10.0, closed=True)
    n = round(2.0 * math.pi * R / 10.0)
    assert points.shape == (n, 2)
    np.testing.assert_allclose(np.hypot(*(points - CENTER).T), R, atol=1e-5 * R)
    chords = np.hypot(*np.diff(np.vstack([points, points[:1]]), axis=0).T)
    np.testing.assert_allclose(chords, 2.0 * R * math.sin(math.pi / n), rtol=1e-5)
    np.testing.assert_allclose(points[0], circle()[0], atol=1e-9)


def test_turn_radius_min():
    quintic = PathCurve(circle(), closed=True, degree=5)
    assert turn_radius_min(quintic) == pytest.approx(R, rel=1e-6)
    cubic = PathCurve(circle(), closed=True)
    assert turn_radius_min(cubic) == pytest.approx(
        R / cubic_spline_circle_knot_curvature(THETA), rel=1e-9)
    assert turn_radius_min([[0.0, 0.0], [3.0, 4.0]]) == math.inf
    assert turn_radius_min(np.outer(np.arange(9.0), [2.0, 1.0])) == math.inf


# ---- duplicates, hint, consistency

def test_consecutive_duplicates_are_merged_keeping_the_index():
    pts = sine_points(20)
    doubled = np.insert(pts, [7, 7, 19], pts[[7, 7, 19]], axis=0)
    doubled[8] += 1e-13 * 400  # within 1e-12 of the size: a duplicate too
    # rows: 0..7, dup 8, dup 9, 10..20 (old 8..18), 21 (old 19), dup 22
    curve = PathCurve(doubled)
    assert curve.points.shape == (20, 2)
    assert curve.sigma_range == (0.0, 22.0)
    np.testing.assert_array_equal(curve.knots, np.r_[0:8, 10:21, 22])
    frame = curve.evaluate(curve.knots)
    np.testing.assert_allclose(frame.point, pts, atol=1e-9)
    assert np.isfinite(curve.evaluate(np.linspace(0.0, 22.0, 500)).curvature).all()


def test_hint_returns_the_global_minimum_when_unambiguous():
    curve = PathCurve(operator_points())
    rng = np.random.default_rng(8)
    lo, hi = curve.points.min(axis=0) - 20.0, curve.points.max(axis=0) + 20.0
    for p, hint in zip(rng.uniform(lo, hi, (150, 2)), rng.uniform(0.0, 39.0, 150),
                       strict=True):
        free, hinted = curve.closest(p), curve.closest(p, hint=hint)
        assert math.hypot(*(hinted.point - p)) <= math.hypot(*(free.point - p)) + 1e-9


def gerono(n: int = N) -> np.ndarray:
    """Figure-eight x = A cos t, y = A sin t cos t: its two branches cross at right angles at
    the origin, which is a knot of both (sigma = n/4 and 3n/4) by symmetry."""
    t = np.arange(n) * 2.0 * math.pi / n
    return 100.0 * np.column_stack([np.cos(t), np.sin(t) * np.cos(t)])


def test_hint_keeps_the_branch_at_a_crossing():
    curve = PathCurve(gerono(), closed=True)
    for hint, branch in ((15.2, 16.0), (16.9, 16.0), (47.1, 48.0), (48.6, 48.0)):
        hit = curve.closest([0.0, 0.0], hint=hint)
        assert hit.sigma == pytest.approx(branch, abs=1e-6)
        assert abs(hit.distance) < 1e-9


def test_hint_margin_is_hysteresis_between_branches():
    """p 5 px off branch A along A's normal lies on the tangent of branch B (perpendicular) at
    about 5 px / (14 px per index) from its crossing knot: B is closer by about 5 px."""
    curve = PathCurve(gerono(), closed=True)
    branch_a = curve.evaluate(16.0)
    p = branch_a.point + 5.0 * branch_a.normal
    jumped = curve.closest(p, hint=16.2)
    assert jumped.sigma == pytest.approx(48.0 + 5.0 / curve.evaluate(48.0).ds_dsigma, abs=0.02)
    assert abs(jumped.distance) < 0.01
    assert jumped.sigma == pytest.approx(curve.closest(p).sigma, abs=1e-12)
    kept = curve.closest(p, hint=16.2, margin=6.0)
    assert kept.sigma == pytest.approx(16.0, abs=0.01)
    assert kept.distance == pytest.approx(5.0, abs=1e-3)
    assert curve.closest(p, hint=16.2, margin=4.0).sigma == pytest.approx(jumped.sigma)


def test_hint_window_edge_is_not_kept_by_the_margin():
    curve = PathCurve(circle(), closed=True)
    p = CENTER + 1.2 * (curve.evaluate(30.0).point - CENTER)
    hit = curve.closest(p, hint=10.0, window=1.0, margin=1000.0)
    assert hit.sigma == pytest.approx(30.0, abs=1e-4)


def test_closest_agrees_with_evaluate():
    curve = PathCurve(operator_points())
    rng = np.random.default_rng(12)
    for p in rng.uniform(curve.points.min(axis=0), curve.points.max(axis=0), (40, 2)):
        hit = curve.closest(p)
        frame = curve.evaluate(hit.sigma)
        assert isinstance(frame, CurveFrame)
        np.testing.assert_allclose(hit.point, frame.point, atol=1e-12 * 500)
        np.testing.assert_allclose(hit.tangent, frame.tangent, atol=1e-12)
        np.testing.assert_allclose(hit.normal, frame.normal, atol=1e-12)
        for name in ("s", "curvature", "curvature_rate", "ds_dsigma"):
            assert getattr(hit, name) == pytest.approx(float(getattr(frame, name)), rel=1e-10,
                                                       abs=1e-14), name


def test_ends_are_flagged_for_an_open_arc():
    curve = PathCurve(circle(arc=1.5 * math.pi, closed=False))
    before = curve.closest(CENTER + [R + 10.0, -30.0])  # beyond sigma = 0 (angle 0)
    after = curve.closest(CENTER + [20.0, -R - 5.0])  # beyond the end (angle 270 deg)
    assert before.at_start and not before.at_end and before.sigma == 0.0 and before.s == 0.0
    assert after.at_end and not after.at_start and after.sigma == N - 1.0
    assert after.s == curve.length
    middle = curve.closest(CENTER + [0.0, 1.3 * R])
    assert not (middle.at_start or middle.at_end)


# ---- bad input

@pytest.mark.parametrize(
    ("points", "kwargs", "message"),
    [
        ([[0.0, 0.0], [1.0, math.nan], [2.0, 0.0]], {}, r"points must be finite.*row\(s\) \[1\]"),
        ([[0.0, 0.0], [1.0, math.inf]], {}, "points must be finite"),
        (np.zeros((5, 3)), {}, r"points must be an array of shape \(N, 2\), got shape \(5, 3\)"),
        ([1.0, 2.0], {}, r"points must be an array of shape \(N, 2\), got shape \(2,\)"),
        ([["a", "b"], ["c", "d"]], {}, "points must be a numeric array"),
        ([[1.0, 2.0]], {}, "points must hold at least 2 distinct points.*got 1 distinct of 1"),
        ([[1.0, 2.0]] * 4, {}, "points must hold at least 2 distinct points.*got 1 distinct"),
        (np.zeros((0, 2)), {}, "points must hold at least 2 distinct points"),
        ([[0.0, 0.0], [1.0, 0.0], [0.0, 0.0]], {"closed": True},
         "points must hold at least 3 distinct points for a closed curve"),
        (sine_points(5), {"degree": 5}, "points must hold at least 6 distinct points"),
        (sine_points(), {"degree": 4}, "degree must be 3 or 5, got 4"),
    ],
)
def test_bad_points(points, kwargs, message):
    with pytest.raises(ValueError, match=message):
        PathCurve(points, **kwargs)


def test_bad_arguments():
    curve = PathCurve(sine_points())
    with pytest.raises(ValueError, match=r"p must be a point of shape \(2,\), got shape \(3,\)"):
        curve.closest([1.0, 2.0, 3.0])
    with pytest.raises(ValueError, match="p must be finite"):
        curve.closest([1.0, math.nan])
    with pytest.raises(ValueError, match=r"hint must lie in \[0, 63\]"):
        curve.closest([1.0, 2.0], hint=70.0)
    with pytest.raises(ValueError, match="hint must be a scalar"):
        curve.closest([1.0, 2.0], hint=[1.0, 2.0])
    with pytest.raises(ValueError, match="window must be finite and > 0, got 0.0"):
        curve.closest([1.0, 2.0], hint=3.0, window=0.0)
    with pytest.raises(ValueError, match="margin must be finite and >= 0"):
        curve.closest([1.0, 2.0], hint=3.0, margin=-1.0)
    with pytest.raises(ValueError, match=r"sigma must lie in \[0, 63\]"):
        curve.evaluate([-0.5, 2.0])
    with pytest.raises(ValueError, match="sigma must be a finite"):
        curve.evaluate(math.nan)
    with pytest.raises(ValueError, match=r"s must lie in \[0, length"):
        curve.sigma_at_s(curve.length * 1.01)
    with pytest.raises(ValueError, match="spacing must be finite and > 0"):
        resample(curve, -1.0)


@pytest.mark.parametrize("closed", [False, True])
def test_closest_distances_equal_closest_for_many_points(closed: bool) -> None:
    rng = np.random.default_rng(11)
    theta = np.linspace(0.0, 2 * np.pi if closed else 5.0, 40, endpoint=not closed)
    points = np.c_[300 + 150 * np.cos(theta) * (1 + 0.3 * np.sin(3 * theta)),
                   240 + 100 * np.sin(theta)] + rng.normal(0.0, 2.0, (40, 2))
    curve = PathCurve(points, closed=closed)
    queries = np.vstack([rng.uniform(0, 640, (150, 2)),                  # anywhere
                         points[rng.integers(0, 40, 60)] + rng.normal(0, 1, (60, 2)),
                         points[[0, -1]] + [[-20.0, 3.0], [25.0, -4.0]]])  # beyond the ends
    expected = [curve.closest(q).distance for q in queries]
    np.testing.assert_allclose(curve.closest_distances(queries), expected, rtol=0, atol=1e-9)


def test_closest_distances_of_a_circle_are_radial() -> None:
    theta = np.linspace(0.0, 2 * np.pi, 256, endpoint=False)
    curve = PathCurve(np.c_[100 * np.cos(theta), 100 * np.sin(theta)], closed=True)
    radius = np.array([10.0, 50.0, 99.0, 101.0, 180.0])
    queries = np.c_[radius * np.cos(0.3 + radius), radius * np.sin(0.3 + radius)]
    # counterclockwise: the normal points inward, so inside is positive
    np.testing.assert_allclose(curve.closest_distances(queries), 100.0 - radius, atol=1e-3)
    with pytest.raises(ValueError, match="finite"):
        curve.closest_distances([[np.nan, 0.0]])
