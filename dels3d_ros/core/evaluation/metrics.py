"""Evaluation metrics of the paper: pose errors (median translation / rotation) and segmentation
pixel accuracy, mean class accuracy and mean IoU from a confusion matrix."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from ..geometry import Pose, rotation_error, translation_error


def pose_errors(estimates: Sequence[Pose], truths: Sequence[Pose]) -> dict[str, float]:
    """Median translation error (m) and median rotation angle (deg), the paper's Table 1 metrics."""
    t = [translation_error(a, b) for a, b in zip(estimates, truths, strict=True)]
    r = [np.rad2deg(rotation_error(a, b)) for a, b in zip(estimates, truths, strict=True)]
    return {"median_translation_m": float(np.median(t)), "median_rotation_deg": float(np.median(r))}


TURNING_DEG_S = 10.0     # a frame is on a turn when the true yaw rate is over this


def yaw_rates_deg_s(stamps_ns: Sequence[int], truths: Sequence[Pose]) -> np.ndarray:
    """|yaw rate| (deg/s) at each frame from its true poses: the rotation between neighbouring frames about the
    map's z axis (whatever the body axes), the mean of the intervals either side."""
    if len(truths) < 2:
        return np.zeros(len(truths))
    dt = np.diff(np.asarray(stamps_ns, np.float64)) / 1e9
    pairs = zip(truths[:-1], truths[1:], strict=True)
    yaw = np.array([(b.rotation * a.rotation.inv()).as_rotvec()[2] for a, b in pairs])
    rate = np.abs(np.rad2deg(yaw) / np.maximum(dt, 1e-9))
    return np.concatenate([[rate[0]], (rate[:-1] + rate[1:]) / 2, [rate[-1]]])


def spread(values: np.ndarray) -> dict[str, float]:
    """Median, 95th percentile and maximum."""
    return {"median": float(np.median(values)), "p95": float(np.percentile(values, 95)), "max": float(np.max(values))}


def turn_errors(estimates: Sequence[Pose], truths: Sequence[Pose], turning: np.ndarray) -> dict[str, float]:
    """Median and p95 translation (m) and rotation (deg) errors on turning frames and on the others
    (turning_median_rotation_deg, straight_p95_translation_m, ...); a split without frames is left out."""
    t = np.array([translation_error(a, b) for a, b in zip(estimates, truths, strict=True)])
    r = np.rad2deg([rotation_error(a, b) for a, b in zip(estimates, truths, strict=True)])
    out = {}
    for name, mask in (("turning", turning), ("straight", ~turning)):
        if mask.any():
            for what, errors in (("translation_m", t[mask]), ("rotation_deg", r[mask])):
                out[f"{name}_median_{what}"] = float(np.median(errors))
                out[f"{name}_p95_{what}"] = float(np.percentile(errors, 95))
    return out


def mean_and_sd(runs: Sequence[dict[str, float]]) -> dict[str, float]:
    """Each metric of repeated simulations as its mean and standard deviation (the paper's "x +- S.D.")."""
    out = {}
    for key in runs[0]:
        values = np.array([r[key] for r in runs], dtype=np.float64)
        out[key], out[key + "_sd"] = float(values.mean()), float(values.std(ddof=1)) if len(values) > 1 else 0.0
    return out


def confusion(pred: np.ndarray, truth: np.ndarray, mask: np.ndarray | None = None,
              num_classes: int = 256) -> np.ndarray:
    """(num_classes, num_classes) counts, rows = truth, columns = prediction, over mask."""
    p, t = pred.ravel().astype(np.int64), truth.ravel().astype(np.int64)
    if mask is not None:
        keep = mask.ravel()
        p, t = p[keep], t[keep]
    return np.bincount(t * num_classes + p, minlength=num_classes * num_classes).reshape(num_classes, num_classes)


def segmentation_scores(conf: np.ndarray) -> dict[str, float]:
    """Pixel accuracy, mean class accuracy and mean IoU over the classes present in the truth."""
    tp = np.diag(conf).astype(np.float64)
    truth = conf.sum(axis=1).astype(np.float64)
    pred = conf.sum(axis=0).astype(np.float64)
    present = truth > 0
    with np.errstate(invalid="ignore", divide="ignore"):
        acc = tp / truth
        iou = tp / (truth + pred - tp)
    return {"pixel_accuracy": float(tp.sum() / max(truth.sum(), 1)),
            "mean_class_accuracy": float(np.mean(acc[present])) if present.any() else 0.0,
            "mean_iou": float(np.mean(iou[present])) if present.any() else 0.0}


def nees(estimates: Sequence[Pose], covariances: Sequence[np.ndarray], truths: Sequence[Pose]) -> dict[str, float]:
    """Mean normalised estimation error squared of translation and of rotation (3 is ideal for 3 degrees of
    freedom): e^T Sigma^-1 e with e in the map axes of the 6 x 6 ROS covariance's blocks."""
    t, r = [], []
    for est, cov, gt in zip(estimates, covariances, truths, strict=True):
        e_t = est.t - gt.t
        e_r = (gt.rotation * est.rotation.inv()).as_rotvec()
        t.append(e_t @ np.linalg.solve(cov[:3, :3], e_t))
        r.append(e_r @ np.linalg.solve(cov[3:, 3:], e_r))
    return {"nees_translation": float(np.mean(t)), "nees_rotation": float(np.mean(r))}
