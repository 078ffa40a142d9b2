"""The pose CNN (DESIGN.md, method step 4): the camera image and the label map rendered at the coarse pose
in, a correction of the coarse pose out (7 numbers: quaternion offset + translation, rigid.apply_correction).
DeMoN-style stages of 1D filter pairs (k x 1 then 1 x k, each stride 2 along its axis)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from . import config_from_dict
from .layers import FilterPair, filter_pairs, regression_head


@dataclass(frozen=True)
class PoseCNNConfig:
    """Defaults read like the paper's channel list {32, 32, 64, 128, 256, 1024, 128, 7}."""

    num_classes: int = 30                                   # label ids 0..29 (labels.py), one-hot encoded
    stage_channels: tuple[int, ...] = (32, 32, 64, 128, 256)
    stage_kernels: tuple[int, ...] = (7, 5, 3, 3, 3)
    fc_channels: tuple[int, ...] = (1024, 128)
    pooled_size: tuple[int, int] = (3, 4)                   # rows, cols before the fully connected layers
    with_labels: bool = True                                # False: the image alone (the PoseNet baseline)

    @classmethod
    def from_dict(cls, doc: dict) -> PoseCNNConfig:
        """Strict: an unknown key is an error naming it."""
        return config_from_dict(cls, doc, "pose CNN")


class PoseCNN(nn.Module):
    """RGB (B, 3, H, W) in [0, 1] + label ids (B, H, W) -> (B, 7) correction of the coarse pose.

    The image and the one-hot label map each get their own first stage (they look nothing alike); the
    streams are concatenated and go through the remaining stages, an adaptive pooling and the
    fully connected layers. The last layer starts at zero: an untrained net returns the coarse pose."""

    def __init__(self, config: PoseCNNConfig = PoseCNNConfig()) -> None:
        super().__init__()
        self.config = config
        c, k = config.stage_channels, config.stage_kernels
        self.image_stem = FilterPair(3, c[0], k[0])
        self.label_stem = FilterPair(config.num_classes, c[0], k[0]) if config.with_labels else None
        self.stages = filter_pairs((2 if config.with_labels else 1) * c[0], c[1:], k[1:])
        self.pool, self.fc, self.head = regression_head(c[-1], config.pooled_size, config.fc_channels)

    def forward(self, image: torch.Tensor, labels: torch.Tensor | None = None) -> torch.Tensor:
        x = self.image_stem(image)
        if self.label_stem is not None:
            onehot = nn.functional.one_hot(labels.long().clamp(0, self.config.num_classes - 1),
                                           self.config.num_classes).permute(0, 3, 1, 2).to(image.dtype)
            x = torch.cat([x, self.label_stem(onehot)], 1)
        return self.head(self.fc(self.pool(self.stages(x)).flatten(1)))
