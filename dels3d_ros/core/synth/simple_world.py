"""A simple procedural street grid: the test map used until SynthTown and for map benchmarks.

Roads on a square grid (car lanes, bike lanes, curbs, pedestrian lanes), building facades set
back from the kerb, and light poles; points are sampled uniformly over the surfaces.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ..labels import DEFAULT_TABLE

# Cross-section of a road from its centre line outwards: (class name, half-width band start, end).
_ROAD_BANDS = (("car-lane", 0.0, 3.5), ("bike-lane", 3.5, 5.0), ("curb", 5.0, 5.3), ("ped-lane", 5.3, 8.0))
_FACADE_SETBACK = 9.0
_POLE_SPACING = 20.0
_POLE_OFFSET = 5.5


@dataclass(frozen=True)
class SimpleWorld:
    extent: float = 120.0        # metres, side of the square area
    block: float = 60.0          # metres between parallel roads
    num_points: int = 200_000
    camera_height: float = 1.5

    def road_centres(self) -> np.ndarray:
        """Road centre lines (the same for x and y), half a block in from the edges."""
        return np.arange(self.block / 2, self.extent, self.block)

    def sample(self, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
        """(N, 3) float32 points and (N,) uint8 labels; deterministic for a seed."""
        rng = np.random.default_rng(seed)
        rects = []  # (label, kind, params): kind 'h' = horizontal rectangle, 'v' = vertical rectangle
        e = self.extent
        for c in self.road_centres():
            for name, a, b in _ROAD_BANDS:
                cid = DEFAULT_TABLE.by_name(name).id
                z = 0.15 if name in ("curb", "ped-lane") else 0.0
                for lo, hi in ((c + a, c + b), (c - b, c - a)):
                    rects.append((cid, "h", (0.0, e, lo, hi, z)))    # road along x
                    rects.append((cid, "h", (lo, hi, 0.0, e, z)))    # road along y
            building = DEFAULT_TABLE.by_name("building").id
            for side in (-1, 1):
                off = c + side * _FACADE_SETBACK
                rects.append((building, "v", (0.0, off, e, off, 0.0, 12.0)))
                rects.append((building, "v", (off, 0.0, off, e, 0.0, 12.0)))
        areas = np.array([_area(kind, p) for _, kind, p in rects])
        counts = rng.multinomial(int(self.num_points * 0.97), areas / areas.sum())
        pts = [_sample_rect(kind, p, n, rng) for (_, kind, p), n in zip(rects, counts, strict=False)]
        labels = [np.full(n, cid, np.uint8) for (cid, _, _), n in zip(rects, counts, strict=False)]
        poles = self._poles(self.num_points - int(counts.sum()), rng)
        xyz = np.concatenate(pts + [poles])
        lab = np.concatenate(labels + [np.full(len(poles), DEFAULT_TABLE.by_name("light-pole").id, np.uint8)])
        inside = (xyz[:, 0] >= 0) & (xyz[:, 0] <= e) & (xyz[:, 1] >= 0) & (xyz[:, 1] <= e)
        return xyz[inside].astype(np.float32), lab[inside]

    def _poles(self, n: int, rng: np.random.Generator) -> np.ndarray:
        along = np.arange(_POLE_SPACING / 2, self.extent, _POLE_SPACING)
        c = self.road_centres()
        bases = np.array([(a, ci + _POLE_OFFSET) for ci in c for a in along]
                         + [(ci + _POLE_OFFSET, a) for ci in c for a in along])
        which = rng.integers(0, len(bases), n)
        theta = rng.uniform(0, 2 * np.pi, n)
        r = 0.12
        return np.stack([bases[which, 0] + r * np.cos(theta), bases[which, 1] + r * np.sin(theta),
                         rng.uniform(0.0, 7.0, n)], axis=1)

    def camera_positions(self, spacing: float = 5.0) -> np.ndarray:
        """Camera centres along every road's right-hand car lane."""
        along = np.arange(0.0, self.extent, spacing)
        out = []
        for c in self.road_centres():
            out.append(np.stack([along, np.full_like(along, c - 1.75), np.full_like(along, self.camera_height)], 1))
            out.append(np.stack([np.full_like(along, c + 1.75), along, np.full_like(along, self.camera_height)], 1))
        return np.concatenate(out)


def _area(kind: str, p) -> float:
    if kind == "h":
        x0, x1, y0, y1, _ = p
        return (x1 - x0) * (y1 - y0)
    x0, y0, x1, y1, z0, z1 = p
    return float(np.hypot(x1 - x0, y1 - y0) * (z1 - z0))


def _sample_rect(kind: str, p, n: int, rng: np.random.Generator) -> np.ndarray:
    u, v = rng.random(n), rng.random(n)
    if kind == "h":
        x0, x1, y0, y1, z = p
        return np.stack([x0 + u * (x1 - x0), y0 + v * (y1 - y0), np.full(n, z)], axis=1)
    x0, y0, x1, y1, z0, z1 = p
    return np.stack([x0 + u * (x1 - x0), y0 + u * (y1 - y0), z0 + v * (z1 - z0)], axis=1)
