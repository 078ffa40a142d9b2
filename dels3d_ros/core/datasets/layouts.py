"""A dels3d dataset written back in a real dataset's published layout, so that the importers are tested (and
benchmarked, at scale) on what the release's own files look like.

KITTI-360 (importers.py lists the files): rectified camera 0 calibration, cam0_to_world.txt, timestamps.txt,
PNG images, class-id PNGs and semantic PLY windows (the release's vertex record), with our classes written as
the KITTI-360 ids that map to them (classes KITTI-360 lacks become its 0, unlabeled).

Zpark (DeLS-3D's release): Images/<scene>/<camera>/ with its image list (not in time order, as the release's
is not), camera_pose/ files, semantic_label PNGs (ids in three channels on Camera_1, color_v2.lst colours on
Camera_2), the split lists, color_v2.lst and a semantic_3D_point PCD coloured by class.

ApolloScape self-localization: Road<RR>/pose/<date>/<record>/Camera 5.txt ('<image> roll,pitch,yaw,x,y,z', not
in time order), image/ and label/ beside it, camera_params/Camera_5.txt and pcd/Part01.pcd with a label field.
"""

from __future__ import annotations

import datetime as dt
import shutil
from collections.abc import Iterable
from pathlib import Path

import cv2
import numpy as np
import plyfile

from ..labels import APOLLOSCAPE_TO_NAME, DEFAULT_TABLE, KITTI360_TO_NAME, ZPARK_TO_NAME
from ..map.semantic_map import map_origin, map_tile_points
from .format import Dataset

# the KITTI-360 semantic PLY record (kitti360scripts' '=fffBBBiiBf')
KITTI360_PLY = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
                         ("semantic", "<i4"), ("instanceId", "<i4"), ("isVisible", "u1"), ("confidence", "<f4")])


def source_ids(source_to_name: dict[int, str]) -> np.ndarray:
    """(256,) int32: our class id -> the smallest id of a dataset's table that imports as it (0 where none does)."""
    lut = np.zeros(256, np.int32)
    for sid, name in sorted(source_to_name.items(), reverse=True):
        lut[DEFAULT_TABLE.by_name(name).id] = sid
    return lut


def kitti360_ids() -> np.ndarray:
    return source_ids(KITTI360_TO_NAME)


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


ZPARK_CLASSES = 36          # ids 1..36 (0 background)


def zpark_color(zid: int) -> tuple[int, int, int]:
    """The colour this writer gives Zpark class zid (distinct, never white)."""
    return 7 * zid, 200 - 5 * zid, 3 * zid + 10


def write_zpark_layout(ds: Dataset, root: Path, rounds: list[tuple[str, str, str]], val_scenes: set[str]) -> None:
    """Rounds (round, scene, Camera_1 or Camera_2) of a dataset and its map in Zpark's layout under `root`."""
    root = Path(root)
    ids = source_ids(ZPARK_TO_NAME)
    palette = np.array([(255, 255, 255)] + [zpark_color(z) for z in range(1, ZPARK_CLASSES + 1)], np.uint8)
    (root / "split").mkdir(parents=True, exist_ok=True)
    (root / "color_v2.lst").write_text("".join(f"0x{r:02X}{g:02X}{b:02X}\tclass{z}\n"
                                               for z, (r, g, b) in enumerate(palette[1:], 1)))
    split_lines = {"train": [], "val": []}
    for round_name, scene, cam in rounds:
        r = ds.rounds[round_name]
        images, poses, labels = (root / d / scene / cam for d in ("Images", "camera_pose", "semantic_label"))
        for d in (images, poses, labels):
            d.mkdir(parents=True, exist_ok=True)
        names = []
        for f, stamp, pose in zip(r.frames, r.stamps_ns, r.poses, strict=True):
            stem = _image_named_by_stamp(ds, round_name, f, stamp, cam, images)
            names.append(f"{stem}.jpg")
            roll, pitch, yaw = pose.as_euler()
            (poses / f"{stem}.txt").write_text(" ".join(f"{v:.9f}" for v in (*pose.t, roll, pitch, yaw)) + "\n")
            zids = ids[ds.labels(round_name, f)].astype(np.uint8)
            coded = palette[zids][..., ::-1] if cam == "Camera_2" else np.repeat(zids[..., None], 3, axis=2)
            cv2.imwrite(str(labels / f"{stem}.png"), coded)
            split_lines["val" if scene in val_scenes else "train"].append(f"{scene}/{cam}/{stem}\n")
        order = np.random.default_rng(len(names)).permutation(len(names))      # the release's lists are unsorted
        (images / f"{cam}.txt").write_text("index\tname\n" + "".join(f"{k}\t{names[k]}\n" for k in order))
    for split, lines in split_lines.items():
        (root / "split" / f"{split}.txt").write_text("".join(lines))
    xyz, zids = _map_points(ds, ids)
    _write_color_pcd(root / "semantic_3D_point" / "BkgCloud.pcd", xyz, palette[zids])


