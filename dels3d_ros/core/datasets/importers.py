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
import tempfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import plyfile
from tqdm import tqdm

from ..camera import PinholeCamera
from ..geometry import Pose
from ..labels import APOLLOSCAPE_TO_NAME, KITTI360_TO_NAME, LabelMapping
from ..map_writer import MapWriterConfig, StreamingMapWriter
from ..point_clouds import read_chunks
from ..semantic_map import map_origin, map_tile_points
from .format import META_KEYS, Dataset, DatasetError, RoundInfo, prepare_round, write_meta


@dataclass(frozen=True)
class ImportOptions:
    split: str = "train"
    map_voxel: float = 0.05
    tile_size: float = 40.0
    show_progress: bool = True
    append: bool = False          # add the round to the dataset at `out` and its points to the dataset's map


OVERLAP_VOXEL = 0.001             # metres: with no thinning asked for, points of two windows this close are one
Frame = tuple[int, int, Pose, Path, Path | None]      # frame, stamp ns, camera-to-world, image, label PNG


def _need(path: Path, what: str) -> Path:
    if not path.exists():
        raise DatasetError(f"{path}: missing ({what})")
    return path


def _write_dataset(out: Path, name: str, camera: PinholeCamera, frames: list[Frame],
                   clouds: Iterable[tuple[str, np.ndarray, np.ndarray]], mapping: LabelMapping,
                   opts: ImportOptions, source: dict) -> dict:
    """The shared tail of every importer: the round's images and labels staged, the clouds (where, xyz, their
    ids) streamed into the map, then both put in place and dataset.yaml written last. With opts.append the round
    joins the dataset at `out` (same camera) and its points the dataset's map, in the map's frame."""
    existing = _dataset_to_append_to(out, name, camera) if opts.append else None
    if existing is None and out.exists():
        raise DatasetError(f"{out}: exists (--append adds a round to it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        rounds = [] if existing is None else list(existing.rounds.values())
        origin = None if existing is None else map_origin(existing.map_path)
        cameras = np.array([f[2].t for f in frames] + [p.t + origin for r in rounds for p in r.poses])
        config = MapWriterConfig(tile_size=opts.tile_size, voxel=opts.map_voxel or OVERLAP_VOXEL)
        with StreamingMapWriter(out / "map" if existing else stage / "map", config, origin, cameras,
                                replace=existing is not None) as writer:
            if existing is not None:
                for where, xyz, labels in map_tile_points(existing.map_path):
                    writer.add(xyz + origin, labels, where)      # first: its points keep their voxels
            info, unlabelled = _stage_round(stage, name, frames, mapping, opts)
            for where, xyz, ids in tqdm(clouds, desc=f"map {name}", unit="cloud",
                                        disable=None if opts.show_progress else True):
                labels = mapping(ids, where)
                writer.add(xyz[labels > 0], labels[labels > 0], where)
            written = writer.finish()
        info.poses = [Pose(p.q, p.t - written.header.origin) for p in info.poses]
        summary = {"source": source, "image_format": frames[0][3].suffix.lower().lstrip("."),
                   "map": {"points": written.points, "tiles": written.tiles,
                           "origin": [float(v) for v in written.header.origin]},
                   "frames_without_labels": unlabelled}
        if existing is None:
            write_meta(stage, camera, [info], {k: summary[k] for k in ("source", "image_format", "map")})
            stage.rename(out)
        else:
            (stage / "rounds" / name).rename(out / "rounds" / name)
            extra = {k: v for k, v in existing.meta.items() if k not in META_KEYS}
            extra["appended"] = [*extra.get("appended", []), source]
            write_meta(out, camera, [*rounds, info], {**extra, "map": summary["map"]})
        return summary
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _dataset_to_append_to(out: Path, name: str, camera: PinholeCamera) -> Dataset:
    existing = Dataset.load(out)
    if name in existing.rounds:
        raise DatasetError(f"{out / 'dataset.yaml'}: has a round {name} already")
    if existing.camera != camera:
        raise DatasetError(f"{out / 'dataset.yaml'}: its camera {existing.camera} differs from {name}'s {camera} "
                           "(a dataset holds one camera)")
    return existing


def _stage_round(stage: Path, name: str, frames: list[Frame], mapping: LabelMapping,
                 opts: ImportOptions) -> tuple[RoundInfo, int]:
    """Images copied (each checked to decode), labels remapped to our ids; frames without a label kept."""
    prepare_round(stage, name)
    info, unlabelled = RoundInfo(name, opts.split), 0
    ext = frames[0][3].suffix.lower().lstrip(".")
    for frame, stamp, pose, image, label in tqdm(frames, desc=f"import {name}", unit="frame",
                                                 disable=None if opts.show_progress else True):
        if cv2.imread(str(image), cv2.IMREAD_REDUCED_GRAYSCALE_8) is None:
            raise DatasetError(f"{image}: not a readable image")
        shutil.copyfile(image, stage / "rounds" / name / "images" / f"{frame:06d}.{ext}")
        if label is not None and label.is_file():
            ids = cv2.imread(str(label), cv2.IMREAD_UNCHANGED)
            if ids is None or ids.ndim != 2:
                raise DatasetError(f"{label}: not a single-channel class-id PNG")
            cv2.imwrite(str(stage / "rounds" / name / "labels" / f"{frame:06d}.png"), mapping(ids, str(label))
                        .reshape(ids.shape))
        else:
            unlabelled += 1
        if info.stamps_ns and stamp <= info.stamps_ns[-1]:
            raise DatasetError(f"{image}: stamp {stamp} ns does not follow the previous frame's {info.stamps_ns[-1]}")
        info.frames.append(frame)
        info.stamps_ns.append(stamp)
        info.poses.append(pose)
    return info, unlabelled


# --- KITTI-360 ---------------------------------------------------------------------------

def read_kitti360_perspective(path: Path, camera: str = "image_00") -> tuple[PinholeCamera, float]:
    """The rectified camera of `camera` (image_00 or image_01) and its baseline to image_00 along x, m."""
    values = {}
    for line in _need(path, "KITTI-360 calibration").read_text().splitlines():
        if ":" in line:
            key, rest = line.split(":", 1)
            values[key.strip()] = rest.split()
    n = camera[-2:]
    try:
        p = np.array([float(v) for v in values[f"P_rect_{n}"]]).reshape(3, 4)
        w, h = (int(float(v)) for v in values[f"S_rect_{n}"])
    except (KeyError, ValueError) as e:
        raise DatasetError(f"{path}: expected P_rect_{n} (12 values) and S_rect_{n} (width height): {e}") from None
    return PinholeCamera.from_matrix(p[:, :3], w, h), float(-p[0, 3] / p[0, 0])   # P[0, 3] = -fx * baseline


def read_kitti360_poses(path: Path) -> dict[int, Pose]:
    poses = {}
    for n, line in enumerate(_need(path, "KITTI-360 poses").read_text().splitlines(), 1):
        parts = line.split()
        if not parts:
            continue
        if len(parts) != 17:
            raise DatasetError(f"{path}:{n}: expected frame + 16 values of a 4x4 matrix, got {len(parts)} fields")
        try:
            frame = int(parts[0])
            pose = Pose.from_matrix(np.array([float(v) for v in parts[1:]]).reshape(4, 4))
        except ValueError as e:
            raise DatasetError(f"{path}:{n}: {e}") from None
        if frame in poses:
            raise DatasetError(f"{path}:{n}: frame {frame} repeats")
        poses[frame] = pose
    return poses


def read_kitti360_window(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """One semantic PLY window: x y z float64 (a survey's coordinates) and KITTI-360 semantic ids."""
    try:
        v = plyfile.PlyData.read(str(path))["vertex"].data
        return np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64), np.asarray(v["semantic"]).astype(np.int64)
    except (ValueError, KeyError, OSError, plyfile.PlyParseError) as e:
        raise DatasetError(f"{path}: not a KITTI-360 semantic PLY (x, y, z, semantic): {e}") from None


def _kitti_stamps(path: Path, frames: list[int]) -> list[int]:
    if not path.is_file():
        return [int(f * 1e8) for f in frames]        # 10 Hz
    lines = path.read_text().split("\n")
    out = []
    for f in frames:
        try:
            date, time = lines[f].strip().split()
            whole, frac = time.split(".")
            t = dt.datetime.fromisoformat(f"{date}T{whole}").replace(tzinfo=dt.UTC)
        except (IndexError, ValueError):
            raise DatasetError(f"{path}:{f + 1}: expected 'YYYY-MM-DD hh:mm:ss.nnnnnnnnn' for frame {f}") from None
        out.append(int(t.timestamp()) * 10**9 + int(frac.ljust(9, "0")[:9]))
    return out


def import_kitti360(root: Path, seq: int, out: Path, opts: ImportOptions = ImportOptions(),
                    camera_name: str = "image_00") -> dict:
    """One sequence and camera as a round: the map streamed window by window into tiles (one point per voxel;
    overlaps of windows kept once), frames without a 2D label kept for localization."""
    root, out = Path(root), Path(out)
    seq_name = f"2013_05_28_drive_{seq:04d}_sync"
    name = seq_name if camera_name == "image_00" else f"{seq_name}_{camera_name}"
    camera, baseline = read_kitti360_perspective(root / "calibration/perspective.txt", camera_name)
    to_camera = Pose(Pose.identity().q, np.array([baseline, 0.0, 0.0]))   # rectified image_00 -> this one
    poses = {f: p @ to_camera for f, p in
             read_kitti360_poses(root / "data_poses" / seq_name / "cam0_to_world.txt").items()}
    static = _need(root / "data_3d_semantics/train" / seq_name / "static", "semantic PLY windows")
    windows = sorted(static.glob("*.ply"))
    if not windows:
        raise DatasetError(f"{static}: no .ply windows")
    img_dir = root / "data_2d_raw" / seq_name / camera_name
    frames = sorted(f for f in poses if (img_dir / "data_rect" / f"{f:010d}.png").is_file())
    if not frames:
        raise DatasetError(f"{img_dir / 'data_rect'}: no image matches a frame of cam0_to_world.txt")
    stamps = _kitti_stamps(img_dir / "timestamps.txt", frames)
    sem_dir = root / "data_2d_semantics/train" / seq_name / camera_name / "semantic"
    rows = [(f, s, poses[f], img_dir / "data_rect" / f"{f:010d}.png", sem_dir / f"{f:010d}.png")
            for f, s in zip(frames, stamps, strict=True)]
    mapping = LabelMapping.from_names(KITTI360_TO_NAME, "the KITTI-360 class table", strict=False)
    clouds = ((str(w), *read_kitti360_window(w)) for w in windows)
    return _write_dataset(out, name, camera, rows, clouds, mapping, opts,
                          {"dataset": "KITTI-360", "root": str(root), "sequence": seq, "camera": camera_name})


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
    files = sorted((road_dir / "pcd").glob("Part*.pcd"))
    if not files:
        raise DatasetError(f"{road_dir / 'pcd'}: no Part*.pcd clouds")
    # the release's pose files are not in time order (its Camera 5.txt): frames are numbered by stamp
    timed = sorted((_apollo_stamp(name, k * 10**8), k, name, pose) for k, (name, pose) in enumerate(entries))
    for (a, *_), (b, _, name, _) in zip(timed, timed[1:], strict=False):
        if a == b:
            raise DatasetError(f"{seq.poses}: stamp of {name} repeats")
    rows = [(k, stamp, pose, _need(img_dir / name, "image named in pose.txt"),
             road_dir / "label" / seq.relative / img_dir.name / (Path(name).stem + ".png"))
            for k, (stamp, _, name, pose) in enumerate(timed)]
    clouds = ((str(f), xyz, ids) for f in files for xyz, ids in read_chunks(f, "label"))
    mapping = LabelMapping.from_names(APOLLOSCAPE_TO_NAME, "the ApolloScape class table", strict=False)
    return _write_dataset(out, f"{record}_{camera_name}", camera, rows, clouds, mapping, opts,
                          {"dataset": "ApolloScape", "root": str(root), "road": road, "record": record})
