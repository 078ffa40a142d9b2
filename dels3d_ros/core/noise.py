"""The paper's simulated GPS/IMU noise (Sec. 5): eps_t ~ U(0, 7.5 m), eps_r ~ U(0, 15 deg)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from .geometry import Pose


def _random_unit_vector(rng: np.random.Generator) -> np.ndarray:
    # A normalised isotropic Gaussian is uniform on the sphere.
    v = rng.standard_normal(3)
    return v / np.linalg.norm(v)


@dataclass(frozen=True)
class GpsImuNoise:
    """Translation offset of uniform length in a uniform direction; rotation of uniform angle
    about a uniform axis (applied in the map frame)."""

    max_translation: float = 7.5      # metres
    max_rotation_deg: float = 15.0    # degrees

    def __post_init__(self) -> None:
        if not (self.max_translation >= 0 and self.max_rotation_deg >= 0):
            raise ValueError("noise bounds must be >= 0")

    def perturb(self, pose: Pose, rng: np.random.Generator) -> Pose:
        """A noisy copy of pose: exactly eps_t metres and eps_r radians away from it."""
        eps_t = rng.uniform(0.0, self.max_translation)
        eps_r = rng.uniform(0.0, np.deg2rad(self.max_rotation_deg))
        t = pose.t + eps_t * _random_unit_vector(rng)
        delta = Rotation.from_rotvec(eps_r * _random_unit_vector(rng))
        return Pose.from_rotation(delta * pose.rotation, t)

    def covariance(self) -> np.ndarray:
        """6x6 covariance (x, y, z, rot x, rot y, rot z) the noise implies, as in ROS messages.

        A length r ~ U(0, a) in a uniform 3D direction gives E[r^2] = a^2 / 3, split evenly over
        three axes: a^2 / 9 per axis (small-angle approximation for the rotation)."""
        var_t = self.max_translation**2 / 9.0
        var_r = np.deg2rad(self.max_rotation_deg) ** 2 / 9.0
        return np.diag([var_t] * 3 + [var_r] * 3)
