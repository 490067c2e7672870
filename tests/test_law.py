"""The control law's pieces against hand-derived cases: the turn rate of the 2D path-following law
(eq. 4 with the chained-form u2), its sign conventions, the two discretizations on a circle, and
the trifocal mapping (eqs. 9-20) against a true geometry: a beam rotating at a known angular
velocity, its spot on an analytic surface, seen by two pinhole cameras, differentiated in time."""

from __future__ import annotations

import math

import cv2
import numpy as np
import pytest

from controllers.path import PathCurve
from controllers.path_following import (
    MAX_HEADING_ERROR,
    FrenetState,
    frenet_state,
    path_following_step,
    turn_rate,
    wrap_angle,
)
from controllers.trifocal import RoughCalibration, beam_rate, epipolar_crossing, skew
from cosim.run.plant import look_at

A1, A2 = 0.4, 0.3  # the paper's gains (1/mm^2, 1/mm)


def straight(d: float, theta_e: float) -> FrenetState:
    return FrenetState(distance=d, heading_error=theta_e, curvature=0.0, curvature_rate=0.0)


# ---------------------------------------------------------------- turn rate, eq. (4)


@pytest.mark.parametrize(("v", "d", "theta_e", "u2", "omega"), [
    # u1 = v cos(theta_e) = 2; u2 = -0.4 * 2 * 1 - 0 = -0.8; omega = u2 / (1 + 0)
    (2.0, 1.0, 0.0, -0.8, -0.8),
    # u1 = cos(pi/4) = 0.70711; u2 = -0.3 * 0.70711 * tan(pi/4) = -0.21213; omega = u2 / 2
    (1.0, 0.0, math.pi / 4, -0.21213203435596423, -0.10606601717798213),
    # u1 = 1.5 cos(-0.3) = 1.43300; u2 = -0.4 * 1.43300 * (-2) - 0.3 * 1.43300 * tan(-0.3)
    #    = 1.14640 + 0.13298 = 1.27939; omega = u2 cos^2(-0.3) = 1.27939 * 0.91267 = 1.16766
    (1.5, -2.0, -0.3, 1.27938787994833, 1.1676561312767373),
])
def test_turn_rate_on_a_straight_path(v: float, d: float, theta_e: float, u2: float,
                                      omega: float) -> None:
    # C = 0: omega = u2 / (1 + tan^2 theta_e) = u2 cos^2 theta_e
    assert omega == pytest.approx(u2 * math.cos(theta_e) ** 2, rel=1e-12)
    assert turn_rate(straight(d, theta_e), v, A1, A2) == pytest.approx(omega, rel=1e-12)


def test_turn_rate_is_linear_in_the_speed_on_a_straight_path() -> None:
    one = turn_rate(straight(0.7, 0.2), 1.0, A1, A2)
    assert turn_rate(straight(0.7, 0.2), 3.0, A1, A2) == pytest.approx(3.0 * one, rel=1e-12)
    assert turn_rate(straight(0.0, 0.0), 5.0, A1, A2) == 0.0


@pytest.mark.parametrize("curvature", [0.1, -0.25, 0.5])
@pytest.mark.parametrize("curvature_rate", [0.0, 0.03])
def test_turn_rate_on_a_circle_is_v_times_c(curvature: float, curvature_rate: float) -> None:
    # d = 0, theta_e = 0: u1 = v, u2 = 0, the tan and d terms vanish: omega = s_dot C = v C
    state = FrenetState(0.0, 0.0, curvature, curvature_rate)
    assert turn_rate(state, 25.0, A1, A2) == pytest.approx(25.0 * curvature, rel=1e-12)


