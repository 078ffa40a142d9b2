"""Pinhole camera in the optical frame (z forward, x right, y down), pixel centres at integers."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np

from .geometry import Pose

MAX_SIZE = 16384                    # pixels per side
FOV_RANGE_DEG = (1.0, 170.0)        # what a pinhole camera's intrinsics may imply, per axis
# the label maps the renderer draws, width x height: the coarse one is the pose CNN's input (304 x 256 misses its
# 20 ms budget on 2 cores), the refined one the segment CNN's prior at its input size, half SynthTown's camera
COARSE_LABEL_MAP_SIZE = (152, 128)
REFINED_LABEL_MAP_SIZE = (304, 256)


@dataclass(frozen=True)
class PinholeCamera:
    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def __post_init__(self) -> None:
        vals = np.array([self.fx, self.fy, self.cx, self.cy], dtype=np.float64)
        if not np.all(np.isfinite(vals)) or self.fx <= 0 or self.fy <= 0:
            raise ValueError(f"camera: focal lengths must be finite and > 0, got fx={self.fx} fy={self.fy}")
        if not (0 < self.width <= MAX_SIZE and 0 < self.height <= MAX_SIZE):
            raise ValueError(f"camera: size must be 1..{MAX_SIZE} pixels per side, got {self.width}x{self.height}")
        lo, hi = FOV_RANGE_DEG
        fov = np.rad2deg(2 * np.arctan2([self.width / 2, self.height / 2], [self.fx, self.fy]))
        if not (np.all(fov >= lo) and np.all(fov <= hi)):
            raise ValueError(f"camera: fx={self.fx:g} fy={self.fy:g} imply a field of view of {fov[0]:.3g} x "
                             f"{fov[1]:.3g} deg at {self.width}x{self.height}; a pinhole camera has {lo:g}-{hi:g}")
        w, h = self.width, self.height
        if not (-0.5 * w <= self.cx <= 1.5 * w and -0.5 * h <= self.cy <= 1.5 * h):
            raise ValueError(f"camera: principal point ({self.cx:g}, {self.cy:g}) lies far outside the "
                             f"{self.width}x{self.height} image")

    @classmethod
    def from_matrix(cls, k, width: int, height: int) -> PinholeCamera:
        k = np.asarray(k, dtype=np.float64).reshape(3, 3)
        return cls(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]), int(width), int(height))

    @property
    def matrix(self) -> np.ndarray:
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    def scaled(self, width: int, height: int) -> PinholeCamera:
        """The same field of view at another resolution (pixel-centre convention)."""
        sx, sy = width / self.width, height / self.height
        return replace(self, fx=self.fx * sx, fy=self.fy * sy, cx=(self.cx + 0.5) * sx - 0.5,
                       cy=(self.cy + 0.5) * sy - 0.5, width=int(width), height=int(height))

    def project(self, points_cam: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) optical-frame points -> (N, 2) pixel coordinates and (N,) depth z.

        Points with z <= 0 get NaN pixel coordinates."""
        p = np.asarray(points_cam, dtype=np.float64)
        z = p[:, 2]
        with np.errstate(divide="ignore", invalid="ignore"):
            inv_z = np.where(z > 0, 1.0 / z, np.nan)
        uv = np.stack([self.fx * p[:, 0] * inv_z + self.cx, self.fy * p[:, 1] * inv_z + self.cy], axis=1)
        return uv, z

    def project_world(self, points_map: np.ndarray, camera_to_map: Pose) -> tuple[np.ndarray, np.ndarray]:
        """Project map-frame points seen from a camera-to-map pose."""
        return self.project(camera_to_map.inverse().transform(points_map))

    def in_image(self, uv: np.ndarray) -> np.ndarray:
        """True for pixel coordinates that fall on the image (NaN is outside)."""
        u, v = uv[:, 0], uv[:, 1]
        with np.errstate(invalid="ignore"):
            return (u >= -0.5) & (u < self.width - 0.5) & (v >= -0.5) & (v < self.height - 0.5)
