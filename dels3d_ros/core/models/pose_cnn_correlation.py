"""The correlation pose CNN (after CMRNet, Cattaneo et al. 2019, on PWC-Net's layers): the camera image and the
label map rendered at the coarse pose are encoded apart, compared through a cost volume at 1/8 of the input,
then again at 1/4 after the label features are warped by the flow the coarse level found, and the pose
correction (7 numbers, as PoseCNN's) is regressed from the two levels' decoders.

Why the label map and not the rendered depth: the label map's class boundaries (kerb, facade, pole, sky line)
are where the image has edges, so the two correlate; a depth map has no counterpart in one RGB image, and the
renderer node would have to publish it."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from . import config_from_dict
from .correlation import cost_volume, warp
from .layers import conv_bn_relu, filter_pairs, regression_head

ENCODER_KERNELS = (7, 5, 3)


@dataclass(frozen=True)
class CorrelationPoseCNNConfig:
    num_classes: int = 30                                 # label ids 0..29 (labels.py), one-hot encoded
    encoder_channels: tuple[int, int, int] = (16, 32, 64)  # at 1/2, 1/4, 1/8 of the input
    coarse_radius: int = 4                                 # search window at 1/8: +-4 px = +-32 input px
    fine_radius: int = 3                                   # at 1/4, after the warp: +-3 px = +-12 input px
    decoder_channels: int = 64
    head_channels: tuple[int, int] = (128, 256)           # 1/16, 1/32
    fc_channels: tuple[int, ...] = (512, 128)
    pooled_size: tuple[int, int] = (3, 4)

    @classmethod
    def from_dict(cls, doc: dict) -> CorrelationPoseCNNConfig:
        """Strict: an unknown key is an error naming it."""
        return config_from_dict(cls, doc, "correlation pose CNN")


def _pyramid(encoder: nn.Sequential, x: torch.Tensor) -> list[torch.Tensor]:
    levels = []
    for stage in encoder:
        x = stage(x)
        levels.append(x)
    return levels                    # 1/2, 1/4, 1/8


class CorrelationPoseCNN(nn.Module):
    """RGB (B, 3, H, W) in [0, 1] + label ids (B, H, W) -> (B, 7) correction of the coarse pose, any H and W.
    The flow head and the last layer start at zero: an untrained net returns the coarse pose."""

    def __init__(self, config: CorrelationPoseCNNConfig = CorrelationPoseCNNConfig()) -> None:
        super().__init__()
        self.config = config
        e, d = config.encoder_channels, config.decoder_channels
        self.image_encoder = filter_pairs(3, e, ENCODER_KERNELS)
        self.label_encoder = filter_pairs(config.num_classes, e, ENCODER_KERNELS)
        coarse_k, fine_k = (2 * config.coarse_radius + 1) ** 2, (2 * config.fine_radius + 1) ** 2
        self.coarse_decoder = nn.Sequential(conv_bn_relu(coarse_k + e[2], 96), conv_bn_relu(96, d))
        self.coarse_flow = nn.Conv2d(d, 2, 3, padding=1)
        self.fine_decoder = nn.Sequential(conv_bn_relu(fine_k + e[1] + 2, d), conv_bn_relu(d, d, stride=2))
        self.head_stages = filter_pairs(2 * d, config.head_channels, (3,) * len(config.head_channels))
        self.pool, self.fc, self.head = regression_head(config.head_channels[-1], config.pooled_size,
                                                        config.fc_channels)
        nn.init.zeros_(self.coarse_flow.weight)
        nn.init.zeros_(self.coarse_flow.bias)

    def forward(self, image: torch.Tensor, labels: torch.Tensor) -> torch.Tensor:
        onehot = F.one_hot(labels.long().clamp(0, self.config.num_classes - 1),
                           self.config.num_classes).permute(0, 3, 1, 2).to(image.dtype)
        _, img4, img8 = _pyramid(self.image_encoder, image)
        _, lab4, lab8 = _pyramid(self.label_encoder, onehot)
        coarse = self.coarse_decoder(torch.cat([cost_volume(img8, lab8, self.config.coarse_radius), img8], 1))
        # the coarse level's flow, at 1/4 (twice the pixels), brings the label features onto the image's
        flow = 2.0 * F.interpolate(self.coarse_flow(coarse), size=img4.shape[-2:], mode="bilinear",
                                   align_corners=False)
        fine = self.fine_decoder(torch.cat([cost_volume(img4, warp(lab4, flow), self.config.fine_radius),
                                            img4, flow], 1))
        if fine.shape[-2:] != coarse.shape[-2:]:        # odd sizes at 1/4
            fine = F.interpolate(fine, size=coarse.shape[-2:], mode="bilinear", align_corners=False)
        x = self.head_stages(torch.cat([coarse, fine], 1))
        return self.head(self.fc(self.pool(x).flatten(1)))
