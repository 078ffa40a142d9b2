"""Road prior (paper Sec. 4.2): a raster of road cells and the offset of every cell to the nearest one.

A coarse GPS/IMU translation that falls off the road is moved onto the nearest road cell before
rendering, because the vehicle carrying the camera drives on the road.

The cells are those of one global grid of the map frame (cell (col, row) = floor(xy / resolution)), stored in
square blocks of `block_cells` cells, one per map tile, so a process holds the road of the tiles it holds; a
RoadGrid is the dense raster over some blocks (from_blocks) or over a whole cloud (build).
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from scipy import ndimage

from ..geometry import Pose
from ..labels import DEFAULT_TABLE, ClassTable

FORMAT = "dels3d-road-grid-1"


@dataclass(eq=False)
class RoadGrid:
    """Cell (row, col) covers x in [x0 + col*res, +res), y in [y0 + row*res, +res)."""

    origin: tuple[float, float]
    resolution: float
    mask: np.ndarray                      # (H, W) bool, True on road cells
    road_classes: tuple[int, ...] = ()
    _nearest: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self) -> None:
        if self.mask.ndim != 2 or self.mask.dtype != bool:
            raise ValueError(f"road grid mask must be a 2D bool array, got {self.mask.dtype} {self.mask.shape}")
        if not self.mask.any():
            raise ValueError("road grid has no road cell")
        if not (np.isfinite(self.resolution) and self.resolution > 0):
            raise ValueError(f"road grid resolution must be > 0, got {self.resolution}")

    @classmethod
    def build(cls, xyz: np.ndarray, labels: np.ndarray, table: ClassTable = DEFAULT_TABLE,
              resolution: float = 0.05, margin: float = 10.0, fill_gaps: float = 0.3) -> RoadGrid:
        """Rasterise the road-class points over their XY bounds plus margin metres (see from_cells)."""
        return cls.from_cells(road_cells(xyz, labels, table, resolution), resolution, table, margin, fill_gaps)

    @classmethod
    def from_cells(cls, cells: np.ndarray, resolution: float, table: ClassTable = DEFAULT_TABLE,
                   margin: float = 10.0, fill_gaps: float = 0.3) -> RoadGrid:
        """The grid of road cells (N, 2) (col, row on the map's global grid of `resolution`), so a map written
        piece by piece gets the grid the whole cloud would.

        LiDAR points lie sparser than 0.05 m, so gaps up to fill_gaps metres between road cells are
        closed (a separable max-then-min filter) rather than left as holes in the road."""
        if not len(cells):
            raise ValueError("map has no road points: the road prior needs at least one")
        pad = int(np.ceil(margin / resolution))
        lo = cells.min(axis=0) - pad
        width, height = (cells.max(axis=0) + pad - lo + 1).tolist()
        mask = np.zeros((height, width), dtype=bool)
        mask[cells[:, 1] - lo[1], cells[:, 0] - lo[0]] = True
        mask = close_gaps(mask, resolution, fill_gaps)
        return cls((float(lo[0] * resolution), float(lo[1] * resolution)), float(resolution), mask, road_ids(table))

    @classmethod
    def from_blocks(cls, blocks: Mapping[tuple[int, int], np.ndarray], block_cells: int, resolution: float,
                    road_classes: tuple[int, ...] = (), margin: float = 10.0) -> RoadGrid | None:
        """The dense grid over these blocks ((bx, by) -> (n, n) bool) plus margin metres; None without a road cell.
        Inside the whole road's grid (build) the nearest road cell is the same: it is searched exactly."""
        blocks = {b: m for b, m in blocks.items() if m.any()}
        if not blocks:
            return None
        n, pad = int(block_cells), int(np.ceil(margin / resolution))
        idx = np.array(sorted(blocks))
        lo = idx.min(axis=0) * n - pad
        width, height = ((idx.max(axis=0) + 1) * n + pad - lo).tolist()
        mask = np.zeros((height, width), dtype=bool)
        for (bx, by), block in blocks.items():
            r, c = by * n - lo[1], bx * n - lo[0]
            mask[r:r + n, c:c + n] = block
        return cls((float(lo[0] * resolution), float(lo[1] * resolution)), float(resolution), mask,
                   tuple(road_classes))

    def blocks(self, block_cells: int) -> dict[tuple[int, int], np.ndarray]:
        """The grid cut into the global grid's blocks of block_cells: (bx, by) -> (n, n) bool, those with road."""
        n = int(block_cells)
        c0, r0 = self._origin_cells.astype(int).tolist()
        h, w = self.mask.shape
        out = {}
        for by in range(r0 // n, (r0 + h - 1) // n + 1):
            for bx in range(c0 // n, (c0 + w - 1) // n + 1):
                block = np.zeros((n, n), bool)
                gr, gc = max(by * n, r0), max(bx * n, c0)
                er, ec = min((by + 1) * n, r0 + h), min((bx + 1) * n, c0 + w)
                block[gr - by * n:er - by * n, gc - bx * n:ec - bx * n] = self.mask[gr - r0:er - r0, gc - c0:ec - c0]
                if block.any():
                    out[(bx, by)] = block
        return out

    @property
    def nearest_road_cell(self) -> np.ndarray:
        """(2, H, W) int32: (row, col) of the nearest road cell of every cell, exact Euclidean (8 bytes a cell:
        for offsets(); a single cell's is nearest_road_cell_of's, which needs no table)."""
        if self._nearest is None:
            self._nearest = ndimage.distance_transform_edt(
                ~self.mask, return_distances=False, return_indices=True).astype(np.int32, copy=False)
        return self._nearest

    def offsets(self) -> np.ndarray:
        """(2, H, W) float32: (dx, dy) in metres from every cell centre to its nearest road cell's."""
        rows, cols = np.indices(self.mask.shape, dtype=np.int32)
        near = self.nearest_road_cell
        return np.stack([near[1] - cols, near[0] - rows]).astype(np.float32) * self.resolution

    @property
    def _origin_cells(self) -> np.ndarray:
        return np.round(np.asarray(self.origin) / self.resolution)

    def cell_of(self, xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Row, col (clamped into the grid) and an inside flag for (N, 2) points."""
        h, w = self.mask.shape
        # clipped before the cast: a far-away point (1e30) must not overflow int64
        # the global grid's cells (road_cells'), whatever the rounding of origin / resolution
        rc = np.clip(np.floor(np.asarray(xy, dtype=np.float64) / self.resolution) - self._origin_cells,
                     -1, max(h, w)).astype(np.int64)
        inside = (rc[:, 0] >= 0) & (rc[:, 0] < w) & (rc[:, 1] >= 0) & (rc[:, 1] < h)
        return np.clip(rc[:, 1], 0, h - 1), np.clip(rc[:, 0], 0, w - 1), inside

    def nearest_road_cell_of(self, row: int, col: int) -> tuple[int, int]:
        """The nearest road cell to cell (row, col), exact, without the whole grid's table: the road cells of a
        window around it, the window doubled until the nearest found is no further than the window's edge (any
        cell outside it is further), or the window is the grid."""
        if self._nearest is not None:
            return int(self._nearest[0, row, col]), int(self._nearest[1, row, col])
        h, w = self.mask.shape
        half = 64
        while True:
            r0, r1, c0, c1 = max(0, row - half), min(h, row + half + 1), max(0, col - half), min(w, col + half + 1)
            cells = np.argwhere(self.mask[r0:r1, c0:c1]) + [r0, c0]
            whole = (r0, c0, r1, c1) == (0, 0, h, w)
            if len(cells):
                d2 = ((cells - [row, col]) ** 2).sum(axis=1)
                k = int(np.argmin(d2))
                edge = min(row - r0 if r0 else np.inf, r1 - 1 - row if r1 < h else np.inf,
                           col - c0 if c0 else np.inf, c1 - 1 - col if c1 < w else np.inf)
                if whole or d2[k] <= edge * edge:
                    return int(cells[k, 0]), int(cells[k, 1])
            half *= 2

    def move_onto_road(self, t: np.ndarray) -> tuple[np.ndarray, bool]:
        """Road rectification (Sec. 4.2): t with x, y moved to the nearest road cell centre when off road."""
        t = np.asarray(t, dtype=np.float64)
        row, col, _ = self.cell_of(t[None, :2])
        if self.mask[row[0], col[0]]:
            return t.copy(), False
        near_row, near_col = self.nearest_road_cell_of(int(row[0]), int(col[0]))
        out = t.copy()
        out[0] = (self._origin_cells[0] + near_col + 0.5) * self.resolution
        out[1] = (self._origin_cells[1] + near_row + 0.5) * self.resolution
        return out, True

    def packed_mask(self) -> np.ndarray:
        return np.packbits(self.mask, axis=None)

    @classmethod
    def from_packed(cls, origin, resolution: float, width: int, height: int, bits: np.ndarray,
                    road_classes=()) -> RoadGrid:
        bits = np.asarray(bits, dtype=np.uint8)
        if bits.size != (width * height + 7) // 8:
            raise ValueError(f"road grid: {bits.size} mask bytes do not fit {width}x{height} cells")
        mask = np.unpackbits(bits, count=width * height).astype(bool).reshape(height, width)
        return cls((float(origin[0]), float(origin[1])), float(resolution), mask, tuple(road_classes))

    def save(self, path: Path) -> None:
        h, w = self.mask.shape
        np.savez_compressed(path, format=np.array(FORMAT), origin=np.array(self.origin),
                            resolution=np.array(self.resolution), shape=np.array([h, w]),
                            road_bits=self.packed_mask(), road_classes=np.array(self.road_classes, np.uint8))

    @classmethod
    def load(cls, path: Path) -> RoadGrid:
        """Read a road grid .npz (never unpickles); ValueError naming the file on bad content."""
        try:
            with np.load(path, allow_pickle=False) as z:
                if str(z["format"]) != FORMAT:
                    raise ValueError(f"format is {str(z['format'])!r}, expected {FORMAT!r}")
                h, w = (int(v) for v in z["shape"])
                return cls.from_packed(z["origin"], float(z["resolution"]), w, h, z["road_bits"],
                                       tuple(int(v) for v in z["road_classes"]))
        except (KeyError, ValueError, OSError) as e:
            raise ValueError(f"{path}: invalid road grid: {e}") from None


class RoadBlocks:
    """The road prior of the tiles a process holds (a renderer's, from GetTiles): blocks added and dropped with
    their tiles; a pose's own cell is looked up in its block, the dense grid over the blocks is made only when a
    pose lies off the road, and again only after the blocks changed."""

    def __init__(self, block_cells: int, resolution: float) -> None:
        self.block_cells, self.resolution = int(block_cells), float(resolution)
        self._blocks: dict[tuple[int, int], np.ndarray] = {}
        self._grid: RoadGrid | None = None
        self._stale = False

    def add(self, block: tuple[int, int], mask: np.ndarray) -> None:
        self._blocks[block] = mask
        self._stale = True

    def drop(self, block: tuple[int, int]) -> None:
        if self._blocks.pop(block, None) is not None:
            self._stale = True

    def __len__(self) -> int:
        return len(self._blocks)

    def move_onto_road(self, t: np.ndarray) -> tuple[np.ndarray, bool]:
        """RoadGrid.move_onto_road over the held blocks (t unchanged while none is held)."""
        t = np.asarray(t, dtype=np.float64)
        cell = np.floor(t[:2] / self.resolution).astype(np.int64)
        mask = self._blocks.get(tuple((cell // self.block_cells).tolist()))
        if mask is not None and mask[cell[1] % self.block_cells, cell[0] % self.block_cells]:
            return t.copy(), False
        if self._stale:
            self._grid = RoadGrid.from_blocks(self._blocks, self.block_cells, self.resolution)
            self._stale = False
        return (t.copy(), False) if self._grid is None else self._grid.move_onto_road(t)


def road_ids(table: ClassTable) -> tuple[int, ...]:
    return tuple(int(c.id) for c in table.classes if c.is_road)


def close_gaps(mask: np.ndarray, resolution: float, fill_gaps: float) -> np.ndarray:
    """Gaps up to fill_gaps metres between road cells closed (a max-then-min filter): LiDAR points lie sparser
    than the cells. A cell's result depends on cells up to closing_reach() away."""
    size = 2 * int(round(fill_gaps / resolution / 2)) + 1
    if size > 1:
        mask = ndimage.minimum_filter(ndimage.maximum_filter(mask, size=size), size=size)
    return mask


def closing_reach(resolution: float, fill_gaps: float) -> int:
    return 2 * int(round(fill_gaps / resolution / 2))


def closed_block(block: tuple[int, int], cells: np.ndarray, block_cells: int, resolution: float,
                 fill_gaps: float = 0.3) -> np.ndarray:
    """Block (bx, by) of the grid from_cells would build of all road cells (N, 2), given the cells of it and of
    its neighbours (any others are ignored): what a map written tile by tile stores."""
    n, h = int(block_cells), closing_reach(resolution, fill_gaps)
    lo = np.array(block) * n - h
    local = np.asarray(cells, np.int64) - lo
    local = local[np.all((local >= 0) & (local < n + 2 * h), axis=1)]
    window = np.zeros((n + 2 * h, n + 2 * h), bool)
    window[local[:, 1], local[:, 0]] = True
    return close_gaps(window, resolution, fill_gaps)[h:h + n, h:h + n]


def pack_block(mask: np.ndarray) -> np.ndarray:
    return np.packbits(mask, axis=None)


def unpack_block(bits: np.ndarray, block_cells: int, where: str) -> np.ndarray:
    """An (n, n) block from its packed bits; ValueError naming `where` when the count does not fit."""
    n = int(block_cells)
    bits = np.asarray(bits, np.uint8).ravel()
    if bits.size != (n * n + 7) // 8:
        raise ValueError(f"{where}: {bits.size} road mask bytes do not fit a {n}x{n} block")
    return np.unpackbits(bits, count=n * n).astype(bool).reshape(n, n)


def road_cells(xyz: np.ndarray, labels: np.ndarray, table: ClassTable = DEFAULT_TABLE,
               resolution: float = 0.05) -> np.ndarray:
    """The distinct cells (N, 2) int64 (col, row = floor(xy / resolution)) holding a road-class point."""
    xy = np.asarray(xyz, np.float64)[table.road_mask(labels), :2]
    return np.unique(np.floor(xy / resolution).astype(np.int64), axis=0).reshape(-1, 2)


def rectify_pose(pose: Pose, grid: RoadGrid | RoadBlocks | None) -> tuple[Pose, bool]:
    """Road prior (Sec. 4.2): the pose with its translation moved onto the nearest road cell."""
    if grid is None:
        return pose, False
    t, moved = grid.move_onto_road(pose.t)
    return (Pose(pose.q, t), True) if moved else (pose, False)
