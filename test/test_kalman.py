import numpy as np
import pytest

from dels3d_ros.core.geometry import Pose, rotation_error, translation_error
from dels3d_ros.core.models.kalman import ConstantVelocityKalman
from dels3d_ros.core.noise import GpsImuNoise


def turning_drive(n=300, rate_hz=10.0, speed=10.0, yaw_rate=0.1):
    """A camera driving at constant speed and yaw rate (a circle of 100 m radius)."""
    t = np.arange(n) / rate_hz
    yaw = yaw_rate * t
    xy = speed / yaw_rate * np.c_[np.sin(yaw), 1 - np.cos(yaw)]
    return t, [Pose.from_euler(0.0, 0.0, float(a), [x, y, 1.5]) for a, (x, y) in zip(yaw, xy, strict=True)]


def test_the_filter_cuts_gps_imu_noise_on_a_smooth_drive():
    t, truth = turning_drive(yaw_rate=0.02)                   # a 500 m radius bend
    rng = np.random.default_rng(0)
    noisy = [GpsImuNoise().perturb(p, rng) for p in truth]
    est = ConstantVelocityKalman().filter(t, noisy)
    after = slice(30, None)                                   # once the velocities are learned

    def median(err, poses):
        return np.median([err(a, b) for a, b in zip(poses[after], truth[after], strict=True)])
    assert median(translation_error, est) < 0.6 * median(translation_error, noisy)
    assert median(rotation_error, est) < 0.6 * median(rotation_error, noisy)


def test_exact_measurements_of_a_constant_velocity_drive_are_followed_exactly():
    t, truth = turning_drive(yaw_rate=1e-9)                    # a straight line at constant velocity
    est = ConstantVelocityKalman().filter(t, truth)
    assert translation_error(est[-1], truth[-1]) < 1e-3 and rotation_error(est[-1], truth[-1]) < 1e-6


def test_stamps_must_increase_and_match_the_poses():
    t, truth = turning_drive(n=5)
    with pytest.raises(ValueError, match="stamps must increase"):
        ConstantVelocityKalman().filter([0.0, 0.1, 0.1, 0.2, 0.3], truth)
    with pytest.raises(ValueError, match="4 stamps for 5 poses"):
        ConstantVelocityKalman().filter(t[:4], truth)
