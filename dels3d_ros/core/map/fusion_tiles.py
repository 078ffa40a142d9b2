"""Eq. 1 (core/map/fusion.py) tile by tile, so that Dask can spread it over workers: a task holds one XY tile of
every round for its query points and that tile grown by eps_d (the halo) for the trees, which holds every
point within eps_d of a query point. A point's keep flag therefore equals the whole-cloud one, and the
assembled map is the single-process build's, bit for bit."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from ..dask_run import dask_client
from ..labels import DEFAULT_TABLE, ClassTable
from .fusion import ConsistencyFilter, FusionReport, consistency_masks, fused
from .semantic_map import tile_id

Scan = tuple[np.ndarray, np.ndarray]


def partition(scans: list[Scan], tile_size: float, halo: float) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """tile id -> per round (indices of its points in the tile, indices of its points in the tile's halo box: the
    tile's own and those of its neighbours within `halo` of the shared edge)."""
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    empty = np.zeros(0, np.int64)
    for r, (xyz, _) in enumerate(scans):
        xy = np.asarray(xyz[:, :2], np.float64)
        cell = np.floor(xy / tile_size).astype(np.int64)
        frac = xy - cell * tile_size
        low, high = frac < halo, frac >= tile_size - halo          # near an edge: in the neighbour's halo
        core = _groups(cell, np.arange(len(xy)))
        near: dict[tuple[int, int], list[np.ndarray]] = {}
        for ox in (-1, 0, 1):
            for oy in (-1, 0, 1):
                if ox == oy == 0:
                    continue
                m = np.ones(len(xy), bool)
                for axis, o in ((0, ox), (1, oy)):
                    if o:
                        m &= (low if o < 0 else high)[:, axis]
                idx = np.flatnonzero(m)
                for key, members in _groups(cell[idx] + [ox, oy], idx).items():
                    near.setdefault(key, []).append(members)
        for key in core.keys() | near.keys():
            own = core.get(key, empty)
            rounds = parts.setdefault(tile_id(*key), [(empty, empty)] * len(scans))
            rounds[r] = (own, np.sort(np.concatenate([own, *near.get(key, [])])))
    return {tid: p for tid, p in parts.items() if any(len(c) for c, _ in p)}


def _groups(cells: np.ndarray, idx: np.ndarray) -> dict[tuple[int, int], np.ndarray]:
    """idx grouped by their (x, y) cell, each group in increasing order (one argsort of one int64 key)."""
    if not len(idx):
        return {}
    lo = cells.min(axis=0)
    ny = int(cells[:, 1].max() - lo[1]) + 1
    key = (cells[:, 0] - lo[0]) * ny + (cells[:, 1] - lo[1])
    order = np.argsort(key, kind="stable")                       # stable: indices stay increasing in a group
    key = key[order]
    starts = np.flatnonzero(np.r_[True, key[1:] != key[:-1]])
    return {(int(lo[0] + key[s] // ny), int(lo[1] + key[s] % ny)): idx[order[s:e]]
            for s, e in zip(starts, np.r_[starts[1:], len(order)], strict=True)}


def tile_masks(halo_scans: list[Scan], core_scans: list[Scan], filt: ConsistencyFilter) -> list[np.ndarray]:
    """One task: the keep flags of a tile's points of every round (one thread: the workers are the parallelism)."""
    return consistency_masks(halo_scans, [x for x, _ in core_scans], [lab for _, lab in core_scans], filt, workers=1)


def temporal_consistency_tiled(scans: list[Scan], filt: ConsistencyFilter, tile_size: float,
                               compute: Callable[[dict[str, tuple]], dict[str, list[np.ndarray]]],
                               table: ClassTable = DEFAULT_TABLE) -> tuple[np.ndarray, np.ndarray, FusionReport]:
    """temporal_consistency's result, its tiles' tasks (tile id -> tile_masks' arguments) run by compute, which
    returns each tile's masks; a failed tile's error names it."""
    if len(scans) < 2:
        raise ValueError(f"Eq. 1 needs at least 2 scan rounds, got {len(scans)}")
    parts = partition(scans, tile_size, filt.eps_d)
    tasks = {}
    for tid, rounds in parts.items():
        halo = [(xyz[h], lab[h]) for (xyz, lab), (_, h) in zip(scans, rounds, strict=True)]
        core = [(xyz[c], lab[c]) for (xyz, lab), (c, _) in zip(scans, rounds, strict=True)]
        tasks[tid] = (halo, core, filt)
    results = compute(tasks)
    masks = [np.zeros(len(lab), bool) for _, lab in scans]
    for tid, rounds in parts.items():
        for r, (c, _) in enumerate(rounds):
            masks[r][c] = results[tid][r]
    return fused(scans, masks, table)


def dask_compute(scheduler: str, workers: int = 2) -> Callable[[dict[str, tuple]], dict[str, list[np.ndarray]]]:
    """compute() on a local cluster of `workers` processes (`local`) or the scheduler at a tcp:// address: each
    tile's points scattered to a worker (not through the scheduler), its task submitted under the tile's name,
    retried by Dask if its worker is lost."""
    def compute(tasks: dict[str, tuple]) -> dict[str, list[np.ndarray]]:
        with dask_client(scheduler, workers) as client:
            ids = list(tasks)
            data = client.scatter([tasks[t][:2] for t in ids], hash=False)       # one round trip for all
            futures = {t: client.submit(_run_tile, d, tasks[t][2], key=f"eq1-tile-{t}")
                       for t, d in zip(ids, data, strict=True)}
            out = {}
            for tid, future in futures.items():
                try:
                    out[tid] = future.result()
                except Exception as e:
                    raise RuntimeError(f"Eq. 1 of tile {tid} failed on the Dask workers ({type(e).__name__}: "
                                       f"{e}); no map was written") from None
            return out
    return compute


def _run_tile(data: tuple[list[Scan], list[Scan]], filt: ConsistencyFilter) -> list[np.ndarray]:
    return tile_masks(*data, filt)
