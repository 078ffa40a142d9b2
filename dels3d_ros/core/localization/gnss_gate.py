"""Whether a camera frame's GPS/IMU pose is believed: it is tested against the tracked (refined) pose predicted
to the frame, by the Mahalanobis distance of their difference under both covariances (a chi-square gate, as
robot_localization and Autoware's EKF gate their measurements). A GNSS fault (multipath: a jump of tens of
metres) is refused, and the prediction is rendered instead; refusals that last `lost_after_s` mean that the
track is the one lost, and the graph relocalizes from GPS/IMU."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..geometry import Pose

CHI2_6DOF_999 = 22.458      # chi-square quantile, 6 degrees of freedom, 0.999


@dataclass(frozen=True)
class GnssGatePolicy:
    gate: float = CHI2_6DOF_999     # 0: every GPS/IMU pose is believed
    lost_after_s: float = 3.0       # refused this long (camera time): the track is lost, relocalize from GPS/IMU
    max_track_age_s: float = 1.0    # a tracked pose older than this predicts nothing worth gating with, and
    #                                 after a silence this long (an outage) the GPS/IMU is believed for lost_after_s:
    #                                 the track through an outage is the uncertain one, and the GRU takes frames to
    #                                 come back to the GPS/IMU
    # how fast the prediction's error may grow (sigma per axis per second of prediction): constant velocity
    # through a corner turns 30-45 deg/s wrong; a GNSS jump of tens of metres stays far outside it
    prediction_m_per_s: float = 2.0
    prediction_deg_per_s: float = 45.0


def squared_mahalanobis(a: Pose, b: Pose, covariance: np.ndarray) -> float:
    """d^2 of b from a: [t_b - t_a, rotvec(R_b R_a^T)] (ROS order) under the 6x6 covariance of the difference."""
    error = np.concatenate([b.t - a.t, (b.rotation * a.rotation.inv()).as_rotvec()])
    return float(error @ np.linalg.solve(covariance, error))


@dataclass
class GnssGate:
    """check() per frame in camera time: 'accept', 'refuse', or 'relocalize' (the first frame believed again
    after lost_after_s of refusals: every tracked pose made before it is ignored)."""

    policy: GnssGatePolicy = GnssGatePolicy()
    refused_since_s: float | None = None
    relocalized_at_s: float = -np.inf
    last_checked_s: float = -np.inf
    believe_until_s: float = -np.inf
    last_d2: float = 0.0
    last_distance_m: float = 0.0

    def check(self, stamp_s: float, gnss: Pose, gnss_cov: np.ndarray,
              track: tuple[float, Pose, np.ndarray] | None) -> str:
        """track: (stamp of the tracked pose the prediction comes from, the prediction, its covariance)."""
        if stamp_s < max(self.relocalized_at_s, self.last_checked_s):
            self.refused_since_s, self.relocalized_at_s = None, -np.inf       # time went back: a new drive
            self.last_checked_s = self.believe_until_s = -np.inf
        if stamp_s - self.last_checked_s > self.policy.max_track_age_s:
            self.believe_until_s = stamp_s + self.policy.lost_after_s    # an outage ended: re-acquire
        self.last_checked_s = stamp_s
        reacquiring = stamp_s < self.believe_until_s
        usable = (track is not None and self.policy.gate > 0 and not reacquiring
                  and track[0] > self.relocalized_at_s
                  and 0 <= stamp_s - track[0] <= self.policy.max_track_age_s and np.any(gnss_cov))
        if not usable:
            self.refused_since_s = None
            return "accept"
        track_s, predicted, track_cov = track
        dt, p = stamp_s - track_s, self.policy
        growth = np.repeat([(p.prediction_m_per_s * dt) ** 2, np.radians(p.prediction_deg_per_s * dt) ** 2], 3)
        self.last_d2 = squared_mahalanobis(predicted, gnss, gnss_cov + track_cov + np.diag(growth))
        self.last_distance_m = float(np.linalg.norm(gnss.t - predicted.t))
        if self.last_d2 <= self.policy.gate:
            self.refused_since_s = None
            return "accept"
        if self.refused_since_s is None:
            self.refused_since_s = stamp_s
        if stamp_s - self.refused_since_s < self.policy.lost_after_s:
            return "refuse"
        self.refused_since_s, self.relocalized_at_s = None, stamp_s
        return "relocalize"

    def refused_for_s(self, stamp_s: float) -> float:
        return 0.0 if self.refused_since_s is None else stamp_s - self.refused_since_s

