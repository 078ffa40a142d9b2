"""Labelled point clouds from the files surveys come in, read in chunks: PLY of any field layout (plyfile,
memory-mapped), PCD (Open3D; one file at a time) and LAS/LAZ (laspy with lazrs, streamed).

Each reader yields (xyz float64 (N, 3), labels int64 (N,)) in the file's own coordinates and class ids.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from ..labels import color_keys
from .semantic_map import FLOAT32_MM, MapFormatError

LABEL_FIELDS = ("label", "semantic", "class", "classification")   # tried in this order when none is named
# Open3D reads a PCD's rgb/rgba field as "colors": labels coded as colours come out as color_keys (r<<16|g<<8|b)
CHUNK = 2_000_000
Chunk = tuple[np.ndarray, np.ndarray]


def _label_field(path: Path, names, label_field: str | None) -> str:
    names = list(names)
    if label_field is not None:
        if label_field not in names:
            raise MapFormatError(f"{path}: no field {label_field!r} (has {names})")
        return label_field
    found = next((n for n in LABEL_FIELDS if n in names), None)
    if found is None:
        raise MapFormatError(f"{path}: no label field (has {names}; name one with --label-field)")
    return found


def read_ply_chunks(path: Path, label_field: str | None = None, chunk: int = CHUNK) -> Iterator[Chunk]:
    import plyfile

    try:
        v = plyfile.PlyData.read(str(path))["vertex"]    # binary files are memory-mapped
    except (OSError, ValueError, KeyError, plyfile.PlyParseError) as e:
        raise MapFormatError(f"{path}: not a readable PLY point cloud: {e}") from None
    names = [p.name for p in v.properties]
    for axis in "xyz":
        if axis not in names:
            raise MapFormatError(f"{path}: no field {axis!r} (has {names})")
    field = _label_field(path, names, label_field)
    for s in range(0, v.count, chunk):
        d = v.data[s:s + chunk]
        yield np.stack([d["x"], d["y"], d["z"]], 1).astype(np.float64), np.asarray(d[field]).astype(np.int64)


def read_pcd_chunks(path: Path, label_field: str | None = None, chunk: int = CHUNK) -> Iterator[Chunk]:
    import open3d as o3d

    cloud = o3d.t.io.read_point_cloud(str(path))
    names = [k for k in cloud.point if k != "positions"]   # Open3D names x y z "positions", keeps other fields
    if "positions" not in cloud.point or not len(cloud.point["positions"]):
        raise MapFormatError(f"{path}: not a readable PCD with fields x y z")
    field = _label_field(path, names, label_field)
    xyz = cloud.point["positions"].numpy()
    values = cloud.point[field].numpy().reshape(len(xyz), -1)
    labels = color_keys(values[:, :3]) if field == "colors" else values[:, 0]
    for s in range(0, len(xyz), chunk):
        yield xyz[s:s + chunk].astype(np.float64), labels[s:s + chunk].astype(np.int64)


def read_las_chunks(path: Path, label_field: str | None = None, chunk: int = CHUNK) -> Iterator[Chunk]:
    import laspy

    try:
        reader = laspy.open(str(path))
    except (OSError, laspy.errors.LaspyException) as e:
        raise MapFormatError(f"{path}: not a readable LAS/LAZ file: {e}") from None
    with reader:
        field = _label_field(path, reader.header.point_format.dimension_names, label_field)
        for points in reader.chunk_iterator(chunk):
            yield (np.stack([points.x, points.y, points.z], 1).astype(np.float64),
                   np.asarray(points[field]).astype(np.int64))


READERS = {".ply": read_ply_chunks, ".pcd": read_pcd_chunks, ".las": read_las_chunks, ".laz": read_las_chunks}


def check_cloud_file(path: Path) -> None:
    """MapFormatError unless `path` is a file of a format read here."""
    path = Path(path)
    if not path.is_file():
        raise MapFormatError(f"{path}: missing")
    if path.suffix.lower() not in READERS:
        raise MapFormatError(f"{path}: unknown point cloud format {path.suffix!r} (one of {sorted(READERS)})")


def read_chunks(path: Path, label_field: str | None = None, chunk: int = CHUNK) -> Iterator[Chunk]:
    """The file's points in chunks, by its extension (.ply, .pcd, .las, .laz)."""
    check_cloud_file(path)
    return READERS[Path(path).suffix.lower()](Path(path), label_field, chunk)


def declared_origin(path: Path, tile_size: float) -> np.ndarray | None:
    """The offset a file declares for its coordinates (LAS/LAZ header offsets) on the tile grid, when its
    coordinates need one (further than float32's millimetre range); else None."""
    if Path(path).suffix.lower() not in (".las", ".laz"):
        return None
    import laspy

    with laspy.open(str(path)) as reader:
        offsets = np.asarray(reader.header.offsets, np.float64)
        far = np.abs(np.r_[reader.header.mins, reader.header.maxs]).max() > FLOAT32_MM
    return np.array([*(np.round(offsets[:2] / tile_size) * tile_size), 0.0]) if far else None