def _image_named_by_stamp(ds: Dataset, round_name: str, frame: int, stamp: int, camera: str, folder: Path) -> str:
    """The frame's image as ApolloScape names it (yymmdd_hhmmssmmm_<camera>.jpg); its stem."""
    t = dt.datetime.fromtimestamp(stamp // 10**9, dt.UTC)
    stem = f"{t:%y%m%d_%H%M%S}{stamp % 10**9 // 10**6:03d}_{camera}"
    if ds.image_path(round_name, frame).suffix == ".jpg":      # the very bytes: the import sees our images
        shutil.copyfile(ds.image_path(round_name, frame), folder / f"{stem}.jpg")
    else:
        cv2.imwrite(str(folder / f"{stem}.jpg"), ds.image(round_name, frame)[..., ::-1])
    return stem


def write_apolloscape_layout(ds: Dataset, root: Path, road: int, rounds: list[tuple[str, str, str]]) -> None:
    """Rounds (round, date, record) of a dataset and its map as ApolloScape self-localization road `road`."""
    road_dir, ids, cam = Path(root) / f"Road{road:02d}", source_ids(APOLLOSCAPE_TO_NAME), "Camera_5"
    for round_name, date, record in rounds:
        r = ds.rounds[round_name]
        poses = road_dir / "pose" / date / record
        images, labels = (road_dir / d / date / record / "Camera 5" for d in ("image", "label"))
        for d in (poses, images, labels):
            d.mkdir(parents=True, exist_ok=True)
        lines = []
        for f, stamp, pose in zip(r.frames, r.stamps_ns, r.poses, strict=True):
            stem = _image_named_by_stamp(ds, round_name, f, stamp, cam, images)
            values = (*pose.as_euler(), *pose.t)
            lines.append(f"{stem}.jpg " + ",".join(f"{v:.9f}" for v in values) + "\n")
            cv2.imwrite(str(labels / f"{stem}.png"), ids[ds.labels(round_name, f)].astype(np.uint8))
        order = np.random.default_rng(len(lines)).permutation(len(lines))     # the release's are not in time order
        (poses / "Camera 5.txt").write_text("".join(lines[k] for k in order))
    (road_dir / "camera_params").mkdir(parents=True, exist_ok=True)
    c = ds.camera
    (road_dir / "camera_params" / f"{cam}.txt").write_text(f"{c.fx!r} {c.fy!r} {c.cx!r} {c.cy!r}\n")
    xyz, apollo = _map_points(ds, ids)
    _write_pcd(road_dir / "pcd/Part01.pcd", xyz, "label", "U", apollo)


def _map_points(ds: Dataset, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The dataset's map points in the survey's frame (float64) and their classes as a dataset's ids."""
    origin, xyz, labels = map_origin(ds.map_path), [], []
    for _, t_xyz, t_labels in map_tile_points(ds.map_path):
        xyz.append(t_xyz.astype(np.float64) + origin)
        labels.append(ids[t_labels])
    return np.concatenate(xyz), np.concatenate(labels)


def _write_color_pcd(path: Path, xyz: np.ndarray, rgb: np.ndarray) -> None:
    """A binary PCD of x y z and a packed rgb field (PCL's layout: 0x00RRGGBB read as a float)."""
    rgb = rgb.astype(np.uint32)
    _write_pcd(path, xyz, "rgb", "F", rgb[:, 0] << 16 | rgb[:, 1] << 8 | rgb[:, 2])


def _write_pcd(path: Path, xyz: np.ndarray, field: str, pcd_type: str, values: np.ndarray) -> None:
    """A binary PCD of float32 x y z and one 4-byte field (its PCD TYPE: F, or U for an unsigned id)."""
    rec = np.zeros(len(xyz), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), (field, "<u4")])
    rec["x"], rec["y"], rec["z"] = np.asarray(xyz).T
    rec[field] = values
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_bytes((f"VERSION 0.7\nFIELDS x y z {field}\nSIZE 4 4 4 4\nTYPE F F F {pcd_type}\nCOUNT 1 1 1 1\n"
                      f"WIDTH {len(xyz)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(xyz)}\nDATA binary\n"
                      ).encode() + rec.tobytes())
