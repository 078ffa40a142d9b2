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
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import plyfile
from tqdm import tqdm

from ..camera import PinholeCamera
from ..geometry import Pose
from ..labels import APOLLOSCAPE_TO_NAME, KITTI360_TO_NAME, ZPARK_TO_NAME, LabelMapping, color_keys
from ..map.map_writer import MapWriterConfig, StreamingMapWriter
from ..map.point_clouds import read_chunks
from ..map.semantic_map import MapFormatError, map_origin, map_tile_points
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


def id_png_reader(mapping: LabelMapping) -> Callable[[Path], np.ndarray]:
    """Reads a class-id PNG (one channel of the dataset's ids) as our ids."""
    def read(path: Path) -> np.ndarray:
        ids = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
        if ids is None or ids.ndim != 2:
            raise DatasetError(f"{path}: not a single-channel class-id PNG")
        return mapping(ids, str(path)).reshape(ids.shape)
    return read


@dataclass
class NewRound:
    name: str
    split: str
    frames: list[Frame]
    read_label: Callable[[Path], np.ndarray]     # a label file -> our class ids (H, W)


def write_dataset(out: Path, camera: PinholeCamera, rounds: list[NewRound],
                   clouds: Iterable[tuple[str, np.ndarray, np.ndarray]], opts: ImportOptions, source: dict,
                   origin: np.ndarray | None = None) -> dict:
    """The shared tail of every importer: the rounds' images and labels staged, the clouds (where, xyz, our
    class ids; void left out) streamed into the map, then both put in place and dataset.yaml written last. With
    opts.append the rounds join the dataset at `out` (same camera) and their points its map, in the map's frame.
    A new map's origin: `origin`, else one chosen from the first cloud (StreamingMapWriter's)."""
    existing = _dataset_to_append_to(out, [r.name for r in rounds], camera) if opts.append else None
    if existing is None and out.exists():
        raise DatasetError(f"{out}: exists (--append adds a round to it)")
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        old = [] if existing is None else list(existing.rounds.values())
        origin = origin if existing is None else map_origin(existing.map_path)
        cameras = np.array([f[2].t for r in rounds for f in r.frames] + [p.t + origin for r in old for p in r.poses])
        config = MapWriterConfig(tile_size=opts.tile_size, voxel=opts.map_voxel or OVERLAP_VOXEL)
        with StreamingMapWriter(out / "map" if existing else stage / "map", config, origin, cameras,
                                replace=existing is not None) as writer:
            if existing is not None:
                for where, xyz, labels in map_tile_points(existing.map_path):
                    writer.add(xyz + origin, labels, where)      # first: its points keep their voxels
            staged = [_stage_round(stage, r, opts) for r in rounds]
            for where, xyz, labels in tqdm(clouds, desc="map", unit="cloud",
                                           disable=None if opts.show_progress else True):
                writer.add(xyz[labels > 0], labels[labels > 0], where)
            written = writer.finish()
        for info, _ in staged:
            info.poses = [Pose(p.q, p.t - written.header.origin) for p in info.poses]
        new = [info for info, _ in staged]
        summary = {"source": source, "image_format": rounds[0].frames[0][3].suffix.lower().lstrip("."),
                   "map": {"points": written.points, "tiles": written.tiles,
                           "origin": [float(v) for v in written.header.origin]},
                   "frames_without_labels": sum(n for _, n in staged)}
        if existing is None:
            write_meta(stage, camera, new, {k: summary[k] for k in ("source", "image_format", "map")})
            stage.rename(out)
        else:
            for info in new:
                (stage / "rounds" / info.name).rename(out / "rounds" / info.name)
            extra = {k: v for k, v in existing.meta.items() if k not in META_KEYS}
            extra["appended"] = [*extra.get("appended", []), source]
            write_meta(out, camera, [*old, *new], {**extra, "map": summary["map"]})
        return summary
    finally:
        shutil.rmtree(stage, ignore_errors=True)


def _dataset_to_append_to(out: Path, names: list[str], camera: PinholeCamera) -> Dataset:
    existing = Dataset.load(out)
    for name in names:
        if name in existing.rounds:
            raise DatasetError(f"{out / 'dataset.yaml'}: has a round {name} already")
    if existing.camera != camera:
        raise DatasetError(f"{out / 'dataset.yaml'}: its camera {existing.camera} differs from the import's "
                           f"{camera} (a dataset holds one camera)")
    return existing


