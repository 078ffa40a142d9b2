"""Localizing through a GNSS outage with the map and the camera: while no GPS/IMU pose comes, the last two
refined poses, extrapolated at constant velocity to the camera frame's time, stand in for the coarse pose;
the label map is rendered there and the pose CNN corrects it as it would a GPS/IMU pose (map-based visual
tracking; the paper always has GPS/IMU)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from .geometry import Pose


@dataclass(frozen=True)
class OutagePolicy:
    timeout_s: float = 0.5        # no GPS/IMU pose for this long (camera time): an outage; 0 never predicts
    error_after_s: float = 5.0    # an outage this long is an error in /diagnostics, not a warning


@dataclass
class CoarsePoseSource:
    """Decides, per camera frame, whether the GPS/IMU pose drives the coarse render or a prediction must."""

    policy: OutagePolicy = OutagePolicy()
    last_gnss_s: float | None = None
    refined: list[tuple[float, Pose]] = field(default_factory=list)    # the last two, oldest first

    def on_gnss(self, stamp_s: float) -> None:
        self.last_gnss_s = stamp_s if self.last_gnss_s is None else max(self.last_gnss_s, stamp_s)

    def on_refined(self, stamp_s: float, pose: Pose) -> None:
        if self.refined and stamp_s <= self.refined[-1][0]:
            if stamp_s < self.refined[-1][0]:
                self.refined.clear()          # time went back (a new drive): the old motion does not apply
            else:
                return
        self.refined = [*self.refined[-1:], (stamp_s, pose)]

    def gnss_age(self, stamp_s: float) -> float | None:
        """Camera time since the last GPS/IMU pose (None before the first)."""
        return None if self.last_gnss_s is None else stamp_s - self.last_gnss_s

    def in_outage(self, stamp_s: float) -> bool:
        age = self.gnss_age(stamp_s)
        return self.policy.timeout_s > 0 and age is not None and age > self.policy.timeout_s

    def predict(self, stamp_s: float) -> Pose | None:
        """The refined trajectory at constant velocity (translation and rotation rate) at stamp_s."""
        if not self.refined:
            return None
        t1, p1 = self.refined[-1]
        if len(self.refined) < 2 or stamp_s <= t1:
            return p1
        t0, p0 = self.refined[0]
        k = (stamp_s - t1) / max(t1 - t0, 1e-6)
        step = p1.rotation * p0.rotation.inv()                      # rotation over [t0, t1], map frame
        rotation = Rotation.from_rotvec(step.as_rotvec() * k) * p1.rotation
        return Pose.from_rotation(rotation, p1.t + k * (p1.t - p0.t))


@dataclass(frozen=True)
class OutageDrift:
    """How fast a pose tracked from the map alone drifts: while GPS/IMU is out, the covariance gets
    (rate * time since the last GPS/IMU pose)^2 per axis on top of the GRU's (a constant-velocity drift,
    the growth that robot_localization's process noise gives a gap). Rates come from `dels3d eval outage
    --calibrate` on a train drive."""

    translation_m_per_s: float = 0.0
    rotation_rad_per_s: float = 0.0

    def inflate(self, covariance: np.ndarray, gnss_age_s: float) -> np.ndarray:
        """covariance (6 x 6, ROS order) with the drift of gnss_age_s seconds added."""
        add = np.repeat([(self.translation_m_per_s * gnss_age_s) ** 2, (self.rotation_rad_per_s * gnss_age_s) ** 2], 3)
        return covariance + np.diag(add)


def fit_drift_rate(errors: np.ndarray, covariances: np.ndarray, ages_s: np.ndarray, dof: int = 3) -> float:
    """The rate r whose inflation (r * age)^2 I brings the mean NEES of these errors (N x 3, one block's) with
    these covariances (N x 3 x 3) to dof; 0 when they are already at or under it."""
    def mean_nees(r: float) -> float:
        cov = covariances + (r * ages_s)[:, None, None] ** 2 * np.eye(3)
        return float(np.mean([e @ np.linalg.solve(c, e) for e, c in zip(errors, cov, strict=True)]))

    if mean_nees(0.0) <= dof:
        return 0.0
    lo, hi = 0.0, 1.0
    while mean_nees(hi) > dof:
        lo, hi = hi, hi * 4.0
    for _ in range(60):                  # mean NEES falls as r grows: bisect
        mid = 0.5 * (lo + hi)
        lo, hi = (mid, hi) if mean_nees(mid) > dof else (lo, mid)
    return hi
