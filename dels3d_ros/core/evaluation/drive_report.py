"""What a recording of the whole graph says about one drive: pose errors, label-map accuracy, segmentation
mIoU, frame rate and latencies, read back from the rosbag2 folder against the dataset's ground truth."""

from __future__ import annotations

import bisect
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..bags import BagSource, typestore_with
from ..geometry import Pose, rotation_error, translation_error
from ..localization.mounting import Mounting
from ..localization.pose_track import TrackLimits, resample
from ..stamps import stamp_ns
from .metrics import TURNING_DEG_S, confusion, nees, pose_errors, spread, yaw_rates_deg_s
from .protocol import RenderScores, segmentation_row

POSE_TOPICS = {"noisy": "/gnss_imu/pose", "truth": "/ground_truth/pose", "cnn": "/dels3d/pose/cnn",
               "refined": "/dels3d/pose/refined"}
MAP_TOPICS = {"coarse": "/dels3d/render/coarse", "refined": "/dels3d/render/refined"}
SEGMENTATION_TOPIC = "/dels3d/segmentation"
RECORDED_TOPICS = [*POSE_TOPICS.values(), *MAP_TOPICS.values(), SEGMENTATION_TOPIC]
# the GPS/IMU pose at a frame, as the renderer reads it (its own clock; any gap the drive has)
GNSS_AT_FRAME = TrackLimits(max_gap_s=float("inf"))


def pose_of(msg) -> Pose:
    """geometry_msgs Pose (of any message library) -> Pose."""
    p, o = msg.position, msg.orientation
    return Pose(np.array([o.x, o.y, o.z, o.w]), np.array([p.x, p.y, p.z]))


def mono8_of(msg) -> np.ndarray:
    """A mono8 sensor_msgs/Image (rosbags' message) as an (H, W) array, honouring its step."""
    rows = np.asarray(msg.data, np.uint8)[: msg.step * msg.height].reshape(msg.height, msg.step)
    return rows[:, : msg.width]


@dataclass
class DriveRecording:
    """The recorded topics by header stamp (ns); `received` holds each message's log time (ns)."""

    poses: dict[str, dict[int, Pose]] = field(default_factory=lambda: {k: {} for k in POSE_TOPICS})
    covariance: dict[int, np.ndarray] = field(default_factory=dict)   # of the refined pose
    maps: dict[str, dict[int, np.ndarray]] = field(default_factory=lambda: {k: {} for k in MAP_TOPICS})
    tiles_missing: dict[int, bool] = field(default_factory=dict)      # of the coarse label map
    segmentation: dict[int, np.ndarray] = field(default_factory=dict)
    received: dict[str, dict[int, int]] = field(default_factory=dict)
    mounting: Mounting = field(default_factory=Mounting)    # the drive's camera on base_link (its truth's frame)

    @classmethod
    def read(cls, path: Path, msg_dirs: list[Path] = ()) -> DriveRecording:
        rec = cls()
        ts = typestore_with(msg_dirs)
        pose_keys = {t: k for k, t in POSE_TOPICS.items()}
        map_keys = {t: k for k, t in MAP_TOPICS.items()}
        for m in BagSource(path).messages(RECORDED_TOPICS):
            msg = ts.deserialize_cdr(m.data, m.msgtype)
            stamp = stamp_ns(msg.header.stamp)
            rec.received.setdefault(m.topic, {})[stamp] = m.log_time_ns
            if m.topic in pose_keys:
                pose = msg.pose.pose if hasattr(msg.pose, "pose") else msg.pose
                rec.poses[pose_keys[m.topic]][stamp] = pose_of(pose)
                if m.topic == POSE_TOPICS["refined"]:
                    rec.covariance[stamp] = np.asarray(msg.pose.covariance, np.float64).reshape(6, 6)
            elif m.topic in map_keys:
                rec.maps[map_keys[m.topic]][stamp] = mono8_of(msg.labels)
                if m.topic == MAP_TOPICS["coarse"]:
                    rec.tiles_missing[stamp] = bool(msg.tiles_missing)
            else:
                rec.segmentation[stamp] = mono8_of(msg)
        return rec

    def poses_at(self, stamps: list[int]) -> dict[str, dict[int, Pose]]:
        """The poses by frame stamp, all base_link's: the GPS/IMU's read at each frame (it runs on its own clock),
        the pose CNN's (the camera's) moved by the mounting."""
        gnss = sorted(self.poses["noisy"])
        noisy = resample(gnss, [self.poses["noisy"][s] for s in gnss], stamps, GNSS_AT_FRAME)
        return {**self.poses, "noisy": {s: p for s, p in zip(stamps, noisy, strict=True) if p is not None},
                "cnn": {s: self.mounting.base_pose(p) for s, p in self.poses["cnn"].items()}}


def _resized_truth(truth_of, stamp: int, shape: tuple[int, int]) -> np.ndarray:
    import cv2

    return cv2.resize(truth_of(stamp), (shape[1], shape[0]), interpolation=cv2.INTER_NEAREST)


def latency_ms(sent: dict[int, int], arrived: dict[int, int]) -> dict[str, float | None]:
    """Median and 95th percentile of arrival - publication over the stamps both hold."""
    d = [(arrived[s] - sent[s]) / 1e6 for s in arrived if s in sent]
    if not d:
        return {"median_ms": None, "p95_ms": None}
    return {"median_ms": round(float(np.median(d)), 1), "p95_ms": round(float(np.percentile(d, 95)), 1)}


