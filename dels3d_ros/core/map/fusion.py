"""Map fusion with the temporal-consistency filter of paper Eq. 1: a point seen in one scan round
is kept only if at least a fraction delta of all rounds (its own included) has a point within
eps_d of it. Moving objects are at different places in different rounds, so they drop out.

With `same_class` the point of another round must also carry the same class: a car's wheels
touching the road, or a pedestrian beside a wall, are then no longer confirmed by the road or the
wall. The paper labelled its cloud after fusion, so its Eq. 1 could only look at geometry; a
per-round labelled scan allows the stricter test."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.spatial import cKDTree

from ..labels import DEFAULT_TABLE, ClassTable


@dataclass(frozen=True)
class ConsistencyFilter:
    delta: float = 0.6     # fraction of rounds that must see a point (Eq. 1)
    eps_d: float = 0.025   # metres (Eq. 1)
    same_class: bool = False   # a confirming point must carry the same class (not in the paper)

    def __post_init__(self) -> None:
        if not (0.0 < self.delta <= 1.0 and self.eps_d > 0):
            raise ValueError(f"need 0 < delta <= 1 and eps_d > 0, got delta={self.delta} eps_d={self.eps_d}")


@dataclass
class FusionReport:
    rounds: int
    points_in: int
    points_kept: int
    mover_points_in: int
    mover_points_removed: int
    static_points_in: int
    static_points_lost: int
    per_round_kept: list[int] = field(default_factory=list)

    def as_dict(self) -> dict:
        return dict(self.__dict__)

    def summary(self) -> str:
        mover = self.mover_points_removed / max(1, self.mover_points_in)
        lost = self.static_points_lost / max(1, self.static_points_in)
        return (f"Eq. 1 over {self.rounds} rounds: kept {self.points_kept} of {self.points_in} points; "
                f"removed {self.mover_points_removed} of {self.mover_points_in} mover points ({mover:.1%}); "
                f"lost {self.static_points_lost} of {self.static_points_in} static points ({lost:.1%})")


def temporal_consistency(scans: list[tuple[np.ndarray, np.ndarray]], filt: ConsistencyFilter = ConsistencyFilter(),
                         table: ClassTable = DEFAULT_TABLE) -> tuple[np.ndarray, np.ndarray, FusionReport]:
    """Eq. 1 over labelled scan rounds; returns the kept points of all rounds and a report."""
    if len(scans) < 2:
        raise ValueError(f"Eq. 1 needs at least 2 scan rounds, got {len(scans)}")
    return fused(scans, consistency_masks(scans, [s[0] for s in scans], [s[1] for s in scans], filt), table)


def consistency_masks(scans: list[tuple[np.ndarray, np.ndarray]], query_xyz: list[np.ndarray],
                      query_labels: list[np.ndarray], filt: ConsistencyFilter, workers: int = -1) -> list[np.ndarray]:
    """Eq. 1's keep flag of each query point of each round: seen (within eps_d) by at least delta of the rounds,
    its own counted; the other rounds' points are `scans` (all of them, or those of a tile and its halo)."""
    n = len(scans)
    # one tree per round, or per round and class: the confirming point is then always of the same class
    trees = [{c: cKDTree(np.asarray(xyz[idx], np.float64), balanced_tree=False, compact_nodes=False)
              for c, idx in _groups(lab, filt.same_class).items() if len(idx)} for xyz, lab in scans]
    masks = []
    for i, (xyz, labels) in enumerate(zip(query_xyz, query_labels, strict=True)):
        seen = np.ones(len(xyz), np.int32)                       # its own round
        groups = _groups(labels, filt.same_class)
        for j in range(n):
            if j == i:
                continue
            for c, idx in groups.items():
                if c in trees[j] and len(idx):
                    d, _ = trees[j][c].query(xyz[idx], k=1, distance_upper_bound=filt.eps_d, workers=workers)
                    seen[idx] += d < filt.eps_d
        masks.append(seen >= filt.delta * n - 1e-9)
    return masks


def _groups(labels: np.ndarray, by_class: bool) -> dict[int | None, np.ndarray]:
    """The points' indices by class (or all under None): with same_class a point meets only its own class."""
    if not by_class:
        return {None: np.arange(len(labels))}
    return {int(c): np.flatnonzero(labels == c) for c in np.unique(labels)}


def fused(scans: list[tuple[np.ndarray, np.ndarray]], masks: list[np.ndarray],
          table: ClassTable = DEFAULT_TABLE) -> tuple[np.ndarray, np.ndarray, FusionReport]:
    """The kept points of every round (in round and point order) and the report of what Eq. 1 removed."""
    points_in = movers_in = movers_removed = static_in = static_lost = 0
    per_round = []
    for (xyz, labels), keep in zip(scans, masks, strict=True):
        static = table.static_mask(labels)
        points_in += len(xyz)
        movers_in += int((~static).sum())
        movers_removed += int((~static & ~keep).sum())
        static_in += int(static.sum())
        static_lost += int((static & ~keep).sum())
        per_round.append(int(keep.sum()))
    xyz = np.concatenate([x[k] for (x, _), k in zip(scans, masks, strict=True)]).astype(np.float32)
    labels = np.concatenate([lab[k] for (_, lab), k in zip(scans, masks, strict=True)])
    return xyz, labels, FusionReport(len(scans), points_in, len(labels), movers_in, movers_removed, static_in,
                                     static_lost, per_round)
