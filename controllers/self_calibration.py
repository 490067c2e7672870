"""The rough calibration refined online from the spot's stereo track: a physical image Jacobian
that detection noise barely touches.

The spot lies on the beam: ``X_k = Z_k n(q_k)`` in the mirror frame R0 (pivot at the origin),
with ``n`` from the mount model at the measured tilts and ``Z_k`` its unknown depth along the
beam; each camera sees ``p_i = pi_i(X_k)`` through its pose ``R_i, t_i`` (axes and centre in
R0) and ``K_i``. Every frame gives four numbers (both spots) for one unknown depth, so the
cameras' poses are over-determined by a few frames: the rotations (the rough calibration's
large error) are refined, the centres within a few mm of the rough ones (a prior: with the depths
they fix the scale). With the poses known, the image Jacobian follows from geometry and the
local depth along the path, ``dp_i/dq = dpi_i/dX (Z dn/dq + n dZ/dq)``, fitted over many noisy
frames instead of differenced frame by frame; the learned-Jacobian controller uses it as its
seed where the detections are noisy.

Least squares over a window of frames, Gauss-Newton with each frame's depth eliminated (Schur
complement), warm-started every frame. Lens distortion is not modelled; where it matters the
data-driven Jacobian (clean detections) does not need it.
"""

from __future__ import annotations

from collections import deque

import cv2
import numpy as np

from controllers.trifocal import RoughCalibration

__all__ = ["StereoBeamCalibration"]

ROTATION_PRIOR = 0.35        # rad (20 degrees): how far the rough camera axes may be off
TRANSLATION_PRIOR = 0.005    # m: how far the rough camera centres may be off
STEP = 1e-7                  # finite-difference step of the parameters (rad, m)
FIRST_ITERATIONS = 30        # Gauss-Newton iterations of the first refinement at most


