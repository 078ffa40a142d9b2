"""A camera's lens as ROS's CameraInfo gives it (distortion_model and D on top of K; P the rectified camera):
the maps that rectify its raw images (OpenCV's, computed once per camera) and, for SynthTown, the maps that
distort an ideal render the way that lens would."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from .camera import PinholeCamera

# distortion_model -> how many coefficients D has (sensor_msgs/distortion_models.hpp)
MODELS = {"plumb_bob": 5, "rational_polynomial": 8, "equidistant": 4}


@dataclass(frozen=True)
class Lens:
    """distortion_model and D; no distortion when D is all zero (or empty)."""

    model: str = "plumb_bob"
    d: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if self.model not in MODELS and any(self.d):
            raise ValueError(f"distortion model {self.model!r} is not one of {sorted(MODELS)}")
        if any(self.d) and len(self.d) != MODELS[self.model]:
            raise ValueError(f"distortion model {self.model} has {MODELS[self.model]} coefficients, D has "
                             f"{len(self.d)}")
        if not np.all(np.isfinite(self.d)):
            raise ValueError(f"distortion coefficients must be finite, got {list(self.d)}")

    @property
    def distorted(self) -> bool:
        return any(self.d)

    def rectify_maps(self, raw: PinholeCamera, rectified: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
        """For each pixel of the rectified image, where it lies in the raw one (cv2.remap's maps)."""
        d, size = np.asarray(self.d, np.float64), (rectified.width, rectified.height)
        if self.model == "equidistant":
            return cv2.fisheye.initUndistortRectifyMap(raw.matrix, d, np.eye(3), rectified.matrix, size,
                                                       cv2.CV_32FC1)
        return cv2.initUndistortRectifyMap(raw.matrix, d, None, rectified.matrix, size, cv2.CV_32FC1)

    def distort_maps(self, camera: PinholeCamera) -> tuple[np.ndarray, np.ndarray]:
        """For each pixel of the raw (distorted) image, where it lies in the ideal one of the same K."""
        u, v = np.meshgrid(np.arange(camera.width, dtype=np.float64), np.arange(camera.height, dtype=np.float64))
        raw = np.stack([u.ravel(), v.ravel()], axis=1).reshape(-1, 1, 2)
        d = np.asarray(self.d, np.float64)
        if self.model == "equidistant":
            ideal = cv2.fisheye.undistortPoints(raw, camera.matrix, d, P=camera.matrix)
        else:
            ideal = cv2.undistortPoints(raw, camera.matrix, d, P=camera.matrix)
        ideal = ideal.reshape(camera.height, camera.width, 2).astype(np.float32)
        return ideal[..., 0], ideal[..., 1]


def remap(image: np.ndarray, maps: tuple[np.ndarray, np.ndarray], nearest: bool = False) -> np.ndarray:
    """image resampled through the maps; outside it, 0."""
    return cv2.remap(image, maps[0], maps[1], cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR,
                     borderMode=cv2.BORDER_CONSTANT, borderValue=0)
