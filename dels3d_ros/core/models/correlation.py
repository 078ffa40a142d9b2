"""The cost volume and the feature warp of PWC-Net (Sun et al., CVPR 2018), the layers CMRNet compares a
camera image with a map through."""

from __future__ import annotations

import torch
from torch.nn import functional as F


def cost_volume(a: torch.Tensor, b: torch.Tensor, radius: int) -> torch.Tensor:
    """(B, C, H, W) twice -> (B, (2r+1)^2, H, W): c(x, d) = a(x) . b(x + d) / C for every displacement d of
    the search window |d|_inf <= r, row-major from (-r, -r); b is zero outside the image (PWC-Net Eq. 2)."""
    _, c, h, w = a.shape
    k = 2 * radius + 1
    padded = F.pad(b, (radius, radius, radius, radius))
    # a product per displacement: 10x faster than one product with F.unfold's patches, forward and backward
    return torch.stack([(a * padded[:, :, dy:dy + h, dx:dx + w]).sum(1) for dy in range(k) for dx in range(k)],
                       1) / c


def warp(features: torch.Tensor, flow: torch.Tensor) -> torch.Tensor:
    """features (B, C, H, W) sampled at x + flow(x) (flow (B, 2, H, W), pixels, x then y), bilinearly; zero
    outside (PWC-Net's warping layer)."""
    _, _, h, w = features.shape
    ys, xs = torch.meshgrid(torch.arange(h, dtype=flow.dtype, device=flow.device),
                            torch.arange(w, dtype=flow.dtype, device=flow.device), indexing="ij")
    # grid_sample's coordinates: -1 and 1 are the centres of the corner pixels (align_corners=True)
    gx = (xs + flow[:, 0]) * (2.0 / max(w - 1, 1)) - 1.0
    gy = (ys + flow[:, 1]) * (2.0 / max(h - 1, 1)) - 1.0
    return F.grid_sample(features, torch.stack([gx, gy], -1), align_corners=True, padding_mode="zeros")