def test_turn_rate_with_curvature_by_hand() -> None:
    # d = 0.5, theta_e = 0.1, C = 0.2, C' = 0.01, v = 2:
    # 1 - dC = 0.9; s_dot = 2 cos(0.1) / 0.9 = 2.211120; d_dot = 2 sin(0.1) = 0.199667
    # u2 = -0.4 * 2.211120 * 0.5 - 0.3 * 2.211120 * 0.9 * tan(0.1) = -0.442224 - 0.059900
    #    = -0.502124
    # omega = (u2 + (0.199667 * 0.2 + 0.5 * 0.01 * 2.211120) tan(0.1)) / (0.9 (1 + tan^2(0.1)))
    #         + 2.211120 * 0.2 = (-0.502124 + 0.050989 * 0.100335) / 0.909060 + 0.442224
    #       = -0.546727 + 0.442224 = -0.104503
    d, th, c, cs, v = 0.5, 0.1, 0.2, 0.01, 2.0
    assert turn_rate(FrenetState(d, th, c, cs), v, A1, A2) == pytest.approx(-0.104503, abs=1e-6)


def test_heading_error_is_clamped_short_of_90_degrees() -> None:
    at_limit = turn_rate(straight(0.3, MAX_HEADING_ERROR), 1.0, A1, A2)
    assert turn_rate(straight(0.3, 1.55), 1.0, A1, A2) == pytest.approx(at_limit, rel=1e-12)
    assert math.isfinite(turn_rate(straight(0.3, math.pi / 2), 1.0, A1, A2))


# ---------------------------------------------------------------- sign conventions


def test_signs_on_a_straight_path_along_x() -> None:
    """Path along +x: the normal y_s is +y (the tangent turned +90 degrees), so d > 0 is the
    left of the path (x right, y up) and C > 0 turns toward it. The law steers back."""
    curve = PathCurve(np.column_stack([np.linspace(0.0, 10.0, 11), np.zeros(11)]))
    left = frenet_state(curve.closest([5.0, 1.0]), heading=0.0, scale=1.0)
    assert left.distance == pytest.approx(1.0) and left.heading_error == 0.0
    # left of the path, heading along the tangent: turn right (clockwise), omega < 0
    assert turn_rate(left, 1.0, A1, A2) < 0
    # right of the path: turn left
    right = frenet_state(curve.closest([5.0, -1.0]), heading=0.0, scale=1.0)
    assert right.distance == pytest.approx(-1.0) and turn_rate(right, 1.0, A1, A2) > 0
    # on the path, heading to the left of the tangent (theta_e > 0): turn right
    assert turn_rate(straight(0.0, 0.2), 1.0, A1, A2) < 0
    assert turn_rate(straight(0.0, -0.2), 1.0, A1, A2) > 0


def test_signs_on_a_counter_clockwise_circle() -> None:
    """A counter-clockwise circle turns toward its normal: C > 0 and omega = v C > 0 on it; a
    spot inside (d > 0, toward the centre) turns less (here even clockwise), one outside more."""
    radius = 10.0
    angles = np.linspace(0.0, 2 * math.pi, 64, endpoint=False)
    curve = PathCurve(radius * np.column_stack([np.cos(angles), np.sin(angles)]), closed=True)
    on = curve.closest([radius, 0.0])
    tangent_heading = math.atan2(on.tangent[1], on.tangent[0])
    assert tangent_heading == pytest.approx(math.pi / 2)
    state = frenet_state(on, tangent_heading, scale=1.0)
    assert state.curvature == pytest.approx(1 / radius, rel=1e-3)
    assert turn_rate(state, 5.0, A1, A2) == pytest.approx(5.0 / radius, rel=1e-3)
    inside = frenet_state(curve.closest([radius - 0.5, 0.0]), tangent_heading, scale=1.0)
    outside = frenet_state(curve.closest([radius + 0.5, 0.0]), tangent_heading, scale=1.0)
    assert inside.distance == pytest.approx(0.5) and outside.distance == pytest.approx(-0.5)
    assert turn_rate(inside, 5.0, A1, A2) < 5.0 / radius < turn_rate(outside, 5.0, A1, A2)


def test_frenet_state_scales_curve_units_into_law_units() -> None:
    angles = np.linspace(0.0, math.pi, 40)
    curve = PathCurve(80.0 * np.column_stack([np.cos(angles), np.sin(angles)]))  # px
    closest = curve.closest([0.0, 75.0])
    scale = 0.14  # mm per px
    state = frenet_state(closest, heading=math.pi + 0.1, scale=scale)
    assert state.distance == pytest.approx(closest.distance * scale, rel=1e-12)
    assert state.curvature == pytest.approx(closest.curvature / scale, rel=1e-12)
    assert state.curvature_rate == pytest.approx(closest.curvature_rate / scale**2, rel=1e-12)
    assert state.heading_error == pytest.approx(0.1, abs=1e-6)  # tangent at the top: pi
    assert wrap_angle(3 * math.pi) == pytest.approx(math.pi)
    assert wrap_angle(-3 * math.pi / 2) == pytest.approx(math.pi / 2)


