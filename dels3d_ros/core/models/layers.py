"""Building blocks shared by the pose and segment CNNs."""

from __future__ import annotations

from torch import nn


class FilterPair(nn.Sequential):
    """k x 1 then 1 x k convolutions (DeMoN's 1D filter pairs), each batch-normalised, each with `stride` along
    its own axis: stride 2 is a 2x-downsampling stage. (DeMoN has no normalisation; with it the nets learn
    in the few thousand steps 2 CPU cores allow.)"""

    def __init__(self, c_in: int, c_out: int, k: int, stride: int = 2) -> None:
        super().__init__(nn.Conv2d(c_in, c_out, (k, 1), stride=(stride, 1), padding=(k // 2, 0), bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True),
                         nn.Conv2d(c_out, c_out, (1, k), stride=(1, stride), padding=(0, k // 2), bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


def conv_bn_relu(c_in: int, c_out: int, stride: int = 1) -> nn.Sequential:
    """3 x 3 convolution, batch norm, ReLU (folded into one convolution for inference)."""
    return nn.Sequential(nn.Conv2d(c_in, c_out, 3, stride=stride, padding=1, bias=False),
                         nn.BatchNorm2d(c_out), nn.ReLU(inplace=True))


def filter_pairs(c_in: int, channels: tuple[int, ...], kernels: tuple[int, ...]) -> nn.Sequential:
    """Stages of FilterPair, each halving the resolution."""
    stages = []
    for c_out, k in zip(channels, kernels, strict=True):
        stages.append(FilterPair(c_in, c_out, k))
        c_in = c_out
    return nn.Sequential(*stages)


def regression_head(c_in: int, pooled_size: tuple[int, int], widths: tuple[int, ...],
                    outputs: int = 7) -> tuple[nn.AdaptiveAvgPool2d, nn.Sequential, nn.Linear]:
    """An adaptive pooling, Linear + ReLU layers of these widths and a last linear layer that starts at zero (an
    untrained pose CNN returns the coarse pose)."""
    layers, n_in = [], c_in * pooled_size[0] * pooled_size[1]
    for n_out in widths:
        layers += [nn.Linear(n_in, n_out), nn.ReLU(inplace=True)]
        n_in = n_out
    last = nn.Linear(n_in, outputs)
    nn.init.zeros_(last.weight)
    nn.init.zeros_(last.bias)
    return nn.AdaptiveAvgPool2d(pooled_size), nn.Sequential(*layers), last
