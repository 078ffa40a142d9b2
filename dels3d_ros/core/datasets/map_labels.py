"""A frame's label from the map, for a car that records none (`dels3d import bag --labels-from-map`): the label
map rendered at the frame's recorded pose gives the static classes, and the sky is what the map leaves open above
the horizon. Movers, which the map cannot hold, stay void (0), which the segment CNN's loss ignores."""

from __future__ import annotations

import cv2
import numpy as np

from ..camera import PinholeCamera
from ..geometry import Pose
from ..labels import DEFAULT_TABLE

SKY = DEFAULT_TABLE.by_name("sky").id
# the render's gaps between splats are a few pixels wide at 608 columns; they scale with the image
GAP_PER_COLUMN = 1 / 120


def above_horizon(camera: PinholeCamera, camera_to_map: Pose) -> np.ndarray:
    """(H, W) bool: the pixels whose ray points up in the map (z up, REP-103)."""
    u = (np.arange(camera.width) + 0.5 - camera.cx) / camera.fx
    v = (np.arange(camera.height) + 0.5 - camera.cy) / camera.fy
    r = camera_to_map.as_matrix()[2, :3]           # the map's z of each camera axis
    return (r[0] * u[None, :] + r[1] * v[:, None] + r[2]) > 0


def sky_from_map(rendered: np.ndarray, camera: PinholeCamera, camera_to_map: Pose) -> np.ndarray:
    """(H, W) bool: above the horizon, where the map draws nothing even with the splats' gaps closed, and open to
    the image's top edge. A hole the map leaves low in the view (a missing facade behind a tree) is not sky."""
    gap = max(3, round(camera.width * GAP_PER_COLUMN)) | 1
    drawn = cv2.dilate((rendered > 0).astype(np.uint8), np.ones((gap, gap), np.uint8)) > 0
    open_sky = (~drawn & above_horizon(camera, camera_to_map)).astype(np.uint8)
    _, region = cv2.connectedComponents(open_sky, connectivity=4)
    return np.isin(region, np.unique(region[0][open_sky[0] > 0]))


def labels_from_map(rendered: np.ndarray, camera: PinholeCamera, camera_to_map: Pose) -> np.ndarray:
    """(H, W) uint8 class ids: the render's static classes, the sky where sky_from_map finds it, void elsewhere."""
    labels = rendered.copy()
    labels[sky_from_map(rendered, camera, camera_to_map)] = SKY
    return labels
