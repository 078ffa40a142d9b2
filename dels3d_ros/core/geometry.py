"""Rigid poses in SE(3) and the paper's pose error metrics.

Conventions
- A `Pose` maps points from its child frame into its parent frame: p_parent = R p_child + t.
  Camera poses are camera-to-map (the optical frame: z forward, x right, y down).
- Quaternions are stored scalar-last, (qx, qy, qz, qw), as in ROS messages, and kept with
  qw >= 0 so that equal rotations have equal coefficients.
- Euler angles are (roll, pitch, yaw) in radians with R = Rz(yaw) @ Ry(pitch) @ Rx(roll),
  the ApolloScape convention (and ROS's RPY).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

# A quaternion whose norm is further than this from 1 is rejected instead of normalised.
QUATERNION_NORM_TOLERANCE = 1e-2


def normalized_quaternion(q, tolerance: float = QUATERNION_NORM_TOLERANCE) -> np.ndarray:
    """Unit, qw >= 0 copy of q (x, y, z, w); ValueError when q is not finite or far from unit."""
    q = np.asarray(q, dtype=np.float64)
    if q.shape != (4,) or not np.all(np.isfinite(q)):
        raise ValueError(f"quaternion must be 4 finite numbers, got {q.tolist()}")
    n = np.linalg.norm(q)
    if abs(n - 1.0) > tolerance:
        raise ValueError(f"quaternion norm {n:.4f} is too far from 1 (tolerance {tolerance})")
    q = q / n
    return -q if q[3] < 0 else q


@dataclass(frozen=True, eq=False)
class Pose:
    """A rigid transform: rotation quaternion q (x, y, z, w) and translation t (metres)."""

    q: np.ndarray
    t: np.ndarray

    def __post_init__(self) -> None:
        t = np.asarray(self.t, dtype=np.float64)
        if t.shape != (3,) or not np.all(np.isfinite(t)):
            raise ValueError(f"translation must be 3 finite numbers, got {np.asarray(self.t).tolist()}")
        object.__setattr__(self, "q", normalized_quaternion(self.q))
        object.__setattr__(self, "t", t)

    @classmethod
    def identity(cls) -> Pose:
        return cls(np.array([0.0, 0.0, 0.0, 1.0]), np.zeros(3))

    @classmethod
    def from_rotation(cls, rotation: Rotation, t) -> Pose:
        return cls(rotation.as_quat(), t)

    @classmethod
    def from_matrix(cls, m) -> Pose:
        """From a 4x4 homogeneous matrix (or its top 3x4)."""
        m = np.asarray(m, dtype=np.float64)
        if m.shape not in ((4, 4), (3, 4)) or not np.all(np.isfinite(m)):
            raise ValueError(f"pose matrix must be finite 4x4 or 3x4, got shape {m.shape}")
        r = m[:3, :3]
        if not np.allclose(r @ r.T, np.eye(3), atol=1e-4) or np.linalg.det(r) < 0:
            raise ValueError("pose matrix rotation block is not a proper rotation")
        return cls(Rotation.from_matrix(r).as_quat(), m[:3, 3])

    @classmethod
    def from_euler(cls, roll: float, pitch: float, yaw: float, t) -> Pose:
        """R = Rz(yaw) Ry(pitch) Rx(roll) (ApolloScape, ROS RPY)."""
        return cls(Rotation.from_euler("ZYX", [yaw, pitch, roll]).as_quat(), t)

    @property
    def rotation(self) -> Rotation:
        return Rotation.from_quat(self.q)

    def as_matrix(self) -> np.ndarray:
        m = np.eye(4)
        m[:3, :3] = self.rotation.as_matrix()
        m[:3, 3] = self.t
        return m

    def as_euler(self) -> tuple[float, float, float]:
        """(roll, pitch, yaw) with R = Rz(yaw) Ry(pitch) Rx(roll)."""
        yaw, pitch, roll = self.rotation.as_euler("ZYX")
        return float(roll), float(pitch), float(yaw)

    def __matmul__(self, other: Pose) -> Pose:
        """Composition: (a @ b) maps b's child frame into a's parent frame."""
        r = self.rotation
        return Pose.from_rotation(r * other.rotation, r.apply(other.t) + self.t)

    def inverse(self) -> Pose:
        r_inv = self.rotation.inv()
        return Pose.from_rotation(r_inv, -r_inv.apply(self.t))

    def transform(self, points: np.ndarray) -> np.ndarray:
        """Map (N, 3) points from the child frame into the parent frame."""
        return self.rotation.apply(points) + self.t

    def interpolate(self, other: Pose, s: float) -> Pose:
        """Slerp on rotation, linear on translation; s=0 gives self, s=1 gives other, s outside [0, 1]
        extrapolates at constant velocity."""
        step = other.rotation * self.rotation.inv()          # slerp: (R_b R_a^-1)^s R_a
        return Pose.from_rotation(Rotation.from_rotvec(s * step.as_rotvec()) * self.rotation,
                                  (1.0 - s) * self.t + s * other.t)

    def __repr__(self) -> str:
        return f"Pose(q={np.round(self.q, 6).tolist()}, t={np.round(self.t, 4).tolist()})"


def translation_error(a: Pose, b: Pose) -> float:
    """Euclidean distance between the two translations (metres)."""
    return float(np.linalg.norm(a.t - b.t))


def rotation_error(a: Pose, b: Pose) -> float:
    """Rotation angle between the poses, 2 acos |q1 . q2| (radians), the paper's metric."""
    return float(2.0 * np.arccos(np.clip(abs(np.dot(a.q, b.q)), 0.0, 1.0)))
