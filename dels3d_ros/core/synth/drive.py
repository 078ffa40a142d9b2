"""The ego drive: a route over the street grid, smoothed into a right-lane trajectory, and the
camera poses sampled along it. Each round drives the same route a little differently."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.ndimage import uniform_filter1d

from ..geometry import Pose
from .world import LANE_OFFSET, TownLayout


def perimeter_route(layout: TownLayout) -> list[tuple[int, int]]:
    """Grid nodes (i, j) of the loop around the whole town, counter-clockwise."""
    nx, ny = layout.blocks
    return ([(i, 0) for i in range(nx)] + [(nx, j) for j in range(ny)]
            + [(i, ny) for i in range(nx, 0, -1)] + [(0, j) for j in range(ny, 0, -1)])


def serpentine_route(layout: TownLayout) -> list[tuple[int, int]]:
    """A loop that drives every east-west street, alternating direction, then returns west-side."""
    nx, ny = layout.blocks
    nodes: list[tuple[int, int]] = []
    for j in range(ny + 1):
        row = [(i, j) for i in range(nx + 1)]
        nodes += row[1:] if j % 2 == 0 else row[::-1][1:]
        if j < ny:
            end = nx if j % 2 == 0 else 0
            nodes.append((end, j + 1))
    x_end = nodes[-1][0]
    if x_end != 0:
        nodes += [(i, ny) for i in range(x_end - 1, -1, -1)]
    nodes += [(0, j) for j in range(ny - 1, -1, -1)]
    # drop consecutive duplicates; the loop closes back on (0, 0)
    out = [nodes[0]]
    for n in nodes[1:]:
        if n != out[-1]:
            out.append(n)
    return [(0, 0)] + [n for n in out if n != (0, 0)]


def ego_lanes(layout: TownLayout, route: list[tuple[int, int]]) -> set[tuple[int, int]]:
    """(segment index, side) pairs the ego vehicle drives in (right-hand traffic)."""
    segs = layout.segments()
    bx, by = layout.block_size
    index = {(s.a, s.b): k for k, s in enumerate(segs)}
    lanes = set()
    for (i0, j0), (i1, j1) in zip(route, route[1:] + route[:1], strict=True):
        a, b = (i0 * bx, j0 * by), (i1 * bx, j1 * by)
        if (a, b) in index:
            lanes.add((index[(a, b)], -1))
        elif (b, a) in index:
            lanes.add((index[(b, a)], 1))
    return lanes


@dataclass(frozen=True)
class DriveStyle:
    """How one round drives the route."""

    speed: float = 8.0              # m/s mean
    lateral_amplitude: float = 0.3  # m, slow weaving inside the lane
    camera_height: float = 1.6      # m above the road
    pitch_deg: float = 2.0          # camera looks slightly down
    jitter_deg: float = 0.3         # per-frame attitude noise (suspension)


def lane_centerline(layout: TownLayout, route: list[tuple[int, int]], corner_radius: float = 7.0,
                    step: float = 0.25) -> np.ndarray:
    """(N, 2) points every `step` m along the right lane of the closed route, corners rounded."""
    bx, by = layout.block_size
    nodes = np.array([(i * bx, j * by) for i, j in route], np.float64)
    nodes = np.r_[nodes, nodes[:1]]
    pts = []
    for a, b in zip(nodes[:-1], nodes[1:], strict=True):
        n = max(1, int(np.ceil(np.linalg.norm(b - a) / step)))
        pts.append(a + (b - a) * np.arange(n)[:, None] / n)
    line = np.concatenate(pts)
    # A circular moving average rounds every corner over about corner_radius metres.
    window = max(3, int(2 * corner_radius / step) | 1)
    smooth = uniform_filter1d(line, size=window, axis=0, mode="wrap")
    tangent = np.gradient(smooth, axis=0)
    tangent /= np.linalg.norm(tangent, axis=1, keepdims=True)
    right = np.stack([tangent[:, 1], -tangent[:, 0]], axis=1)
    return smooth + LANE_OFFSET * right


def camera_poses(centerline: np.ndarray, spacing: float, style: DriveStyle,
                 rng: np.random.Generator) -> tuple[list[Pose], np.ndarray]:
    """Camera-to-map poses every `spacing` m of arc length, and their times (s) from the start."""
    seg = np.linalg.norm(np.diff(np.r_[centerline, centerline[:1]], axis=0), axis=1)
    arc = np.r_[0.0, np.cumsum(seg)]
    closed = np.r_[centerline, centerline[:1]]
    total = arc[-1]
    s = np.arange(0.0, total - 1e-6, spacing) + rng.uniform(0, spacing)
    phases = rng.uniform(0, 2 * np.pi, 3)
    wavelengths = np.array([37.0, 83.0, 151.0])
    lateral = style.lateral_amplitude * np.mean(np.sin(2 * np.pi * s[:, None] / wavelengths + phases), axis=1)
    speed = style.speed * (1 + 0.15 * np.sin(2 * np.pi * s / 211.0 + phases[0]))
    times = np.cumsum(np.r_[0.0, np.diff(s) / speed[1:]])
    xy = np.stack([np.interp(s, arc, closed[:, k]) for k in range(2)], axis=1)
    ahead = np.stack([np.interp(s + 1.0, arc, closed[:, k], period=total) for k in range(2)], axis=1)
    fwd = ahead - xy
    fwd /= np.linalg.norm(fwd, axis=1, keepdims=True)
    right2 = np.stack([fwd[:, 1], -fwd[:, 0]], axis=1)
    xy = xy + lateral[:, None] * right2
    poses = []
    for k in range(len(s)):
        jitter = rng.normal(0, np.deg2rad(style.jitter_deg), 2)
        pitch = np.deg2rad(style.pitch_deg) + jitter[0]
        z_fwd = np.array([fwd[k, 0] * np.cos(pitch), fwd[k, 1] * np.cos(pitch), -np.sin(pitch)])
        x_right = np.array([right2[k, 0], right2[k, 1], 0.0])
        x_right = np.cos(jitter[1]) * x_right + np.sin(jitter[1]) * np.cross(z_fwd, x_right)
        x_right -= z_fwd * np.dot(x_right, z_fwd)
        x_right /= np.linalg.norm(x_right)
        y_down = np.cross(z_fwd, x_right)
        m = np.eye(4)
        m[:3, :3] = np.stack([x_right, y_down, z_fwd], axis=1)
        m[:3, 3] = [xy[k, 0], xy[k, 1], style.camera_height + rng.normal(0, 0.01)]
        poses.append(Pose.from_matrix(m))
    return poses, times
