"""Importers from real datasets into the dels3d dataset and map formats.

Tested on small fixtures that follow each published layout (field names, dtypes, line formats);
no real KITTI-360 or ApolloScape download was available to test against.

KITTI-360 (sequence N = 2013_05_28_drive_{N:04d}_sync):
    data_3d_semantics/train/<seq>/static/<start>_<end>.ply   x y z float, red green blue uchar, semantic int, ...
    data_poses/<seq>/cam0_to_world.txt                      frame + 16 values (4x4, rectified camera 0 to world)
    calibration/perspective.txt                             P_rect_00: 12 values, S_rect_00: width height
    data_2d_raw/<seq>/image_00/data_rect/<frame:010d>.png   images; timestamps.txt beside data_rect (optional)
    data_2d_semantics/train/<seq>/image_00/semantic/<frame:010d>.png   class ids (optional per frame)

ApolloScape self-localization (road R = Road{R:02d}), in either of two layouts:
    <road>/pose/<record>/<camera>/pose.txt    "<image name> roll,pitch,yaw,x,y,z" (camera-to-world, R = Rz Ry Rx)
    <road>/pose/<date>/<record>/Camera 5.txt  the same lines: the release DeLS-3D used (ApolloScapeAuto/dataset-api,
                                              self_localization/); its images in <road>/image/<date>/<record>/<camera>/
    <road>/image/<record>/<camera>/<image name>
    <road>/label/<record>/<camera>/<image stem>.png   class ids (optional)
    <road>/pcd/Part*.pcd                      x y z + label fields
"""

from __future__ import annotations

import datetime as dt
import shutil
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import open3d as o3d
import plyfile
from tqdm import tqdm

from ..camera import PinholeCamera
from ..geometry import Pose
from ..labels import APOLLOSCAPE_TO_NAME, KITTI360_TO_NAME, id_mapping
from ..semantic_map import SemanticMap, choose_origin, voxel_downsample
from .format import DatasetError, RoundInfo, prepare_round, write_meta


@dataclass(frozen=True)
class ImportOptions:
    split: str = "train"
    map_voxel: float = 0.05
    tile_size: float = 40.0
    show_progress: bool = True


def _need(path: Path, what: str) -> Path:
    if not path.exists():
        raise DatasetError(f"{path}: missing ({what})")
    return path


def _write_dataset(out: Path, name: str, camera: PinholeCamera, frames: list[tuple[int, int, Pose, Path, Path | None]],
                   xyz: np.ndarray, labels: np.ndarray, label_lut: np.ndarray, opts: ImportOptions,
                   source: dict) -> dict:
    """Copy images, remap label PNGs, build the map: the shared tail of every importer. UTM-sized coordinates
    go into a map frame at the map's origin, the poses with them."""
    origin = choose_origin(xyz, opts.tile_size)
    prepare_round(out, name)
    info = RoundInfo(name, opts.split)
    ext = frames[0][3].suffix.lower().lstrip(".")
    for frame, stamp, pose, image, label in tqdm(frames, desc=f"import {name}", unit="frame",
                                                 disable=None if opts.show_progress else True):
        shutil.copyfile(image, out / "rounds" / name / "images" / f"{frame:06d}.{ext}")
        if label is not None and label.is_file():
            ids = cv2.imread(str(label), cv2.IMREAD_UNCHANGED)
            if ids is None or ids.ndim != 2:
                raise DatasetError(f"{label}: not a single-channel class-id PNG")
            cv2.imwrite(str(out / "rounds" / name / "labels" / f"{frame:06d}.png"), label_lut[np.clip(ids, 0, 255)])
        info.frames.append(frame)
        info.stamps_ns.append(stamp)
        info.poses.append(Pose(pose.q, pose.t - origin))
    mapped = label_lut[np.clip(labels, 0, 255)]
    keep = mapped > 0
    xyz, mapped = voxel_downsample(xyz[keep], mapped[keep], opts.map_voxel)
    smap = SemanticMap.from_points(xyz, mapped, opts.tile_size, camera_positions=np.array([p.t for _, _, p, _, _ in
                                                                                          frames]), origin=origin)
    smap.save(out / "map")
    summary = {"source": source, "image_format": ext, "map": {"points": smap.num_points, "tiles": len(smap.tiles),
                                                                 "origin": [float(v) for v in origin]}}
    write_meta(out, camera, [info], summary)
    return summary


# --- KITTI-360 ---------------------------------------------------------------------------

