"""The alignment frame after frame, as the pose_cnn node runs it and `eval pose` measures it: a cheap solve from
the last aligned pose carried to this frame (a tracker), and the whole search from the pose CNN's pose where
there is no track, the track disagrees with the CNN, or the cheap solve is refused."""

from __future__ import annotations

from dataclasses import dataclass, replace
from typing import NamedTuple

import numpy as np

from ..camera import PinholeCamera
from ..geometry import Pose, rotation_error
from .alignment import (
    Aligner,
    AlignmentConfig,
    AlignmentResult,
    RenderFn,
    covariance_to_map,
    nearest_downsample_offset,
)

# The tracker's solve: one render at the segmenter's size with 4 px splats, one solve, no search (the search is for
# (re)initialisation). The odometry's prediction is close enough for one level: on `small` this gives the refined
# pose of a 152 + 304 schedule at 2 px (README "Pose by alignment") in 32 ms instead of 72. Its inlier share may
# fall to 0.2: the prediction's prior and the gate hold it, and fast turns (60-90 deg/s) keep fewer boundaries
# within the truncation.
TRACK_CONFIG = AlignmentConfig(levels=((304, 256),), renders_per_level=(1,), lod_pixels=(4.0,), min_inliers=0.2)
# ... and for a prediction carried far (TrackPolicy.far_m: a slow camera, frames skipped under load), coarse to
# fine at 2 px: one level at 4 px left tiny's 7 m frames 0.2 m / 0.5 deg off, 15 % refused, against 0.11 / 0.24
FAR_TRACK_CONFIG = AlignmentConfig(levels=((152, 128), (304, 256)), renders_per_level=(1, 1), lod_pixels=(4.0, 2.0),
                                   min_inliers=0.2)
SEARCH_CONFIG = AlignmentConfig(search_m=6.0)


class AlignConfigs(NamedTuple):
    track: AlignmentConfig
    far_track: AlignmentConfig
    search: AlignmentConfig


def configs_for(size: tuple[int, int], camera: PinholeCamera, configs: AlignConfigs | None = None,
                label_offset_px: float | None = None) -> AlignConfigs:
    """The tracker's, far tracker's and search's configurations (default: this module's) for a segmenter's labels
    at size (width, height) of the camera: the finest level at its size, each coarser one half the one after, and
    its labels' offset (default: a segmenter trained on labels downsampled from the camera's size with
    INTER_NEAREST, as ours are)."""
    offset = nearest_downsample_offset(camera.width, size[0]) if label_offset_px is None else label_offset_px

    def fit(c: AlignmentConfig) -> AlignmentConfig:
        n = len(c.levels)
        levels = tuple((size[0] >> (n - 1 - i), size[1] >> (n - 1 - i)) for i in range(n))
        return replace(c, levels=levels, label_offset_px=(offset, offset))
    return AlignConfigs(*map(fit, configs or AlignConfigs(TRACK_CONFIG, FAR_TRACK_CONFIG, SEARCH_CONFIG)))


@dataclass(frozen=True)
class TrackPolicy:
    """When the track is trusted, and how unsure its prediction is."""

    max_gap_s: float = 1.0            # a longer gap between frames ends the track
    # the prediction's prior sigma (per axis): this much a frame, and motion_sigma_per_m of the distance it was
    # carried (the wheel speed's scale error, and how much the view changed). Tight: at 0.3 m a frame the 4 px
    # track slid 2-3 m along straight roads in a few frames (SynthTown small, 2 m a frame); loose enough for tiny's
    # 7 m a frame, where 0.15 m held the track 1-2 m off
    motion_sigma_m: float = 0.1
    motion_sigma_per_m: float = 0.05
    far_m: float = 4.0                # a prediction carried further than this is solved with the far tracker
    motion_sigma_deg: float = 0.5
    turn_share: float = 0.5           # without odometry: the rotation sigma grows by this share of the last turn
    agree_sigma: float = 5.0          # the prediction must lie within this many CNN sigmas of the CNN's position
    # ... unless the CNN's heading is this far from the prediction's: then the CNN is the one that is off (a turn,
    # where its rotation errs by 4-17 deg while the gyro carries the track's), and the track is kept
    cnn_heading_deg: float = 3.0
    # where both solves refuse: publish the odometry-carried prediction (mode "coast") instead of the CNN's pose;
    # off by default: tried on seeds 1 and small, README "Pose by alignment"
    coast: bool = False


@dataclass
class TrackedAlignment:
    result: AlignmentResult
    mode: str      # "track", "search" (no track, or the track was refused), "coast" (TrackPolicy.coast) or "fallback"


