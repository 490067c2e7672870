"""The simplified trifocal constraint (paper eqs. 9-20): the mirror as a third, virtual camera.

With rough calibration, ``0F_i = [0t_i]x 0R_i K_i^-1`` maps a pixel of camera i to the normal
``h_i`` of the plane through the mirror pivot, the camera centre and the viewing ray. The beam
lies in both planes, ``n ~ h_R x h_L``, so differentiating gives the beam's angular velocity
from the two image velocities::

    Omega = eta x (h_R_dot x h_L + h_R x h_L_dot),  eta = (h_R x h_L) / |h_R x h_L|^2

with ``h_i_dot = 0F_i (v_i, 0)``. Omega is expressed in the mirror frame R0 (rad/s).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from controllers.mount import MirrorMount

__all__ = ["BeamRate", "RoughCalibration", "beam_rate", "epipolar_crossing", "skew",
           "view_plane_jacobian"]


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x, the cross-product matrix of a 3-vector."""
    x, y, z = v
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


@dataclass(frozen=True)
class RoughCalibration:
    """What the controller knows of the geometry: rough, from a ruler and a datasheet.

    Attributes
    ----------
    camera_matrix_left, camera_matrix_right : (3, 3) arrays
        K_L, K_R (px).
    rotation_left, rotation_right : (3, 3) arrays
        0R_L, 0R_R: camera axes expressed in the mirror frame R0.
    translation_left, translation_right : (3,) arrays
        0t_L, 0t_R: camera centres in R0 (m).
    mirror_jacobian_inverse : (2, 2) array
        D^-1, mirror joint rates from the beam angular velocity's x, y components in R0.
    working_distance : float
        Nominal distance from the cameras to the surface (m), which scales image lengths to
        surface lengths for the speed v0 and the gains.
    mount : MirrorMount
        The mirror's mount as the controller believes it (the nominal 45-degree mount unless
        told otherwise); the beam direction and its rate at any tilt follow from it.
    """

    camera_matrix_left: np.ndarray
    camera_matrix_right: np.ndarray
    rotation_left: np.ndarray
    rotation_right: np.ndarray
    translation_left: np.ndarray
    translation_right: np.ndarray
    mirror_jacobian_inverse: np.ndarray = field(default_factory=lambda: 0.5 * np.eye(2))
    working_distance: float = 0.1
    mount: MirrorMount = field(default_factory=MirrorMount)

    def fundamental(self, side: str) -> np.ndarray:
        """0F_i = [0t_i]x 0R_i K_i^-1 for ``side`` in {'left', 'right'}."""
        if side == "left":
            k, r, t = self.camera_matrix_left, self.rotation_left, self.translation_left
        elif side == "right":
            k, r, t = self.camera_matrix_right, self.rotation_right, self.translation_right
        else:
            raise ValueError(f"side must be 'left' or 'right', got {side!r}")
        return skew(np.asarray(t, float)) @ np.asarray(r, float) @ np.linalg.inv(k)

    def mm_per_px(self, side: str) -> float:
        """Surface length of one pixel at the working distance (mm)."""
        k = self.camera_matrix_left if side == "left" else self.camera_matrix_right
        return self.working_distance * 1e3 / float(np.sqrt(k[0, 0] * k[1, 1]))


@dataclass(frozen=True)
class BeamRate:
    """The beam's angular velocity and how well the two view planes determine it."""

    omega: np.ndarray        # (3,) rad/s in R0
    plane_angle: float       # angle between the two view planes (rad); 0 is degenerate


def beam_rate(f_left: np.ndarray, f_right: np.ndarray, p_left: np.ndarray, p_right: np.ndarray,
              v_left: np.ndarray, v_right: np.ndarray) -> BeamRate:
    """Omega (rad/s, R0) for spot pixels p_i (px) and desired image velocities v_i (px/s)."""
    h_l = f_left @ np.array([p_left[0], p_left[1], 1.0])
    h_r = f_right @ np.array([p_right[0], p_right[1], 1.0])
    hd_l = f_left @ np.array([v_left[0], v_left[1], 0.0])
    hd_r = f_right @ np.array([v_right[0], v_right[1], 0.0])
    m = np.cross(h_r, h_l)
    norm2 = float(m @ m)
    scale = float(np.linalg.norm(h_l) * np.linalg.norm(h_r))
    if norm2 <= 1e-24 * scale**2:
        return BeamRate(np.zeros(3), 0.0)
    omega = np.cross(m / norm2, np.cross(hd_r, h_l) + np.cross(h_r, hd_l))
    return BeamRate(omega, float(np.arcsin(min(1.0, np.sqrt(norm2) / scale))))


def epipolar_crossing(fundamental: np.ndarray, pixel: np.ndarray, velocity: np.ndarray) -> float:
    """The share of an image velocity across the mirror's epipolar line through ``pixel``.

    Only that component moves the view plane (``h_dot = F (v, 0)`` is blind to motion along
    the line), so a path running along the epipolar line cannot be followed. Returns |sin| of
    the angle between ``velocity`` and the line, in [0, 1].
    """
    h = fundamental @ np.array([pixel[0], pixel[1], 1.0])
    # the plane turns by h x h_dot = [h]x F[:, :2] v; its null direction runs along the line
    sensitivity = skew(h) @ fundamental[:, :2]
    along = np.linalg.svd(sensitivity)[2][-1]
    speed = float(np.linalg.norm(velocity))
    if speed == 0.0:
        return 0.0
    unit = velocity / speed
    return float(abs(unit[0] * along[1] - unit[1] * along[0]))


def view_plane_jacobian(fundamental: np.ndarray, pixel: np.ndarray, beam: np.ndarray,
                        beam_jacobian: np.ndarray) -> np.ndarray:
    """The image Jacobian (2x2, px/rad) that the view-plane constraint alone gives.

    The beam lies in camera i's view plane: ``n . (F p~) = 0``. Differentiated, the tilt rates
    fix the image velocity's component across the mirror's epipolar line,
    ``(F^T n)[:2] . v = -(F p~) . (dn/dq) q_dot``, and say nothing along it (that is the depth,
    which needs the surface). This returns the least-norm Jacobian with that property: rank one,
    the rough trifocal map read forward. ``beam`` (3,) and ``beam_jacobian`` (3, 2) in R0.
    """
    h = fundamental @ np.array([pixel[0], pixel[1], 1.0])
    across = (fundamental.T @ beam)[:2]
    norm2 = float(across @ across)
    if norm2 == 0.0:
        return np.zeros((2, 2))
    return -np.outer(across, h @ beam_jacobian) / norm2
