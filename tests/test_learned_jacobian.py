"""The learned-Jacobian controller's parts against oracles: the estimator against known
Jacobians, the mount model against the MirrorS334 FMU, the view-plane seed against the true
across-epipolar image motion, the noise measurement against known noise."""

from __future__ import annotations

import math
from pathlib import Path

import cv2
import numpy as np
import pytest

from controllers.jacobian import ImageJacobianEstimator
from controllers.mount import MirrorMount
from controllers.spot_filter import DetectionNoise, SpotFilter
from controllers.trifocal import RoughCalibration, view_plane_jacobian
from fmu.loading import FmuBlock

SCALE = 5e-3  # rad: a typical tilt step per frame


def turning_steps(count: int, turn: float = 0.15, seed: int = 0) -> np.ndarray:
    """Tilt steps along a curving path (directions turn by about ``turn`` rad per frame)."""
    rng = np.random.default_rng(seed)
    angles = np.cumsum(turn + 0.05 * rng.standard_normal(count))
    return SCALE * np.column_stack([np.cos(angles), np.sin(angles)])


@pytest.mark.parametrize("trend", [False, True])
def test_estimator_converges_to_a_constant_jacobian_from_a_wrong_seed(trend: bool) -> None:
    true = np.array([[1800.0, -400.0], [250.0, 2100.0]])          # px/rad
    seed = np.array([[900.0, 0.0], [0.0, 0.0]])                  # rank one and far off
    estimator = ImageJacobianEstimator(SCALE, window=8, trend=trend)
    for dq in turning_steps(12):
        estimator.update(dq, true @ dq)
    latest, following, drift = estimator.estimate(seed)
    # the seed's weight (1e-6 frames) pulls a little through the trend's weakly excited terms
    tolerance = 2e-3 if trend else 1e-6
    np.testing.assert_allclose(latest, true, rtol=tolerance)
    np.testing.assert_allclose(following, true, rtol=tolerance)
    np.testing.assert_allclose(drift, 0.0, atol=1e-12)


def test_estimator_extrapolates_a_jacobian_that_changes_along_the_path() -> None:
    start = np.array([[1800.0, -400.0], [250.0, 2100.0]])
    rate = np.array([[30.0, 12.0], [-20.0, 45.0]])                # px/rad per frame
    estimator = ImageJacobianEstimator(SCALE, window=8, trend=True)
    steps = turning_steps(10)
    for k, dq in enumerate(steps):
        estimator.update(dq, (start + k * rate) @ dq)
    latest, following, _ = estimator.estimate(np.zeros((2, 2)))
    np.testing.assert_allclose(latest, start + 9 * rate, rtol=2e-3)
    np.testing.assert_allclose(following, start + 10 * rate, rtol=2e-3)
    # without the trend the estimate lags: it is the window's average
    lagging = ImageJacobianEstimator(SCALE, window=8, trend=False)
    for k, dq in enumerate(steps):
        lagging.update(dq, (start + k * rate) @ dq)
    assert np.linalg.norm(lagging.estimate(np.zeros((2, 2)))[1] - (start + 10 * rate)) > 50


def test_an_unexcited_direction_stays_at_the_seed() -> None:
    # a straight path excites one direction only: the other must not wind up
    true = np.array([[1800.0, -400.0], [250.0, 2100.0]])
    seed = np.array([[1500.0, -300.0], [200.0, 1800.0]])
    estimator = ImageJacobianEstimator(SCALE, window=8, seed_weight=1e-3, trend=False)
    along = np.array([SCALE, 0.0])
    for _ in range(20):
        estimator.update(along, true @ along)
    _, following, _ = estimator.estimate(seed)
    np.testing.assert_allclose(following[:, 0], true[:, 0], rtol=1e-4)   # learned
    np.testing.assert_allclose(following[:, 1], seed[:, 1], rtol=1e-4)   # kept
    assert np.all(np.isfinite(following))


def test_lost_frames_keep_the_window_moving() -> None:
    estimator = ImageJacobianEstimator(SCALE, window=4, trend=False)
    for dq in turning_steps(4):
        estimator.update(dq, 1000.0 * dq)
    for _ in range(4):
        estimator.forget()
    assert not estimator.settled
    np.testing.assert_allclose(estimator.estimate(np.eye(2))[1], np.eye(2), atol=1e-9)


def test_detection_noise_is_measured_and_model_error_is_not_taken_for_it() -> None:
    rng = np.random.default_rng(3)
    noise = rng.uniform(-1.2, 1.2, size=(801, 2))                 # variance 0.48 px^2 per axis
    white, smooth = DetectionNoise(memory=400), DetectionNoise(memory=400)
    for k in range(1, 801):
        white.update(noise[k] - noise[k - 1])                     # what differencing sees
        smooth.update(np.array([0.3 * math.sin(0.05 * k), 0.2]))  # a slowly wrong prediction
    assert white.variance == pytest.approx(1.2**2 / 3, rel=0.2)
    assert smooth.variance < 0.005


def test_spot_filter_passes_clean_detections_and_averages_noisy_ones() -> None:
    spot = SpotFilter()
    spot.reset(np.zeros(2))
    spot.predict(np.array([5.0, 0.0]), model_variance=0.01)
    assert spot.correct(np.array([5.2, 0.0]), noise_variance=0.0) == 1.0
    np.testing.assert_allclose(spot.position, [5.2, 0.0])
    spot.predict(np.array([5.0, 0.0]), model_variance=0.01)
    gain = spot.correct(np.array([12.0, 0.0]), noise_variance=1.0)
    assert 0.0 < gain < 0.05 and spot.position[0] == pytest.approx(10.2 + gain * 1.8)


