"""The graph's pose path as one loop without DDS: per camera frame the coarse pose (the renderer's choice,
coarse_pose: the GPS/IMU pose the gate believes, or the prediction), the road prior, the label map, the
pose CNN's passes and their covariance, the GRU and the outage tracker, the same core calls the renderer,
pose_cnn and pose_gru make, in frame order with every refined pose in time for the next frame (the graph's best
case: no waits)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from ..camera import PinholeCamera
from ..geometry import Pose
from ..map.road_prior import RoadGrid, rectify_pose
from .coarse_pose import CoarsePolicy, CoarsePoseClock
from .inference import PoseCorrector, PoseSmoother, ResidualCovariance
from .outage import OutageTracker


@dataclass
class GraphPosePath:
    corrector: PoseCorrector
    smoother: PoseSmoother
    renderer: object                     # core.render's LabelRenderer or ReferenceRenderer
    camera: PinholeCamera                # at the pose CNN's input size
    grid: RoadGrid | None = None
    iterations: int = 2                  # pose_cnn's passes
    policy: CoarsePolicy = CoarsePolicy()
    tracker: OutageTracker = field(default_factory=OutageTracker)
    lod_pixels: float = 8.0

    def __post_init__(self) -> None:
        self.clock = CoarsePoseClock(self.policy)
        self.cnn_covariance = ResidualCovariance.for_passes(self.iterations)

    def _render(self, pose: Pose) -> np.ndarray:
        return self.renderer.render(pose, self.camera, lod_pixels=self.lod_pixels).labels

    def step(self, stamp_s: float, image: np.ndarray, gnss: tuple[Pose, np.ndarray | None] | None,
             twist: tuple[np.ndarray, np.ndarray] | None) -> tuple[Pose, np.ndarray] | None:
        """The refined pose and covariance for one frame (image at the CNN's size; gnss: the camera's GPS/IMU
        pose at the frame and its covariance, None in an outage); None when there is nothing to predict from."""
        stamp = round(stamp_s * 1e9)
        if twist is not None:
            self.clock.add_odometry(stamp_s, *twist)
            self.tracker.odometry.add(stamp_s, *twist)
        if gnss is not None:
            self.clock.add_gnss(stamp, *gnss)
        self.clock.add_frame(stamp, 0.0)
        # no waits: the frame's GPS/IMU pose, if any, came with it (the mounting is the camera's own)
        (verdict,) = self.clock.ready(float("inf"), lambda pose: pose)
        if verdict.pose is None:
            return None
        coarse = rectify_pose(verdict.pose, self.grid)[0]
        cnn = self.corrector.refine(image, self._render(coarse), coarse, self._render, self.iterations)
        cnn_cov, _ = self.cnn_covariance.update(stamp_s, cnn)
        smoothed_pose, smoothed_cov, _ = self.smoother.update(stamp_s, cnn, self.tracker.odometry)
        source = self.clock.source
        age = source.gnss_age(stamp_s) if source.in_outage(stamp_s) else None
        pose, cov = self.tracker.step(stamp_s, (smoothed_pose, smoothed_cov), (cnn, cnn_cov), age)
        self.clock.on_refined(stamp_s, pose, cov)
        return pose, cov
