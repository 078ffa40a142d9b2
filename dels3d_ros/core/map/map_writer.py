"""A map folder written while its points stream in: each chunk is thinned and spilled to per-tile files on
disk, and each tile is finished on its own, so memory follows the chunk and the largest tile, not the map.

The result equals `SemanticMap.from_points` on the whole (thinned) cloud: voxels and tiles are cells of one
global grid in the map frame's float32 coordinates, and a voxel keeps its first point in input order. Only the
splat sizes (Eq. 2) are estimated from a per-tile subsample. Nothing is visible at `out` until `finish`
renames the finished folder there.
"""

from __future__ import annotations

import logging
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..labels import DEFAULT_TABLE, ClassTable, LabelMapping
from .lod import lod_order
from .road_prior import closed_block, closing_reach, road_cells
from .semantic_map import (
    FLOAT32_MM,
    PLY_DTYPE,
    SemanticMap,
    Tile,
    check_points,
    choose_origin,
    class_distances,
    estimate_point_spacing,
    read_ply,
    road_block_cells,
    splat_sizes_from_distances,
    tile_id,
    tile_index,
    voxel_downsample,
    write_road_block,
    write_tile,
)

log = logging.getLogger(__name__)
SPACING_TILES = 16          # estimate_point_spacing's max_tiles: only these tiles are read back


@dataclass(frozen=True)
class MapWriterConfig:
    tile_size: float = 40.0
    voxel: float = 0.05                 # metres; 0 keeps every point
    road_resolution: float = 0.05
    road_fill_gaps: float = 0.3         # metres of gap closed between road cells (road_prior.close_gaps)
    classes: ClassTable = DEFAULT_TABLE
    splat_samples_per_tile: int = 2000  # per class and tile, for Eq. 2's mean distances


@dataclass(frozen=True)
class WrittenMap:
    header: SemanticMap      # classes, splat sizes, road grid, origin, spacing; no tiles
    points: int
    tiles: int


