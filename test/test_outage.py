"""core.outage: when the GPS/IMU pose counts as stale, and the refined trajectory predicted to a frame."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dels3d_ros.core.geometry import Pose, rotation_error
from dels3d_ros.core.localization.outage import CoarsePoseSource, OutagePolicy


def test_the_gnss_pose_is_stale_only_after_the_timeout_and_never_before_the_first():
    src = CoarsePoseSource(OutagePolicy(timeout_s=0.5))
    assert not src.in_outage(10.0)                  # no GPS/IMU yet: nothing to miss (start-up)
    src.on_gnss(10.0)
    assert not src.in_outage(10.4) and src.in_outage(10.6)
    src.on_gnss(9.0)                                # a late, older pose does not make it fresher
    assert src.gnss_age(10.6) == pytest.approx(0.6)
    assert not CoarsePoseSource(OutagePolicy(timeout_s=0.0), last_gnss_s=0.0).in_outage(100.0)


def test_the_prediction_continues_the_refined_motion_at_constant_velocity():
    src = CoarsePoseSource()
    assert src.predict(1.0) is None
    yaw = Rotation.from_euler("z", [[0.0], [0.1]])
    src.on_refined(1.0, Pose.from_rotation(yaw[0], [0.0, 0.0, 1.5]))
    assert np.allclose(src.predict(1.5).t, [0.0, 0.0, 1.5])          # one pose: stand still
    src.on_refined(1.2, Pose.from_rotation(yaw[1], [2.0, 0.0, 1.5]))
    p = src.predict(1.5)                                              # 1.5 steps on: 10 m/s, 0.5 rad/s
    assert np.allclose(p.t, [5.0, 0.0, 1.5])
    assert rotation_error(p, Pose.from_rotation(Rotation.from_euler("z", 0.25), [5, 0, 1.5])) < 1e-9
    src.on_refined(0.5, Pose.identity())                              # time went back: a new drive
    assert np.allclose(src.predict(0.7).t, 0.0)


def test_the_outage_drift_adds_rate_times_age_squared_and_its_fit_brings_the_mean_nees_to_three():
    from dels3d_ros.core.localization.outage import OutageDrift, fit_drift_rate

    inflated = OutageDrift(0.3, 0.01).inflate(np.eye(6) * 0.01, 2.0)
    assert np.allclose(inflated, np.diag([0.01 + 0.36] * 3 + [0.01 + 0.0004] * 3))
    rng = np.random.default_rng(0)
    ages = rng.uniform(0.6, 10.0, 2000)
    cov = np.tile(np.eye(3) * 0.01, (len(ages), 1, 1))
    errors = rng.standard_normal((len(ages), 3)) * np.sqrt(0.01 + (0.3 * ages) ** 2)[:, None]
    assert abs(fit_drift_rate(errors, cov, ages) - 0.3) < 0.02
    assert fit_drift_rate(errors * 0.01, cov, ages) == 0.0          # the covariance already covers them
