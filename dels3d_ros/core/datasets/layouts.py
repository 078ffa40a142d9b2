"""A dels3d dataset written back in a real dataset's published layout, so that the importers are tested (and
benchmarked, at scale) on what the release's own files look like.

KITTI-360 (importers.py lists the files): rectified camera 0 calibration, cam0_to_world.txt, timestamps.txt,
PNG images, class-id PNGs and semantic PLY windows (the release's vertex record), with our classes written as
the KITTI-360 ids that map to them (classes KITTI-360 lacks become its 0, unlabeled).
"""

from __future__ import annotations

import datetime as dt
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np
import plyfile

from ..labels import DEFAULT_TABLE, KITTI360_TO_NAME
from ..semantic_map import map_origin, map_tile_points
from .format import Dataset

# the KITTI-360 semantic PLY record (kitti360scripts' '=fffBBBiiBf')
KITTI360_PLY = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                         ("semantic", "<i4"), ("instanceId", "<i4"), ("isVisible", "u1"), ("confidence", "<f4")])


def kitti360_ids() -> np.ndarray:
    """(256,) int32: our class id -> the smallest KITTI-360 id that imports as it (0 where none does)."""
    lut = np.zeros(256, np.int32)
    for kid, name in sorted(KITTI360_TO_NAME.items(), reverse=True):
        lut[DEFAULT_TABLE.by_name(name).id] = kid
    return lut


def kitti360_sequence(seq: int) -> str:
    return f"2013_05_28_drive_{seq:04d}_sync"


def write_kitti360_window(path: Path, xyz: np.ndarray, semantic: np.ndarray) -> None:
    """One semantic PLY window: float32 coordinates (the release's are a local metric frame) and ids."""
    v = np.zeros(len(xyz), KITTI360_PLY)
    v["x"], v["y"], v["z"] = np.asarray(xyz).T
    v["semantic"], v["isVisible"], v["confidence"] = semantic, 1, 1.0
    path.parent.mkdir(parents=True, exist_ok=True)
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")], byte_order="<").write(str(path))


def write_kitti360_windows(root: Path, seq: int, windows: Iterable[tuple[np.ndarray, np.ndarray]]) -> int:
    """The sequence's static windows, named by their index range as the release's; the number written."""
    static = Path(root) / "data_3d_semantics/train" / kitti360_sequence(seq) / "static"
    n = 0
    for n, (xyz, semantic) in enumerate(windows, 1):
        write_kitti360_window(static / f"{10 * (n - 1):010d}_{10 * n:010d}.ply", xyz, semantic)
    return n


def map_windows(map_path: Path, window_m: float, overlap_m: float) -> Iterable[tuple[np.ndarray, np.ndarray]]:
    """A map's points (our ids) in windows window_m long along x, each reaching overlap_m into the next (the
    release's windows overlap), as KITTI-360 ids; one pass over the tiles per window, to keep memory flat."""
    origin = map_origin(map_path)
    lo, hi = np.inf, -np.inf
    for _, xyz, _ in map_tile_points(map_path):
        lo, hi = min(lo, float(xyz[:, 0].min())), max(hi, float(xyz[:, 0].max()))
    ids = kitti360_ids()
    for x0 in np.arange(lo, hi + 1e-9, window_m):
        parts = [(xyz[m], labels[m]) for _, xyz, labels in map_tile_points(map_path)
                 for m in [(xyz[:, 0] >= x0) & (xyz[:, 0] < x0 + window_m + overlap_m)] if m.any()]
        if parts:
            xyz = np.concatenate([p[0] for p in parts]).astype(np.float64) + origin
            yield xyz.astype(np.float32), ids[np.concatenate([p[1] for p in parts])]


def write_kitti360_layout(ds: Dataset, round_name: str, root: Path, seq: int, window_m: float = 60.0,
                          overlap_m: float = 2.0) -> None:
    """One round of a dataset and its map as KITTI-360 sequence `seq` (camera image_00) under `root`."""
    root, name, r, cam = Path(root), kitti360_sequence(seq), ds.rounds[round_name], ds.camera
    (root / "calibration").mkdir(parents=True, exist_ok=True)
    p_rect = f"{cam.fx!r} 0 {cam.cx!r} 0 0 {cam.fy!r} {cam.cy!r} 0 0 0 1 0"      # repr: the floats round-trip
    (root / "calibration/perspective.txt").write_text(
        f"image_00: kitti360_rect\nS_rect_00: {cam.width} {cam.height}\nP_rect_00: {p_rect}\n"
        "R_rect_00: 1 0 0 0 1 0 0 0 1\n")
    origin = map_origin(ds.map_path)
    poses = root / "data_poses" / name
    poses.mkdir(parents=True, exist_ok=True)
    lines = []
    for f, p in zip(r.frames, r.poses, strict=True):
        m = p.as_matrix()
        m[:3, 3] += origin
        lines.append(f"{f} " + " ".join(f"{v:.9f}" for v in m.ravel()) + "\n")
    (poses / "cam0_to_world.txt").write_text("".join(lines))
    raw = root / "data_2d_raw" / name / "image_00"
    sem = root / "data_2d_semantics/train" / name / "image_00/semantic"
    for d in (raw / "data_rect", sem):
        d.mkdir(parents=True, exist_ok=True)
    stamps = dict(zip(r.frames, r.stamps_ns, strict=True))
    (raw / "timestamps.txt").write_text("".join(_kitti_time(stamps.get(f, r.stamps_ns[0])) + "\n"
                                                for f in range(max(r.frames) + 1)))
    ids = kitti360_ids()
    for f in r.frames:
        cv2.imwrite(str(raw / "data_rect" / f"{f:010d}.png"), ds.image(round_name, f)[..., ::-1])
        if ds.label_path(round_name, f).is_file():
            cv2.imwrite(str(sem / f"{f:010d}.png"), ids[ds.labels(round_name, f)].astype(np.uint8))
    write_kitti360_windows(root, seq, map_windows(ds.map_path, window_m, overlap_m))


def _kitti_time(stamp_ns: int) -> str:
    t = dt.datetime.fromtimestamp(stamp_ns // 10**9, dt.UTC)
    return f"{t:%Y-%m-%d %H:%M:%S}.{stamp_ns % 10**9:09d}"
