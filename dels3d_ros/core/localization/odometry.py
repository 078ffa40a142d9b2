"""Vehicle odometry (wheel speed and gyro, as Autoware's gyro_odometer gives it) for the stretches without
GPS/IMU: twist samples in the camera's frame, dead reckoning between two times, the process noise that goes
with it, and the simulated odometry the drive bags carry (drawn around the ground truth)."""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import Pose


def body_twist(a: Pose, b: Pose, dt: float) -> tuple[np.ndarray, np.ndarray]:
    """The constant body-frame (linear m/s, angular rad/s) twist that moves pose a to pose b in dt seconds."""
    w = (a.rotation.inv() * b.rotation).as_rotvec() / dt
    v = (a.rotation * Rotation.from_rotvec(w * dt / 2)).inv().apply(b.t - a.t) / dt
    return v, w


def dead_reckon(pose: Pose, linear: np.ndarray, angular: np.ndarray, dt: float) -> Pose:
    """One step of a constant body twist: R <- R exp(w dt), t <- t + R exp(w dt / 2) v dt (midpoint heading)."""
    half = pose.rotation * Rotation.from_rotvec(angular * dt / 2)
    return Pose.from_rotation(pose.rotation * Rotation.from_rotvec(angular * dt), pose.t + half.apply(linear) * dt)


@dataclass(frozen=True)
class OdometryNoise:
    """How good the odometry is: a wheel-speed scale error and a gyro bias fixed per drive, white noise on top.
    Automotive figures (wheel speed to 1-2 %, a MEMS gyro's bias a few hundredths of deg/s once GNSS-aided);
    the same numbers give the dead-reckoning filter its process noise."""

    speed_scale_sigma: float = 0.01          # fraction of the speed, per drive
    speed_sigma_m_per_s: float = 0.05        # per sample
    gyro_bias_sigma_deg_per_s: float = 0.05  # per axis, per drive
    gyro_sigma_deg_per_s: float = 0.05       # per axis, per sample

    def draw(self, poses: Sequence[Pose], stamps_s: Sequence[float], rng: np.random.Generator) -> list[tuple]:
        """One noisy (linear, angular) sample per pose: the twist over the interval ending there (the first
        pose gets the second's)."""
        scale = 1.0 + rng.normal(0.0, self.speed_scale_sigma)
        bias = np.radians(rng.normal(0.0, self.gyro_bias_sigma_deg_per_s, 3))
        out = []
        for k in range(len(poses)):
            i = max(k, 1)
            v, w = body_twist(poses[i - 1], poses[i], stamps_s[i] - stamps_s[i - 1])
            speed = np.linalg.norm(v)
            v_noisy = v * scale + (v / speed if speed > 1e-6 else 0.0) * rng.normal(0.0, self.speed_sigma_m_per_s)
            out.append((v_noisy, w + bias + np.radians(rng.normal(0.0, self.gyro_sigma_deg_per_s, 3))))
        return out

    def covariance(self) -> np.ndarray:
        """6 x 6 twist covariance (linear, angular) of one sample, as in ROS messages."""
        gyro = np.radians(np.hypot(self.gyro_bias_sigma_deg_per_s, self.gyro_sigma_deg_per_s)) ** 2
        return np.diag([self.speed_sigma_m_per_s ** 2] * 3 + [gyro] * 3)

    def process_noise(self, distance_m: float, dt: float) -> np.ndarray:
        """6 x 6 covariance (map translation, map rotation) that dead reckoning adds over one step; the
        per-drive errors counted as if fresh each second (a filter that cannot know them)."""
        scale = self.speed_scale_sigma * distance_m
        rate = np.radians(np.hypot(self.gyro_bias_sigma_deg_per_s, self.gyro_sigma_deg_per_s))
        return np.diag([scale ** 2 + (self.speed_sigma_m_per_s * dt) ** 2] * 3 + [rate ** 2 * dt] * 3)


def odometry_motions(poses: list[Pose], stamps_s: np.ndarray, noise: OdometryNoise,
                     rng: np.random.Generator) -> list[np.ndarray]:
    """4 x 4 motions from each frame's predecessor, dead-reckoned from one drive's noisy odometry (the first:
    identity)."""
    twists = noise.draw(poses, stamps_s, rng)
    dts = np.diff(stamps_s, prepend=stamps_s[0])
    return [np.eye(4)] + [dead_reckon(Pose.identity(), v, w, dt).as_matrix()
                          for (v, w), dt in zip(twists[1:], dts[1:], strict=True)]


class Odometry:
    """Recent twist samples by stamp; each one holds over the interval that ends at its stamp (since the
    sample before it), as an odometer's averaged output does."""

    def __init__(self, max_gap_s: float = 1.0, keep: int = 400) -> None:
        self.max_gap_s, self.keep = max_gap_s, keep
        self.stamps: list[float] = []
        self.twists: list[tuple[np.ndarray, np.ndarray]] = []

    def add(self, stamp_s: float, linear: np.ndarray, angular: np.ndarray) -> None:
        if self.stamps and stamp_s <= self.stamps[-1]:
            if stamp_s < self.stamps[-1]:
                self.stamps, self.twists = [], []       # time went back (a new drive)
            else:
                return
        self.stamps.append(stamp_s)
        self.twists.append((np.asarray(linear, np.float64), np.asarray(angular, np.float64)))
        del self.stamps[:-self.keep], self.twists[:-self.keep]

    def covers(self, t0: float, t1: float) -> bool:
        """Whether samples cover (t0, t1] without a gap longer than max_gap_s."""
        i = bisect.bisect_right(self.stamps, t0)
        j = bisect.bisect_left(self.stamps, t1)
        if j >= len(self.stamps) or i > j:
            return False
        edges = [t0, *self.stamps[i:j + 1]]
        return float(np.max(np.diff(edges))) <= self.max_gap_s if len(edges) > 1 else True

    def integrate(self, pose: Pose, t0: float, t1: float) -> tuple[Pose, float]:
        """pose at t0 dead-reckoned to t1 over the samples (call covers() first); and the distance driven."""
        i = bisect.bisect_right(self.stamps, t0)
        start, distance = t0, 0.0
        for k in range(i, len(self.stamps)):
            end = min(self.stamps[k], t1)
            if end > start:
                linear, angular = self.twists[k]
                pose = dead_reckon(pose, linear, angular, end - start)
                distance += float(np.linalg.norm(linear)) * (end - start)
            start = end
            if end >= t1:
                break
        return pose, distance

    def motion(self, t0: float, t1: float) -> Pose | None:
        """The motion from t0 to t1 in the frame at t0 (what the pose GRU takes); None where samples do not cover it."""
        return self.integrate(Pose.identity(), t0, t1)[0] if t0 < t1 and self.covers(t0, t1) else None
