"""A contact sheet for a person to look at a dataset: per frame the RGB image, the ground-truth
labels, and the map's points projected at the ground-truth pose."""

from __future__ import annotations

import cv2
import numpy as np

from ..camera import PinholeCamera
from ..datasets.format import Dataset
from ..geometry import Pose
from ..labels import DEFAULT_TABLE
from ..map.semantic_map import SemanticMap


def project_labels(xyz: np.ndarray, labels: np.ndarray, cam: PinholeCamera, pose: Pose,
                   max_range: float = 80.0) -> np.ndarray:
    """(H, W) uint8: the label of the nearest map point on each pixel, 0 where none."""
    near = np.linalg.norm(xyz[:, :2] - pose.t[:2], axis=1) < max_range
    uv, z = cam.project_world(xyz[near], pose)
    ok = cam.in_image(uv) & (z > 0.3)
    pix = np.rint(uv[ok, 1]).astype(np.int64) * cam.width + np.rint(uv[ok, 0]).astype(np.int64)
    order = np.argsort(z[ok], kind="stable")
    first = np.unique(pix[order], return_index=True)[1]      # nearest point per pixel
    img = np.zeros(cam.height * cam.width, np.uint8)
    img[pix[order][first]] = labels[near][ok][order][first]
    return img.reshape(cam.height, cam.width)


def contact_sheet(dataset: Dataset, count: int = 3, scale: float = 0.5) -> np.ndarray:
    """RGB image: `count` frames spread over the first test round (or the first round)."""
    names = dataset.split("test") or list(dataset.rounds)
    r = dataset.rounds[names[0]]
    xyz, labels = SemanticMap.load(dataset.map_path).points()
    rows = []
    for k in np.linspace(0, len(r.frames) - 1, count + 2)[1:-1].astype(int):
        f = r.frames[k]
        tiles = [dataset.image(r.name, f), DEFAULT_TABLE.colorize(dataset.labels(r.name, f)),
                 DEFAULT_TABLE.colorize(cv2.dilate(project_labels(xyz, labels, dataset.camera, r.poses[k]),
                                                   np.ones((2, 2), np.uint8)))]
        tiles = [cv2.resize(t, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) for t in tiles]
        for t, text in zip(tiles, (f"{r.name}/{f:06d} RGB", "ground-truth labels", "map at GT pose"), strict=True):
            cv2.putText(t, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(np.concatenate(tiles, axis=1))
    return np.concatenate(rows, axis=0)
