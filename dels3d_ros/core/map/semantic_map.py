"""The semantic 3D map: labelled points in square XY tiles, stored as a folder.

    MAP/map.yaml            frame, class table, tile size, point spacing, splat sizes, road resolution, tile index
    MAP/tiles/<id>.ply      binary PLY, x y z float32 + label uint8 (Open3D, PCL, CloudCompare read it)
    MAP/tiles/<id>.road.npy the tile's road prior cells (road_prior.py), packed bits; only for tiles with road
    MAP/road_grid.npz       older maps: the whole road prior in one raster (still read)

Tile ids are "<ix>_<iy>", the tile cell covering x in [ix*size, (ix+1)*size), same for y.
Points inside a tile are in level-of-detail order (core/map/lod.py; map.yaml says `point_order: lod`);
a map without that field is put in that order when loaded.
"""

from __future__ import annotations

import logging
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import plyfile
import yaml
from scipy.spatial import cKDTree

from ..labels import DEFAULT_TABLE, ClassTable
from .lod import lod_order
from .road_prior import RoadGrid, pack_block, road_cells, road_ids, unpack_block

log = logging.getLogger(__name__)
FORMAT = "dels3d-map"
VERSION = 1
SPLAT_RANGE = (0.025, 0.05)   # metres, the paper's absolute range of splat sizes (Sec. 4.1)
# The default splat range in units of the map's point spacing, chosen by measurement (README, "Splat sizes").
SPLAT_RANGE_PER_SPACING = (0.5, 1.0)
PLY_DTYPE = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "u1")])


class MapFormatError(ValueError):
    """A map folder that cannot be used; the message names the file and the field."""


@dataclass(eq=False)
class Tile:
    id: str
    xyz: np.ndarray       # (N, 3) float32
    labels: np.ndarray    # (N,) uint8

    @property
    def index(self) -> tuple[int, int]:
        ix, iy = self.id.split("_")
        return int(ix), int(iy)

    def cell_bounds(self, tile_size: float) -> tuple[float, float, float, float]:
        ix, iy = self.index
        return ix * tile_size, iy * tile_size, (ix + 1) * tile_size, (iy + 1) * tile_size

    def bounds(self, tile_size: float) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) corners: the tile cell in x, y and the points' extent in z."""
        x0, y0, x1, y1 = self.cell_bounds(tile_size)
        z = self.xyz[:, 2]
        z0, z1 = (float(z.min()), float(z.max())) if len(z) else (0.0, 0.0)
        return np.array([x0, y0, z0]), np.array([x1, y1, z1])


def tile_id(ix: int, iy: int) -> str:
    return f"{ix}_{iy}"


def tile_index(tid: str) -> tuple[int, int]:
    ix, iy = tid.split("_")
    return int(ix), int(iy)


@dataclass(frozen=True)
class TileEntry:
    """A tile as map.yaml lists it: enough to place and count it without reading its file."""

    id: str
    file: Path
    points: int
    lo: tuple[float, float, float]
    hi: tuple[float, float, float]
    road: Path | None = None          # the tile's road block file, if it has road


