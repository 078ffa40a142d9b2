"""The segmentation baseline a user would pick instead: LR-ASPP on MobileNetV3-Large (Howard et al., 2019),
written after torchvision's `lraspp_mobilenet_v3_large` (the same block table, dilated last stage, the
40-channel stride-8 low branch, 128 inter channels). torchvision itself does not load with the CPU torch
build on this machine kind; its pretrained weights cannot be downloaded here, so it trains from scratch."""

from __future__ import annotations

from dataclasses import dataclass
from functools import partial

import torch
from torch import nn
from torch.nn import functional as F

from . import config_from_dict

# torchvision's mobilenet_v3_large table: kernel, expanded, out, squeeze-excite, activation, stride, dilation
MOBILENET_V3_LARGE = (
    (3, 16, 16, False, "RE", 1, 1),
    (3, 64, 24, False, "RE", 2, 1),
    (3, 72, 24, False, "RE", 1, 1),
    (5, 72, 40, True, "RE", 2, 1),
    (5, 120, 40, True, "RE", 1, 1),
    (5, 120, 40, True, "RE", 1, 1),
    (3, 240, 80, False, "HS", 2, 1),
    (3, 200, 80, False, "HS", 1, 1),
    (3, 184, 80, False, "HS", 1, 1),
    (3, 184, 80, False, "HS", 1, 1),
    (3, 480, 112, True, "HS", 1, 1),
    (3, 672, 112, True, "HS", 1, 1),
    (5, 672, 160, True, "HS", 2, 2),
    (5, 960, 160, True, "HS", 1, 2),
    (5, 960, 160, True, "HS", 1, 2),
)
_norm = partial(nn.BatchNorm2d, eps=0.001, momentum=0.01)


def _make_divisible(v: float, divisor: int = 8) -> int:
    new_v = max(divisor, int(v + divisor / 2) // divisor * divisor)
    return new_v + divisor if new_v < 0.9 * v else new_v


def _conv_bn_act(c_in: int, c_out: int, k: int, stride: int = 1, dilation: int = 1, groups: int = 1,
                 act: type[nn.Module] | None = nn.ReLU) -> nn.Sequential:
    layers = [nn.Conv2d(c_in, c_out, k, stride, (k - 1) // 2 * dilation, dilation, groups, bias=False),
              _norm(c_out)]
    return nn.Sequential(*layers, act(inplace=True)) if act else nn.Sequential(*layers)


class SqueezeExcitation(nn.Module):
    def __init__(self, channels: int, squeeze: int) -> None:
        super().__init__()
        self.fc1, self.fc2 = nn.Conv2d(channels, squeeze, 1), nn.Conv2d(squeeze, channels, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        s = self.fc2(F.relu(self.fc1(F.adaptive_avg_pool2d(x, 1)), inplace=True))
        return x * F.hardsigmoid(s, inplace=True)


class InvertedResidual(nn.Module):
    def __init__(self, c_in: int, k: int, expanded: int, c_out: int, se: bool, act: str, stride: int,
                 dilation: int) -> None:
        super().__init__()
        self.residual = stride == 1 and c_in == c_out
        act_cls = nn.Hardswish if act == "HS" else nn.ReLU
        layers = [] if expanded == c_in else [_conv_bn_act(c_in, expanded, 1, act=act_cls)]
        layers.append(_conv_bn_act(expanded, expanded, k, 1 if dilation > 1 else stride, dilation, expanded,
                                   act=act_cls))
        if se:
            layers.append(SqueezeExcitation(expanded, _make_divisible(expanded // 4)))
        layers.append(_conv_bn_act(expanded, c_out, 1, act=None))
        self.block = nn.Sequential(*layers)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.block(x)
        return y + x if self.residual else y


@dataclass(frozen=True)
class LRASPPConfig:
    num_classes: int = 30
    inter_channels: int = 128

    @classmethod
    def from_dict(cls, doc: dict) -> LRASPPConfig:
        """Strict: an unknown key is an error naming it."""
        return config_from_dict(cls, doc, "LR-ASPP")


class LRASPP(nn.Module):
    """RGB (B, 3, H, W) in [0, 1] -> class scores (B, classes, H, W). 3.2 M parameters with 30 classes."""

    low_stage = 4            # after the third stride-2 block: 40 channels at 1/8 (torchvision's low_pos)

    def __init__(self, config: LRASPPConfig = LRASPPConfig()) -> None:
        super().__init__()
        self.config = config
        blocks, c_in = [_conv_bn_act(3, 16, 3, 2, act=nn.Hardswish)], 16
        for row in MOBILENET_V3_LARGE:
            blocks.append(InvertedResidual(c_in, *row))
            c_in = row[2]
        blocks.append(_conv_bn_act(c_in, 6 * c_in, 1, act=nn.Hardswish))
        self.features = nn.Sequential(*blocks)
        high, n, inter = 6 * c_in, config.num_classes, config.inter_channels
        self.cbr = _conv_bn_act(high, inter, 1)
        self.scale = nn.Sequential(nn.AdaptiveAvgPool2d(1), nn.Conv2d(high, inter, 1, bias=False), nn.Sigmoid())
        self.low_classifier = nn.Conv2d(MOBILENET_V3_LARGE[self.low_stage - 1][2], n, 1)
        self.high_classifier = nn.Conv2d(inter, n, 1)

    def forward(self, image: torch.Tensor, prior: None = None) -> torch.Tensor:
        low = self.features[: self.low_stage + 1](image)
        high = self.features[self.low_stage + 1:](low)
        x = F.interpolate(self.cbr(high) * self.scale(high), size=low.shape[-2:], mode="bilinear",
                          align_corners=False)
        out = self.low_classifier(low) + self.high_classifier(x)
        return F.interpolate(out, size=image.shape[-2:], mode="bilinear", align_corners=False)
