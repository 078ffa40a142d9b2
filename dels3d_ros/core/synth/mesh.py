"""Labelled triangle meshes for the procedural worlds: a few primitives and concatenation.

Every triangle carries a class id, an RGB base colour and a surface pattern that the image
renderer turns into texture (asphalt, facade, glass, foliage...). Glass reflects no LiDAR.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

# Surface patterns understood by the camera shader (synth/camera_render.py).
PLAIN, ASPHALT, PAVING, FACADE, GLASS, FOLIAGE, PAINT = range(7)


@dataclass(eq=False)
class Mesh:
    vertices: np.ndarray    # (V, 3) float32
    triangles: np.ndarray   # (T, 3) int32
    labels: np.ndarray      # (T,) uint8 class ids
    colors: np.ndarray      # (T, 3) float32 in [0, 1]
    patterns: np.ndarray    # (T,) uint8

    @classmethod
    def empty(cls) -> Mesh:
        return cls(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.int32), np.zeros(0, np.uint8),
                   np.zeros((0, 3), np.float32), np.zeros(0, np.uint8))

    @classmethod
    def concat(cls, meshes: list[Mesh]) -> Mesh:
        meshes = [m for m in meshes if len(m.triangles)]
        if not meshes:
            return cls.empty()
        offsets = np.cumsum([0] + [len(m.vertices) for m in meshes[:-1]])
        return cls(np.concatenate([m.vertices for m in meshes]).astype(np.float32),
                   np.concatenate([m.triangles + o for m, o in zip(meshes, offsets, strict=True)]).astype(np.int32),
                   np.concatenate([m.labels for m in meshes]),
                   np.concatenate([m.colors for m in meshes]).astype(np.float32),
                   np.concatenate([m.patterns for m in meshes]))

    @property
    def is_glass(self) -> np.ndarray:
        return self.patterns == GLASS

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> Mesh:
        v = self.vertices @ np.asarray(rotation, np.float32).T + np.asarray(translation, np.float32)
        return Mesh(v.astype(np.float32), self.triangles, self.labels, self.colors, self.patterns)


def _mesh(vertices, triangles, label: int, color, pattern: int) -> Mesh:
    t = np.asarray(triangles, np.int32)
    return Mesh(np.asarray(vertices, np.float32), t, np.full(len(t), label, np.uint8),
                np.tile(np.asarray(color, np.float32), (len(t), 1)), np.full(len(t), pattern, np.uint8))


def yaw_matrix(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


_BOX_TRIS = [(0, 2, 1), (0, 3, 2), (4, 5, 6), (4, 6, 7), (0, 1, 5), (0, 5, 4),
             (1, 2, 6), (1, 6, 5), (2, 3, 7), (2, 7, 6), (3, 0, 4), (3, 4, 7)]


def box(center, size, label: int, color, pattern: int = PLAIN, yaw: float = 0.0) -> Mesh:
    """Axis-aligned box (then yawed about its centre), outward-facing triangles."""
    sx, sy, sz = np.asarray(size, np.float64) / 2
    corners = np.array([[-sx, -sy, -sz], [sx, -sy, -sz], [sx, sy, -sz], [-sx, sy, -sz],
                        [-sx, -sy, sz], [sx, -sy, sz], [sx, sy, sz], [-sx, sy, sz]])
    return _mesh(corners @ yaw_matrix(yaw).T + center, _BOX_TRIS, label, color, pattern)


def quad(origin, edge_u, edge_v, label: int, color, pattern: int = PLAIN) -> Mesh:
    """Parallelogram origin + a*edge_u + b*edge_v, a, b in [0, 1]; faces along edge_u x edge_v."""
    o, u, v = (np.asarray(a, np.float64) for a in (origin, edge_u, edge_v))
    return _mesh([o, o + u, o + u + v, o + v], [(0, 1, 2), (0, 2, 3)], label, color, pattern)


def cylinder(base, radius: float, height: float, label: int, color, pattern: int = PLAIN,
             segments: int = 8, top_radius: float | None = None) -> Mesh:
    """Vertical (truncated) cylinder or cone standing on base, with caps."""
    top_radius = radius if top_radius is None else top_radius
    a = np.linspace(0, 2 * np.pi, segments, endpoint=False)
    ring = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], 1)
    b = np.asarray(base, np.float64)
    verts = np.r_[b + radius * ring, b + top_radius * ring + [0, 0, height], [b, b + [0, 0, height]]]
    i = np.arange(segments)
    j = (i + 1) % segments
    side = np.r_[np.stack([i, j, j + segments], 1), np.stack([i, j + segments, i + segments], 1)]
    caps = np.r_[np.stack([np.full(segments, 2 * segments), j, i], 1),
                 np.stack([np.full(segments, 2 * segments + 1), i + segments, j + segments], 1)]
    return _mesh(verts, np.r_[side, caps], label, color, pattern)


def blob(center, radii, label: int, color, pattern: int = PLAIN) -> Mesh:
    """An octahedron subdivided once and scaled: a cheap round crown or bush."""
    v = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], np.float64)
    f = [(0, 2, 4), (2, 1, 4), (1, 3, 4), (3, 0, 4), (2, 0, 5), (1, 2, 5), (3, 1, 5), (0, 3, 5)]
    verts, faces = list(v), []
    for a, b, c in f:
        ab, bc, ca = (len(verts) + k for k in range(3))
        verts += [(v[a] + v[b]) / 2, (v[b] + v[c]) / 2, (v[c] + v[a]) / 2]
        faces += [(a, ab, ca), (ab, b, bc), (ca, bc, c), (ab, bc, ca)]
    verts = np.array(verts)
    verts /= np.linalg.norm(verts, axis=1, keepdims=True)
    return _mesh(verts * radii + center, faces, label, color, pattern)