def refined_errors(rec: DriveRecording, stamps: list[int], truth: list[Pose]) -> tuple[np.ndarray, np.ndarray]:
    """The refined pose's translation (m) and rotation (rad) errors at `stamps`."""
    est = [rec.poses["refined"][s] for s in stamps]
    return (np.array([translation_error(e, g) for e, g in zip(est, truth, strict=True)]),
            np.array([rotation_error(e, g) for e, g in zip(est, truth, strict=True)]))


def outside_two_sigma(rec: DriveRecording, stamps: list[int], err_t: np.ndarray,
                      err_r: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per frame, whether the refined translation / rotation error (refined_errors) is beyond its 2-sigma bound
    (2 sqrt(trace) of its covariance block, the band the report draws)."""
    cov = [rec.covariance[s] for s in stamps]
    return (err_t > np.array([2 * np.sqrt(np.trace(c[:3, :3])) for c in cov]),
            err_r > np.array([2 * np.sqrt(np.trace(c[3:, 3:])) for c in cov]))


def turns_and_bounds(rec: DriveRecording, stamps: list[int], truth: list[Pose]) -> dict:
    """The refined errors on turning frames (true yaw rate over TURNING_DEG_S) apart from the straight ones
    (median, p95, max), and the frames whose error leaves its 2-sigma bound."""
    err_t, err_r = refined_errors(rec, stamps, truth)
    turning = yaw_rates_deg_s(stamps, truth) > TURNING_DEG_S
    out: dict = {"turning_frames": int(turning.sum()), "straight_frames": int((~turning).sum())}
    for name, mask in (("turning", turning), ("straight", ~turning)):
        if mask.any():
            out.update({f"refined_translation_m_{name}_{k}": round(v, 3) for k, v in spread(err_t[mask]).items()})
            out.update({f"refined_rotation_deg_{name}_{k}": round(v, 3)
                        for k, v in spread(np.rad2deg(err_r[mask])).items()})
    beyond_t, beyond_r = outside_two_sigma(rec, stamps, err_t, err_r)
    out.update(refined_outside_2sigma_translation=int(beyond_t.sum()),
               refined_outside_2sigma_rotation=int(beyond_r.sum()))
    return out


def segmentation_figures(segmentation: dict[int, np.ndarray], stamps: list[int], truth_labels_of) -> dict:
    """mIoU (percent, 2 decimals; None without a frame) and each class's IoU over the frames of `stamps`."""
    conf = np.zeros((256, 256), np.int64)
    for s in stamps:
        if s in segmentation:
            gt = _resized_truth(truth_labels_of, s, segmentation[s].shape)
            conf += confusion(segmentation[s], gt, gt > 0)
    if not conf.any():
        return {"miou": None, "per_class": {}}
    row = segmentation_row(conf)
    return {"miou": round(row["miou"], 2), "per_class": row["per_class"]}


def drive_figures(rec: DriveRecording, stamps: list[int], truth_labels_of) -> dict:
    """The demo's figures over a drive's frames (`stamps`); truth_labels_of(stamp) -> the frame's labels.
    Pose errors compare only frames that every pose topic holds, so the rows are comparable."""
    poses = rec.poses_at(stamps)
    gnss = sorted(rec.poses["noisy"])
    common = [s for s in stamps if all(s in poses[k] for k in POSE_TOPICS)]
    truth = [poses["truth"][s] for s in common]
    out: dict = {"frames": len(stamps), **{f"frames_with_{k}": sum(s in rec.poses[k] for s in stamps)
                                           for k in ("cnn", "refined")},
                 "frames_with_segmentation": sum(s in rec.segmentation for s in stamps)}
    if common:
        for key in ("noisy", "cnn", "refined"):
            errors = pose_errors([poses[key][s] for s in common], truth)
            out[f"{key}_translation_m"] = round(errors["median_translation_m"], 3)
            out[f"{key}_rotation_deg"] = round(errors["median_rotation_deg"], 3)
        refined_nees = nees([rec.poses["refined"][s] for s in common], [rec.covariance[s] for s in common], truth)
        out.update({f"refined_{k}": round(v, 2) for k, v in refined_nees.items()})
        out.update(turns_and_bounds(rec, common, truth))
    for key in MAP_TOPICS:
        scores = RenderScores()
        for s in stamps:
            if s in rec.maps[key]:
                scores.add(rec.maps[key][s], _resized_truth(truth_labels_of, s, rec.maps[key][s].shape))
        out[f"render_{key}_pixel_accuracy"] = round(scores.pixel_accuracy, 4) if scores.frames else None
    row = segmentation_figures(rec.segmentation, stamps, truth_labels_of)
    out["segmentation_miou"] = row["miou"]
    if row["per_class"]:
        out["segmentation_per_class_iou"] = row["per_class"]
    drive = set(stamps)       # the recording may hold warm-up frames too
    arrivals = {key: {s: t for s, t in rec.received.get(topic, {}).items() if s in drive}
                for key, topic in (("pose", POSE_TOPICS["refined"]), ("segmentation", SEGMENTATION_TOPIC))}
    refined_at = sorted(arrivals["pose"].values())
    span_s = (refined_at[-1] - refined_at[0]) / 1e9 if len(refined_at) > 1 else 0.0
    out["fps"] = round((len(refined_at) - 1) / span_s, 2) if span_s > 0 else None
    # from the arrival of the first GPS/IMU pose stamped at or after the frame: the one it waited for
    gnss_arrived = rec.received.get(POSE_TOPICS["noisy"], {})
    sent = {s: gnss_arrived[gnss[i]] for s in stamps if (i := bisect.bisect_left(gnss, s)) < len(gnss)}
    for key, arrived in arrivals.items():
        out.update({f"latency_{key}_{k}": v for k, v in latency_ms(sent, arrived).items()})
    return out
