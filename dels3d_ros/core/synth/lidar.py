"""A two-scanner mobile-mapping van, after the layout of RIEGL's VMX systems that surveyed
ApolloScape: two 360-degree profile scanners at the rear of the roof, their scan planes turned
+-45 deg about the vertical so that from above they cross in an X, and tilted so that the part
of each plane below the scanner reaches the road behind the van. The van's body (a box ahead of
and below the scanners) hides what lies in front of it, which the scanners see a moment later.
Density falls with range by construction; glass returns nothing; movers are captured where they
were at the moment of the scan."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .mesh import Mesh
from .world import Mover, movers_mesh


@dataclass(frozen=True)
class ScannerConfig:
    line_spacing: float = 0.1      # m driven between two profiles of one scanner
    angle_step_deg: float = 0.35   # angular step inside a profile
    height: float = 2.9            # m, scanner centres above the road (roof rack of a large van)
    plane_yaw_deg: float = 45.0    # each scan plane turned this much from the lateral axis (the X)
    plane_tilt_deg: float = 20.0   # each plane tilted about its own horizontal axis, its lower half backwards
    max_range: float = 80.0
    range_noise: float = 0.004     # m, 1 sigma
    path_offset: float = 0.3       # m, each round keeps its own line in the lane: a constant offset in +-this
    # The van body in van coordinates relative to the scanners (forward, left, up from the road), metres:
    # the scanners sit 0.2 m behind the rear of a 5.8 m long, 2 m wide, 2.6 m high body.
    body_forward: tuple[float, float] = (0.2, 6.0)
    body_half_width: float = 1.0
    body_up: tuple[float, float] = (0.3, 2.6)
    chunk: float = 15.0            # m of drive simulated with the movers frozen at one instant


def raycast_scene(mesh: Mesh):
    """An Open3D raycasting scene of the mesh's triangles."""
    # imported here, not with the module: every `dels3d` command's parser imports this module (2 s)
    import open3d as o3d

    scene = o3d.t.geometry.RaycastingScene()
    scene.add_triangles(o3d.core.Tensor(mesh.vertices), o3d.core.Tensor(mesh.triangles.astype(np.uint32)))
    return scene


def _cast(scene, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    import open3d as o3d

    ans = scene.cast_rays(o3d.core.Tensor(rays))
    return ans["t_hit"].numpy(), ans["primitive_ids"].numpy().astype(np.int64)


def profile_directions(config: ScannerConfig) -> np.ndarray:
    """(2, A, 3) ray directions of both scanners in van coordinates (forward, left, up)."""
    theta = np.deg2rad(np.arange(-180.0, 180.0, config.angle_step_deg))       # 0 = up, +-pi = down
    yaw, tilt = np.deg2rad(config.plane_yaw_deg), np.deg2rad(config.plane_tilt_deg)
    up = np.array([0.0, 0.0, 1.0])
    out = []
    for sign in (1.0, -1.0):
        # the plane's horizontal axis: the lateral axis (-left) turned towards forward
        a = np.array([sign * np.sin(yaw), -np.cos(yaw), 0.0])
        back = np.cross(up, a)
        back = back if back[0] < 0 else -back                                  # horizontal, a's normal, backwards
        b = np.cos(tilt) * up - np.sin(tilt) * back                           # "up" in the plane: leans forward
        out.append(np.sin(theta)[:, None] * a + np.cos(theta)[:, None] * b)
    return np.stack(out)


def body_blocks(dirs: np.ndarray, config: ScannerConfig) -> np.ndarray:
    """True for van-frame rays from the scanner that enter the van's body box (a slab test)."""
    origin = np.array([0.0, 0.0, config.height])
    lo = np.array([config.body_forward[0], -config.body_half_width, config.body_up[0]])
    hi = np.array([config.body_forward[1], config.body_half_width, config.body_up[1]])
    with np.errstate(divide="ignore", invalid="ignore"):
        t0, t1 = (lo - origin) / dirs, (hi - origin) / dirs
    near = np.nanmax(np.minimum(t0, t1), axis=-1)
    far = np.nanmin(np.maximum(t0, t1), axis=-1)
    return (far >= np.maximum(near, 0.0)) & np.isfinite(far)


def scan_round(static: Mesh, movers: list[Mover], centerline: np.ndarray, speed: float, config: ScannerConfig,
               rng: np.random.Generator, static_scene=None) -> tuple[np.ndarray, np.ndarray]:
    """One round's scan along the closed lane centreline: (N, 3) float32 points, (N,) uint8 labels."""
    static_scene = static_scene or raycast_scene(static)
    closed = np.r_[centerline, centerline[:1]]
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(closed, axis=0), axis=1))]
    # no two rounds sample the same places: their own profile phase and line in the lane
    s = np.arange(rng.uniform(0.0, config.line_spacing), arc[-1], config.line_spacing)
    offset = rng.uniform(-config.path_offset, config.path_offset)
    xy = np.stack([np.interp(s, arc, closed[:, k]) for k in range(2)], 1)
    ahead = np.stack([np.interp(s + 0.5, arc, closed[:, k], period=arc[-1]) for k in range(2)], 1)
    fwd = ahead - xy
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    left = np.stack([-fwd[:, 1], fwd[:, 0]], 1)
    xy = xy - offset * left

    van_dirs = van_directions(config)
    pts, labs = [], []
    for start in np.arange(0.0, arc[-1], config.chunk):
        idx = np.flatnonzero((s >= start) & (s < start + config.chunk))
        if not len(idx):
            continue
        mover_mesh = movers_mesh(movers, float(s[idx].mean() / speed))
        p, lab = scan_profiles(static, static_scene, mover_mesh, xy[idx], fwd[idx], van_dirs, config, rng)
        pts.append(p)
        labs.append(lab)
    return np.concatenate(pts).astype(np.float32), np.concatenate(labs)