def read_kitti360_perspective(path: Path) -> PinholeCamera:
    values = {}
    for line in _need(path, "KITTI-360 calibration").read_text().splitlines():
        if ":" in line:
            key, rest = line.split(":", 1)
            values[key.strip()] = rest.split()
    try:
        p = np.array([float(v) for v in values["P_rect_00"]]).reshape(3, 4)
        w, h = (int(float(v)) for v in values["S_rect_00"])
    except (KeyError, ValueError) as e:
        raise DatasetError(f"{path}: expected P_rect_00 (12 values) and S_rect_00 (width height): {e}") from None
    return PinholeCamera.from_matrix(p[:, :3], w, h)


def read_kitti360_poses(path: Path) -> dict[int, Pose]:
    poses = {}
    for n, line in enumerate(_need(path, "KITTI-360 poses").read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 17:
            raise DatasetError(f"{path}:{n}: expected frame + 16 values of a 4x4 matrix, got {len(parts)} fields")
        try:
            poses[int(parts[0])] = Pose.from_matrix(np.array([float(v) for v in parts[1:]]).reshape(4, 4))
        except ValueError as e:
            raise DatasetError(f"{path}:{n}: {e}") from None
    return poses


def read_kitti360_windows(files: list[Path]) -> tuple[np.ndarray, np.ndarray]:
    """All points of the semantic PLY windows; points in the overlap of two windows kept once."""
    xyz, sem = [], []
    for f in files:
        try:
            v = plyfile.PlyData.read(str(f))["vertex"].data
            xyz.append(np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64))
            sem.append(np.asarray(v["semantic"]).astype(np.int64))
        except (ValueError, KeyError, OSError, plyfile.PlyParseError) as e:
            raise DatasetError(f"{f}: not a KITTI-360 semantic PLY (x, y, z, semantic): {e}") from None
    xyz, sem = np.concatenate(xyz), np.concatenate(sem)
    _, first = np.unique(np.round(xyz * 1000).astype(np.int64), axis=0, return_index=True)   # 1 mm grid
    first.sort()
    return xyz[first], np.clip(sem[first], 0, 255).astype(np.uint8)      # float64: a survey's coordinates


def _kitti_stamps(path: Path, frames: list[int]) -> list[int]:
    if not path.is_file():
        return [int(f * 1e8) for f in frames]        # 10 Hz
    lines = path.read_text().split("\n")
    out = []
    for f in frames:
        date, time = lines[f].strip().split()
        whole, frac = time.split(".")
        t = dt.datetime.fromisoformat(f"{date}T{whole}").replace(tzinfo=dt.UTC)
        out.append(int(t.timestamp()) * 10**9 + int(frac.ljust(9, "0")[:9]))
    return out


def import_kitti360(root: Path, seq: int, out: Path, opts: ImportOptions = ImportOptions()) -> dict:
    root, out = Path(root), Path(out)
    name = f"2013_05_28_drive_{seq:04d}_sync"
    camera = read_kitti360_perspective(root / "calibration/perspective.txt")
    poses = read_kitti360_poses(root / "data_poses" / name / "cam0_to_world.txt")
    windows = sorted(_need(root / "data_3d_semantics/train" / name / "static", "semantic PLY windows").glob("*.ply"))
    if not windows:
        raise DatasetError(f"{root / 'data_3d_semantics/train' / name / 'static'}: no .ply windows")
    xyz, sem = read_kitti360_windows(windows)
    img_dir = root / "data_2d_raw" / name / "image_00"
    frames = sorted(f for f in poses if (img_dir / "data_rect" / f"{f:010d}.png").is_file())
    if not frames:
        raise DatasetError(f"{img_dir / 'data_rect'}: no image matches a frame of cam0_to_world.txt")
    stamps = _kitti_stamps(img_dir / "timestamps.txt", frames)
    sem_dir = root / "data_2d_semantics/train" / name / "image_00/semantic"
    rows = [(f, s, poses[f], img_dir / "data_rect" / f"{f:010d}.png", sem_dir / f"{f:010d}.png")
            for f, s in zip(frames, stamps, strict=True)]
    return _write_dataset(out, name, camera, rows, xyz, sem, id_mapping(KITTI360_TO_NAME), opts,
                          {"dataset": "KITTI-360", "root": str(root), "sequence": seq})


# --- ApolloScape -------------------------------------------------------------------------

