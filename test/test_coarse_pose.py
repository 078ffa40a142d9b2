"""Each camera frame's coarse pose (localization/coarse_pose), the renderer's choice and the offline path's: the GPS/IMU
on its own clock read at the frame, the gate, the prediction, in stamp order, on a caller's clock."""

import numpy as np

from dels3d_ros.core.geometry import Pose
from dels3d_ros.core.localization.coarse_pose import CoarsePolicy, CoarsePoseClock
from dels3d_ros.core.localization.gnss_gate import GnssGatePolicy
from dels3d_ros.core.localization.outage import OutagePolicy
from dels3d_ros.core.localization.pose_track import TrackLimits

MS = 1_000_000
GNSS_COV = np.diag([6.25] * 3 + [np.radians(5.0) ** 2] * 3)
TRACK_COV = np.diag([0.25] * 3 + [np.radians(1.0) ** 2] * 3)


def at(x: float) -> Pose:
    return Pose.from_euler(0.0, 0.0, 0.0, np.array([x, 0.0, 0.0]))


def camera(pose: Pose) -> Pose:
    return pose


def test_a_frame_waits_for_a_gps_pose_after_it_then_gets_it_interpolated_and_holds_back_later_frames():
    clock = CoarsePoseClock(CoarsePolicy(wait_s=0.4))
    clock.add_gnss(0, at(0.0), GNSS_COV)
    clock.add_frame(50 * MS, now=10.0)
    clock.add_frame(150 * MS, now=10.1)
    assert clock.ready(10.2, camera) == [] and set(clock.waiting) == {50 * MS, 150 * MS}
    clock.add_gnss(100 * MS, at(1.0), GNSS_COV)                       # after the first frame only
    (first,) = clock.ready(10.2, camera)
    assert first.stamp_ns == 50 * MS and first.source == "interpolated" and first.gate == "accept"
    assert np.allclose(first.pose.t, [0.5, 0.0, 0.0]) and first.read.span_s == 0.1
    (second,) = clock.ready(10.6, camera)                             # waited: extrapolated 50 ms
    assert second.source == "extrapolated" and np.allclose(second.pose.t, [1.5, 0.0, 0.0])
    note, late = clock.add_gnss(140 * MS, at(1.4), GNSS_COV)         # its frame went on without it
    assert note is None and late and not clock.waiting


def test_without_a_gps_pose_the_refined_pose_is_predicted_and_an_outage_says_its_age():
    clock = CoarsePoseClock(CoarsePolicy(TrackLimits(max_extrapolation_s=0.1), OutagePolicy(timeout_s=0.5)))
    clock.add_frame(0, now=0.0)
    (none,) = clock.ready(1.0, camera)
    assert none.source == "without_prediction" and none.pose is None and none.outage_age_s is None
    clock.add_gnss(0, at(0.0), GNSS_COV)
    clock.on_refined(0.0, at(0.0), TRACK_COV)
    clock.on_refined(0.1, at(1.0), TRACK_COV)
    clock.add_frame(1000 * MS, now=2.0)                               # 1 s after the last GPS/IMU pose
    (predicted,) = clock.ready(3.0, camera)
    assert predicted.source == "predicted" and predicted.read is None and predicted.outage_age_s == 1.0
    assert np.allclose(predicted.pose.t, [10.0, 0.0, 0.0])            # on at constant velocity, 10 m/s
    off = CoarsePoseClock(CoarsePolicy(outage=OutagePolicy(timeout_s=0.0)))
    off.add_frame(0, now=0.0)
    assert off.ready(1.0, camera)[0].source == "without_pose"


def test_a_gps_jump_is_refused_for_the_prediction_until_it_lasts_then_the_track_relocalizes_on_it():
    clock = CoarsePoseClock(CoarsePolicy(gate=GnssGatePolicy(lost_after_s=1.0)))
    verdicts = []
    for k in range(30):
        t_ns = k * 100 * MS
        jump = 30.0 if k >= 10 else 0.0
        clock.add_gnss(t_ns, at(k + jump), GNSS_COV)
        clock.add_frame(t_ns, now=0.0)
        (v,) = clock.ready(0.0, camera)
        verdicts.append(v)
        clock.on_refined(t_ns * 1e-9, at(k) if v.source == "predicted" else v.pose, TRACK_COV)
    sources = [v.source for v in verdicts]
    assert set(sources[:10]) == {"interpolated"} and sources[10] == "predicted" and verdicts[10].gate == "refuse"
    assert np.allclose(verdicts[10].read.pose.t, [40.0, 0.0, 0.0]) and abs(verdicts[10].pose.t[0] - 10.0) < 0.5
    relocalized = next(k for k, v in enumerate(verdicts) if v.gate == "relocalize")
    assert 19 <= relocalized <= 21 and verdicts[relocalized].source == "interpolated"
    assert np.allclose(verdicts[relocalized].pose.t, [relocalized + 30.0, 0.0, 0.0])


def test_the_mounting_moves_the_gps_pose_to_the_camera_and_a_duplicate_is_refused():
    clock = CoarsePoseClock()
    clock.add_gnss(0, at(0.0), None)
    assert clock.add_gnss(0, at(0.0), None) == ("duplicate", False)
    clock.add_frame(0, now=0.0)
    (v,) = clock.ready(0.0, lambda base: base @ Pose.from_euler(0.0, 0.0, 0.0, np.array([1.6, 0.0, 1.4])))
    assert np.allclose(v.pose.t, [1.6, 0.0, 1.4]) and np.allclose(v.read.pose.t, 0.0)
