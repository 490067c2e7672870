"""The mirror's kinematics from its mount: the beam direction and its derivative at any tilt.

The same optics as the MirrorS334 FMU (models/MirrorS334/README.md): the mirror frame M is
turned into place by the rotation vector ``mirror_rotation``; its normal tilted by (a, b) is
``m = R_M (sin b, -sin a cos b, cos a cos b)``, and the incoming laser ``d`` leaves along
``n = d - 2 (d . m) m``. Expressed in the mirror frame R0 of the design (z along the beam at
zero tilt, x the beam's rotation axis for a positive tilt A), so that it speaks the rough
calibration's language. A rough mount is the nominal one (laser along +x, mirror at 45 degrees),
not a calibrated one; unlike a constant D^-1 it stays right at large tilts.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

__all__ = ["MirrorMount"]


def _rotation_matrix(rotation_vector: np.ndarray) -> np.ndarray:
    """Rodrigues' formula (the FMU's ``mat3_from_rotation_vector``)."""
    angle = float(np.linalg.norm(rotation_vector))
    if angle < 1e-300:
        return np.eye(3)
    k = np.asarray(rotation_vector, float) / angle
    kx = np.array([[0.0, -k[2], k[1]], [k[2], 0.0, -k[0]], [-k[1], k[0], 0.0]])
    return np.eye(3) + math.sin(angle) * kx + (1 - math.cos(angle)) * kx @ kx


@dataclass(frozen=True)
class MirrorMount:
    """A tip/tilt mirror's mount: laser direction and mirror orientation (world frame).

    Parameters
    ----------
    laser_direction : (3,) array
        Incoming laser direction (any length; aimed at the pivot).
    mirror_rotation : (3,) array
        Rotation vector (rad) of the mirror frame (x: tilt axis A, y: tilt axis B, z: rest
        normal). The default, Ry(-45 deg) with the laser along +x, sends the beam along +z.
    """

    laser_direction: tuple[float, float, float] = (1.0, 0.0, 0.0)
    mirror_rotation: tuple[float, float, float] = (0.0, -math.pi / 4, 0.0)
    _r_m: np.ndarray = field(init=False, repr=False, compare=False)
    _d: np.ndarray = field(init=False, repr=False, compare=False)
    _to_r0: np.ndarray = field(init=False, repr=False, compare=False)

    def __post_init__(self) -> None:
        d = np.asarray(self.laser_direction, float)
        if not np.all(np.isfinite(d)) or np.linalg.norm(d) == 0.0:
            raise ValueError(f"laser_direction must be a finite non-zero vector, got {d}")
        object.__setattr__(self, "_r_m", _rotation_matrix(np.asarray(self.mirror_rotation)))
        object.__setattr__(self, "_d", d / np.linalg.norm(d))
        object.__setattr__(self, "_to_r0", np.eye(3))
        z = self._world_beam(0.0, 0.0)
        x = np.cross(z, self._world_jacobian(0.0, 0.0)[:, 0])  # the axis a tilt A turns it about
        x /= np.linalg.norm(x)
        object.__setattr__(self, "_to_r0", np.vstack([x, np.cross(z, x), z]))

    def _normal(self, a: float, b: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The tilted normal and its derivatives in a and b (world)."""
        sa, ca, sb, cb = math.sin(a), math.cos(a), math.sin(b), math.cos(b)
        r = self._r_m
        return (r @ np.array([sb, -sa * cb, ca * cb]), r @ np.array([0.0, -ca * cb, -sa * cb]),
                r @ np.array([cb, sa * sb, -ca * sb]))

    def _world_beam(self, a: float, b: float) -> np.ndarray:
        m = self._normal(a, b)[0]
        n = self._d - 2.0 * float(self._d @ m) * m
        return n / np.linalg.norm(n)

    def beam(self, tilts: np.ndarray) -> np.ndarray:
        """Unit beam direction (R0) at tilts (a, b) (rad)."""
        return self._to_r0 @ self._world_beam(float(tilts[0]), float(tilts[1]))

    def _world_jacobian(self, a: float, b: float) -> np.ndarray:
        m, m_a, m_b = self._normal(a, b)
        d, dm = self._d, float(self._d @ m)
        return np.column_stack([-2.0 * (float(d @ dm_q) * m + dm * dm_q) for dm_q in (m_a, m_b)])

    def beam_jacobian(self, tilts: np.ndarray) -> np.ndarray:
        """dn/dq (3, 2) in R0 at tilts (a, b): the beam's rate per unit tilt rate (rad/rad)."""
        return self._to_r0 @ self._world_jacobian(float(tilts[0]), float(tilts[1]))
