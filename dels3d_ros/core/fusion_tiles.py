"""Eq. 1 (core/fusion.py) tile by tile, so that Dask can spread it over workers: a task holds one XY tile of
every round for its query points and that tile grown by eps_d (the halo) for the trees, which holds every
point within eps_d of a query point. A point's keep flag therefore equals the whole-cloud one, and the
assembled map is the single-process build's, bit for bit."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from .fusion import ConsistencyFilter, FusionReport, consistency_masks, fused
from .labels import DEFAULT_TABLE, ClassTable
from .semantic_map import tile_id

Scan = tuple[np.ndarray, np.ndarray]


def partition(scans: list[Scan], tile_size: float, halo: float) -> dict[str, list[tuple[np.ndarray, np.ndarray]]]:
    """tile id -> per round (indices of its points in the tile, indices of its points in the tile's halo box)."""
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    empty = np.zeros(0, np.int64)
    for r, (xyz, _) in enumerate(scans):
        xy = np.asarray(xyz[:, :2], np.float64)
        core = _groups(np.floor(xy / tile_size).astype(np.int64))
        near: dict[tuple[int, int], list[np.ndarray]] = {}
        for dx in (-halo, halo):              # the box's corners: every cell the point's halo touches
            for dy in (-halo, halo):
                for key, idx in _groups(np.floor((xy + [dx, dy]) / tile_size).astype(np.int64)).items():
                    near.setdefault(key, []).append(idx)
        for key in core.keys() | near.keys():
            tid = tile_id(*key)
            rounds = parts.setdefault(tid, [(empty, empty)] * len(scans))
            halo_idx = np.unique(np.concatenate(near[key])) if key in near else empty
            rounds[r] = (core.get(key, empty), halo_idx)
    return {tid: p for tid, p in parts.items() if any(len(c) for c, _ in p)}


def _groups(cells: np.ndarray) -> dict[tuple[int, int], np.ndarray]:
    order = np.lexsort((cells[:, 1], cells[:, 0]))
    cells = cells[order]
    starts = np.flatnonzero(np.r_[True, np.any(cells[1:] != cells[:-1], axis=1)])
    return {tuple(cells[s].tolist()): np.sort(order[s:e]) for s, e in zip(starts, np.r_[starts[1:], len(order)],
                                                                            strict=True)}


def tile_masks(halo_scans: list[Scan], core_scans: list[Scan], filt: ConsistencyFilter) -> list[np.ndarray]:
    """One task: the keep flags of a tile's points of every round (one thread: the workers are the parallelism)."""
    return consistency_masks(halo_scans, [x for x, _ in core_scans], [lab for _, lab in core_scans], filt, workers=1)


def temporal_consistency_tiled(scans: list[Scan], filt: ConsistencyFilter, tile_size: float,
                               compute: Callable[[dict[str, object]], dict[str, list[np.ndarray]]],
                               table: ClassTable = DEFAULT_TABLE) -> tuple[np.ndarray, np.ndarray, FusionReport]:
    """temporal_consistency's result, its tiles' tasks run by compute({tile id: dask.delayed task}) -> {tile id:
    masks}; a failed tile's error names it."""
    import dask

    if len(scans) < 2:
        raise ValueError(f"Eq. 1 needs at least 2 scan rounds, got {len(scans)}")
    parts = partition(scans, tile_size, filt.eps_d)
    tasks = {}
    for tid, rounds in parts.items():
        halo = [(xyz[h], lab[h]) for (xyz, lab), (_, h) in zip(scans, rounds, strict=True)]
        core = [(xyz[c], lab[c]) for (xyz, lab), (c, _) in zip(scans, rounds, strict=True)]
        tasks[tid] = dask.delayed(tile_masks, pure=True, name=f"eq1-tile-{tid}")(halo, core, filt)
    results = compute(tasks)
    masks = [np.zeros(len(lab), bool) for _, lab in scans]
    for tid, rounds in parts.items():
        for r, (c, _) in enumerate(rounds):
            masks[r][c] = results[tid][r]
    return fused(scans, masks, table)


def dask_compute(scheduler: str, workers: int = 2) -> Callable[[dict[str, object]], dict[str, list[np.ndarray]]]:
    """compute() on a local cluster of `workers` processes (`local`) or the scheduler at a tcp:// address."""
    def compute(tasks: dict[str, object]) -> dict[str, list[np.ndarray]]:
        from distributed import Client, LocalCluster

        cluster = LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) \
            if scheduler == "local" else None
        try:
            with Client(cluster if cluster is not None else scheduler) as client:
                futures = client.compute(list(tasks.values()))
                out = {}
                for tid, future in zip(tasks, futures, strict=True):
                    try:
                        out[tid] = future.result()
                    except Exception as e:
                        raise RuntimeError(f"Eq. 1 of tile {tid} failed on the Dask workers ({type(e).__name__}: "
                                           f"{e}); no map was written") from None
                return out
        finally:
            if cluster is not None:
                cluster.close()
    return compute