# ---------------------------------------------------------------- discretizations


def test_one_step_of_each_discretization() -> None:
    state = FrenetState(0.0, 0.0, 0.1, 0.0)  # on a circle of radius 10: omega = v C = 2.5
    v, period, heading = 25.0, 0.04, 0.3
    turn = 2.5 * period
    paper = path_following_step(state, heading, v, period, A1, A2, "paper")
    exact = path_following_step(state, heading, v, period, A1, A2, "exact")
    for out in (paper, exact):
        assert out.omega == pytest.approx(2.5) and out.heading == pytest.approx(heading + turn)
    # paper: the full turn, then straight at v along the new heading
    assert paper.velocity == pytest.approx(v * np.array([math.cos(heading + turn),
                                                         math.sin(heading + turn)]))
    # exact: along the chord, half the turn, length v T sin(turn/2) / (turn/2)
    chord = v * math.sin(turn / 2) / (turn / 2)
    assert exact.velocity == pytest.approx(chord * np.array([math.cos(heading + turn / 2),
                                                             math.sin(heading + turn / 2)]))
    with pytest.raises(ValueError, match="discretization must be 'paper' or 'exact'"):
        path_following_step(state, heading, v, period, A1, A2, "euler")  # type: ignore[arg-type]


def follow_circle(radius: float, speed: float, period: float, alpha1: float, alpha2: float,
                  discretization: str, steps: int, start_offset: float = 0.0) -> np.ndarray:
    """The unicycle of the law, counter-clockwise on a circle about the origin, from
    (radius - start_offset, 0) heading along the tangent; returns d at every step."""
    p = np.array([radius - start_offset, 0.0])
    heading = math.pi / 2
    distances = []
    for _ in range(steps):
        phi = math.atan2(p[1], p[0])
        d = radius - math.hypot(*p)  # the normal of a counter-clockwise circle points inward
        state = FrenetState(d, wrap_angle(heading - (phi + math.pi / 2)), 1.0 / radius, 0.0)
        out = path_following_step(state, heading, speed, period, alpha1, alpha2,
                                  discretization)  # type: ignore[arg-type]
        p = p + out.velocity * period
        heading = out.heading
        distances.append(d)
    return np.array(distances)


