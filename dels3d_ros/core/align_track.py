"""The alignment frame after frame, as the pose_cnn node runs it and `eval pose` measures it: a cheap solve from
the last aligned pose carried to this frame (a tracker), and the whole search from the pose CNN's pose where
there is no track, the track disagrees with the CNN, or the cheap solve is refused."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .alignment import (
    Aligner,
    AlignmentConfig,
    AlignmentResult,
    RenderFn,
    covariance_to_camera,
    covariance_to_map,
    deviation,
    nearest_downsample_offset,
)
from .camera import PinholeCamera
from .geometry import Pose

# The tracker's solve: one render at half the segmenter's size, then one at its size, no search (DESIGN 6b:
# from starts 0.3 m off, these two renders reach 0.13 m / 0.3 deg; the search is for (re)initialisation).
TRACK_CONFIG = AlignmentConfig(levels=((152, 128), (304, 256)), renders_per_level=(1, 1), lod_pixels=(4.0, 2.0))
SEARCH_CONFIG = AlignmentConfig(search_m=6.0)


def configs_for(size: tuple[int, int], camera: PinholeCamera, track: AlignmentConfig = TRACK_CONFIG,
                search: AlignmentConfig = SEARCH_CONFIG) -> tuple[AlignmentConfig, AlignmentConfig]:
    """The tracker's and the search's configurations for a segmenter's labels at size (width, height) of the
    camera: the finest level at its size, each coarser one half the one after, and its labels' offset."""
    offset = nearest_downsample_offset(camera.width, size[0])

    def fit(c: AlignmentConfig) -> AlignmentConfig:
        n = len(c.levels)
        levels = tuple((size[0] >> (n - 1 - i), size[1] >> (n - 1 - i)) for i in range(n))
        return replace(c, levels=levels, label_offset_px=(offset, offset))
    return fit(track), fit(search)


@dataclass(frozen=True)
class TrackPolicy:
    """When the track is trusted, and how unsure its prediction is."""

    max_gap_s: float = 1.0            # a longer gap between frames ends the track
    motion_sigma_m: float = 0.3       # the prediction's prior sigma (per axis) over one frame
    motion_sigma_deg: float = 0.5
    agree_sigma: float = 5.0          # the prediction must lie within this many CNN sigmas of the CNN's pose


@dataclass
class TrackedAlignment:
    result: AlignmentResult
    mode: str                         # "track", "search" (no track, or the track was refused) or "fallback"


class AlignmentTrack:
    """update(stamp, segmentation, CNN pose, CNN covariance, motion) -> the pose to publish, per frame."""

    def __init__(self, render: RenderFn, camera: PinholeCamera, track: AlignmentConfig = TRACK_CONFIG,
                 search: AlignmentConfig = SEARCH_CONFIG, policy: TrackPolicy = TrackPolicy()) -> None:
        self.tracker, self.searcher = Aligner(render, camera, track), Aligner(render, camera, search)
        self.policy = policy
        self.reset()

    def reset(self) -> None:
        self.history: list[tuple[float, Pose]] = []     # the last two aligned poses

    def predict(self, stamp_s: float, motion: Pose | None) -> Pose | None:
        """The last aligned pose carried to stamp_s: by motion (the camera's since the last frame) if given,
        else at the velocity of the last two; None without a recent track."""
        if not self.history or not 0 < stamp_s - self.history[-1][0] <= self.policy.max_gap_s:
            return None
        t1, p1 = self.history[-1]
        if motion is not None:
            return p1 @ motion
        if len(self.history) < 2:
            return None
        t0, p0 = self.history[-2]
        return p0.interpolate(p1, (stamp_s - t0) / max(t1 - t0, 1e-6))

    def update(self, stamp_s: float, labels: np.ndarray, cnn_pose: Pose, cnn_cov: np.ndarray,
               motion: Pose | None = None) -> TrackedAlignment:
        """The aligned pose and covariance (or the CNN's, when neither solve is accepted)."""
        predicted = self.predict(stamp_s, motion)
        if predicted is not None and self._agrees(predicted, cnn_pose, cnn_cov):
            res = self.tracker.align(labels, predicted, self._prediction_covariance(predicted))
            if res.converged:
                return self._keep(stamp_s, TrackedAlignment(res, "track"))
        res = self.searcher.align(labels, cnn_pose, cnn_cov)
        if not res.converged:
            self.reset()
        return self._keep(stamp_s, TrackedAlignment(res, "search" if res.converged else "fallback"))

    def _keep(self, stamp_s: float, out: TrackedAlignment) -> TrackedAlignment:
        if out.result.converged:
            self.history = (self.history + [(stamp_s, out.result.pose)])[-2:]
        return out

    def _agrees(self, predicted: Pose, cnn_pose: Pose, cnn_cov: np.ndarray) -> bool:
        d = deviation(cnn_pose.as_matrix(), predicted.as_matrix())
        info = np.linalg.inv(covariance_to_camera(cnn_pose, cnn_cov))
        return float(np.sqrt(d @ info @ d)) <= self.policy.agree_sigma

    def _prediction_covariance(self, predicted: Pose) -> np.ndarray:
        p = self.policy
        return covariance_to_map(predicted, np.diag([p.motion_sigma_m ** 2] * 3
                                                    + [np.deg2rad(p.motion_sigma_deg) ** 2] * 3))
