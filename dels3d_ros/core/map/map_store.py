"""A map folder served in constant memory: map.yaml's index held, tiles read from disk when asked for and kept
in a least-recently-used cache bounded in points, so a process that serves or renders a city holds the tiles
around the car, not the city.

Tiles stay the folder's binary PLY files (semantic_map.py): one read per tile (a few ms for 10^5 points), and the
format Open3D, PCL and CloudCompare open. A tile that cannot be read (missing, truncated, not matching its index
entry) is refused, counted and left out; the rest is served.
"""

from __future__ import annotations

import logging
from collections import OrderedDict
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from .road_prior import RoadBlocks, RoadGrid
from .semantic_map import (
    MapFormatError,
    SemanticMap,
    Tile,
    differential_tiles,
    estimate_point_spacing,
    load_header,
    read_tile,
    tile_index,
    voxel_downsample,
)

log = logging.getLogger(__name__)
CACHE_POINTS = 4_000_000          # default cache: about 52 MB of points (13 bytes each) and their arrays
# offline work (training, evaluation) holds a map of at most this many points whole (about 400 MB); a larger one
# is read around each frame
WHOLE_MAP_POINTS = 30_000_000
TILE_RADIUS = 150.0               # metres: the tiles a window holds around its pose (the renderer node's default)


class TileCache(Mapping[str, Tile]):
    """Tiles by id, read on first use and evicted least recently used once more than capacity_points are held."""

    def __init__(self, header: SemanticMap, point_order: str | None, capacity_points: int = CACHE_POINTS) -> None:
        self.header, self.point_order, self.capacity = header, point_order, int(capacity_points)
        self._held: OrderedDict[str, Tile] = OrderedDict()
        self._held_points = 0
        self.reads = 0
        self.refused: dict[str, str] = {}         # tile id -> why

    def __getitem__(self, tid: str) -> Tile:
        if tid in self._held:
            self._held.move_to_end(tid)
            return self._held[tid]
        if tid in self.refused:
            raise MapFormatError(self.refused[tid])
        entry = self.header.entries[tid]            # KeyError for an id the map lacks, as a dict's
        try:
            tile = read_tile(entry, self.header, self.point_order)
        except MapFormatError as e:
            self.refused[tid] = str(e)
            log.error("tile %s refused, the rest of the map is served: %s", tid, e)
            raise
        self.reads += 1
        self._held[tid] = tile
        self._held_points += len(tile.labels)
        while self._held_points > self.capacity and len(self._held) > 1:
            _, old = self._held.popitem(last=False)
            self._held_points -= len(old.labels)
        return tile

    def __iter__(self) -> Iterator[str]:
        return iter(self.header.entries)

    def __len__(self) -> int:
        return len(self.header.entries)

    def __contains__(self, tid: object) -> bool:
        return tid in self.header.entries

    @property
    def held_points(self) -> int:
        return self._held_points


def open_map(path: Path, cache_points: int = CACHE_POINTS) -> SemanticMap:
    """The map folder with its tiles read on demand (map.yaml and the road grid read and validated now)."""
    header, point_order = load_header(Path(path))
    cache = TileCache(header, point_order, cache_points)
    smap = SemanticMap(cache, header.tile_size, header.classes, header.splat_sizes, header.road_grid,
                       header.frame_id, header.point_spacing, header.origin, header.entries, header.road_resolution)
    if smap.point_spacing < 0:           # a map without the field: estimated from its largest tiles
        largest = sorted(header.entries, key=lambda t: -header.entries[t].points)[:16]
        smap.point_spacing = estimate_point_spacing(cache[t] for t in largest)
    return smap


def drop_tile(smap: SemanticMap, tid: str) -> None:
    """Leave a refused tile out of the map's index (queries, MapInfo), as if it had never been listed."""
    smap.entries.pop(tid, None)


def load_map(path: Path, whole_points: int = WHOLE_MAP_POINTS) -> SemanticMap:
    """A map for offline work: held whole (SemanticMap.load) up to whole_points points, else read on demand, which
    renderer_for_map renders through a TileWindow and road_prior reads the road of around each pose."""
    smap = open_map(path)
    return SemanticMap.load(path) if smap.num_points <= whole_points else smap


