"""core.odometry and the dead-reckoning filter: twists that reproduce a trajectory, integration over
samples, and the Kalman filter that fuses the pose CNN's poses with the dead reckoning in an outage."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from dels3d_ros.core.geometry import Pose, rotation_error
from dels3d_ros.core.localization.odometry import Odometry, OdometryNoise, body_twist, dead_reckon
from dels3d_ros.core.localization.outage import CoarsePoseSource, DeadReckoningFilter, OutageDrift, OutageTracker


def arc(n: int = 20, dt: float = 0.2) -> tuple[list[float], list[Pose]]:
    """A car on a left curve at 8 m/s, 0.4 rad/s, with some pitch wobble."""
    stamps = [k * dt for k in range(n)]
    poses = [Pose.from_rotation(Rotation.from_euler("zy", [0.4 * s, 0.02 * np.sin(3 * s)]),
                                [20 * np.sin(0.4 * s), 20 * (1 - np.cos(0.4 * s)), 1.6]) for s in stamps]
    return stamps, poses


def test_the_twist_between_two_poses_dead_reckons_one_onto_the_other():
    a = Pose.from_rotation(Rotation.from_euler("xyz", [0.1, -0.2, 0.7]), [3.0, -1.0, 2.0])
    b = Pose.from_rotation(Rotation.from_euler("xyz", [0.15, -0.1, 1.1]), [4.0, 0.5, 2.1])
    v, w = body_twist(a, b, 0.25)
    c = dead_reckon(a, v, w, 0.25)
    assert np.allclose(c.t, b.t) and rotation_error(c, b) < 1e-9


def test_odometry_integrates_its_samples_over_any_interval_and_knows_what_it_covers():
    stamps, poses = arc()
    odo = Odometry(max_gap_s=0.5)
    for k, (v, w) in enumerate(OdometryNoise(0, 0, 0, 0).draw(poses, stamps, np.random.default_rng(0))):
        odo.add(stamps[k], v, w)
    end, distance = odo.integrate(poses[3], stamps[3], stamps[15])
    assert np.linalg.norm(end.t - poses[15].t) < 1e-6 and rotation_error(end, poses[15]) < 1e-9
    assert distance == pytest.approx(8.0 * (stamps[15] - stamps[3]), rel=1e-3)
    mid, _ = odo.integrate(poses[3], stamps[3], stamps[4] - 0.1)    # half a sample: half its motion
    assert np.linalg.norm(mid.t - poses[3].t) == pytest.approx(0.8, rel=1e-3)
    assert odo.covers(stamps[3], stamps[15]) and not odo.covers(stamps[3], stamps[-1] + 0.1)
    assert not odo.covers(stamps[5], stamps[3])                      # backwards covers nothing
    del odo.stamps[8], odo.twists[8], odo.stamps[8], odo.twists[8]   # a 0.6 s hole
    assert not odo.covers(stamps[3], stamps[15])


def test_the_prediction_dead_reckons_through_a_turn_where_constant_velocity_cuts_the_corner():
    stamps, poses = arc()
    twists = OdometryNoise(0, 0, 0, 0).draw(poses, stamps, np.random.default_rng(0))
    with_odometry, without = CoarsePoseSource(), CoarsePoseSource()
    for src in (with_odometry, without):
        src.on_refined(stamps[0], Pose.from_rotation(Rotation.from_euler("z", 0.0), poses[0].t - [1.6, 0, 0]))
        src.on_refined(stamps[1], poses[1])
    for k in range(2, 12):
        with_odometry.odometry.add(stamps[k], *twists[k])
    assert np.linalg.norm(with_odometry.predict(stamps[11]).t - poses[11].t) < 1e-6
    assert np.linalg.norm(without.predict(stamps[11]).t - poses[11].t) > 2.0


def test_the_filter_grows_its_covariance_while_dead_reckoning_and_shrinks_it_with_each_correction():
    stamps, poses = arc()
    odo = Odometry()
    for k, tw in enumerate(OdometryNoise().draw(poses, stamps, np.random.default_rng(1))):
        odo.add(stamps[k], *tw)
    f = DeadReckoningFilter()
    f.start(stamps[0], poses[0], np.eye(6) * 1e-4)
    f.predict(stamps[10], odo)
    grown = f.covariance.copy()
    assert np.trace(grown[:3, :3]) > 3e-4 and np.all(np.linalg.eigvalsh(grown) > 0)
    off = Pose.from_rotation(poses[10].rotation, poses[10].t + [0.0, 0.3, 0.0])
    assert f.update(off, np.eye(6) * 1e-2)
    assert np.trace(f.covariance) < np.trace(grown)
    assert 0.0 < f.pose.t[1] - poses[10].t[1] < 0.3 + 0.1              # pulled towards the measurement
    far = Pose.from_rotation(poses[10].rotation, poses[10].t + [0.0, 30.0, 0.0])
    before = f.pose
    assert not f.update(far, np.eye(6) * 1e-2) and f.pose is before   # the gate refuses a 30 m jump


def test_the_tracker_publishes_the_gru_until_an_outage_then_the_filter_then_the_drift_without_odometry():
    stamps, poses = arc()
    tracker = OutageTracker()
    cov = np.eye(6) * 0.01
    for k, tw in enumerate(OdometryNoise(0, 0, 0, 0).draw(poses, stamps, np.random.default_rng(0))):
        if k < 12:
            tracker.odometry.add(stamps[k], *tw)
    gru = (poses[5], cov)
    assert tracker.step(stamps[5], gru, gru, None) is gru                       # GPS/IMU fresh: the GRU's
    wrong = (Pose.from_rotation(poses[6].rotation, poses[6].t + [0.5, 0, 0]), cov)
    pose, c = tracker.step(stamps[6], wrong, wrong, 1.0)                        # outage: the filter's
    assert tracker.filter.active and np.linalg.norm(pose.t - poses[6].t) < 0.5
    pose, c = tracker.step(stamps[14], (poses[14], cov), (poses[14], cov), 3.0)   # no odometry there
    assert not tracker.filter.active and pose is poses[14] and np.allclose(c, cov)   # drift 0: unchanged


def test_a_gru_that_takes_odometry_answers_through_an_outage_and_its_covariance_grows_only_without_odometry():
    stamps, poses = arc()
    tracker = OutageTracker(OutageDrift(0.5, 0.01), gru_takes_odometry=True)
    cov = np.eye(6) * 0.01
    for k, tw in enumerate(OdometryNoise(0, 0, 0, 0).draw(poses, stamps, np.random.default_rng(0))):
        if k < 12:
            tracker.odometry.add(stamps[k], *tw)
    tracker.step(stamps[5], (poses[5], cov), (poses[5], cov), None)
    wrong = (Pose.from_rotation(poses[6].rotation, poses[6].t + [0.5, 0, 0]), cov)
    pose, c = tracker.step(stamps[6], wrong, wrong, 1.0)              # outage with odometry: the GRU's as it is
    assert pose is wrong[0] and np.allclose(c, cov) and tracker.with_odometry and not tracker.filter.active
    pose, c = tracker.step(stamps[14], (poses[14], cov), (poses[14], cov), 3.0)   # no odometry there: the drift
    assert pose is poses[14] and not tracker.with_odometry and np.isclose(c[0, 0], 0.01 + (0.5 * 3.0) ** 2)


def test_a_base_link_twist_moved_to_the_camera_is_the_camera_s_own_motion():
    from dels3d_ros.core.localization.mounting import Mounting

    # the camera 1.5 m ahead, 0.3 m left, 1.6 m up on base_link (x forward, z up), looking forward (optical axes)
    optical = Rotation.from_matrix([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    mounting = Mounting.from_list([1.5, 0.3, 1.6, *optical.as_quat()])

    def base(s):            # a car on a 20 m radius left turn at 8 m/s
        yaw = 0.4 * s
        return Pose.from_rotation(Rotation.from_euler("z", yaw), [20 * np.sin(yaw), 20 * (1 - np.cos(yaw)), 0.0])

    def camera(s):
        b = base(s)
        return Pose.from_rotation(b.rotation * mounting.rotation, b.t + b.rotation.apply(mounting.position))

    h = 1e-4

    def twist(pose):        # the body-frame twist at s = 1, by central differences
        a, b = pose(1.0 - h), pose(1.0 + h)
        linear = pose(1.0).rotation.inv().apply(b.t - a.t) / (2 * h)
        return linear, (a.rotation.inv() * b.rotation).as_rotvec() / (2 * h)
    v, w = mounting.camera_twist(*twist(base))
    v_cam, w_cam = twist(camera)
    assert np.allclose(v, v_cam, atol=1e-5) and np.allclose(w, w_cam, atol=1e-6)
    # the lever arm matters: 1.5 m ahead of the axle the camera also slides 0.6 m/s sideways in the turn
    assert np.linalg.norm(v_cam - mounting.rotation.inv().apply(twist(base)[0])) > 0.5
    with pytest.raises(ValueError, match="unit quaternion"):
        Mounting.from_list([0, 0, 0, 0, 0, 0, 0])


def test_a_camera_pose_s_covariance_moved_to_base_link_is_what_its_samples_give():
    from dels3d_ros.core.localization.mounting import Mounting

    optical = Rotation.from_matrix([[0.0, 0.0, 1.0], [-1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    mounting = Mounting.from_list([1.6, 0.0, 1.4, *optical.as_quat()])
    camera = mounting.camera_pose(Pose.from_euler(0.0, 0.0, 0.7, [10.0, -3.0, 0.5]))
    assert np.allclose(mounting.camera_pose(mounting.base_pose(camera)).t, camera.t)
    cov = np.diag([0.04, 0.09, 0.01, 1e-4, 4e-4, 9e-4])
    rng = np.random.default_rng(0)
    base = mounting.base_pose(camera)
    d = rng.multivariate_normal(np.zeros(6), cov, 20000)          # map-axis perturbations of the camera pose
    rotations = Rotation.from_rotvec(d[:, 3:]) * camera.rotation
    # base_link = camera o mounting^-1: R_b = R_c R_m^T, t_b = t_c - R_b p_m
    base_rotations = rotations * mounting.rotation.inv()
    base_t = camera.t + d[:, :3] - base_rotations.apply(mounting.position)
    errors = np.hstack([base_t - base.t, (base_rotations * base.rotation.inv()).as_rotvec()])
    np.testing.assert_allclose(np.cov(errors.T), mounting.base_covariance(camera, cov), atol=2e-3)
    assert not np.allclose(mounting.base_covariance(camera, cov), cov, atol=1e-3)     # the lever arm shows
