"""A contact sheet for a person to look at a dataset: per frame the RGB image, the ground-truth
labels, and the map's points projected at the ground-truth pose."""

from __future__ import annotations

import cv2
import numpy as np

from ..datasets.format import Dataset
from ..labels import DEFAULT_TABLE
from ..semantic_map import SemanticMap


def project_points(xyz: np.ndarray, labels: np.ndarray, dataset: Dataset, pose, max_range: float = 80.0) -> np.ndarray:
    """Colourised (H, W, 3) image of map points at a pose, nearest point on top, 2 px dots."""
    cam = dataset.camera
    near = np.linalg.norm(xyz[:, :2] - pose.t[:2], axis=1) < max_range
    uv, z = cam.project_world(xyz[near], pose)
    ok = cam.in_image(uv) & (z > 0.3)
    uv, z, lab = uv[ok], z[ok], labels[near][ok]
    order = np.argsort(-z)                                  # far first, so near points overwrite them
    u = np.rint(uv[order, 0]).astype(int)
    v = np.rint(uv[order, 1]).astype(int)
    img = np.zeros((cam.height, cam.width), np.uint8)
    for du in (0, 1):
        for dv in (0, 1):
            img[np.clip(v + dv, 0, cam.height - 1), np.clip(u + du, 0, cam.width - 1)] = lab[order]
    return DEFAULT_TABLE.colorize(img)


def contact_sheet(dataset: Dataset, count: int = 3, scale: float = 0.5) -> np.ndarray:
    """RGB image: `count` frames spread over the first test round (or the first round)."""
    names = dataset.split("test") or list(dataset.rounds)
    r = dataset.rounds[names[0]]
    xyz, labels = SemanticMap.load(dataset.map_path).points()
    rows = []
    for k in np.linspace(0, len(r.frames) - 1, count + 2)[1:-1].astype(int):
        f = r.frames[k]
        tiles = [dataset.image(r.name, f), DEFAULT_TABLE.colorize(dataset.labels(r.name, f)),
                 project_points(xyz, labels, dataset, r.poses[k])]
        tiles = [cv2.resize(t, None, fx=scale, fy=scale, interpolation=cv2.INTER_AREA) for t in tiles]
        for t, text in zip(tiles, (f"{r.name}/{f:06d} RGB", "ground-truth labels", "map at GT pose"), strict=True):
            cv2.putText(t, text, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (255, 255, 255), 1, cv2.LINE_AA)
        rows.append(np.concatenate(tiles, axis=1))
    return np.concatenate(rows, axis=0)