def road_prior(smap: SemanticMap) -> RoadGrid | RoadWindow | None:
    """What rectify_pose takes for this map: the whole raster of a map held whole (or an older map's), the road of
    the tiles around each pose of one read on demand, None without a road prior."""
    if not smap.has_road:
        return None
    return smap.road_grid if smap.road_grid is not None else RoadWindow(smap)


class RoadWindow:
    """The road prior of an on-demand map around each pose: the road blocks of the tiles within `radius`, read as
    the pose moves (RoadBlocks: the nearest road cell within them, exact as the whole raster's nearby)."""

    def __init__(self, smap: SemanticMap, radius: float = TILE_RADIUS) -> None:
        self.map, self.radius = smap, float(radius)
        self.blocks = RoadBlocks(smap.road_block_cells, smap.road_resolution)
        self.held: set[str] = set()

    def move_onto_road(self, t: np.ndarray) -> tuple[np.ndarray, bool]:
        new, drop = differential_tiles(self.map, np.asarray(t)[:2], self.radius, self.held)
        for tid in drop:
            self.blocks.drop(tile_index(tid))
            self.held.discard(tid)
        for tid in new:
            try:
                block = self.map.road_block(tid)
            except MapFormatError as e:
                log.error("road block of tile %s refused: %s", tid, e)
                block = None
            if block is not None:
                self.blocks.add(tile_index(tid), block)
            self.held.add(tid)
        return self.blocks.move_onto_road(t)


class TileWindow:
    """A renderer holding only the tiles of an on-demand map within `radius` m of the pose it last rendered at
    (differential loading, as the renderer node's from map_server)."""

    def __init__(self, smap: SemanticMap, renderer, radius: float) -> None:
        self.map, self.renderer, self.radius = smap, renderer, float(radius)
        self.loaded: set[str] = set()

    def render(self, pose, camera, **kw):
        new, drop = differential_tiles(self.map, pose.t[:2], self.radius, self.loaded)
        for tid in drop:
            self.renderer.drop_tile(tid)
            self.loaded.discard(tid)
        for tid in new:
            try:
                tile = self.map.tiles[tid]
            except MapFormatError:
                continue                     # refused (logged once by the cache): rendered without it
            self.renderer.add_tile(tid, tile.xyz, tile.labels)
            self.loaded.add(tid)
        return self.renderer.render(pose, camera, **kw)

    def set_splat(self, splat) -> None:
        self.renderer.set_splat(splat)

    def release(self) -> None:
        self.renderer.release()


class ViewerCloud:
    """The map thinned to one point per voxel and strided to its share of max_points (its share of the map's
    points), one tile read per step(), so a city's cloud is built in the memory of a tile and of max_points,
    and a server can build it between its answers."""

    def __init__(self, smap: SemanticMap, voxel: float, max_points: int) -> None:
        self.map, self.voxel, self.max_points = smap, float(voxel), int(max_points)
        self._ids = iter(sorted(smap.tiles))
        self._total = max(1, smap.num_points)
        self._xyz: list[np.ndarray] = []
        self._labels: list[np.ndarray] = []
        self.refused: list[str] = []
        self.tiles_read = 0

    def step(self) -> bool:
        """Thin the next tile; True once every tile is done."""
        tid = next(self._ids, None)
        if tid is None:
            return True
        try:
            tile = self.map.tiles[tid]
        except MapFormatError:
            self.refused.append(tid)
            return False
        share = max(1, int(np.ceil(self.max_points * len(tile.labels) / self._total)))
        x, lab = voxel_downsample(tile.xyz, tile.labels, self.voxel, share)
        self._xyz.append(x)
        self._labels.append(lab)
        self.tiles_read += 1
        return False

    def result(self) -> tuple[np.ndarray, np.ndarray]:
        if not self._xyz:
            return np.zeros((0, 3), np.float32), np.zeros(0, np.uint8)
        return voxel_downsample(np.concatenate(self._xyz), np.concatenate(self._labels), 0.0, self.max_points)


def viewer_cloud(smap: SemanticMap, voxel: float, max_points: int) -> tuple[np.ndarray, np.ndarray, list[str]]:
    """ViewerCloud built whole: the cloud and the ids of the tiles refused on the way."""
    builder = ViewerCloud(smap, voxel, max_points)
    while not builder.step():
        pass
    return (*builder.result(), builder.refused)
