"""Where the camera sits on the vehicle (REP-105: map -> odom -> base_link -> camera): the camera optical
frame's pose in base_link, as a car's robot_state_publisher puts it on /tf_static. Moves the vehicle's poses,
their covariances and its twist to the camera and back; identity when they are the camera's (SynthTown)."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import Pose

IDENTITY = (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0)


def skew(v: np.ndarray) -> np.ndarray:
    """[v]x, the cross product with v as a matrix."""
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


@dataclass(frozen=True)
class Mounting:
    """The camera's position (m) and orientation in base_link."""

    position: np.ndarray = field(default_factory=lambda: np.zeros(3))
    rotation: Rotation = field(default_factory=Rotation.identity)

    @classmethod
    def from_list(cls, values: Sequence[float]) -> Mounting:
        """From [x, y, z, qx, qy, qz, qw]; ValueError unless 7 finite numbers with a unit quaternion."""
        v = np.asarray(values, dtype=np.float64)
        if v.shape != (7,) or not np.all(np.isfinite(v)) or abs(np.linalg.norm(v[3:]) - 1.0) > 1e-3:
            raise ValueError(f"expected [x, y, z, qx, qy, qz, qw] with a unit quaternion, got {list(values)}")
        return cls(v[:3], Rotation.from_quat(v[3:]))

    @property
    def is_identity(self) -> bool:
        return not np.any(self.position) and self.rotation.magnitude() == 0.0

    @property
    def pose(self) -> Pose:
        """The camera's pose in base_link."""
        return Pose.from_rotation(self.rotation, self.position)

    def camera_pose(self, base: Pose) -> Pose:
        """base_link's pose in map -> the camera's."""
        return base if self.is_identity else base @ self.pose

    def base_pose(self, camera: Pose) -> Pose:
        """The camera's pose in map -> base_link's."""
        return camera if self.is_identity else camera @ self.pose.inverse()

    def base_covariance(self, camera: Pose, covariance: np.ndarray) -> np.ndarray:
        """The camera pose's covariance (6 x 6, map axes, [x y z rx ry rz]) as base_link's: the rotation error
        is shared, and swings base_link about the camera by the lever arm v (map axes, base_link -> camera):
        dt_b = dt_c + [v]x dr, so Sigma_b = J Sigma_c J^T with J = [[I, [v]x], [0, I]]."""
        if self.is_identity:
            return covariance
        jacobian = np.eye(6)
        jacobian[:3, 3:] = skew(camera.t - self.base_pose(camera).t)
        return jacobian @ covariance @ jacobian.T

    def camera_covariance(self, base: Pose, covariance: np.ndarray) -> np.ndarray:
        """base_link's pose covariance as the camera's: base_covariance undone (J^-1 = [[I, -[v]x], [0, I]])."""
        if self.is_identity:
            return covariance
        jacobian = np.eye(6)
        jacobian[:3, 3:] = -skew(self.camera_pose(base).t - base.t)
        return jacobian @ covariance @ jacobian.T

    def camera_twist(self, linear: np.ndarray, angular: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """base_link's twist (in its own frame) as the camera's (in the camera's frame): a rigid body's,
        w_c = R^T w, v_c = R^T (v + w x p)."""
        inverse = self.rotation.inv()
        return inverse.apply(linear + np.cross(angular, self.position)), inverse.apply(angular)
