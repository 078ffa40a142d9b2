"""A dataset's drive as the graph sees it when a car recorded it (CarRecording), for the offline evaluations:
the GPS/IMU's base_link poses on their own clock, read back at each frame's stamp and moved to the camera, as the
renderer does; the image through the car's lens and JPEG and rectified, as pose_cnn does; the poses reported as
base_link's, as pose_gru does. The identity view (no car) is SynthTown's own drive."""

from __future__ import annotations

from dataclasses import dataclass, field

import cv2
import numpy as np

from ..camera import PinholeCamera
from ..distortion import remap
from ..geometry import Pose
from ..localization.pose_track import TrackLimits, resample
from .bag_export import CarRecording, jpeg
from .format import RoundInfo


@dataclass
class CarView:
    car: CarRecording = field(default_factory=CarRecording)
    camera: PinholeCamera | None = None          # the dataset's (the lens's raw = rectified camera)
    limits: TrackLimits = field(default_factory=TrackLimits)        # the renderer's defaults
    _maps: tuple | None = field(default=None, init=False, repr=False)

    @property
    def identity(self) -> bool:
        return not self.car.name

    def truth(self, r: RoundInfo) -> list[Pose]:
        """The frames' ground truth as the car reports it: base_link's poses."""
        return [self.car.mounting.base_pose(p) for p in r.poses]

    def coarse(self, r: RoundInfo, noisy_base: list[Pose]) -> list[Pose]:
        """The camera pose the renderer reads at each frame from GPS/IMU poses drawn at the frames (noisy_base),
        recorded on the car's GPS/IMU clock."""
        base = noisy_base
        if self.car.gnss is not None:
            stamps, poses = zip(*self.car.gnss.record(list(r.stamps_ns), noisy_base), strict=True)
            base = resample(list(stamps), list(poses), list(r.stamps_ns), self.limits)
            if any(p is None for p in base):
                raise ValueError(f"round {r.name}: the GPS/IMU clock {self.car.gnss.name} leaves frames without "
                                 f"a pose within the renderer's limits {self.limits}")
        return [self.car.mounting.camera_pose(p) for p in base]

    def image(self, image: np.ndarray) -> np.ndarray:
        """An ideal image as pose_cnn sees it after the car: distorted by its lens, JPEG-compressed, then
        decoded and rectified."""
        lens = self.car.lens
        if lens.distorted:
            if self._maps is None:
                self._maps = (lens.distort_maps(self.camera), lens.rectify_maps(self.camera, self.camera))
            image = remap(image, self._maps[0])
        if self.car.compressed:
            image = cv2.imdecode(jpeg(image), cv2.IMREAD_COLOR)[..., ::-1]
        return remap(image, self._maps[1]) if lens.distorted else image

    def reported(self, camera: Pose, covariance: np.ndarray | None = None):
        """A camera pose (and its covariance) as base_link's, as /dels3d/pose/refined gives it."""
        base = self.car.mounting.base_pose(camera)
        if covariance is None:
            return base
        return base, self.car.mounting.base_covariance(camera, covariance)
