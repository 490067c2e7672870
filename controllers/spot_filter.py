"""A noise-aware estimate of the laser spot in one image.

:class:`DetectionNoise` measures the detector's noise from the prediction residuals
``e_k = dp_k - (J dq_k + c)``: white detection noise of variance r per axis makes consecutive
residuals anticorrelated (``E[e_k . e_(k-1)] = -2 r``), while the smooth errors of the model do
not, so ``r = -E[e_k . e_(k-1)] / 2`` sees the noise and not the model.

:class:`SpotFilter` is a Kalman filter of the spot position (px) that predicts with the motion
the mirror was commanded (``J dq + c``) and weighs each detection by the measured noise: with
clean detections it passes them through; with noisy ones it averages over frames.
"""

from __future__ import annotations

import numpy as np

__all__ = ["DetectionNoise", "SpotFilter"]


class DetectionNoise:
    """The detection noise variance per axis (px^2), from consecutive prediction residuals.

    Parameters
    ----------
    memory : float
        Time constant of the running averages (frames).
    """

    def __init__(self, memory: float = 20.0):
        self.rate = 1.0 / max(memory, 1.0)
        self.lag_product = 0.0           # running mean of e_k . e_(k-1)
        self.square = 0.0                # running mean of |e_k|^2
        self.count = 0
        self.previous: np.ndarray | None = None

    def update(self, residual: np.ndarray | None) -> None:
        """Add this frame's residual (px), or None when the spot was not seen."""
        if residual is not None and self.previous is not None:
            self.count += 1
            rate = max(self.rate, 1.0 / self.count)
            self.lag_product += rate * (float(residual @ self.previous) - self.lag_product)
            self.square += rate * (float(residual @ residual) - self.square)
        self.previous = None if residual is None else np.asarray(residual, float)

    @property
    def variance(self) -> float:
        """r (px^2 per axis); 0 until two residuals in a row were seen."""
        return max(0.0, -self.lag_product / 2.0)

    @property
    def model_variance(self) -> float:
        """The prediction's own error (px^2 per axis and frame): what the residuals hold
        beyond the detection noise of the two positions they difference."""
        return max(0.0, self.square / 2.0 - 2.0 * self.variance)


class SpotFilter:
    """Kalman filter of one image's spot (px), isotropic.

    Parameters
    ----------
    floor : float
        Process noise floor (px, standard deviation per frame).
    """

    def __init__(self, floor: float = 0.01):
        self.floor = floor
        self.position: np.ndarray | None = None
        self.variance = 0.0              # px^2 per axis

    def reset(self, position: np.ndarray) -> None:
        self.position = np.asarray(position, float).copy()
        self.variance = 0.0

    def predict(self, motion: np.ndarray, model_variance: float) -> None:
        """Move by the predicted motion (px) and grow the uncertainty by the prediction's
        error variance (px^2 per axis)."""
        if self.position is None:
            return
        self.position = self.position + motion
        self.variance += model_variance + self.floor**2

    def correct(self, detection: np.ndarray, noise_variance: float) -> float:
        """Blend in a detection (px) of the given noise variance (px^2); returns the gain."""
        detection = np.asarray(detection, float)
        if self.position is None:
            self.reset(detection)
            return 1.0
        gain = self.variance / (self.variance + noise_variance) if noise_variance > 0 else 1.0
        self.position = self.position + gain * (detection - self.position)
        self.variance *= 1.0 - gain
        return gain