def read_apollo_poses(path: Path) -> list[tuple[str, Pose]]:
    out = []
    for n, line in enumerate(_need(path, "ApolloScape poses").read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            name, values = line.split()
            roll, pitch, yaw, x, y, z = (float(v) for v in values.split(","))
            out.append((name, Pose.from_euler(roll, pitch, yaw, [x, y, z])))
        except ValueError as e:
            raise DatasetError(f"{path}:{n}: expected '<image> roll,pitch,yaw,x,y,z': {e}") from None
    return out


def read_pcd_with_labels(path: Path) -> tuple[np.ndarray, np.ndarray]:
    cloud = o3d.t.io.read_point_cloud(str(path))
    if "positions" not in cloud.point or "label" not in cloud.point:
        raise DatasetError(f"{path}: PCD needs fields x y z and label")
    return (cloud.point["positions"].numpy().astype(np.float64),
            np.clip(cloud.point["label"].numpy().ravel(), 0, 255).astype(np.uint8))


def _apollo_stamp(image_name: str, fallback: int) -> int:
    """ApolloScape names start with yymmdd_hhmmssmmm (e.g. 170908_061502408_Camera_5.jpg)."""
    try:
        day, clock = image_name.split("_")[:2]
        t = dt.datetime.strptime(day + clock[:6], "%y%m%d%H%M%S").replace(tzinfo=dt.UTC)
        return int(t.timestamp()) * 10**9 + int(clock[6:9]) * 10**6
    except (ValueError, IndexError):
        return fallback


@dataclass(frozen=True)
class ApolloSequence:
    poses: Path          # the pose file
    relative: Path       # the record's folder below pose/ (and image/, label/)


def find_apollo_sequence(road_dir: Path, record: str | None, camera_name: str) -> ApolloSequence:
    """The record's pose file in either layout (<record>/<camera>/pose.txt, or .../<record>/Camera 5.txt)."""
    pose_dir = _need(road_dir / "pose", "pose folder")
    spaced = camera_name.replace("_", " ")
    found = {p.parent.parent.relative_to(pose_dir): p for p in pose_dir.rglob("pose.txt")
             if p.parent.name == camera_name}
    found.update({p.parent.relative_to(pose_dir): p for p in pose_dir.rglob(f"{spaced}.txt")})
    if not found:
        raise DatasetError(f"{pose_dir}: no {camera_name}/pose.txt nor '{spaced}.txt' below it")
    chosen = sorted(rel for rel in found if record is None or rel.name == record)
    if not chosen:
        raise DatasetError(f"{pose_dir}: no record {record!r} (has {sorted(str(r) for r in found)})")
    return ApolloSequence(found[chosen[0]], chosen[0])


def import_apolloscape(root: Path, road: int, out: Path, intrinsics: tuple[float, float, float, float],
                       record: str | None = None, camera_name: str = "Camera_5",
                       opts: ImportOptions = ImportOptions()) -> dict:
    root, out = Path(root), Path(out)
    road_dir = _need(root / f"Road{road:02d}", "ApolloScape road folder")
    seq = find_apollo_sequence(road_dir, record, camera_name)
    record = seq.relative.name
    entries = read_apollo_poses(seq.poses)
    if not entries:
        raise DatasetError(f"{seq.poses}: no poses")
    candidates = [road_dir / "image" / seq.relative / c for c in (camera_name, camera_name.replace("_", " "))]
    img_dir = next((d for d in candidates if d.is_dir()), candidates[0])
    first = cv2.imread(str(_need(img_dir / entries[0][0], "image named in pose.txt")), cv2.IMREAD_UNCHANGED)
    if first is None:
        raise DatasetError(f"{img_dir / entries[0][0]}: not a readable image")
    fx, fy, cx, cy = intrinsics
    camera = PinholeCamera(fx, fy, cx, cy, first.shape[1], first.shape[0])
    clouds = sorted((road_dir / "pcd").glob("Part*.pcd"))
    if not clouds:
        raise DatasetError(f"{road_dir / 'pcd'}: no Part*.pcd clouds")
    xyz, labels = zip(*(read_pcd_with_labels(p) for p in clouds), strict=True)
    rows = [(k, _apollo_stamp(name, k * 10**8), pose, _need(img_dir / name, "image named in pose.txt"),
             road_dir / "label" / seq.relative / img_dir.name / (Path(name).stem + ".png"))
            for k, (name, pose) in enumerate(entries)]
    return _write_dataset(out, f"{record}_{camera_name}", camera, rows, np.concatenate(xyz), np.concatenate(labels),
                          id_mapping(APOLLOSCAPE_TO_NAME), opts,
                          {"dataset": "ApolloScape", "root": str(root), "road": road, "record": record})
