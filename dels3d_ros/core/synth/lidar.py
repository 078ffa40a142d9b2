"""A push-broom mobile-mapping LiDAR (after the two-scanner survey vans of ApolloScape): rays in
two vertical planes turned +-30 deg about the vertical, fired every `line_spacing` metres along
the drive. Density falls with range by construction; glass returns nothing; movers are captured
where they were at the moment of the scan."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d

from .mesh import Mesh
from .world import Mover, movers_mesh


@dataclass(frozen=True)
class ScannerConfig:
    line_spacing: float = 0.1      # m between scan lines along the drive
    angle_step_deg: float = 0.35   # angular step inside a scan line
    height: float = 2.2            # m, scanner above the road
    plane_yaw_deg: float = 30.0    # each scanner plane turned this much from the lateral axis
    max_range: float = 80.0
    range_noise: float = 0.004     # m, 1 sigma
    blocked_deg: float = 35.0      # half-angle straight down hidden by the van itself
    chunk: float = 15.0            # m of drive simulated with the movers frozen at one instant


def _scene(mesh: Mesh) -> o3d.t.geometry.RaycastingScene:
    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices), o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    return scene


def _cast(scene, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ans = scene.cast_rays(o3d.core.Tensor(rays))
    return ans["t_hit"].numpy(), ans["primitive_ids"].numpy().astype(np.int64)


def scan_round(static: Mesh, movers: list[Mover], centerline: np.ndarray, speed: float, config: ScannerConfig,
               rng: np.random.Generator, static_scene=None) -> tuple[np.ndarray, np.ndarray]:
    """One round's scan along the closed lane centreline: (N, 3) float32 points, (N,) uint8 labels."""
    static_scene = static_scene or _scene(static)
    closed = np.r_[centerline, centerline[:1]]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))]
    s = np.arange(0.0, arc[-1], config.line_spacing)
    xy = np.stack([np.interp(s, arc, closed[:, k]) for k in range(2)], 1)
    ahead = np.stack([np.interp(s + 0.5, arc, closed[:, k], period=arc[-1]) for k in range(2)], 1)
    fwd = ahead - xy
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    right = np.stack([fwd[:, 1], -fwd[:, 0]], 1)

    theta = np.deg2rad(np.arange(-180.0, 180.0, config.angle_step_deg))
    theta = theta[np.abs(np.abs(theta) - np.pi) > np.deg2rad(config.blocked_deg)]   # 0 = up, +-pi = down
    a = np.deg2rad(config.plane_yaw_deg)
    pts, labs = [], []
    for start in np.arange(0.0, arc[-1], config.chunk):
        idx = np.flatnonzero((s >= start) & (s < start + config.chunk))
        if not len(idx):
            continue
        mover_mesh = movers_mesh(movers, float(s[idx].mean() / speed))
        dirs = []
        for sign in (1, -1):
            # plane spanned by the vertical and the lateral axis turned by +-a towards forward
            lateral = np.cos(a) * right[idx] + sign * np.sin(a) * fwd[idx]
            d = (np.sin(theta)[None, :, None] * np.c_[lateral, np.zeros(len(idx))][:, None, :]
                 + np.cos(theta)[None, :, None] * np.array([0.0, 0.0, 1.0]))
            dirs.append(d.reshape(-1, 3))
        dirs = np.concatenate(dirs)
        origins = np.repeat(np.c_[xy[idx], np.full(len(idx), config.height)], len(theta), axis=0)
        origins = np.r_[origins, origins]
        rays = np.c_[origins, dirs].astype(np.float32)
        t_static, prim_static = _cast(static_scene, rays)
        label = np.where(static.is_glass[np.minimum(prim_static, len(static.labels) - 1)], 0,
                         static.labels[np.minimum(prim_static, len(static.labels) - 1)])
        t = t_static
        if len(mover_mesh.triangles):
            t_mov, prim_mov = _cast(_scene(mover_mesh), rays)
            closer = t_mov < t_static
            t = np.where(closer, t_mov, t_static)
            label = np.where(closer, mover_mesh.labels[np.minimum(prim_mov, len(mover_mesh.labels) - 1)], label)
        keep = np.isfinite(t) & (t < config.max_range) & (label > 0)
        r = t[keep] + rng.normal(0.0, config.range_noise, int(keep.sum()))
        pts.append(origins[keep] + dirs[keep] * r[:, None])
        labs.append(label[keep].astype(np.uint8))
    return np.concatenate(pts).astype(np.float32), np.concatenate(labs)
