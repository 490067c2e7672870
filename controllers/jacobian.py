"""Online estimate of an image Jacobian: how a camera's spot moves when the mirror tilts.

Per camera, frame k's measured spot displacement ``dp_k`` (px) and tilt displacement ``dq_k``
(rad) follow ``dp_k = (J + (k - n) J') dq_k + c``: a Jacobian ``J`` (2x2, px/rad) at the
latest frame n that changes along the path at the rate ``J'`` (per frame), and optionally
``c``, the spot's own motion at fixed tilts (px per frame: a deforming or moving target).
The next frame's Jacobian is ``J + J'``. The trend matters: on a curved target the surface's
slope under the spot changes the Jacobian by a few percent per frame, and a Jacobian learned
without it lags the path by the window's age (measured: 0.11 px against 0.006 px of one-frame
prediction error on the static helix).

The estimate is least squares over a sliding window of the last n frames, regularized toward
a seed (the rough trifocal map at the current spot; the trend and drift toward 0)::

    min  sum_(k in window) |dp_k - (J + (k-n) J') dq_k - c|^2
         + rho (|(J - J_seed) s|^2 + |J' s|^2 + |c|^2)

with ``s`` the typical tilt step, so that ``rho`` is in frames' worth of data.

Why this and not a Kalman filter or Broyden's update: Broyden's rank-one update uses one frame
and was fragile; an exponentially weighted window (a Kalman filter with a random-walk Jacobian
is one) weighs old frames whose trend is no longer linear and measured 10x worse than a hard
window of 8 frames; the hard window costs one 4x4 (5x5 with drift) solve per camera and frame.
The seed term keeps it well posed where the motion excites only one direction (a straight path)
and where frames are missing: unexcited directions stay at the seed.
"""

from __future__ import annotations

from collections import deque

import numpy as np

__all__ = ["ImageJacobianEstimator"]


class ImageJacobianEstimator:
    """``dp = (J + age J') dq + c`` for one camera over a sliding window, regularized.

    Parameters
    ----------
    tilt_scale : float
        Typical |dq| per frame (rad); regressors are scaled by it so that ``seed_weight`` is
        in frames' worth of data.
    window : int
        Frames in the window (>= 2).
    seed_weight : float
        Weight of the seed (frames' worth of well-excited data, > 0).
    trend : bool
        Learn J' (otherwise J' = 0).
    drift : bool
        Learn c (otherwise c = 0).
    """

    def __init__(self, tilt_scale: float, window: int = 8, seed_weight: float = 1e-6,
                 trend: bool = True, drift: bool = False, trend_weight: float | None = None):
        if not tilt_scale > 0.0:
            raise ValueError(f"tilt_scale must be > 0 rad, got {tilt_scale}")
        self.tilt_scale = float(tilt_scale)
        self.trend, self.drift = trend, drift
        self.seed_weight = float(seed_weight)
        self.trend_weight = self.seed_weight if trend_weight is None else float(trend_weight)
        self.frames: deque[tuple[np.ndarray, np.ndarray] | None] = deque()
        self.set_window(window)

    def set_window(self, window: int) -> None:
        """Change the number of frames in the window (>= 2)."""
        self.window = max(int(window), 2)
        while len(self.frames) > self.window:
            self.frames.popleft()

    @property
    def settled(self) -> bool:
        """Whether the window is full of frames with data."""
        return len(self.frames) == self.window and all(f is not None for f in self.frames)

    def _push(self, item: tuple[np.ndarray, np.ndarray] | None) -> None:
        self.frames.append(item)
        if len(self.frames) > self.window:
            self.frames.popleft()

    def update(self, dq: np.ndarray, dp: np.ndarray) -> None:
        """Add this frame's tilt displacement dq (rad) and spot displacement dp (px)."""
        self._push((np.asarray(dq, float) / self.tilt_scale, np.asarray(dp, float)))

    def forget(self) -> None:
        """A frame without data (spot not seen): the window still moves on."""
        self._push(None)

    def _regressors(self) -> tuple[np.ndarray, np.ndarray]:
        """The window's regressors (frames with data, size) and displacements (frames, 2)."""
        last = len(self.frames) - 1
        rows, values = [], []
        for k, item in enumerate(self.frames):
            if item is None:
                continue
            u, age = item[0], k - last
            row = [u[0], u[1]]
            if self.trend:
                row += [age * u[0], age * u[1]]
            if self.drift:
                row.append(1.0)
            rows.append(row)
            values.append(item[1])
        size = 2 + 2 * self.trend + self.drift
        return np.array(rows).reshape(len(rows), size), np.array(values).reshape(len(values), 2)

    def estimate(self, seed: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """J at the latest frame and J + J' at the next one (2x2, px/rad), and c (2,, px per
        frame), given the seed Jacobian (2x2, px/rad)."""
        size = 2 + 2 * self.trend + self.drift
        normal = self.seed_weight * np.eye(size)
        if self.trend:
            normal[2:4, 2:4] = self.trend_weight * np.eye(2)
        rhs = np.zeros((size, 2))
        rhs[:2] = self.seed_weight * (np.asarray(seed, float) * self.tilt_scale).T
        x, dp = self._regressors()
        if len(x):
            normal += x.T @ x
            rhs += x.T @ dp
        theta = np.linalg.solve(normal, rhs).T        # (2, size): rows of [J, J', c]
        latest = theta[:, :2] / self.tilt_scale
        rate = theta[:, 2:4] / self.tilt_scale if self.trend else 0.0
        drift = theta[:, -1] if self.drift else np.zeros(2)
        return latest, latest + rate, drift