def test_mount_model_agrees_with_the_mirror_fmu(mirror_fmu: Path) -> None:
    mount = MirrorMount()
    names = [f"beam_dir_{a}" for a in "xyz"]
    exact = {"ideal": True, "travel_limit": 0.4, "resolution": 0.0, "cross_coupling": 0.0}
    with FmuBlock(mirror_fmu, "m", exact) as mirror:
        mirror.initialize()
        for k, tilts in enumerate(np.random.default_rng(1).uniform(-0.3, 0.3, size=(8, 2))):
            mirror.set({"target_a": float(tilts[0]), "target_b": float(tilts[1])})
            mirror.do_step(k * 1e-3, 1e-3)
            np.testing.assert_allclose(mount.beam(tilts), mirror.get(names), atol=1e-12)
    # its Jacobian against central differences, at a large tilt where D^-1 is off
    tilts, h = np.array([0.25, -0.2]), 1e-7
    numeric = np.column_stack([(mount.beam(tilts + e) - mount.beam(tilts - e)) / (2 * h)
                               for e in (np.array([h, 0.0]), np.array([0.0, h]))])
    np.testing.assert_allclose(mount.beam_jacobian(tilts), numeric, atol=1e-7)


def _pinhole(point: np.ndarray, rotation: np.ndarray, centre: np.ndarray, k: np.ndarray):
    """Pixel of a world point in a camera whose axes in the world are ``rotation``."""
    x = k @ (rotation.T @ (point - centre))
    return x[:2] / x[2]


def test_view_plane_seed_gives_the_true_across_epipolar_motion() -> None:
    # a tilted plane in front of the mirror, one camera turned toward it, exact calibration
    k = np.array([[900.0, 0, 320], [0, 900.0, 240], [0, 0, 1]])
    centre = np.array([-0.04, 0.035, -0.02])
    rotation = cv2.Rodrigues(np.array([0.2, 0.3, 0.05]))[0]
    normal, offset = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0]), -0.1
    mount = MirrorMount()

    def pixel(tilts: np.ndarray) -> np.ndarray:
        beam = mount.beam(tilts)
        return _pinhole(beam * offset / (normal @ beam), rotation, centre, k)

    tilts, h = np.array([0.02, -0.03]), 1e-7
    true = np.column_stack([(pixel(tilts + e) - pixel(tilts - e)) / (2 * h)
                            for e in (np.array([h, 0.0]), np.array([0.0, h]))])
    calibration = RoughCalibration(k, k, rotation, rotation, centre, -centre)
    f = calibration.fundamental("left")
    seed = view_plane_jacobian(f, pixel(tilts), mount.beam(tilts), mount.beam_jacobian(tilts))
    across = (f.T @ mount.beam(tilts))[:2]
    across /= np.linalg.norm(across)
    np.testing.assert_allclose(across @ seed, across @ true, rtol=1e-5)
    assert np.linalg.matrix_rank(seed, tol=1e-6 * np.linalg.norm(seed)) == 1


def test_self_calibration_recovers_the_camera_rotations_and_the_jacobian() -> None:
    from controllers.self_calibration import StereoBeamCalibration

    k = np.array([[900.0, 0, 320], [0, 900.0, 240], [0, 0, 1]])
    centres = [np.array([-0.04, 0.035, -0.02]), np.array([0.04, 0.035, -0.02])]
    truth = [cv2.Rodrigues(np.array(v))[0] for v in ([0.25, 0.3, 0.0], [0.25, -0.3, 0.0])]
    error = cv2.Rodrigues(np.array([0.1, -0.2, 0.15]))[0]          # about 15 degrees
    rough = RoughCalibration(k, k, error @ truth[0], error.T @ truth[1], centres[0],
                             centres[1], working_distance=0.12)
    normal = np.array([0.1, -0.2, -1.0]) / np.linalg.norm([0.1, -0.2, -1.0])
    mount = MirrorMount()

    def spot(tilts: np.ndarray) -> np.ndarray:
        beam = mount.beam(tilts)
        return beam * -0.1 / (normal @ beam)                      # on the plane n.X = -0.1

    model = StereoBeamCalibration(rough)
    rng = np.random.default_rng(2)
    tilts = np.zeros(2)
    for step in turning_steps(40, turn=0.12):
        tilts = tilts + step
        pixels = [_pinhole(spot(tilts), r, c, k) + rng.uniform(-0.5, 0.5, 2)
                  for r, c in zip(truth, centres, strict=True)]
        model.add(tilts, tuple(pixels))
    model.refine(noise_px=0.3)
    for i in range(2):
        found = model._poses(model.params)[i][0]
        angle = math.degrees(np.linalg.norm(cv2.Rodrigues(found @ truth[i].T)[0]))
        assert angle < 2.5, angle                                  # from 15 degrees off
    h = 1e-7
    true_left = np.column_stack([(_pinhole(spot(tilts + e), truth[0], centres[0], k)
                                  - _pinhole(spot(tilts - e), truth[0], centres[0], k)) / (2 * h)
                                 for e in (np.array([h, 0.0]), np.array([0.0, h]))])
    left, _ = model.jacobian(tilts)
    assert np.linalg.norm(left - true_left) < 0.05 * np.linalg.norm(true_left)  # measured 3 %
