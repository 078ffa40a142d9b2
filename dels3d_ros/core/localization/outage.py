"""Localizing through a GNSS outage with the map and the camera: while no GPS/IMU pose comes, the last refined
pose, dead-reckoned over the vehicle's odometry to the camera frame's time (at constant velocity when there
is none), stands in for the coarse pose; the label map is rendered there and the pose CNN corrects it as it
would a GPS/IMU pose (map-based visual tracking; the paper always has GPS/IMU). With odometry, the refined
pose is a Kalman filter of the dead reckoning and the pose CNN's poses (DeadReckoningFilter); without, the
pose GRU's with a covariance grown by the outage's age (OutageDrift)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial.transform import Rotation

from ..geometry import Pose
from .odometry import Odometry, OdometryNoise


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
    odometry: Odometry = field(default_factory=Odometry)                # twist samples, when the car sends them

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
        """The last refined pose dead-reckoned to stamp_s over the odometry; without odometry for that
        interval, the refined trajectory at constant velocity (translation and rotation rate)."""
        if not self.refined:
            return None
        t1, p1 = self.refined[-1]
        if stamp_s > t1 and self.odometry.covers(t1, stamp_s):
            return self.odometry.integrate(p1, t1, stamp_s)[0]
        if len(self.refined) < 2 or stamp_s <= t1:
            return p1
        t0, p0 = self.refined[0]
        return p0.interpolate(p1, 1.0 + (stamp_s - t1) / max(t1 - t0, 1e-6))      # on at constant velocity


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


def _skew(v: np.ndarray) -> np.ndarray:
    return np.array([[0.0, -v[2], v[1]], [v[2], 0.0, -v[0]], [-v[1], v[0], 0.0]])


# chi-square(6 dof) at 0.999: a correction this unlikely under both covariances is refused
CORRECTION_GATE = 22.46


@dataclass
class DeadReckoningFilter:
    """Tracking through a GNSS outage with odometry and the map: an error-state Kalman filter on the pose
    (map-frame translation and a rotation vector on the left, the ROS covariance's axes) whose prediction is
    dead reckoning over the twist samples and whose measurement is the pose CNN's pose with its covariance
    (robot_localization's fusion of odometry and a pose source, with the map and camera as the pose source)."""

    noise: OdometryNoise = field(default_factory=OdometryNoise)
    gate: float = CORRECTION_GATE
    stamp_s: float | None = None
    pose: Pose | None = None
    covariance: np.ndarray = field(default_factory=lambda: np.zeros((6, 6)))

    @property
    def active(self) -> bool:
        return self.pose is not None

    def start(self, stamp_s: float, pose: Pose, covariance: np.ndarray) -> None:
        self.stamp_s, self.pose, self.covariance = stamp_s, pose, np.array(covariance, np.float64)

    def stop(self) -> None:
        self.stamp_s, self.pose = None, None

    def predict(self, stamp_s: float, odometry: Odometry) -> None:
        """Dead-reckon to stamp_s: P <- F P F^T + Q, F = [[I, -[d]x], [0, I]] for the displacement d (the
        heading's error swings the displacement)."""
        moved, distance = odometry.integrate(self.pose, self.stamp_s, stamp_s)
        f = np.eye(6)
        f[:3, 3:] = -_skew(moved.t - self.pose.t)
        self.covariance = f @ self.covariance @ f.T + self.noise.process_noise(distance, stamp_s - self.stamp_s)
        self.stamp_s, self.pose = stamp_s, moved

    def update(self, measured: Pose, covariance: np.ndarray) -> bool:
        """Fuse a measured pose (the Kalman update, H = I); False when its innovation fails the gate."""
        y = np.r_[measured.t - self.pose.t, (measured.rotation * self.pose.rotation.inv()).as_rotvec()]
        s = self.covariance + covariance
        if y @ np.linalg.solve(s, y) > self.gate:
            return False
        k = np.linalg.solve(s, self.covariance).T            # P S^-1 (both symmetric)
        dx = k @ y
        self.pose = Pose.from_rotation(Rotation.from_rotvec(dx[3:]) * self.pose.rotation, self.pose.t + dx[:3])
        i_k = np.eye(6) - k
        self.covariance = i_k @ self.covariance @ i_k.T + k @ covariance @ k.T       # Joseph form
        return True


@dataclass
class OutageTracker:
    """What pose_gru publishes for each pose CNN pose: the GRU's while GPS/IMU comes; in an outage, when odometry
    covers the step, the GRU's still if it fuses the odometry itself (`gru_takes_odometry`), else the dead-
    reckoning filter started from the last pose published; without odometry, the GRU's with the outage drift.
    The filter gets the CNN's covariance multiplied by cnn_inflation: in tracking its errors follow the scene
    and the prediction, not independent from frame to frame as the filter assumes."""

    drift: OutageDrift = field(default_factory=OutageDrift)
    filter: DeadReckoningFilter = field(default_factory=DeadReckoningFilter)
    odometry: Odometry = field(default_factory=Odometry)
    cnn_inflation: float = 4.0
    # the GRU with odometry, measured (`dels3d eval outage --offline`, 4 towns): better in translation than
    # this filter everywhere, and its NEES in [1.5, 6] where the filter's rotation was 15 (issue 25)
    gru_takes_odometry: bool = False
    last: tuple[float, Pose, np.ndarray] | None = None
    refused: int = 0                # CNN poses the filter's gate refused
    with_odometry: bool = False     # whether the last step tracked with odometry

    def step(self, stamp_s: float, smoothed: tuple[Pose, np.ndarray], measured: tuple[Pose, np.ndarray | None],
             gnss_age_s: float | None) -> tuple[Pose, np.ndarray]:
        """The pose and covariance to publish; gnss_age_s None while GPS/IMU is not stale; a measured pose
        without a covariance (unknown) is not fused: the step is dead reckoning alone."""
        self.with_odometry = (gnss_age_s is not None and self.last is not None
                              and self.odometry.covers(self.last[0], stamp_s))
        if not self.with_odometry or self.gru_takes_odometry:
            self.filter.stop()
            out = smoothed if gnss_age_s is None or self.with_odometry else (
                smoothed[0], self.drift.inflate(smoothed[1], gnss_age_s))
        else:
            if not self.filter.active:
                self.filter.start(*self.last)
            self.filter.predict(stamp_s, self.odometry)
            if measured[1] is not None and not self.filter.update(measured[0], measured[1] * self.cnn_inflation):
                self.refused += 1
            out = (self.filter.pose, self.filter.covariance.copy())
        self.last = (stamp_s, *out)
        return out
