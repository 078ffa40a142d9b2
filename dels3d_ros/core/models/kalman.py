"""Constant-velocity Kalman filter over a pose sequence: the temporal baseline the paper sets against
its pose RNN (Sec. 5). Position and orientation are filtered apart, each with a constant-velocity
model driven by white acceleration noise; the orientation is a multiplicative (error-state) filter
on rotation vectors in the map frame, so no angle wraps."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import Pose


@dataclass(frozen=True)
class ConstantVelocityKalman:
    accel_sigma: float = 1.0              # m/s^2, white acceleration noise (tuned on SynthTown small train)
    angular_accel_sigma: float = 0.05     # rad/s^2, likewise for the orientation
    position_sigma: float = 2.5           # m per axis, measurement noise (GpsImuNoise: 7.5 / 3)
    rotation_sigma: float = np.deg2rad(5.0)   # rad per axis (GpsImuNoise: 15 deg / 3)

    def filter(self, stamps_s: Sequence[float], measurements: Sequence[Pose]) -> list[Pose]:
        """Causal estimates, one per measurement (the first is the first measurement)."""
        if len(stamps_s) != len(measurements):
            raise ValueError(f"{len(stamps_s)} stamps for {len(measurements)} poses")
        if not measurements:
            return []
        pos = _CVFilter(measurements[0].t, self.accel_sigma, self.position_sigma)
        rot = _CVFilter(np.zeros(3), self.angular_accel_sigma, self.rotation_sigma)
        orientation = measurements[0].rotation
        out = [measurements[0]]
        for k in range(1, len(measurements)):
            dt = float(stamps_s[k] - stamps_s[k - 1])
            if not dt > 0:
                raise ValueError(f"stamps must increase: {stamps_s[k - 1]} then {stamps_s[k]}")
            pos.predict(dt)
            pos.update(measurements[k].t)
            # orientation: predict by the angular rate, correct by the rotation from it to the measurement
            orientation = Rotation.from_rotvec(rot.x[3:] * dt) * orientation
            rot.predict(dt)
            rot.x[:3] = 0.0
            rot.update((measurements[k].rotation * orientation.inv()).as_rotvec())
            orientation = Rotation.from_rotvec(rot.x[:3]) * orientation
            out.append(Pose.from_rotation(orientation, pos.x[:3].copy()))
        return out


class _CVFilter:
    """State (value, rate) of three independent axes, x = [v0 v1 v2 r0 r1 r2]."""

    def __init__(self, value: np.ndarray, accel_sigma: float, meas_sigma: float) -> None:
        self.x = np.r_[np.asarray(value, np.float64), np.zeros(3)]
        self.P = np.diag([meas_sigma**2] * 3 + [1e2] * 3)     # the rate is unknown at the start
        self.q, self.r = accel_sigma**2, meas_sigma**2

    def predict(self, dt: float) -> None:
        eye = np.eye(3)
        F = np.block([[eye, dt * eye], [np.zeros((3, 3)), eye]])
        Q = self.q * np.block([[dt**4 / 4 * eye, dt**3 / 2 * eye], [dt**3 / 2 * eye, dt**2 * eye]])
        self.x = F @ self.x
        self.P = F @ self.P @ F.T + Q

    def update(self, z: np.ndarray) -> None:
        H = np.c_[np.eye(3), np.zeros((3, 3))]
        S = H @ self.P @ H.T + self.r * np.eye(3)
        K = self.P @ H.T @ np.linalg.inv(S)
        self.x = self.x + K @ (z - H @ self.x)
        self.P = (np.eye(6) - K @ H) @ self.P
