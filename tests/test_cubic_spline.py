"""The numpy cubic spline against its oracle, scipy.interpolate.CubicSpline."""

import numpy as np
import pytest
from scipy.interpolate import CubicSpline

from controllers.cubic_spline import cubic_coefficients, evaluate


def _knots(n: int, rng: np.random.Generator) -> np.ndarray:
    return np.cumsum(rng.uniform(0.2, 2.0, n))


@pytest.mark.parametrize("n", [2, 3, 4, 5, 17, 200, 400])  # 400: beyond DENSE_LIMIT
def test_not_a_knot_matches_scipy(n: int) -> None:
    rng = np.random.default_rng(n)
    x, y = _knots(n, rng), rng.normal(size=(n, 2))
    oracle = CubicSpline(x, y, bc_type="not-a-knot")
    np.testing.assert_allclose(cubic_coefficients(x, y), oracle.c, rtol=1e-9, atol=1e-10)
    at = np.linspace(x[0], x[-1], 501)
    np.testing.assert_allclose(evaluate(x, cubic_coefficients(x, y), at), oracle(at),
                               rtol=1e-9, atol=1e-10)


@pytest.mark.parametrize("n", [3, 4, 9, 128, 400])
def test_periodic_matches_scipy(n: int) -> None:
    rng = np.random.default_rng(100 + n)
    x, y = _knots(n, rng), rng.normal(size=(n, 3))
    y[-1] = y[0]
    oracle = CubicSpline(x, y, bc_type="periodic")
    np.testing.assert_allclose(cubic_coefficients(x, y, periodic=True), oracle.c,
                               rtol=1e-9, atol=1e-10)


def test_a_cubic_is_reproduced_exactly() -> None:
    x = np.linspace(-1.0, 2.0, 7)
    y = (x**3 - 2 * x + 1)[:, None]
    at = np.linspace(-1.0, 2.0, 101)
    np.testing.assert_allclose(evaluate(x, cubic_coefficients(x, y), at)[:, 0],
                               at**3 - 2 * at + 1, atol=1e-12)