class StreamingMapWriter:
    """add() chunks of survey-frame points, then finish(): the map folder at `out` (an existing one is refused,
    or with `replace` swapped for the new one once it is complete)."""

    def __init__(self, out: Path, config: MapWriterConfig = MapWriterConfig(), origin: np.ndarray | None = None,
                 camera_positions: np.ndarray | None = None, replace: bool = False):
        self.out, self.config = Path(out), config
        road_block_cells(config.tile_size, config.road_resolution)
        if self.out.exists() and not replace:
            raise FileExistsError(f"{self.out}: exists (not replaced)")
        self.origin = None if origin is None else np.asarray(origin, np.float64)
        self._cameras = None if camera_positions is None else np.asarray(camera_positions, np.float64)
        self.out.parent.mkdir(parents=True, exist_ok=True)
        self._stage = Path(tempfile.mkdtemp(prefix=f".{self.out.name}.partial-", dir=self.out.parent))
        (self._stage / "spill").mkdir()
        self.points_added = 0
        self._far_warned = False

    def add(self, xyz: np.ndarray, labels: np.ndarray, where: str = "points") -> None:
        """One chunk: (N, 3) coordinates in the survey's frame (float64 for UTM) and (N,) class ids."""
        labels = np.asarray(labels, np.uint8)
        check_points(np.asarray(xyz), labels, self.config.classes, where)
        if not len(labels):
            return
        if self.origin is None:
            self.origin = choose_origin(xyz, self.config.tile_size)
        local = (np.asarray(xyz, np.float64) - self.origin).astype(np.float32)
        if not self._far_warned and np.abs(local).max() > FLOAT32_MM:
            self._far_warned = True
            log.warning("%s: points lie up to %.0f m from the map origin %s: float32 holds them to worse than 1 mm "
                        "(give an origin nearer the data)", where, float(np.abs(local).max()), self.origin.tolist())
        local, labels = voxel_downsample(local, labels, self.config.voxel)
        self.points_added += len(labels)
        cell = np.floor(local[:, :2].astype(np.float64) / self.config.tile_size).astype(np.int64)
        order = np.lexsort((cell[:, 1], cell[:, 0]))
        cell = cell[order]
        starts = np.flatnonzero(np.r_[True, np.any(cell[1:] != cell[:-1], axis=1)])
        records = np.empty(len(order), PLY_DTYPE)
        records["x"], records["y"], records["z"] = local[order].T
        records["label"] = labels[order]
        for s, e in zip(starts, np.r_[starts[1:], len(order)], strict=True):
            with open(self._stage / "spill" / f"{tile_id(*cell[s].tolist())}.bin", "ab") as f:
                records[s:e].tofile(f)

    def finish(self, frame_id: str = "map") -> WrittenMap:
        """Finish every tile, write map.yaml and move the folder to `out` (replacing one there if asked)."""
        spills = sorted((self._stage / "spill").glob("*.bin"))
        if not spills:
            self.abort()
            raise ValueError(f"{self.out}: no point to write a map of")
        (self._stage / "tiles").mkdir()
        (self._stage / "road-spill").mkdir()
        index, sizes_of, distances = [], {}, {}
        # the cameras in the map frame, one tree for every tile's Eq. 2 distances
        cameras = None if self._cameras is None else cKDTree(self._cameras - self.origin)
        for path in spills:
            tile = self._finish_tile(path)
            index.append(write_tile(self._stage, tile, self.config.tile_size))
            sizes_of[tile.id] = len(tile.labels)
            spill_road_cells(self._stage / "road-spill", road_cells(tile.xyz, tile.labels, self.config.classes,
                                                                    self.config.road_resolution), self._block_cells)
            if cameras is not None:
                add_distances(distances, tile, cameras, self.config.splat_samples_per_tile)
            path.unlink()
        shutil.rmtree(self._stage / "spill")
        header = write_header(self._stage, index, sizes_of, distances, self.config, self.origin, frame_id)
        move_into_place(self._stage, self.out)
        return WrittenMap(header, sum(sizes_of.values()), len(sizes_of))

    @property
    def _block_cells(self) -> int:
        return road_block_cells(self.config.tile_size, self.config.road_resolution)

    def abort(self) -> None:
        """Remove what was staged; `out` is left as it was."""
        shutil.rmtree(self._stage, ignore_errors=True)

    def _finish_tile(self, path: Path) -> Tile:
        rec = np.fromfile(path, PLY_DTYPE)
        xyz = np.stack([rec["x"], rec["y"], rec["z"]], axis=1)
        xyz, labels = voxel_downsample(xyz, rec["label"], self.config.voxel)    # a voxel across chunks
        order = lod_order(xyz, seed=len(labels))
        return Tile(path.stem, np.ascontiguousarray(xyz[order]), np.ascontiguousarray(labels[order]))

    def __enter__(self) -> StreamingMapWriter:
        return self

    def __exit__(self, exc_type, *_) -> None:
        if exc_type is not None:
            self.abort()


def add_distances(acc: dict[int, tuple[float, int]], tile: Tile, cameras: cKDTree, samples: int) -> None:
    """Eq. 2's running sums per class: the tile's subsampled distances to the nearest camera."""
    for c, (mean, n) in class_distances(tile.xyz, tile.labels, cameras, samples).items():
        total, count = acc.get(c, (0.0, 0))
        acc[c] = (total + mean * n, count + n)


def write_header(folder: Path, index: list[dict], sizes_of: dict[str, int], distances: dict[int, tuple[float, int]],
                 config: MapWriterConfig, origin: np.ndarray, frame_id: str = "map") -> SemanticMap:
    """Given a folder of written tiles and spilled road cells: the road blocks, point spacing (from the largest
    tiles, read back), splat sizes (Eq. 2 from the sums) and map.yaml; the header."""
    index.sort(key=lambda e: e["id"])
    has_road = add_road_blocks(folder, index, config)
    largest = sorted(sizes_of, key=lambda t: (-sizes_of[t], t))[:SPACING_TILES]   # estimate_point_spacing's
    spacing = estimate_point_spacing(Tile(t, *read_ply(folder / "tiles" / f"{t}.ply")) for t in largest)
    sizes = splat_sizes_from_distances({c: total / n for c, (total, n) in sorted(distances.items())})
    header = SemanticMap({}, float(config.tile_size), config.classes, sizes, None, frame_id, spacing, origin,
                         road_resolution=config.road_resolution if has_road else 0.0)
    header.write_index(folder, index)
    return header