class StereoBeamCalibration:
    """Camera poses refined from (tilts, left spot, right spot) frames; see the module.

    Parameters
    ----------
    calibration : RoughCalibration
        The rough calibration: the starting poses, K, the mount, the working distance.
    window : int
        Frames kept for the refinement.
    """

    def __init__(self, calibration: RoughCalibration, window: int = 60):
        self.calibration = calibration
        self.mount = calibration.mount
        self.rotations = (np.asarray(calibration.rotation_left, float),
                          np.asarray(calibration.rotation_right, float))
        self.centres = (np.asarray(calibration.translation_left, float),
                        np.asarray(calibration.translation_right, float))
        self.cameras = (np.asarray(calibration.camera_matrix_left, float),
                        np.asarray(calibration.camera_matrix_right, float))
        self.params = np.zeros(12)               # rotation vector and centre shift per camera
        self.frames: deque[tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]] = deque(
            maxlen=window)                       # (tilts, beam, spots (2, 2), seen (2,))
        self.depths: deque[float] = deque(maxlen=window)
        self.started = False
        self.prior = np.concatenate([np.full(3, 1 / ROTATION_PRIOR**2),
                                     np.full(3, 1 / TRANSLATION_PRIOR**2)] * 2)

    # ---- data ----

    def add(self, tilts: np.ndarray, spots: tuple[np.ndarray | None, np.ndarray | None]) -> None:
        """A frame: the measured tilts (rad) and each image's spot (px) or None if not seen."""
        seen = np.array([s is not None for s in spots])
        if not seen.any():
            return
        points = np.array([s if s is not None else np.zeros(2) for s in spots], float)
        tilts = np.asarray(tilts, float)
        self.frames.append((tilts, self.mount.beam(tilts), points, seen))
        self.depths.append(self.depths[-1] if self.depths else
                           self.calibration.working_distance)

    # ---- model ----

    def _poses(self, params: np.ndarray) -> list[tuple[np.ndarray, np.ndarray]]:
        return [(cv2.Rodrigues(params[6 * i:6 * i + 3])[0] @ self.rotations[i],
                 self.centres[i] + params[6 * i + 3:6 * i + 6]) for i in range(2)]

    def _project(self, params: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Pixels (n, 2, 2) of points (n, 3) in R0, both cameras."""
        out = []
        for (rotation, centre), k in zip(self._poses(params), self.cameras, strict=True):
            xc = (points - centre) @ rotation                 # camera coordinates
            out.append(np.column_stack([k[0, 0] * xc[:, 0] / xc[:, 2] + k[0, 2],
                                        k[1, 1] * xc[:, 1] / xc[:, 2] + k[1, 2]]))
        return np.stack(out, axis=1)

    # ---- refinement ----

    def refine(self, noise_px: float, iterations: int = 2) -> None:
        """Gauss-Newton steps on the window (noise_px: the detections' standard deviation);
        the first call iterates until the step is small (the rough poses may be 20-30 degrees
        off), later ones warm-start from the last solution."""
        if len(self.frames) < 4:
            return
        if not self.started:
            iterations, self.started = FIRST_ITERATIONS, True
        beams = np.array([f[1] for f in self.frames])
        spots = np.array([f[2] for f in self.frames])                 # (n, 2, 2)
        seen = np.repeat(np.array([f[3] for f in self.frames]), 2, axis=1).astype(float)
        depths = np.array(self.depths)
        weight = 1.0 / max(noise_px, 1e-3)
        for _ in range(iterations):
            before = self.params.copy()
            depths = self._gauss_newton(beams, spots, seen * weight, depths)
            if np.max(np.abs(self.params - before)) < 1e-9:
                break
        self.depths = deque(depths, maxlen=self.frames.maxlen)

    def _gauss_newton(self, beams: np.ndarray, spots: np.ndarray, weights: np.ndarray,
                      depths: np.ndarray) -> np.ndarray:
        points = depths[:, None] * beams
        base = self._project(self.params, points)
        residual = ((base - spots).reshape(len(beams), 4)) * weights          # (n, 4)
        d_params = np.empty((len(beams), 4, 12))
        for j in range(12):
            shifted = self.params.copy()
            shifted[j] += STEP
            d_params[:, :, j] = ((self._project(shifted, points) - base).reshape(-1, 4)
                                 * weights / STEP)
        d_depth = ((self._project(self.params, points + STEP * beams) - base).reshape(-1, 4)
                   * weights / STEP)                                         # (n, 4)
        zz = np.einsum("ni,ni->n", d_depth, d_depth) + 1e-12
        pz = np.einsum("nij,ni->nj", d_params, d_depth)                       # (n, 12)
        normal = (np.einsum("nij,nik->jk", d_params, d_params)
                  - np.einsum("nj,nk,n->jk", pz, pz, 1 / zz) + np.diag(self.prior))
        rz = np.einsum("ni,ni->n", d_depth, residual)
        gradient = (np.einsum("nij,ni->j", d_params, residual) - pz.T @ (rz / zz)
                    + self.prior * self.params)
        step = -np.linalg.solve(normal, gradient)
        self.params = self.params + step
        return depths - (rz + pz @ step) / zz

    # ---- the Jacobian ----

    def jacobian(self, tilts: np.ndarray, recent: int = 12) -> tuple[np.ndarray, np.ndarray]:
        """Both images' Jacobians (2x2 each, px/rad) at ``tilts``, from the refined poses and
        the depth along the beam fitted over the ``recent`` frames (linear in the tilts, its
        gradient across the path kept small where the path does not tell it)."""
        tilts = np.asarray(tilts, float)
        frames = list(self.frames)[-recent:]
        q = np.array([f[0] for f in frames]) - tilts
        z = np.array(list(self.depths)[-recent:])
        design = np.column_stack([np.ones(len(q)), q])
        coef = np.linalg.solve(design.T @ design + np.diag([0.0, 1e-6, 1e-6]), design.T @ z)

        def pixels(at: np.ndarray) -> np.ndarray:
            depth = coef[0] + (at - tilts) @ coef[1:]
            return self._project(self.params, (depth * self.mount.beam(at))[None])[0]

        h = 1e-6
        columns = [(pixels(tilts + e) - pixels(tilts - e)) / (2 * h)
                   for e in (np.array([h, 0.0]), np.array([0.0, h]))]
        both = np.stack(columns, axis=-1)                                    # (2 cams, 2, 2)
        return both[0], both[1]

    @property
    def ready(self) -> bool:
        """Enough frames for a refined pose."""
        return len(self.frames) >= 8
