import numpy as np
import pytest

from dels3d_ros.core.evaluation.metrics import (
    confusion,
    mean_and_sd,
    pose_errors,
    segmentation_scores,
    turn_errors,
    yaw_rates_deg_s,
)
from dels3d_ros.core.geometry import Pose


def test_segmentation_scores_from_a_known_confusion():
    truth = np.array([[1, 1, 2, 2], [3, 3, 3, 3]])
    pred = np.array([[1, 2, 2, 2], [3, 3, 1, 0]])
    s = segmentation_scores(confusion(pred, truth))
    assert s["pixel_accuracy"] == pytest.approx(5 / 8)
    # class accuracies 1/2, 2/2, 2/4; IoUs 1/3, 2/3, 2/4
    assert s["mean_class_accuracy"] == pytest.approx((0.5 + 1 + 0.5) / 3)
    assert s["mean_iou"] == pytest.approx((1 / 3 + 2 / 3 + 0.5) / 3)
    masked = segmentation_scores(confusion(pred, truth, mask=truth != 3))
    assert masked["pixel_accuracy"] == pytest.approx(3 / 4)


def test_pose_errors_are_medians_in_metres_and_degrees():
    truth = [Pose.identity()] * 3
    est = [Pose.from_euler(0, 0, np.deg2rad(d), [t, 0, 0]) for d, t in ((1, 1.0), (5, 2.0), (10, 9.0))]
    e = pose_errors(est, truth)
    assert e["median_translation_m"] == pytest.approx(2.0) and e["median_rotation_deg"] == pytest.approx(5.0)


def test_mean_and_sd_of_repeated_simulations():
    out = mean_and_sd([{"e": 1.0}, {"e": 2.0}, {"e": 3.0}])
    assert out == {"e": 2.0, "e_sd": 1.0}                 # sample S.D. (ddof 1)
    assert mean_and_sd([{"e": 5.0}]) == {"e": 5.0, "e_sd": 0.0}


def test_yaw_rate_is_read_about_the_map_z_axis_whatever_the_body_axes_and_splits_the_errors():
    from scipy.spatial.transform import Rotation

    # 10 Hz: 10 frames straight, then a 20 deg/s turn; the camera's optical axes (z forward, y down) too
    stamps = [int(k * 1e8) for k in range(20)]
    yaw = np.deg2rad([0.0] * 10 + [2.0 * k for k in range(1, 11)])
    base = [Pose.from_euler(0.0, 0.0, y, [k, 0.0, 0.0]) for k, y in enumerate(yaw)]
    optical = Rotation.from_euler("xyz", [-90, 0, -90], degrees=True)
    camera = [Pose.from_rotation(p.rotation * optical, p.t) for p in base]
    rates = yaw_rates_deg_s(stamps, base)
    np.testing.assert_allclose(rates, yaw_rates_deg_s(stamps, camera), atol=1e-6)
    np.testing.assert_allclose(rates[:9], 0.0, atol=1e-9)
    np.testing.assert_allclose(rates[11:], 20.0, atol=1e-6)
    turning = rates > 10.0
    # errors: 1 deg of yaw on the turn, 0.1 deg on the straight
    bias = np.deg2rad(np.where(turning, 1.0, 0.1))
    est = [Pose.from_rotation(Rotation.from_euler("z", b) * p.rotation, p.t) for p, b in zip(base, bias, strict=True)]
    split = turn_errors(est, base, turning)
    assert split["turning_median_rotation_deg"] == pytest.approx(1.0)
    assert split["straight_p95_rotation_deg"] == pytest.approx(0.1)
    assert split["turning_median_translation_m"] == 0.0
    assert "turning_median_rotation_deg" not in turn_errors(est, base, np.zeros(20, bool))
