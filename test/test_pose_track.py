"""A pose stream on its own clock read at the camera's stamps: interpolation, extrapolation, gaps and the
stream's own faults (duplicates, stamps going back, a looped replay)."""

import numpy as np
import pytest

from dels3d_ros.core.geometry import Pose, rotation_error, translation_error
from dels3d_ros.core.localization.pose_track import NS, PoseTrack, TrackLimits, resample

SIGMA = np.diag([1.0, 1.0, 1.0, 0.01, 0.01, 0.01])


def turning(t_s: float) -> Pose:
    """A car turning at 0.2 rad/s while driving 10 m/s: rotation is extrapolated exactly, translation along
    the chord (millimetres over 50 ms)."""
    yaw = 0.2 * t_s
    return Pose.from_euler(0.0, 0.0, yaw, [50.0 * np.sin(yaw), 50.0 * (1 - np.cos(yaw)), 1.5])


def track_of(stamps_s, limits=None) -> PoseTrack:
    track = PoseTrack(limits or TrackLimits())
    for t in stamps_s:
        assert track.add(round(t * NS), turning(t), SIGMA) is None
    return track


def test_a_stamp_between_two_poses_is_interpolated_in_se3_and_an_exact_one_is_the_pose():
    track = track_of([0.0, 0.02, 0.04, 0.06])
    exact = track.at(round(0.04 * NS))
    assert exact.span_s == 0.0 and translation_error(exact.pose, turning(0.04)) == 0.0
    got = track.at(round(0.033 * NS))
    assert got.extrapolated_s == 0.0 and got.span_s == pytest.approx(0.02)
    assert translation_error(got.pose, turning(0.033)) < 1e-3 and rotation_error(got.pose, turning(0.033)) < 1e-9
    np.testing.assert_allclose(got.covariance, SIGMA)


def test_past_the_last_pose_it_extrapolates_at_constant_velocity_only_as_far_as_allowed():
    track = track_of([0.0, 0.02, 0.04], TrackLimits(max_extrapolation_s=0.1))
    assert track.at(round(0.09 * NS), extrapolate=False) is None       # the next pose may still come
    got = track.at(round(0.09 * NS))
    assert got.extrapolated_s == pytest.approx(0.05)
    assert translation_error(got.pose, turning(0.09)) < 0.01 and rotation_error(got.pose, turning(0.09)) < 1e-9
    k = 0.05 / 0.02
    np.testing.assert_allclose(got.covariance, SIGMA * (1 + 2 * k * k))     # grown with the extrapolation
    assert track.at(round(0.15 * NS)) is None
    assert track.at(round(-0.05 * NS)).extrapolated_s == pytest.approx(0.05)   # before the first pose too


def test_no_pose_is_made_across_a_gap_longer_than_the_limit():
    track = track_of([0.0, 0.1])
    assert track.add(round(1.0 * NS), turning(1.0), SIGMA) == "gap"
    assert track.at(round(0.5 * NS)) is None
    assert track.at(round(0.05 * NS)) is not None


def test_duplicates_and_stamps_going_back_are_refused_but_a_looped_replay_starts_again():
    track = track_of([10.0, 10.02, 10.04])
    assert track.add(round(10.04 * NS), turning(10.04), SIGMA) == "duplicate"
    assert track.add(round(10.0 * NS), turning(10.0), SIGMA) == "out of order"
    assert list(track.stamps) == [round(t * NS) for t in (10.0, 10.02, 10.04)]
    assert track.add(round(1.0 * NS), turning(1.0), SIGMA) == "restart"        # back by more than the horizon
    assert list(track.stamps) == [NS]


def test_only_the_horizon_is_kept():
    track = track_of(np.arange(0.0, 20.0, 0.02), TrackLimits(horizon_s=2.0))
    assert (track.stamps[-1] - track.stamps[0]) / NS <= 2.0 and len(track.stamps) <= 101


def test_a_drive_resampled_to_another_clock_and_back_keeps_its_poses():
    camera = [round(t * NS) for t in np.arange(0.0, 5.0, 0.1)]
    gnss = [round((t + 0.013) * NS) for t in np.arange(-0.02, 5.02, 0.02)]      # 50 Hz, 13 ms off
    poses = [turning(s / NS) for s in camera]
    on_gnss = resample(camera, poses, gnss)
    assert sum(p is None for p in on_gnss) <= 1              # only past the allowed extrapolation, if at all
    kept = [(s, p) for s, p in zip(gnss, on_gnss, strict=True) if p is not None]
    back = resample([s for s, _ in kept], [p for _, p in kept], camera)
    assert max(translation_error(a, b) for a, b in zip(back, poses, strict=True)) < 0.01