@pytest.mark.parametrize("radius", [10.0, 5.0, 2.5])
def test_exact_discretization_stays_on_the_circle(radius: float) -> None:
    """On the circle with the heading along it, omega = v / R and the chord move lands on the
    circle again with the heading along it: d stays at rounding level over 5 turns."""
    v, period = 25.0, 0.04
    steps = round(5 * 2 * math.pi * radius / (v * period))
    exact = follow_circle(radius, v, period, A1, A2, "exact", steps)
    assert np.abs(exact).max() < 1e-12 * radius
    paper = follow_circle(radius, v, period, A1, A2, "paper", steps)
    assert np.abs(paper[steps // 2:]).min() > 1e6 * np.abs(exact).max()


@pytest.mark.parametrize(("radius", "speed", "alpha1", "alpha2"), [
    (10.0, 25.0, 0.4, 0.3), (5.0, 25.0, 0.4, 0.3), (10.0, 50.0, 0.4, 0.3),
    (10.0, 25.0, 0.8, 0.3), (20.0, 25.0, 0.4, 0.6)])
def test_paper_discretization_offset_on_a_circle(radius: float, speed: float, alpha1: float,
                                                 alpha2: float) -> None:
    """The paper's step (turn by omega T, then straight) moves along chords whose direction lags
    the tangent at their end by omega T / 2, so the law settles at theta_e = -omega T / 2 with
    u2 = 0: alpha1 d = -alpha2 tan(theta_e), i.e. d = (alpha2 / alpha1) v T / (2 R) inside the
    circle (0.0375 mm at R = 10 mm, v = 25 mm/s, T = 0.04 s: DESIGN 8's 0.038 mm). It scales
    with v T / R times the gains' length alpha2 / alpha1, not with (v T)^2 / R."""
    period = 0.04
    steps = round(4 * 2 * math.pi * radius / (speed * period))
    d = follow_circle(radius, speed, period, alpha1, alpha2, "paper", steps)
    settled = d[steps // 2:]
    expected = alpha2 / alpha1 * speed * period / (2 * radius)
    assert settled.mean() == pytest.approx(expected, rel=0.03)
    assert settled.std() < 0.01 * expected


def test_both_discretizations_converge_from_an_offset() -> None:
    radius, v, period, steps = 10.0, 25.0, 0.04, 400
    exact = follow_circle(radius, v, period, A1, A2, "exact", steps, start_offset=0.5)
    paper = follow_circle(radius, v, period, A1, A2, "paper", steps, start_offset=0.5)
    assert exact[0] == pytest.approx(0.5) and abs(exact[-1]) < 1e-4
    assert paper[-1] == pytest.approx(A2 / A1 * v * period / (2 * radius), rel=0.03)


# ---------------------------------------------------------------- the trifocal mapping

K = np.array([[900.0, 0.0, 320.0], [0.0, 900.0, 240.0], [0.0, 0.0, 1.0]])
# the mirror frame R0 in the world: pivot and orientation (columns: R0's axes in the world)
PIVOT = np.array([0.01, -0.02, 0.005])
TO_WORLD = cv2.Rodrigues(np.array([0.1, -0.2, 0.3]))[0]
SPHERE_CENTRE, SPHERE_RADIUS = PIVOT + TO_WORLD @ np.array([0.0, 0.0, 0.16]), 0.07
CAMERAS = {"left": np.array([-0.04, 0.035, -0.02]), "right": np.array([0.045, 0.03, -0.015])}


def camera(side: str) -> tuple[np.ndarray, np.ndarray]:
    """World-to-camera (R, t) of a camera aimed at the sphere (OpenCV: X_c = R X_w + t)."""
    position = PIVOT + TO_WORLD @ CAMERAS[side]
    rvec, tvec = look_at(position, SPHERE_CENTRE - TO_WORLD @ np.array([0.0, 0.0, 0.06]))
    return cv2.Rodrigues(rvec)[0], tvec


def true_calibration() -> RoughCalibration:
    """The exact calibration: camera axes and centres expressed in R0."""
    poses = {}
    for side in ("left", "right"):
        r, t = camera(side)
        poses[side] = (TO_WORLD.T @ r.T, TO_WORLD.T @ (-r.T @ t - PIVOT))
    return RoughCalibration(K, K.copy(), poses["left"][0], poses["right"][0], poses["left"][1],
                            poses["right"][1])


def beam_direction(omega: np.ndarray, n0: np.ndarray, t: float) -> np.ndarray:
    """n(t) in R0: n0 rotated at the constant angular velocity omega (rad/s)."""
    return cv2.Rodrigues(omega * t)[0] @ n0


def spot_on_sphere(n: np.ndarray) -> np.ndarray:
    """First intersection (world) of the beam from the pivot along n (R0) with the sphere."""
    d = TO_WORLD @ n
    oc = PIVOT - SPHERE_CENTRE
    b = d @ oc
    s = -b - math.sqrt(b * b - (oc @ oc - SPHERE_RADIUS**2))
    return PIVOT + s * d


def spot_on_plane(n: np.ndarray) -> np.ndarray:
    """Intersection (world) with a tilted plane m . X = c."""
    m, c = np.array([0.2, -0.1, 1.0]), 0.12
    d = TO_WORLD @ n
    return PIVOT + (c - m @ PIVOT) / (m @ d) * d


def pixel(side: str, point: np.ndarray) -> np.ndarray:
    r, t = camera(side)
    x = K @ (r @ point + t)
    return x[:2] / x[2]


def image_motion(surface, omega: np.ndarray, n0: np.ndarray, h: float = 1e-5) -> dict:
    """Spot pixels at t = 0 and their velocities (central differences, px/s) per camera."""
    out = {}
    for side in ("left", "right"):
        before, after = (pixel(side, surface(beam_direction(omega, n0, s))) for s in (-h, h))
        out[side] = (pixel(side, surface(n0)), (after - before) / (2 * h))
    return out


N0 = np.array([0.08, -0.05, 1.0]) / np.linalg.norm([0.08, -0.05, 1.0])


@pytest.mark.parametrize("surface", [spot_on_sphere, spot_on_plane])
@pytest.mark.parametrize("omega", [np.array([0.3, -0.2, 0.0]), np.array([-0.1, 0.4, 0.25]),
                                   np.array([0.0, 0.0, 1.0])])
def test_beam_rate_recovers_the_beam_angular_velocity(surface, omega: np.ndarray) -> None:
    """With the true geometry, the two image velocities give back Omega's component across the
    beam (the part along n, a spin of the beam about itself, moves no spot)."""
    cal = true_calibration()
    f_l, f_r = cal.fundamental("left"), cal.fundamental("right")
    motion = image_motion(surface, omega, N0)
    (p_l, v_l), (p_r, v_r) = motion["left"], motion["right"]
    assert np.all((p_l > 0) & (p_l < [640, 480])) and np.all((p_r > 0) & (p_r < [640, 480]))
    rate = beam_rate(f_l, f_r, p_l, p_r, v_l, v_r)
    across = omega - (omega @ N0) * N0
    assert rate.omega == pytest.approx(across, abs=1e-6 * np.linalg.norm(omega) + 1e-9)
    assert rate.omega @ N0 == pytest.approx(0.0, abs=1e-12)
    assert 0.1 < rate.plane_angle <= math.pi / 2
    # F is defined up to scale, and the sign of eta (h_R x h_L vs h_L x h_R) does not matter
    scaled = beam_rate(3.0 * f_l, -0.25 * f_r, p_l, p_r, v_l, v_r)
    assert scaled.omega == pytest.approx(rate.omega, rel=1e-9, abs=1e-12)
    swapped = beam_rate(f_r, f_l, p_r, p_l, v_r, v_l)
    assert swapped.omega == pytest.approx(rate.omega, rel=1e-9, abs=1e-12)
    # twice the image speeds, twice the beam rate
    doubled = beam_rate(f_l, f_r, p_l, p_r, 2 * v_l, 2 * v_r)
    assert doubled.omega == pytest.approx(2 * rate.omega, rel=1e-9, abs=1e-12)


def test_beam_rate_of_a_still_spot_is_zero_and_degenerate_planes_give_zero() -> None:
    cal = true_calibration()
    f_l, f_r = cal.fundamental("left"), cal.fundamental("right")
    motion = image_motion(spot_on_sphere, np.zeros(3), N0)
    rate = beam_rate(f_l, f_r, motion["left"][0], motion["right"][0], np.zeros(2), np.zeros(2))
    assert np.all(rate.omega == 0.0)
    # one view plane twice: no intersection line, no rate
    same = beam_rate(f_l, f_l, motion["left"][0], motion["left"][0], np.ones(2), np.ones(2))
    assert np.all(same.omega == 0.0) and same.plane_angle == 0.0


def test_view_planes_contain_the_beam() -> None:
    """h_i = 0F_i p~_i is the normal of the plane (pivot, camera centre, viewing ray): the beam
    through a point P seen at p_i satisfies n . h_i = 0, and n ~ h_R x h_L (eq. 13)."""
    cal = true_calibration()
    for n in (N0, np.array([0.0, 0.0, 1.0]), np.array([-0.1, 0.12, 1.0]) / math.hypot(
            -0.1, 0.12, 1.0)):
        spot = spot_on_sphere(n)
        h = {}
        for side in ("left", "right"):
            p = pixel(side, spot)
            h[side] = cal.fundamental(side) @ np.array([p[0], p[1], 1.0])
            assert n @ h[side] == pytest.approx(0.0, abs=1e-12 * np.linalg.norm(h[side]))
        line = np.cross(h["right"], h["left"])
        assert np.cross(n, line / np.linalg.norm(line)) == pytest.approx(np.zeros(3), abs=1e-9)


# ---------------------------------------------------------------- epipolar lines


def test_epipolar_crossing_along_and_across_the_mirror_epipolar_line() -> None:
    """The mirror's epipolar line through a pixel is the image of the plane (pivot, camera
    centre, ray): a spot sliding along the beam toward the pivot stays on it."""
    cal = true_calibration()
    spot = spot_on_sphere(N0)
    nearer = spot + 0.01 * (PIVOT - spot)  # on the same beam
    for side in ("left", "right"):
        f = cal.fundamental(side)
        p = pixel(side, spot)
        along = pixel(side, nearer) - p
        across = np.array([-along[1], along[0]])
        assert epipolar_crossing(f, p, along) == pytest.approx(0.0, abs=1e-6)
        assert epipolar_crossing(f, p, -3.0 * along) == pytest.approx(0.0, abs=1e-6)
        assert epipolar_crossing(f, p, across) == pytest.approx(1.0, abs=1e-9)
        diagonal = along / np.linalg.norm(along) + across / np.linalg.norm(across)
        assert epipolar_crossing(f, p, diagonal) == pytest.approx(math.sqrt(0.5), abs=1e-6)
        assert epipolar_crossing(f, p, np.zeros(2)) == 0.0
        # along the line h does not change; across it, it does
        h_dot = f @ np.array([*along, 0.0])
        h = f @ np.array([*p, 1.0])
        assert np.linalg.norm(np.cross(h, h_dot)) < 1e-6 * np.linalg.norm(h) * np.linalg.norm(
            f @ np.array([*across, 0.0]))


# ---------------------------------------------------------------- rough calibration


def test_fundamental_by_hand() -> None:
    """0F = [t]x R K^-1 with t = (1, 2, 3), R = Rz(90 deg), K = [[100, 0, 50], [0, 200, 40],
    [0, 0, 1]]: [t]x R = [[-3, 0, 2], [0, -3, -1], [1, 2, 0]], K^-1 = [[0.01, 0, -0.5],
    [0, 0.005, -0.2], [0, 0, 1]], so 0F = [[-0.03, 0, 3.5], [0, -0.015, -0.4],
    [0.01, 0.01, -0.9]]."""
    k = np.array([[100.0, 0.0, 50.0], [0.0, 200.0, 40.0], [0.0, 0.0, 1.0]])
    rz = np.array([[0.0, -1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    cal = RoughCalibration(k, np.diag([2.0, 2.0, 1.0]), rz, np.eye(3),
                           np.array([1.0, 2.0, 3.0]), np.array([0.0, 0.0, 1.0]),
                           working_distance=0.125)
    expected = np.array([[-0.03, 0.0, 3.5], [0.0, -0.015, -0.4], [0.01, 0.01, -0.9]])
    assert cal.fundamental("left") == pytest.approx(expected, abs=1e-15)
    # right: t = z, R = I, K = diag(2, 2, 1): [z]x K^-1 = [[0, -0.5, 0], [0.5, 0, 0], [0, 0, 0]]
    assert cal.fundamental("right") == pytest.approx(
        np.array([[0.0, -0.5, 0.0], [0.5, 0.0, 0.0], [0.0, 0.0, 0.0]]), abs=1e-15)
    assert skew(np.array([1.0, 2.0, 3.0])) @ np.array([4.0, 5.0, 6.0]) == pytest.approx(
        np.cross([1.0, 2.0, 3.0], [4.0, 5.0, 6.0]))
    # mm per px at the working distance: 125 mm / sqrt(fx fy)
    assert cal.mm_per_px("left") == pytest.approx(125.0 / math.sqrt(100.0 * 200.0))
    assert cal.mm_per_px("right") == pytest.approx(125.0 / 2.0)
    with pytest.raises(ValueError, match="side must be 'left' or 'right'"):
        cal.fundamental("middle")


def test_default_mirror_jacobian_inverse_is_a_2x2() -> None:
    cal = RoughCalibration(K, K, np.eye(3), np.eye(3), np.ones(3), -np.ones(3))
    assert np.asarray(cal.mirror_jacobian_inverse).shape == (2, 2)