def van_directions(config: ScannerConfig) -> np.ndarray:
    """Both scanners' rays in van coordinates, less those the van's body hides on every profile."""
    van_dirs = profile_directions(config).reshape(-1, 3)
    return van_dirs[~body_blocks(van_dirs, config)]


def scan_profiles(static: Mesh, static_scene, mover_mesh: Mesh, xy: np.ndarray, fwd: np.ndarray,
                  van_dirs: np.ndarray, config: ScannerConfig, rng: np.random.Generator,
                  min_range: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The hits (float64 points, labels) of one profile per van position (xy, unit forward fwd), movers frozen;
    none nearer than min_range (a real scanner's blind zone; 0 keeps a ray that starts on a surface)."""
    left = np.stack([-fwd[:, 1], fwd[:, 0]], 1)
    # van (forward, left, up) -> map, per profile
    dirs = (van_dirs[None, :, :1] * np.c_[fwd, np.zeros(len(xy))][:, None, :]
            + van_dirs[None, :, 1:2] * np.c_[left, np.zeros(len(xy))][:, None, :]
            + van_dirs[None, :, 2:] * np.array([0.0, 0.0, 1.0])).reshape(-1, 3)
    origins = np.repeat(np.c_[xy, np.full(len(xy), config.height)], len(van_dirs), axis=0)
    rays = np.c_[origins, dirs].astype(np.float32)
    t_static, prim_static = _cast(static_scene, rays)
    label = np.where(static.is_glass[np.minimum(prim_static, len(static.labels) - 1)], 0,
                     static.labels[np.minimum(prim_static, len(static.labels) - 1)])
    t = t_static
    if len(mover_mesh.triangles):
        t_mov, prim_mov = _cast(raycast_scene(mover_mesh), rays)
        closer = t_mov < t_static
        t = np.where(closer, t_mov, t_static)
        label = np.where(closer, mover_mesh.labels[np.minimum(prim_mov, len(mover_mesh.labels) - 1)], label)
    keep = np.isfinite(t) & (t < config.max_range) & (label > 0) & (t >= min_range)
    r = t[keep] + rng.normal(0.0, config.range_noise, int(keep.sum()))
    return origins[keep] + dirs[keep] * r[:, None], label[keep].astype(np.uint8)