def _stage_round(stage: Path, new: NewRound, opts: ImportOptions) -> tuple[RoundInfo, int]:
    """Images copied (each checked to decode), labels remapped to our ids; frames without a label kept."""
    name = new.name
    prepare_round(stage, name)
    info, unlabelled = RoundInfo(name, new.split), 0
    ext = new.frames[0][3].suffix.lower().lstrip(".")
    for frame, stamp, pose, image, label in tqdm(new.frames, desc=f"import {name}", unit="frame",
                                                 disable=None if opts.show_progress else True):
        if cv2.imread(str(image), cv2.IMREAD_REDUCED_GRAYSCALE_8) is None:
            raise DatasetError(f"{image}: not a readable image")
        shutil.copyfile(image, stage / "rounds" / name / "images" / f"{frame:06d}.{ext}")
        if label is not None and label.is_file():
            cv2.imwrite(str(stage / "rounds" / name / "labels" / f"{frame:06d}.png"), new.read_label(label))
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
    clouds = ((str(w), xyz, mapping(ids, str(w))) for w in windows for xyz, ids in [read_kitti360_window(w)])
    return write_dataset(out, camera, [NewRound(name, opts.split, rows, id_png_reader(mapping))], clouds, opts,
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


def find_apollo_sequences(road_dir: Path, record: str | None, camera_name: str) -> list[ApolloSequence]:
    """Every record's pose file (or the named record's) in either layout (<record>/<camera>/pose.txt, or
    .../<record>/Camera 5.txt)."""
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
    return [ApolloSequence(found[rel], rel) for rel in chosen]


def read_apollo_camera_params(road_dir: Path, camera_name: str, width: int, height: int
                              ) -> tuple[float, float, float, float] | None:
    """fx fy cx cy from <road>/camera_params/<camera>*, when there: the file's numbers, either fx fy cx cy or a
    3x3 K (an assumption: the release names the folder, not its format); values under 2 are taken as fractions
    of the image's width and height, as the authors' code stores them."""
    folder = road_dir / "camera_params"
    files = sorted(p for p in folder.glob("*") if p.is_file() and p.stem.replace(" ", "_").startswith(camera_name)) \
        if folder.is_dir() else []
    if not files:
        return None
    text = files[0].read_text()
    numbers = [float(v) for v in re.findall(r"[-+]?\d+\.?\d*(?:[eE][-+]?\d+)?", text)]
    if len(numbers) == 9:
        numbers = [numbers[0], numbers[4], numbers[2], numbers[5]]
    if len(numbers) != 4:
        raise DatasetError(f"{files[0]}: expected fx fy cx cy or a 3x3 K, got {len(numbers)} numbers")
    fx, fy, cx, cy = numbers
    if max(numbers) < 2:
        fx, fy, cx, cy = fx * width, fy * height, cx * width, cy * height
    return fx, fy, cx, cy


def import_apolloscape(root: Path, road: int, out: Path, intrinsics: tuple[float, float, float, float] | None = None,
                       record: str | None = None, camera_name: str = "Camera_5",
                       opts: ImportOptions = ImportOptions()) -> dict:
    """Every record of a road's camera (or the one named) as a round, frames in stamp order; intrinsics given, or
    read from the road's camera_params."""
    root, out = Path(root), Path(out)
    road_dir = _need(root / f"Road{road:02d}", "ApolloScape road folder")
    mapping = LabelMapping.from_names(APOLLOSCAPE_TO_NAME, "the ApolloScape class table", strict=False)
    rounds, camera = [], None
    for seq in find_apollo_sequences(road_dir, record, camera_name):
        entries = read_apollo_poses(seq.poses)
        if not entries:
            raise DatasetError(f"{seq.poses}: no poses")
        candidates = [road_dir / "image" / seq.relative / c for c in (camera_name, camera_name.replace("_", " "))]
        img_dir = next((d for d in candidates if d.is_dir()), candidates[0])
        if camera is None:
            first = cv2.imread(str(_need(img_dir / entries[0][0], "image named in pose.txt")), cv2.IMREAD_UNCHANGED)
            if first is None:
                raise DatasetError(f"{img_dir / entries[0][0]}: not a readable image")
            h, w = first.shape[:2]
            intrinsics = intrinsics or read_apollo_camera_params(road_dir, camera_name, w, h)
            if intrinsics is None:
                raise DatasetError(f"{road_dir / 'camera_params'}: no intrinsics for {camera_name} (give them)")
            camera = PinholeCamera(*intrinsics, w, h)
        # the release's pose files are not in time order (its Camera 5.txt): frames are numbered by stamp
        timed = sorted((_apollo_stamp(name, k * 10**8), k, name, pose) for k, (name, pose) in enumerate(entries))
        for (a, *_), (b, _, name, _) in zip(timed, timed[1:], strict=False):
            if a == b:
                raise DatasetError(f"{seq.poses}: stamp of {name} repeats")
        rows = [(k, stamp, pose, _need(img_dir / name, "image named in pose.txt"),
                 road_dir / "label" / seq.relative / img_dir.name / (Path(name).stem + ".png"))
                for k, (stamp, _, name, pose) in enumerate(timed)]
        rounds.append(NewRound(f"{seq.relative.name}_{camera_name}", opts.split, rows, id_png_reader(mapping)))
    files = sorted((road_dir / "pcd").glob("Part*.pcd"))
    if not files:
        raise DatasetError(f"{road_dir / 'pcd'}: no Part*.pcd clouds")
    clouds = ((str(f), xyz, mapping(ids, str(f))) for f in files for xyz, ids in read_chunks(f, "label"))
    return write_dataset(out, camera, rounds, clouds, opts,
                          {"dataset": "ApolloScape", "root": str(root), "road": road,
                           "records": [r.name for r in rounds]})


# --- Zpark (DeLS-3D's release) -------------------------------------------------------------

ZPARK_INTRINSICS = (1450.317230113, 1451.184836113, 1244.386581025, 1013.145997723)  # both cameras, fx fy cx cy
ZPARK_SIZE = (2452, 2056)                         # the size those intrinsics are for
ZPARK_CAMERAS = ("Camera_1", "Camera_2")


def read_zpark_colors(path: Path) -> dict[int, int]:
    """color_v2.lst: line i is '0xRRGGBB<TAB>...', the colour of class i + 1; white is 0 (background)."""
    colors = {0xFFFFFF: 0}
    for n, line in enumerate(_need(path, "Zpark label colours").read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            colors[int(line.split("\t")[0].strip()[2:8], 16)] = n
        except ValueError:
            raise DatasetError(f"{path}:{n}: expected '0xRRGGBB<TAB>name'") from None
    return colors


def zpark_mappings(colors: dict[int, int]) -> tuple[LabelMapping, LabelMapping]:
    """(Zpark ids -> ours, with unlisted ids such as 255 void; label colours -> ours, an unknown colour refused)."""
    ids = LabelMapping.from_names(ZPARK_TO_NAME, "the Zpark class table", strict=False)
    by_color = {key: int(ids(np.array([zid]), "color_v2.lst")[0]) for key, zid in colors.items()}
    return ids, LabelMapping(by_color, "color_v2.lst")


def read_zpark_label(path: Path, ids: LabelMapping, by_color: LabelMapping) -> np.ndarray:
    """A semantic_label PNG, as our ids: ids in one channel or in three equal ones (the release reads channel
    0), else colours of color_v2.lst."""
    img = cv2.imread(str(path), cv2.IMREAD_UNCHANGED)
    if img is None or img.ndim not in (2, 3):
        raise DatasetError(f"{path}: not a readable label PNG")
    if img.ndim == 2 or (np.all(img[..., 0] == img[..., 1]) and np.all(img[..., 1] == img[..., 2])):
        plane = img if img.ndim == 2 else img[..., 0]
        return ids(plane, str(path)).reshape(plane.shape)
    return by_color(color_keys(img[..., 2::-1]), str(path)).reshape(img.shape[:2])


def read_zpark_pose(path: Path) -> Pose:
    """camera_pose/<scene>/<camera>/<image>.txt: x y z roll pitch yaw, camera-to-world (the release's
    render_from_3d inverts it for the view)."""
    try:
        v = np.loadtxt(_need(path, "Zpark camera pose"), dtype=np.float64).ravel()
    except ValueError as e:
        raise DatasetError(f"{path}: {e}") from None
    if v.shape != (6,) or not np.all(np.isfinite(v)):
        raise DatasetError(f"{path}: expected 6 finite numbers 'x y z roll pitch yaw', got {v.size}")
    return Pose.from_euler(v[3], v[4], v[5], v[:3])


def read_zpark_image_list(folder: Path) -> list[str]:
    """The image names a scene's camera folder lists in its .txt (a header line, then tab-separated lines whose
    second field is the image file's name)."""
    lists = sorted(folder.glob("*.txt"))
    if not lists:
        raise DatasetError(f"{folder}: no image list (.txt)")
    names = []
    for n, line in enumerate(lists[0].read_text().splitlines()[1:], 2):
        fields = line.split("\t")
        if not line.strip():
            continue
        if len(fields) < 2 or not fields[1].strip():
            raise DatasetError(f"{lists[0]}:{n}: expected tab-separated fields, the image name second")
        names.append(fields[1].strip())
    return names


def read_zpark_split(path: Path) -> list[str]:
    """split/train.txt or val.txt: lines '<scene>/<camera>/<image>'; the scenes named."""
    return sorted({line.split("/")[0].strip() for line in _need(path, "Zpark split").read_text().splitlines()
                   if line.strip()})


def import_zpark(root: Path, out: Path, opts: ImportOptions = ImportOptions(),
                 cameras: tuple[str, ...] = ZPARK_CAMERAS,
                 intrinsics: tuple[float, float, float, float] | None = None) -> dict:
    """DeLS-3D's Zpark release: every scene and camera a round, split by split/train.txt and val.txt (val is our
    test), frames in stamp order, labels by id or colour, semantic_3D_point clouds by label field or colour.
    Intrinsics: the release's (scaled to its images' size) unless given (fx fy cx cy at the images' size)."""
    root, out = Path(root), Path(out)
    colors = read_zpark_colors(root / "color_v2.lst")
    ids, by_color = zpark_mappings(colors)
    test = set(read_zpark_split(root / "split/val.txt"))
    train = set(read_zpark_split(root / "split/train.txt"))
    scenes = sorted(p.name for p in _need(root / "Images", "Zpark images").iterdir() if p.is_dir())
    rounds, camera = [], None
    for scene in scenes:
        for cam in cameras:
            folder = root / "Images" / scene / cam
            if not folder.is_dir():
                continue
            names = read_zpark_image_list(folder)
            if not names:
                continue
            if camera is None:
                first = cv2.imread(str(_need(folder / names[0], "image named in the list")), cv2.IMREAD_UNCHANGED)
                if first is None:
                    raise DatasetError(f"{folder / names[0]}: not a readable image")
                h, w = first.shape[:2]
                sx, sy = (1.0, 1.0) if intrinsics else (w / ZPARK_SIZE[0], h / ZPARK_SIZE[1])  # a resized release
                fx, fy, cx, cy = intrinsics or ZPARK_INTRINSICS
                camera = PinholeCamera(fx * sx, fy * sy, cx * sx, cy * sy, w, h)
            timed = sorted((_apollo_stamp(name, k * 10**8), name) for k, name in enumerate(names))
            for (a, _), (b, name) in zip(timed, timed[1:], strict=False):
                if a == b:
                    raise DatasetError(f"{folder}: the stamp of {name} repeats")
            stem = lambda name: Path(name).stem
            frames = [(k, stamp, read_zpark_pose(root / "camera_pose" / scene / cam / f"{stem(name)}.txt"),
                       _need(folder / name, "image named in the list"),
                       root / "semantic_label" / scene / cam / f"{stem(name)}.png")
                      for k, (stamp, name) in enumerate(timed)]
            split = "test" if scene in test else "train"
            rounds.append(NewRound(f"{scene}_{cam}", split, frames,
                                   lambda p: read_zpark_label(p, ids, by_color)))
    if not rounds:
        raise DatasetError(f"{root / 'Images'}: no <scene>/{'|'.join(cameras)} folder with images")
    files = sorted(_need(root / "semantic_3D_point", "Zpark point clouds").glob("*.pcd"))
    if not files:
        raise DatasetError(f"{root / 'semantic_3D_point'}: no .pcd cloud")
    clouds = ((str(f), xyz, labels) for f in files for xyz, labels in _zpark_cloud(f, ids, by_color))
    return write_dataset(out, camera, rounds, clouds, opts,
                          {"dataset": "Zpark (DeLS-3D)", "root": str(root), "scenes": scenes,
                           "unsplit_scenes": sorted(set(scenes) - test - train)})


def _zpark_cloud(path: Path, ids: LabelMapping, by_color: LabelMapping):
    """A semantic_3D_point cloud in our ids: from its label field when it has one, else from its colours."""
    try:
        for xyz, labels in read_chunks(path, "label"):
            yield xyz, ids(labels, str(path))
    except MapFormatError as e:
        if "no field 'label'" not in str(e):
            raise
        for xyz, keys in read_chunks(path, "colors"):
            yield xyz, by_color(keys, str(path))