def split_into_tiles(xyz: np.ndarray, labels: np.ndarray, tile_size: float) -> dict[str, Tile]:
    """Group points into square XY tiles (one sort, no per-point Python), each tile in LOD order."""
    cell = np.floor(xyz[:, :2] / tile_size).astype(np.int64)
    lo = cell.min(axis=0)
    ny = int(cell[:, 1].max() - lo[1]) + 1
    key = (cell[:, 0] - lo[0]) * ny + (cell[:, 1] - lo[1])
    order = np.argsort(key, kind="stable")
    key_sorted = key[order]
    starts = np.flatnonzero(np.r_[True, key_sorted[1:] != key_sorted[:-1]])
    ends = np.r_[starts[1:], len(order)]
    xyz32 = np.ascontiguousarray(xyz, dtype=np.float32)
    tiles = {}
    for s, e in zip(starts.tolist(), ends.tolist(), strict=False):
        idx = order[s:e]
        idx = idx[lod_order(xyz32[idx], seed=e - s)]
        k = int(key_sorted[s])
        tid = tile_id(int(lo[0]) + k // ny, int(lo[1]) + k % ny)
        tiles[tid] = Tile(tid, xyz32[idx], labels[idx])
    return tiles


def splat_sizes(xyz: np.ndarray, labels: np.ndarray, camera_positions: np.ndarray,
                size_range: tuple[float, float] = SPLAT_RANGE, max_samples: int = 200_000) -> dict[int, float]:
    """Class splat sizes, paper Eq. 2, from the points' distances to the nearest ground-truth camera centre."""
    tree = cKDTree(np.asarray(camera_positions, dtype=np.float64))
    means = {c: d for c, (d, _) in class_distances(xyz, labels, tree, max_samples).items()}
    return splat_sizes_from_distances(means, size_range)


def class_distances(xyz: np.ndarray, labels: np.ndarray, cameras: cKDTree,
                    max_samples: int = 200_000) -> dict[int, tuple[float, int]]:
    """Per class: (mean distance of its points to the nearest camera centre, a KD-tree of them; its points)."""
    out = {}
    for c in np.unique(labels).tolist():
        idx = np.flatnonzero(labels == c)
        sample = idx[:: max(1, len(idx) // max_samples)]   # an even subsample estimates the mean
        out[c] = (float(cameras.query(xyz[sample].astype(np.float64))[0].mean()), len(idx))
    return out


def splat_sizes_from_distances(mean_dist: dict[int, float],
                               size_range: tuple[float, float] = SPLAT_RANGE) -> dict[int, float]:
    """Eq. 2: s_c grows with class c's mean distance to the cameras, mapped linearly onto size_range (m)."""
    d = np.array(list(mean_dist.values()))
    lo, hi = size_range
    span = d.max() - d.min() if len(d) else 0.0
    scale = (d - d.min()) / span if span > 0 else np.full_like(d, 0.5)
    return {c: float(lo + s * (hi - lo)) for c, s in zip(mean_dist, scale, strict=False)}


def estimate_point_spacing(tiles: Iterable[Tile], samples_per_tile: int = 2000, max_tiles: int = 16,
                           k: int = 32) -> float:
    """The map's sample spacing (m) on its surfaces: 1 / sqrt(points per m^2), from the distance r_k to the
    k-th neighbour (k = density * pi r_k^2), median over an even sample of up to max_tiles of the largest tiles.
    Unlike the nearest-neighbour distance it is not fooled by scan lines sampled densely along themselves."""
    tiles = sorted((t for t in tiles if len(t.labels) > k), key=lambda t: (-len(t.labels), t.id))[:max_tiles]
    if not tiles:
        return 0.0
    r = []
    for t in tiles:
        tree = cKDTree(t.xyz.astype(np.float64))
        sample = t.xyz[:: max(1, len(t.xyz) // samples_per_tile)].astype(np.float64)
        r.append(tree.query(sample, k=k + 1)[0][:, k])
    return float(np.median(np.concatenate(r)) * np.sqrt(np.pi / k))


def splat_range_for_spacing(spacing: float) -> tuple[float, float]:
    """The renderer's default splat range for a map of this point spacing (the paper's range when unknown)."""
    if not spacing > 0:
        return SPLAT_RANGE
    return SPLAT_RANGE_PER_SPACING[0] * spacing, SPLAT_RANGE_PER_SPACING[1] * spacing


@dataclass(eq=False)
class SemanticMap:
    tiles: dict[str, Tile]
    tile_size: float
    classes: ClassTable = DEFAULT_TABLE
    splat_sizes: dict[int, float] = field(default_factory=dict)
    road_grid: RoadGrid | None = None
    frame_id: str = "map"
    point_spacing: float = 0.0     # metres, the sample spacing on the surfaces (estimate_point_spacing); 0 = unknown
    # the map frame's origin in the frame it was surveyed in (UTM/ENU), m: points, tiles and poses are the map
    # frame's, numbers small enough for float32 to hold millimetres
    origin: np.ndarray = field(default_factory=lambda: np.zeros(3))
    # map.yaml's index when the tiles are read on demand (map_store.open_map); empty for a map held whole
    entries: dict[str, TileEntry] = field(default_factory=dict)
    road_resolution: float = 0.0   # metres of a road prior cell; 0: the map has no road prior
    _road_blocks: dict | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.road_grid is not None and not self.road_resolution:
            self.road_resolution = self.road_grid.resolution

    @property
    def has_road(self) -> bool:
        return self.road_resolution > 0

    @property
    def road_block_cells(self) -> int:
        return road_block_cells(self.tile_size, self.road_resolution)

    def road_block(self, tid: str) -> np.ndarray | None:
        """Tile tid's road prior cells, (n, n) bool (row = y), or None where it has no road: read from the tile's
        file when the map is read on demand, cut from the whole grid when it is held."""
        if self.road_grid is not None:
            if self._road_blocks is None:
                self._road_blocks = self.road_grid.blocks(self.road_block_cells)
            return self._road_blocks.get(tile_index(tid))
        entry = self.entries.get(tid)
        if entry is None or entry.road is None:
            return None
        return read_road_block(entry.road, self.road_block_cells)

    @property
    def default_splat_range(self) -> tuple[float, float]:
        return splat_range_for_spacing(self.point_spacing)

    @classmethod
    def from_points(cls, xyz: np.ndarray, labels: np.ndarray, tile_size: float = 50.0,
                    classes: ClassTable = DEFAULT_TABLE, camera_positions: np.ndarray | None = None,
                    road_resolution: float = 0.05, origin: np.ndarray | None = None) -> SemanticMap:
        """Tile a labelled cloud, build its road grid and (given camera centres) its splat sizes. Points and
        camera centres are in the survey's frame (float64 for UTM-sized ones) and are stored relative to
        `origin` (default: choose_origin's)."""
        check_points(xyz, labels, classes, "points")
        origin = choose_origin(xyz, tile_size) if origin is None else np.asarray(origin, np.float64)
        if np.any(origin):
            xyz = np.asarray(xyz, np.float64) - origin
            camera_positions = None if camera_positions is None else np.asarray(camera_positions) - origin
        sizes = splat_sizes(xyz, labels, camera_positions) if camera_positions is not None else {}
        grid = road_grid_or_none(road_cells(xyz, labels, classes, road_resolution), road_resolution, classes)
        if grid is not None:
            road_block_cells(tile_size, road_resolution)      # refused now, not when it is saved
        tiles = split_into_tiles(xyz, labels, tile_size)
        return cls(tiles, float(tile_size), classes, sizes, grid, point_spacing=estimate_point_spacing(tiles.values()),
                   origin=origin)

    @property
    def num_points(self) -> int:
        return sum(self.tile_points(t) for t in self.tiles)

    def tile_points(self, tid: str) -> int:
        return self.entries[tid].points if self.entries else len(self.tiles[tid].labels)

    def tile_bounds(self, tid: str) -> tuple[np.ndarray, np.ndarray]:
        """(min, max) corners of the tile (Tile.bounds), from the index when the tiles are read on demand."""
        if self.entries:
            return np.array(self.entries[tid].lo), np.array(self.entries[tid].hi)
        return self.tiles[tid].bounds(self.tile_size)

    def points(self) -> tuple[np.ndarray, np.ndarray]:
        """All points, concatenated in tile-id order."""
        tiles = [self.tiles[k] for k in sorted(self.tiles)]
        return np.concatenate([t.xyz for t in tiles]), np.concatenate([t.labels for t in tiles])

    def bounds(self) -> tuple[np.ndarray, np.ndarray]:
        if self.entries:            # the index's (the cells' x, y; the points' z)
            return (np.min([e.lo for e in self.entries.values()], axis=0),
                    np.max([e.hi for e in self.entries.values()], axis=0))
        xyz_lo = np.min([t.xyz.min(axis=0) for t in self.tiles.values()], axis=0)
        xyz_hi = np.max([t.xyz.max(axis=0) for t in self.tiles.values()], axis=0)
        return xyz_lo.astype(np.float64), xyz_hi.astype(np.float64)

    def tiles_in_radius(self, center_xy, radius: float) -> list[str]:
        """Ids of the tiles whose XY cell intersects the disc (center, radius), sorted."""
        cx, cy = (float(v) for v in center_xy[:2])
        if not (np.isfinite(cx) and np.isfinite(cy)):
            raise ValueError(f"tile query: center must be finite, got ({cx}, {cy})")
        if not (np.isfinite(radius) and radius >= 0):
            raise ValueError(f"tile query: radius must be finite and >= 0, got {radius}")
        ids = sorted(self.tiles)
        idx = np.array([tile_index(k) for k in ids], dtype=np.float64).reshape(-1, 2)
        lo, hi = idx * self.tile_size, (idx + 1) * self.tile_size
        c = np.array([cx, cy])
        gap = np.maximum(np.maximum(lo - c, c - hi), 0.0)
        inside = np.hypot(gap[:, 0], gap[:, 1]) <= radius
        return [k for k, keep in zip(ids, inside, strict=False) if keep]

    def save(self, path: Path) -> None:
        path = Path(path)
        (path / "tiles").mkdir(parents=True, exist_ok=True)
        self.write_index(path, [write_tile(path, self.tiles[tid], self.tile_size, self.road_block(tid))
                                for tid in sorted(self.tiles)])

    def write_index(self, path: Path, index: list[dict]) -> None:
        """map.yaml for tiles (and road blocks) already written (write_tile's entries)."""
        doc = {
            "format": FORMAT, "version": VERSION, "frame_id": self.frame_id,
            "tile_size": self.tile_size, "point_spacing": round(float(self.point_spacing), 5),
            "classes": self.classes.to_records(),
            "splat_sizes": {int(k): round(float(v), 6) for k, v in sorted(self.splat_sizes.items())},
            "road_resolution": float(self.road_resolution) if self.has_road else None,
            "point_order": "lod",
            "origin": [float(v) for v in self.origin],
            "tiles": index,
        }
        (path / "map.yaml").write_text(yaml.safe_dump(doc, sort_keys=False))

    @classmethod
    def load(cls, path: Path) -> SemanticMap:
        """Read and validate a whole map folder; MapFormatError names the file and field at fault."""
        return _load_map(Path(path))


def write_tile(path: Path, tile: Tile, tile_size: float, road: np.ndarray | None = None) -> dict:
    """The tile's PLY (and road block) in MAP/tiles/ and its map.yaml index entry."""
    write_ply(path / "tiles" / f"{tile.id}.ply", tile.xyz, tile.labels)
    lo, hi = tile.bounds(tile_size)
    entry = {"id": tile.id, "file": f"tiles/{tile.id}.ply", "points": len(tile.labels),
             "bounds": [round(float(v), 4) for v in (*lo, *hi)]}
    if road is not None:
        entry["road"] = write_road_block(path, tile.id, road)
    return entry


def write_road_block(path: Path, tid: str, block: np.ndarray) -> str:
    """A tile's road block as MAP/tiles/<id>.road.npy (packed bits); its map.yaml name."""
    name = f"tiles/{tid}.road.npy"
    np.save(path / name, pack_block(block), allow_pickle=False)
    return name


def read_road_block(file: Path, block_cells: int) -> np.ndarray:
    """A tile's road block; MapFormatError naming the file when it is unreadable or of the wrong size."""
    try:
        bits = np.load(file, allow_pickle=False)
    except (OSError, ValueError) as e:
        raise MapFormatError(f"{file}: not a road block: {e}") from None
    try:
        return unpack_block(bits, block_cells, str(file))
    except ValueError as e:
        raise MapFormatError(str(e)) from None


def road_block_cells(tile_size: float, resolution: float) -> int:
    """Road cells along a tile's edge; ValueError unless the tile is a whole number of cells."""
    n = int(round(tile_size / resolution))
    if n < 1 or abs(n * resolution - tile_size) > 1e-6 * tile_size:
        raise ValueError(f"tile size {tile_size} m is not a whole number of road cells of {resolution} m")
    return n


def check_points(xyz: np.ndarray, labels: np.ndarray, classes: ClassTable, where: str) -> None:
    """Reject NaN/inf coordinates and labels outside the class table, naming `where`."""
    if xyz.ndim != 2 or xyz.shape[1] != 3 or labels.shape != (len(xyz),):
        raise MapFormatError(f"{where}: expected (N, 3) coordinates and (N,) labels, "
                             f"got {xyz.shape} and {labels.shape}")
    bad = ~np.isfinite(xyz).all(axis=1)
    if bad.any():
        raise MapFormatError(f"{where}: field x/y/z: {int(bad.sum())} points have NaN or inf "
                             f"coordinates (first at index {int(np.argmax(bad))})")
    unknown = ~classes.valid_mask(labels)
    if unknown.any():
        raise MapFormatError(f"{where}: field label: ids {sorted(set(labels[unknown].tolist()))[:10]} "
                             "are not in the class table")


def write_ply(path: Path, xyz: np.ndarray, labels: np.ndarray) -> None:
    v = np.empty(len(labels), dtype=PLY_DTYPE)
    v["x"], v["y"], v["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    v["label"] = labels
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")], text=False, byte_order="<").write(str(path))


def read_ply(path: Path) -> tuple[np.ndarray, np.ndarray]:
    """x, y, z float32 and label uint8 from a PLY; MapFormatError when the fields differ."""
    try:
        ply = plyfile.PlyData.read(str(path))
        v = ply["vertex"].data
    except (OSError, ValueError, KeyError, plyfile.PlyParseError) as e:
        raise MapFormatError(f"{path}: not a readable PLY point cloud: {e}") from None
    for name, dt in PLY_DTYPE.fields.items():
        if name not in v.dtype.names:
            raise MapFormatError(f"{path}: field {name}: missing (has {list(v.dtype.names)})")
        if v.dtype[name].base != dt[0].base:
            raise MapFormatError(f"{path}: field {name}: type {v.dtype[name].base}, expected {dt[0].base}")
    xyz = np.stack([v["x"], v["y"], v["z"]], axis=1).astype(np.float32)
    return xyz, np.asarray(v["label"], dtype=np.uint8)


_KEYS = {"format", "version", "frame_id", "tile_size", "point_spacing", "classes", "splat_sizes", "road_grid",
         "road_resolution", "point_order", "origin", "tiles"}
FLOAT32_MM = 8192.0     # metres from the origin where float32's step reaches 1 mm (2^13 * 2^-23)
_TILE_KEYS = {"id", "file", "points", "bounds", "road"}


def _field(doc: dict, key: str, types, where: str):
    if key not in doc:
        raise MapFormatError(f"{where}: field {key}: missing")
    value = doc[key]
    types = types if isinstance(types, tuple) else (types,)
    # YAML's true/false load as bool, a subclass of int: never accept them as numbers.
    if not isinstance(value, types) or (isinstance(value, bool) and bool not in types):
        names = "/".join(t.__name__ for t in types)
        raise MapFormatError(f"{where}: field {key}: expected {names}, got {type(value).__name__} {value!r:.60}")
    return value


def _check_keys(doc: dict, allowed: Iterable[str], where: str) -> None:
    unknown = sorted(set(doc) - set(allowed))
    if unknown:
        raise MapFormatError(f"{where}: unknown keys {unknown} (allowed: {sorted(allowed)})")


def _map_doc(path: Path) -> dict:
    """map.yaml, checked to be a map of this format and version."""
    meta = path / "map.yaml"
    if not path.is_dir():
        raise MapFormatError(f"{path}: map folder does not exist")
    if not meta.is_file():
        raise MapFormatError(f"{meta}: missing (a map folder holds map.yaml and tiles/)")
    try:
        doc = yaml.safe_load(meta.read_text())
    except yaml.YAMLError as e:
        raise MapFormatError(f"{meta}: not valid YAML: {e}") from None
    if not isinstance(doc, dict):
        raise MapFormatError(f"{meta}: expected a mapping at the top level")
    where = str(meta)
    _check_keys(doc, _KEYS, where)
    if _field(doc, "format", str, where) != FORMAT:
        raise MapFormatError(f"{where}: field format: expected {FORMAT!r}, got {doc['format']!r}")
    if _field(doc, "version", int, where) != VERSION:
        raise MapFormatError(f"{where}: field version: {doc['version']} is not supported (expected {VERSION})")
    return doc


def map_origin(path: Path) -> np.ndarray:
    """The map folder's origin (map.yaml field origin; zeros when absent)."""
    return _origin(_map_doc(Path(path)), str(Path(path) / "map.yaml"))


def map_tile_points(path: Path) -> Iterator[tuple[str, np.ndarray, np.ndarray]]:
    """Each tile of a map folder as (its file, xyz float32 in the map frame, labels), read one at a time."""
    path = Path(path)
    for i, entry in enumerate(_field(_map_doc(path), "tiles", list, str(path / "map.yaml"))):
        file = path / _field(entry, "file", str, f"{path / 'map.yaml'}: tiles[{i}]")
        yield (str(file), *read_ply(file))


def _origin(doc: dict, where: str) -> np.ndarray:
    origin = np.asarray(doc.get("origin", [0.0, 0.0, 0.0]), dtype=object)
    if origin.shape != (3,) or not all(isinstance(v, (int, float)) and not isinstance(v, bool) and np.isfinite(v)
                                       for v in origin):
        raise MapFormatError(f"{where}: field origin: expected [x, y, z], 3 finite metres, got {doc['origin']!r:.80}")
    return origin.astype(np.float64)


def _load_map(path: Path) -> SemanticMap:
    header, point_order = load_header(path)
    tiles = {tid: read_tile(e, header, point_order) for tid, e in header.entries.items()}
    spacing = header.point_spacing
    if spacing < 0:
        spacing = estimate_point_spacing(tiles.values())
        log.warning("%s has no point_spacing (written before the field existed, or imported): estimated %.4f m "
                    "from the points", path / "map.yaml", spacing)
    grid = header.road_grid
    if grid is None and header.has_road:
        grid = RoadGrid.from_blocks({tile_index(t): header.road_block(t) for t, e in header.entries.items() if e.road},
                                    header.road_block_cells, header.road_resolution, road_ids(header.classes))
    return SemanticMap(tiles, header.tile_size, header.classes, header.splat_sizes, grid,
                       header.frame_id, spacing, header.origin)


def load_header(path: Path) -> tuple[SemanticMap, str | None]:
    """map.yaml validated, the road grid read, no tile file opened: a SemanticMap without tiles whose `entries`
    are the index (point_spacing -1 when the file lacks it), and the file's point_order."""
    path = Path(path)
    doc = _map_doc(path)
    where = str(path / "map.yaml")
    frame_id = _field(doc, "frame_id", str, where)
    tile_size = float(_field(doc, "tile_size", (int, float), where))
    if not tile_size > 0:
        raise MapFormatError(f"{where}: field tile_size: must be > 0, got {tile_size}")
    try:
        classes = ClassTable.from_records(_field(doc, "classes", list, where))
    except ValueError as e:
        raise MapFormatError(f"{where}: field {e}") from None
    sizes_doc = _field(doc, "splat_sizes", dict, where)
    try:
        sizes = {int(k): float(v) for k, v in sizes_doc.items()}
    except (TypeError, ValueError):
        raise MapFormatError(f"{where}: field splat_sizes: expected class id -> metres") from None
    point_order = doc.get("point_order", None)
    if point_order not in (None, "lod"):
        raise MapFormatError(f"{where}: field point_order: expected 'lod' or nothing, got {point_order!r}")
    tiles_doc = _field(doc, "tiles", list, where)
    if not tiles_doc:
        raise MapFormatError(f"{where}: field tiles: the map has no tile")
    entries: dict[str, TileEntry] = {}
    for i, entry in enumerate(tiles_doc):
        tw = f"{where}: tiles[{i}]"
        if not isinstance(entry, dict):
            raise MapFormatError(f"{tw}: expected a mapping")
        _check_keys(entry, _TILE_KEYS, tw)
        tid = _field(entry, "id", str, tw)
        try:
            ix, iy = tile_index(tid)
        except ValueError:
            raise MapFormatError(f"{tw}: field id: {tid!r} is not '<ix>_<iy>'") from None
        if tid in entries or tile_id(ix, iy) != tid:
            raise MapFormatError(f"{tw}: field id: {tid!r} is duplicated or not canonical")
        file = path / _field(entry, "file", str, tw)
        if not file.is_file():
            raise MapFormatError(f"{file}: tile file missing (listed in {tw})")
        count = _field(entry, "points", int, tw)
        bounds = _field(entry, "bounds", list, tw)
        if len(bounds) != 6 or not all(isinstance(v, (int, float)) and not isinstance(v, bool) for v in bounds):
            raise MapFormatError(f"{tw}: field bounds: expected 6 numbers (min x y z, max x y z)")
        road = entry.get("road", None)
        if road is not None:
            if not isinstance(road, str):
                raise MapFormatError(f"{tw}: field road: expected a file name")
            road = path / road
            if not road.is_file():
                raise MapFormatError(f"{road}: road block file missing (listed in {tw})")
        entries[tid] = TileEntry(tid, file, count, tuple(map(float, bounds[:3])), tuple(map(float, bounds[3:])), road)
    grid = None
    grid_file = doc.get("road_grid", None)
    if grid_file is not None:
        if not isinstance(grid_file, str):
            raise MapFormatError(f"{where}: field road_grid: expected a file name or null")
        if not (path / grid_file).is_file():
            raise MapFormatError(f"{path / grid_file}: road grid file missing (field road_grid)")
        try:
            grid = RoadGrid.load(path / grid_file)
        except ValueError as e:
            raise MapFormatError(str(e)) from None
    spacing = -1.0
    if "point_spacing" in doc:
        spacing = float(_field(doc, "point_spacing", (int, float), where))
        if not (np.isfinite(spacing) and spacing >= 0):
            raise MapFormatError(f"{where}: field point_spacing: must be finite and >= 0 metres, got {spacing}")
    resolution = grid.resolution if grid is not None else 0.0
    if doc.get("road_resolution") is not None:
        resolution = float(_field(doc, "road_resolution", (int, float), where))
        try:
            road_block_cells(tile_size, resolution)
        except ValueError as e:
            raise MapFormatError(f"{where}: field road_resolution: {e}") from None
    if grid is None and any(e.road for e in entries.values()) and not resolution:
        raise MapFormatError(f"{where}: field road_resolution: missing, and tiles list road blocks")
    return SemanticMap({}, tile_size, classes, sizes, grid, frame_id, spacing, _origin(doc, where), entries,
                       resolution), point_order


def upgrade_road_prior(path: Path) -> int | None:
    """An older map's road_grid.npz cut into per-tile road blocks (the same cells), map.yaml rewritten to list
    them (replaced in one rename) and the raster removed; the tiles that got one, or None when nothing was to do."""
    path = Path(path)
    header, _ = load_header(path)
    if header.road_grid is None:
        return None
    doc = _map_doc(path)
    with_road = 0
    for entry in doc["tiles"]:
        block = header.road_block(entry["id"])
        entry.pop("road", None)
        if block is not None:
            entry["road"] = write_road_block(path, entry["id"], block)
            with_road += 1
    grid_file = path / doc["road_grid"]
    doc["road_grid"] = None
    doc["road_resolution"] = float(header.road_resolution)
    tmp = path / "map.yaml.upgrade"
    tmp.write_text(yaml.safe_dump(doc, sort_keys=False))
    tmp.replace(path / "map.yaml")
    grid_file.unlink()
    return with_road


def read_tile(entry: TileEntry, header: SemanticMap, point_order: str | None = "lod") -> Tile:
    """One tile's file, checked against its index entry and the map (count, classes, finite, inside its cell)."""
    xyz, labels = read_ply(entry.file)
    if len(labels) != entry.points:
        raise MapFormatError(f"{entry.file}: field points: index says {entry.points}, file has {len(labels)}")
    check_points(xyz, labels, header.classes, str(entry.file))
    tile_size = header.tile_size
    x0, y0, x1, y1 = Tile(entry.id, xyz, labels).cell_bounds(tile_size)
    slack = 1e-3 * max(1.0, tile_size)
    outside = ((xyz[:, 0] < x0 - slack) | (xyz[:, 0] > x1 + slack)
               | (xyz[:, 1] < y0 - slack) | (xyz[:, 1] > y1 + slack))
    if outside.any():
        raise MapFormatError(f"{entry.file}: field x/y: {int(outside.sum())} points lie outside tile {entry.id}")
    if point_order != "lod":
        order = lod_order(xyz, seed=entry.points)
        xyz, labels = xyz[order], labels[order]
    return Tile(entry.id, xyz, labels)


def road_grid_or_none(cells: np.ndarray, resolution: float, classes: ClassTable) -> RoadGrid | None:
    """The road prior of these road cells; None (said once) for a map without road points."""
    if not len(cells):
        log.warning("the map has no road-class points (%s): it is written without a road grid and served with "
                    "the road prior off", ", ".join(c.name for c in classes.classes if c.is_road))
        return None
    return RoadGrid.from_cells(cells, resolution, classes)


def choose_origin(xyz: np.ndarray, tile_size: float) -> np.ndarray:
    """Where a cloud's map frame starts: none (zeros) when float32 holds every point to the millimetre, else
    its XY centre on the tile grid (z 0), so UTM-sized coordinates are stored as small ones."""
    if not len(xyz) or np.abs(xyz).max() <= FLOAT32_MM:
        return np.zeros(3)
    lo, hi = np.asarray(xyz, np.float64).min(axis=0), np.asarray(xyz, np.float64).max(axis=0)
    return np.array([*(np.round((lo[:2] + hi[:2]) / 2 / tile_size) * tile_size), 0.0])


def differential_tiles(smap: SemanticMap, center_xy, radius: float,
                       cached_ids: Iterable[str]) -> tuple[list[str], list[str]]:
    """Differential loading (after Autoware): tiles in the disc the caller lacks, and cached ids
    to drop (outside the disc or unknown to this map)."""
    wanted = smap.tiles_in_radius(center_xy, radius)
    cached = set(cached_ids)
    return [t for t in wanted if t not in cached], sorted(cached - set(wanted))


def voxel_downsample(xyz: np.ndarray, labels: np.ndarray, voxel: float,
                     max_points: int | None = None) -> tuple[np.ndarray, np.ndarray]:
    """One point per occupied voxel (the first in input order), then an even stride down to max_points."""
    if voxel > 0 and len(xyz):
        cell = np.floor(xyz / voxel).astype(np.int64)
        cell -= cell.min(axis=0)
        dims = cell.max(axis=0) + 1
        key = (cell[:, 0] * dims[1] + cell[:, 1]) * dims[2] + cell[:, 2]
        keep = np.sort(np.unique(key, return_index=True)[1])
        xyz, labels = xyz[keep], labels[keep]
    if max_points is not None and len(xyz) > max_points:
        keep = np.linspace(0, len(xyz) - 1, max_points).astype(np.int64)
        xyz, labels = xyz[keep], labels[keep]
    return xyz, labels


def nearest_tiles_first(smap: SemanticMap, ids: Iterable[str], center_xy, max_points: int = 0) -> list[str]:
    """ids ordered by their cell centre's distance to center_xy, cut after max_points points (at least one
    tile is kept; 0: no cut), so a large area can be sent in answers that do not stall the receiver."""
    c = np.asarray(center_xy[:2], dtype=np.float64)

    def distance(tid: str) -> float:
        ix, iy = tile_index(tid)
        x0, y0, x1, y1 = ix * smap.tile_size, iy * smap.tile_size, (ix + 1) * smap.tile_size, (iy + 1) * smap.tile_size
        return float(np.hypot((x0 + x1) / 2 - c[0], (y0 + y1) / 2 - c[1]))

    ordered = sorted(ids, key=lambda t: (distance(t), t))
    if max_points <= 0:
        return ordered
    sizes = np.cumsum([smap.tile_points(t) for t in ordered])
    return ordered[: max(1, int(np.searchsorted(sizes, max_points, side="right")))]
