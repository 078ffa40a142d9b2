"""Level of detail inside a tile: points grouped in LOD_CELL cells, in random order inside a cell, so
every prefix of a cell is an even subsample of it. The renderer draws a prefix sized to the cell's
distance (any length: no fixed levels); maps store their tiles in this order, so a renderer finds
the cells without sorting."""

from __future__ import annotations

import numpy as np

LOD_CELL = 4.0                                                    # metres, cell edge


def cell_keys(xyz: np.ndarray) -> np.ndarray:
    """(N,) int64 key of each point's cell, ordered x-major like the cells themselves."""
    cell = np.floor(xyz[:, :2] / LOD_CELL).astype(np.int64)
    cell -= cell.min(axis=0)
    return cell[:, 0] * (int(cell[:, 1].max()) + 1) + cell[:, 1]


def lod_order(xyz: np.ndarray, seed: int = 0) -> np.ndarray:
    """The permutation that puts points cell by cell, in random order inside each cell."""
    shuffled = np.random.default_rng(seed).permutation(len(xyz))
    return shuffled[np.argsort(cell_keys(xyz)[shuffled], kind="stable")]


def lod_cells(xyz: np.ndarray) -> tuple[np.ndarray | None, np.ndarray, np.ndarray]:
    """(order, cell_first, cell_count): the permutation into LOD order (None when the points already are),
    each cell's first point and its number of points."""
    key = cell_keys(xyz)
    order = None
    if len(key) > 1 and bool(np.any(key[1:] < key[:-1])):      # not stored in LOD order (a map from elsewhere)
        order = lod_order(xyz, len(key))
        key = key[order]
    first = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    return order, first, np.diff(np.r_[first, len(key)])
