"""Batched rigid transforms in torch, with the conventions of core/geometry.py: quaternions scalar-last
(x, y, z, w), camera-to-map poses p_map = R p_cam + t."""

from __future__ import annotations

import torch

IDENTITY_QUATERNION = (0.0, 0.0, 0.0, 1.0)


def quaternion_to_matrix(q: torch.Tensor) -> torch.Tensor:
    """(..., 4) quaternions (x, y, z, w), normalised here -> (..., 3, 3) rotation matrices."""
    x, y, z, w = torch.unbind(q / q.norm(dim=-1, keepdim=True).clamp_min(1e-12), dim=-1)
    return torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w),
        2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w),
        2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y),
    ], dim=-1).reshape(*q.shape[:-1], 3, 3)


def apply_correction(coarse_r: torch.Tensor, coarse_t: torch.Tensor,
                     output: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """The pose CNN's 7 outputs as a correction in the coarse camera's frame, T = T_coarse o Delta (SE(3)).

    output (B, 7) = quaternion offset (4) + translation (3): Delta's quaternion is output[:4] + (0, 0, 0, 1)
    normalised, so an all-zero output leaves the coarse pose as it is."""
    q = output[:, :4] + output.new_tensor(IDENTITY_QUATERNION)
    delta_r = quaternion_to_matrix(q)
    return coarse_r @ delta_r, coarse_t + (coarse_r @ output[:, 4:, None]).squeeze(-1)


def project(points_map: torch.Tensor, r: torch.Tensor, t: torch.Tensor, k: torch.Tensor,
            min_depth: float = 0.1) -> torch.Tensor:
    """(B, N, 3) map points seen from camera-to-map poses (B, 3, 3), (B, 3) through intrinsics (B, 3, 3) or
    (3, 3) -> (B, N, 2) pixels; depth is clamped at min_depth so points behind a wrong pose stay finite."""
    cam = (points_map - t[:, None, :]) @ r                       # R^T (X - t), row vectors
    z = cam[..., 2:].clamp_min(min_depth)
    k = k.expand(len(points_map), 3, 3) if k.dim() == 2 else k
    uv = cam[..., :2] / z
    return uv * torch.stack([k[:, 0, 0], k[:, 1, 1]], -1)[:, None, :] + k[:, None, :2, 2]


def so3_exp(w: torch.Tensor) -> torch.Tensor:
    """(..., 3) rotation vectors -> (..., 3, 3) matrices (Rodrigues; the series near zero keeps gradients)."""
    theta2 = (w * w).sum(-1, keepdim=True)[..., None]
    theta = theta2.clamp_min(1e-12).sqrt()
    small = theta2 < 1e-8
    a = torch.where(small, 1 - theta2 / 6, torch.sin(theta) / theta)
    b = torch.where(small, 0.5 - theta2 / 24, (1 - torch.cos(theta)) / theta2.clamp_min(1e-12))
    x, y, z = torch.unbind(w, -1)
    o = torch.zeros_like(x)
    k = torch.stack([o, -z, y, z, o, -x, -y, x, o], -1).reshape(*w.shape[:-1], 3, 3)
    return torch.eye(3, dtype=w.dtype, device=w.device) + a * k + b * (k @ k)


def so3_log(r: torch.Tensor) -> torch.Tensor:
    """(..., 3, 3) rotations (angle below pi) -> (..., 3) rotation vectors; atan2 keeps it exact near zero."""
    s = 0.5 * torch.stack([r[..., 2, 1] - r[..., 1, 2], r[..., 0, 2] - r[..., 2, 0], r[..., 1, 0] - r[..., 0, 1]], -1)
    sin = (s * s).sum(-1, keepdim=True).add(1e-18).sqrt()
    cos = 0.5 * (r[..., 0, 0] + r[..., 1, 1] + r[..., 2, 2] - 1)[..., None]
    theta = torch.atan2(sin, cos)
    return s * torch.where(sin < 1e-6, 1 + theta * theta / 6, theta / sin)
