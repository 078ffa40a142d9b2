import numpy as np
import pytest

from dels3d_ros.core.geometry import Pose
from dels3d_ros.core.metrics import confusion, mean_and_sd, pose_errors, segmentation_scores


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
