"""The segment CNN (DESIGN.md, method step 6; paper Sec. 4.3, Fig. 4): the camera image and the label map
rendered at the refined pose in, per-pixel class scores out.

Two sub-networks, both of DeMoN-style 1D filter pairs. The first, an encoder-decoder with mirror (skip)
connections, parses the scene at 1/4 of the input; the second, a refinement net, brings it back to 1/2
with the image's detail. In both, the label map, one-hot encoded and embedded to 32 channels, is
concatenated after the first image layer (which they share), and a residual stream adds the rendered
labels to the output scores at the full size, so thin structures the map holds (poles, lights, signs)
keep their detail. Heads after the encoder and after the decoder supervise training
only."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn
from torch.nn import functional as F

from . import config_from_dict
from .layers import FilterPair, conv_bn_relu


@dataclass(frozen=True)
class SegCNNConfig:
    num_classes: int = 30                              # label ids 0..29 (labels.py); 0 (void) is never predicted
    with_prior: bool = True                            # False: the image alone ("SegCNN w/o pose")
    prior_channels: int = 32                           # the one-hot label map embedded to 32 channels (the paper)
    stem_channels: int = 24                            # the first image layer, 3 x 3 stride 2: 1/2
    encoder_channels: tuple[int, ...] = (32, 96, 192, 256)  # filter pairs, stride 2 each: 1/4 ... 1/32
    encoder_kernels: tuple[int, ...] = (3, 3, 3, 3)
    decoder_channels: tuple[int, ...] = (192, 96, 32)       # back up with mirror connections: 1/16, 1/8, 1/4
    refine_channels: int = 24                          # the refinement net, at 1/2

    @classmethod
    def from_dict(cls, doc: dict) -> SegCNNConfig:
        """Strict: an unknown key is an error naming it."""
        return config_from_dict(cls, doc, "segment CNN")


def class_fractions(labels: torch.Tensor, num_classes: int, size: tuple[int, int]) -> torch.Tensor:
    """Label ids (B, H, W) -> (B, h, w, classes): the share of each class in each cell of an h x w grid, i.e.
    the one-hot map averaged down (a pole one pixel wide still leaves its trace). A 1 x 1 convolution of it is
    the one-hot map embedded and averaged down, at a fraction of the cost."""
    b, hh, ww = labels.shape
    h, w = size
    rows = torch.arange(hh, device=labels.device) * h // hh
    cols = torch.arange(ww, device=labels.device) * w // ww
    cell = (rows[:, None] * w + cols[None, :]).flatten()
    index = ((torch.arange(b, device=labels.device)[:, None] * (h * w) + cell) * num_classes
             + labels.long().clamp(0, num_classes - 1).flatten(1))
    counts = torch.bincount(index.flatten(), minlength=b * h * w * num_classes).view(b, h, w, num_classes)
    return counts.float() * (h * w / (hh * ww))


class Pointwise(nn.Linear):
    """A 1 x 1 convolution as a matrix product over the channels (torch's CPU 1 x 1 convolution takes a slow
    im2col path). (B, C, H, W) -> (B, C', H, W), in channels-last memory; `nhwc` takes (B, H, W, C)."""

    def forward(self, x: torch.Tensor, nhwc: bool = False) -> torch.Tensor:
        return super().forward(x if nhwc else x.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)


class SegCNN(nn.Module):
    """RGB (B, 3, H, W) in [0, 1] (+ rendered label ids (B, H, W)) -> class scores (B, classes, H, W).

    In training mode it returns (scores, [encoder scores at 1/16, decoder scores at 1/4]) for the
    intermediate supervision; in eval mode only the scores, and the two heads are never run."""

    def __init__(self, config: SegCNNConfig = SegCNNConfig()) -> None:
        super().__init__()
        self.config = config
        n, p = config.num_classes, config.prior_channels if config.with_prior else 0
        # sub-network 1: encoder-decoder
        self.stem = conv_bn_relu(3, config.stem_channels, stride=2)
        self.prior = Pointwise(n, p, bias=False) if p else None       # one-hot -> 32 channels
        widths, c_in = [config.stem_channels + p], config.stem_channels + p
        self.encoder = nn.ModuleList()
        for c, k in zip(config.encoder_channels, config.encoder_kernels, strict=True):
            self.encoder.append(FilterPair(c_in, c, k))
            widths.append(c)
            c_in = c
        self.decoder = nn.ModuleList()
        for level, c in enumerate(config.decoder_channels):
            skip = widths[-2 - level]                  # the encoder output of the same size: the mirror
            self.decoder.append(FilterPair(c_in + skip, c, 3, stride=1))
            c_in = c
        self.encoder_head = nn.Conv2d(widths[-1], n, 1)
        self.decoder_head = nn.Conv2d(c_in, n, 1)
        # sub-network 2: refinement at 1/2, from the (shared) first image layer, the label map and the decoder
        r = config.refine_channels
        self.refine_prior = Pointwise(n, p, bias=False) if p else None
        # its input layer, a 1 x 1 convolution of [first image layer, decoder features, label embedding], as the
        # sum of one per part (no concatenated copy; the decoder's part taken at 1/4 before upsampling)
        self.refine_image = Pointwise(config.stem_channels, r, bias=False)
        self.refine_decoder = Pointwise(c_in, r, bias=False)
        self.refine_label = Pointwise(p, r, bias=False) if p else None
        if p:
            nn.init.zeros_(self.refine_label.weight)          # as the zeros a fine-tune from image-only gets
        self.refine = nn.Sequential(nn.BatchNorm2d(r), nn.ReLU(inplace=True), FilterPair(r, r, 3, stride=1))
        # scores at 1/2, each cell's for its 2 x 2 input pixels: the residual stream brings the map's detail to
        # the full size; a bilinear upsampling of every class's scores would cost more than the refinement net
        self.head = nn.Linear(r, n)
        # the residual stream from the rendered labels: a learned gain per class (softplus of this), starting
        # near nothing so that a model fine-tuned from the image-only one starts where that one is
        self.prior_gain = nn.Parameter(torch.full((n,), -4.0)) if p else None

    def forward(self, image: torch.Tensor, prior: torch.Tensor | None = None):
        cells, intermediate = self._cells(image, prior)
        n = self.config.num_classes
        # each 1/2 cell's scores to its 2 x 2 input pixels (channels-last memory)
        scores = cells.repeat_interleave(2, 1).repeat_interleave(2, 2)[:, : image.shape[-2], : image.shape[-1]]
        scores = scores.permute(0, 3, 1, 2)
        if self.prior_gain is not None:
            ids = prior.long().clamp(0, n - 1)[:, None]
            scores = scores.scatter_add(1, ids, self.residual_gain()[ids].to(scores.dtype))
        return (scores, intermediate) if self.training else scores

    def residual_gain(self) -> torch.Tensor:
        """What a rendered label adds to its class's score, per class (>= 0: the map is evidence for, never
        against, the class it shows)."""
        return F.softplus(self.prior_gain)

    @torch.no_grad()
    def labels(self, image: torch.Tensor, prior: torch.Tensor | None = None) -> torch.Tensor:
        """The argmax of forward() over the classes but void (B, H, W), without making the full-size scores
        (the node's path)."""
        cells, _ = self._cells(image, prior)
        cells[..., 0] = -torch.inf                                  # void is never predicted
        best, arg = cells.max(-1)
        size = image.shape[-2:]

        def up(a: torch.Tensor) -> torch.Tensor:
            return a.repeat_interleave(2, 1).repeat_interleave(2, 2)[:, : size[0], : size[1]]
        if self.prior_gain is None:
            return up(arg)
        ids = prior.long().clamp(0, self.config.num_classes - 1)
        b, h, w, n = cells.shape
        cell = (torch.arange(size[0]) // 2)[:, None] * w + (torch.arange(size[1]) // 2)[None, :]
        own = cells.view(b, h * w * n).gather(1, (cell[None] * n + ids).flatten(1)).view(ids.shape)
        boosted = own + self.residual_gain()[ids]
        return torch.where((ids > 0) & (boosted >= up(best)), ids, up(arg))

    def _cells(self, image: torch.Tensor, prior: torch.Tensor | None):
        """Scores (B, h, w, classes) at 1/2 of the input, and the intermediate heads' scores in training mode."""
        if (prior is None) == (self.prior is not None):
            raise ValueError("this segment CNN " + ("needs a label map" if self.prior is not None else
                                                    "takes no label map (it was trained on the image alone)"))
        first = self.stem(image)                                   # the first image layer, both sub-networks'
        half = first.shape[-2:]
        x = first
        if self.prior is not None:
            fractions = class_fractions(prior, self.config.num_classes, half).to(first.dtype)
            x = torch.cat([first, self.prior(fractions, nhwc=True)], 1)
        skips = [x]
        for stage in self.encoder:
            skips.append(stage(skips[-1]))
        y = skips[-1]
        for level, stage in enumerate(self.decoder):
            skip = skips[-2 - level]
            y = stage(torch.cat([F.interpolate(y, size=skip.shape[-2:], mode="bilinear", align_corners=False),
                                 skip], 1))
        z = self.refine_image(first) + F.interpolate(self.refine_decoder(y), size=half, mode="bilinear",
                                                     align_corners=False)
        if self.refine_prior is not None:
            z = z + self.refine_label(self.refine_prior(fractions, nhwc=True))
        cells = self.head(self.refine(z).permute(0, 2, 3, 1))
        return cells, ([self.encoder_head(skips[-1]), self.decoder_head(y)] if self.training else [])