def move_into_place(stage: Path, out: Path) -> None:
    """The finished folder renamed to `out`; one there is replaced only once the new one is complete."""
    if out.exists():
        old = out.with_name(f".{out.name}.old")
        shutil.rmtree(old, ignore_errors=True)
        out.rename(old)
        stage.rename(out)
        shutil.rmtree(old)
    else:
        stage.rename(out)


def spill_road_cells(spill: Path, cells: np.ndarray, block_cells: int, part: str = "") -> None:
    """Append road cells (N, 2) to their blocks' spill files (`part` names a writer's own files)."""
    # int32 halves what the cells hold (a cell index fits it for 100 000 km at 5 cm)
    cells = np.asarray(cells).astype(np.int32)
    block = cells // block_cells
    for b in np.unique(block, axis=0):
        with open(spill / f"{tile_id(*b.tolist())}{part}.bin", "ab") as f:
            cells[np.all(block == b, axis=1)].tofile(f)


def add_road_blocks(folder: Path, index: list[dict], config: MapWriterConfig) -> bool:
    """Each indexed tile's road block, closed over its neighbours' spilled cells (road_prior.closed_block) so it
    equals the whole map's grid's; writes the files, adds `road` to the entries, removes the spill. False (said
    once) when the map has no road cell."""
    spill = folder / "road-spill"
    n = road_block_cells(config.tile_size, config.road_resolution)
    if closing_reach(config.road_resolution, config.road_fill_gaps) > n:
        raise ValueError(f"road_fill_gaps {config.road_fill_gaps} m reaches past a tile of {n} road cells")
    files: dict[str, list[Path]] = {}
    for f in spill.glob("*.bin"):
        files.setdefault(f.stem.split(".")[0], []).append(f)
    found = False
    for entry in index:
        ix, iy = tile_index(entry["id"])
        near = [f for dx in (-1, 0, 1) for dy in (-1, 0, 1) for f in files.get(tile_id(ix + dx, iy + dy), [])]
        if not near:
            continue
        cells = np.concatenate([np.fromfile(f, np.int32).reshape(-1, 2) for f in near])
        block = closed_block((ix, iy), cells, n, config.road_resolution, config.road_fill_gaps)
        if block.any():
            entry["road"] = write_road_block(folder, entry["id"], block)
            found = True
    shutil.rmtree(spill)
    if not found:
        log.warning("the map has no road-class points (%s): it is written without a road prior and served with "
                    "it off", ", ".join(c.name for c in config.classes.classes if c.is_road))
    return found


def map_from_files(files: list[Path], out: Path, mapping: LabelMapping | None = None, label_field: str | None = None,
                   config: MapWriterConfig = MapWriterConfig(), origin: np.ndarray | None = None,
                   replace: bool = False, progress=lambda n: None) -> WrittenMap:
    """A map folder from point cloud files (point_clouds.read_chunks), their class ids through `mapping` (none:
    they are this table's ids); points mapped to void are left out. progress(n) after each chunk of n points."""
    from .point_clouds import check_cloud_file, declared_origin, read_chunks

    for path in files:
        check_cloud_file(path)
    if origin is None and files:
        origin = declared_origin(files[0], config.tile_size)
    with StreamingMapWriter(out, config, origin, replace=replace) as writer:
        for path in files:
            for xyz, ids in read_chunks(path, label_field):
                labels = mapping(ids, str(path)) if mapping is not None else _own_ids(ids, str(path))
                keep = labels > 0
                writer.add(xyz[keep], labels[keep], str(path))
                progress(len(ids))
        return writer.finish()


def _own_ids(ids: np.ndarray, where: str) -> np.ndarray:
    if len(ids) and (ids.min() < 0 or ids.max() > 255):
        raise ValueError(f"{where}: label ids {int(ids.min())}..{int(ids.max())} are not this map's class ids "
                         "(0..255): give --class-map")
    return ids.astype(np.uint8)
