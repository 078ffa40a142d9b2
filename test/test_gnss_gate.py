import numpy as np

from dels3d_ros.core.geometry import Pose
from dels3d_ros.core.localization.gnss_gate import GnssGate, GnssGatePolicy, squared_mahalanobis

GNSS_COV = np.diag([6.25] * 3 + [np.radians(5.0) ** 2] * 3)      # SynthTown's GPS/IMU noise: 2.5 m, 5 deg
TRACK_COV = np.diag([0.25] * 3 + [np.radians(1.0) ** 2] * 3)


def at(x: float, yaw_deg: float = 0.0) -> Pose:
    return Pose.from_euler(0.0, 0.0, np.radians(yaw_deg), np.array([x, 0.0, 0.0]))


def test_the_distance_is_the_difference_weighed_by_the_covariance():
    assert squared_mahalanobis(at(0), at(3), np.eye(6)) == np.float64(9.0)
    assert np.isclose(squared_mahalanobis(at(0), at(0, 10), np.eye(6) * np.radians(10) ** 2), 1.0)


def test_noise_is_believed_a_jump_refused_and_a_lasting_disagreement_relocalizes():
    gate = GnssGate(GnssGatePolicy(lost_after_s=1.0))
    stamps = np.arange(0.0, 4.0, 0.1)
    verdicts = []
    for t in stamps:
        gnss = at(t * 10 + (30.0 if t >= 1.0 else 5.0), yaw_deg=8.0)        # noise, then a 30 m jump that stays
        track = (t - 0.1, at(t * 10), TRACK_COV)
        verdicts.append(gate.check(t, gnss, GNSS_COV, track))
        if verdicts[-1] == "relocalize":
            break
    first_jump = int(np.argmax(stamps >= 1.0))
    assert set(verdicts[:first_jump]) == {"accept"}
    relocalized = verdicts.index("relocalize")
    assert set(verdicts[first_jump:relocalized]) == {"refuse"} and np.isclose(stamps[relocalized], 2.0)
    # the track made before the relocalization predicts nothing: GPS/IMU is believed until a new track comes
    assert gate.check(2.1, at(51.0), GNSS_COV, (stamps[relocalized], at(21.0), TRACK_COV)) == "accept"
    assert gate.check(2.2, at(52.0), GNSS_COV, (2.15, at(52.0), TRACK_COV)) == "accept"


def test_without_a_recent_track_or_a_covariance_every_pose_is_believed_and_so_is_all_after_an_outage():
    gate = GnssGate()                                        # lost_after_s 3: re-acquired for 3 s after a silence
    far, track = at(100.0), (lambda t: (t - 0.1, at(0.0), TRACK_COV))
    assert {gate.check(t, far, GNSS_COV, track(t)) for t in (5.0, 5.5, 6.0, 6.5, 7.0, 7.5)} == {"accept"}
    assert gate.check(8.0, far, GNSS_COV, None) == "accept"
    assert gate.check(8.5, far, GNSS_COV, (7.0, at(0.0), TRACK_COV)) == "accept"               # 1.5 s old
    assert gate.check(9.0, far, np.zeros((6, 6)), track(9.0)) == "accept"
    assert GnssGate(GnssGatePolicy(gate=0.0)).check(9.0, far, GNSS_COV, track(9.0)) == "accept"
    assert gate.check(9.5, far, GNSS_COV, track(9.5)) == "refuse"
    assert gate.check(11.0, far, GNSS_COV, track(11.0)) == "accept"       # 1.5 s without one: an outage ended


def test_time_going_back_starts_the_gate_again():
    gate = GnssGate(GnssGatePolicy(lost_after_s=0.5))
    verdicts = [gate.check(t, at(100.0), GNSS_COV, (t - 0.1, at(0.0), TRACK_COV))
                for t in (10.0, 10.3, 10.6, 10.9, 11.2)]
    assert verdicts == ["accept", "accept", "refuse", "refuse", "relocalize"] and gate.relocalized_at_s == 11.2
    # a replay looped: the old relocalization and a track from the future do not apply
    assert gate.check(1.0, at(100.0), GNSS_COV, (11.2, at(0.0), TRACK_COV)) == "accept"
    assert gate.check(1.6, at(100.0), GNSS_COV, (1.5, at(0.0), TRACK_COV)) == "refuse"