class AlignmentTrack:
    """update(stamp, segmentation, CNN pose, CNN covariance, motion) -> the pose to publish, per frame."""

    def __init__(self, render: RenderFn, camera: PinholeCamera, track: AlignmentConfig = TRACK_CONFIG,
                 far_track: AlignmentConfig = FAR_TRACK_CONFIG, search: AlignmentConfig = SEARCH_CONFIG,
                 policy: TrackPolicy = TrackPolicy(), splat: np.ndarray | None = None) -> None:
        """splat: the renderer's world splat sizes (Aligner)."""
        self.tracker = Aligner(render, camera, track, splat=splat)
        self.far_tracker = Aligner(render, camera, far_track, splat=splat)
        self.searcher = Aligner(render, camera, search, splat=splat)
        self.policy = policy
        self.reset()

    def reset(self) -> None:
        self.history: list[tuple[float, Pose]] = []     # the last two aligned poses
        self.carried: Pose | None = None                # the last aligned pose carried by odometry to the last frame
        self.misses = 0                                 # frames since the last aligned one

    def predict(self, stamp_s: float, motion: Pose | None) -> tuple[Pose, float] | None:
        """The last aligned pose carried to stamp_s: by odometry (motion: the camera's since the last frame) if
        every frame since had it, else at the velocity of the last two aligned poses; and the rotation (deg) that
        prediction turned through (0 with odometry). None without an aligned pose within max_gap_s."""
        if not self.history or not 0 < stamp_s - self.history[-1][0] <= self.policy.max_gap_s:
            return None
        if motion is not None and self.carried is not None:
            return self.carried @ motion, 0.0
        if len(self.history) < 2:
            return None
        (t0, p0), (t1, p1) = self.history
        predicted = p0.interpolate(p1, (stamp_s - t0) / max(t1 - t0, 1e-6))
        return predicted, float(np.rad2deg(rotation_error(predicted, p1)))

    def update(self, stamp_s: float, labels: np.ndarray, cnn_pose: Pose, cnn_cov: np.ndarray,
               motion: Pose | None = None) -> TrackedAlignment:
        """The aligned pose and covariance; where neither solve is accepted, the search's start (the prediction
        if there is a track, else the CNN's pose) with the CNN's covariance, or with coasting the prediction's."""
        prediction = self.predict(stamp_s, motion)
        start = cnn_pose
        if prediction is not None and self._agrees(prediction[0], cnn_pose, cnn_cov):
            far = self._carried_m(prediction[0]) > self.policy.far_m
            res = (self.far_tracker if far else self.tracker).align(labels, prediction[0],
                                                                     self._prediction_covariance(*prediction))
            if res.converged:
                return self._keep(stamp_s, TrackedAlignment(res, "track"), prediction, motion)
            start = prediction[0]        # on a turn, say, where the CNN's heading is worse than the track's
        res = self.searcher.align(labels, start, cnn_cov)
        if not res.converged and self.policy.coast and prediction is not None and motion is not None:
            res = replace(res, pose=prediction[0], covariance=self._prediction_covariance(*prediction))
            return self._keep(stamp_s, TrackedAlignment(res, "coast"), prediction, motion)
        return self._keep(stamp_s, TrackedAlignment(res, "search" if res.converged else "fallback"), prediction,
                          motion)

    def _keep(self, stamp_s: float, out: TrackedAlignment, prediction, motion) -> TrackedAlignment:
        if out.result.converged:
            self.history = (self.history + [(stamp_s, out.result.pose)])[-2:]
            self.carried, self.misses = out.result.pose, 0
        else:            # the track goes on by odometry until max_gap_s has passed without an aligned frame
            self.carried = prediction[0] if prediction is not None and motion is not None else None
            self.misses += 1
        return out

    def _agrees(self, predicted: Pose, cnn_pose: Pose, cnn_cov: np.ndarray) -> bool:
        """Whether the track is kept against the CNN: its position lies within agree_sigma of the CNN's (a track
        that slid to a look-alike place along the road does not, and keeps its heading), or the CNN's heading is
        off the track's by over cnn_heading_deg (the CNN is what is wrong: on turns its heading is the worse)."""
        d = predicted.t - cnn_pose.t
        if float(np.sqrt(d @ np.linalg.solve(cnn_cov[:3, :3], d))) <= self.policy.agree_sigma:
            return True
        return float(np.rad2deg(rotation_error(predicted, cnn_pose))) > self.policy.cnn_heading_deg

    def _prediction_covariance(self, predicted: Pose, turn_deg: float) -> np.ndarray:
        """The prediction's prior: a frame's motion sigmas, grown with the frames carried since the last
        aligned one and the distance carried (and, without odometry, with the turn it extrapolated)."""
        p, frames = self.policy, 1 + self.misses
        variance_m2 = frames * p.motion_sigma_m ** 2 + (p.motion_sigma_per_m * self._carried_m(predicted)) ** 2
        sigma_rad = np.deg2rad(p.motion_sigma_deg + p.turn_share * turn_deg)
        return covariance_to_map(predicted, np.diag([variance_m2] * 3 + [frames * sigma_rad ** 2] * 3))

    def _carried_m(self, predicted: Pose) -> float:
        """How far the prediction was carried from the last aligned pose."""
        return float(np.linalg.norm(predicted.t - self.history[-1][1].t))
