"""The on-disk dataset: one folder per drive round, laid out like KITTI-360 / ApolloScape.

    DATASET/dataset.yaml                 format, camera intrinsics, rounds and their split, provenance
    DATASET/map/                         the semantic map (semantic_map.py)
    DATASET/scans/<round>.ply            optional raw LiDAR rounds (x y z float32 + label uint8)
    DATASET/rounds/<round>/images/NNNNNN.jpg   RGB (or .png: dataset.yaml field image_format)
    DATASET/rounds/<round>/labels/NNNNNN.png   class ids (uint8 PNG, labels.py ids)
    DATASET/rounds/<round>/poses.txt     per line: frame stamp_ns r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz
                                         (camera-to-map, optical frame)
    DATASET/splits/{train,test}.txt      one "<round>/<frame>" per line
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import cv2
import numpy as np
import yaml

from ..camera import PinholeCamera
from ..geometry import Pose

FORMAT = "dels3d-dataset"
VERSION = 1
POSES_HEADER = "# frame stamp_ns r11 r12 r13 tx r21 r22 r23 ty r31 r32 r33 tz (camera-to-map, optical frame)\n"


class DatasetError(ValueError):
    """A dataset folder that cannot be used; the message names the file and what is wrong."""


@dataclass
class RoundInfo:
    name: str
    split: str                      # "train" or "test"
    frames: list[int] = field(default_factory=list)
    stamps_ns: list[int] = field(default_factory=list)
    poses: list[Pose] = field(default_factory=list)


def write_poses(path: Path, frames, stamps_ns, poses: list[Pose]) -> None:
    lines = [POSES_HEADER]
    for f, s, p in zip(frames, stamps_ns, poses, strict=True):
        vals = " ".join(f"{v:.9f}" for v in p.as_matrix()[:3].ravel())
        lines.append(f"{int(f)} {int(s)} {vals}\n")
    path.write_text("".join(lines))


def read_poses(path: Path) -> tuple[list[int], list[int], list[Pose]]:
    frames, stamps, poses = [], [], []
    for n, line in enumerate(path.read_text().splitlines(), 1):
        if not line.strip() or line.startswith("#"):
            continue
        parts = line.split()
        if len(parts) != 14:
            raise DatasetError(f"{path}:{n}: expected 14 fields (frame stamp_ns + 3x4 pose), got {len(parts)}")
        try:
            m = np.array([float(v) for v in parts[2:]]).reshape(3, 4)
            poses.append(Pose.from_matrix(m))
            frames.append(int(parts[0]))
            stamps.append(int(parts[1]))
        except ValueError as e:
            raise DatasetError(f"{path}:{n}: {e}") from None
    return frames, stamps, poses


@dataclass
class Dataset:
    root: Path
    camera: PinholeCamera
    rounds: dict[str, RoundInfo]
    meta: dict

    def image_path(self, round_name: str, frame: int) -> Path:
        ext = self.meta.get("image_format", "jpg")
        return self.root / "rounds" / round_name / "images" / f"{frame:06d}.{ext}"

    def label_path(self, round_name: str, frame: int) -> Path:
        return self.root / "rounds" / round_name / "labels" / f"{frame:06d}.png"

    def image(self, round_name: str, frame: int) -> np.ndarray:
        """RGB (H, W, 3) uint8."""
        return _read(self.image_path(round_name, frame), cv2.IMREAD_COLOR)[..., ::-1].copy()

    def labels(self, round_name: str, frame: int) -> np.ndarray:
        return _read(self.label_path(round_name, frame), cv2.IMREAD_UNCHANGED)

    def labelled(self, round_name: str) -> list[int]:
        """Indices into the round's frames of those with a ground-truth label image (an import may lack some)."""
        r = self.rounds[round_name]
        return [k for k, f in enumerate(r.frames) if self.label_path(round_name, f).is_file()]

    def split(self, name: str) -> list[str]:
        return [r.name for r in self.rounds.values() if r.split == name]

    @property
    def map_path(self) -> Path:
        return self.root / "map"

    @classmethod
    def load(cls, root: Path) -> Dataset:
        root = Path(root)
        meta_file = root / "dataset.yaml"
        if not meta_file.is_file():
            raise DatasetError(f"{meta_file}: missing (not a dels3d dataset folder)")
        try:
            meta = yaml.safe_load(meta_file.read_text())
            if meta.get("format") != FORMAT or meta.get("version") != VERSION:
                raise DatasetError(f"{meta_file}: format/version is not {FORMAT} {VERSION}")
            c = meta["camera"]
            camera = PinholeCamera(float(c["fx"]), float(c["fy"]), float(c["cx"]), float(c["cy"]),
                                   int(c["width"]), int(c["height"]))
            rounds = {}
            for r in meta["rounds"]:
                name, split = str(r["name"]), str(r["split"])
                frames, stamps, poses = read_poses(root / "rounds" / name / "poses.txt")
                rounds[name] = RoundInfo(name, split, frames, stamps, poses)
        except (KeyError, TypeError, AttributeError, OSError) as e:
            raise DatasetError(f"{meta_file}: {type(e).__name__}: {e}") from None
        except ValueError as e:
            raise DatasetError(f"{meta_file}: {e}") from None
        return cls(root, camera, rounds, meta)


def _read(path: Path, flags: int) -> np.ndarray:
    img = cv2.imread(str(path), flags)
    if img is None:
        raise DatasetError(f"{path}: missing or not a readable image")
    return img


def write_frame(root: Path, round_name: str, frame: int, rgb: np.ndarray, labels: np.ndarray,
                jpeg_quality: int = 92) -> None:
    d = root / "rounds" / round_name
    cv2.imwrite(str(d / "images" / f"{frame:06d}.jpg"), rgb[..., ::-1], [cv2.IMWRITE_JPEG_QUALITY, jpeg_quality])
    cv2.imwrite(str(d / "labels" / f"{frame:06d}.png"), labels, [cv2.IMWRITE_PNG_COMPRESSION, 3])


def prepare_round(root: Path, round_name: str) -> None:
    for sub in ("images", "labels"):
        (root / "rounds" / round_name / sub).mkdir(parents=True, exist_ok=True)


META_KEYS = ("format", "version", "camera", "rounds")      # what write_meta writes itself; the rest is `extra`


def write_meta(root: Path, camera: PinholeCamera, rounds: list[RoundInfo], extra: dict) -> None:
    """The poses files, the split lists and dataset.yaml, last and whole (a reader never sees half of it)."""
    doc = {"format": FORMAT, "version": VERSION,
           "camera": {"fx": camera.fx, "fy": camera.fy, "cx": camera.cx, "cy": camera.cy,
                      "width": camera.width, "height": camera.height},
           "rounds": [{"name": r.name, "split": r.split, "frames": len(r.frames)} for r in rounds], **extra}
    (root / "splits").mkdir(parents=True, exist_ok=True)
    for r in rounds:
        write_poses(root / "rounds" / r.name / "poses.txt", r.frames, r.stamps_ns, r.poses)
    for split in ("train", "test"):
        lines = [f"{r.name}/{f:06d}\n" for r in rounds if r.split == split for f in r.frames]
        (root / "splits" / f"{split}.txt").write_text("".join(lines))
    (root / "dataset.yaml.partial").write_text(yaml.safe_dump(doc, sort_keys=False))
    (root / "dataset.yaml.partial").replace(root / "dataset.yaml")
