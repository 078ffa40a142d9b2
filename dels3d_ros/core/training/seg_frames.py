"""Segment CNN training samples: per frame the image, its ground-truth labels and the label maps rendered at
the poses a prior is drawn from (`SegFrames`, saved as .npz), all at the network's input size; samples are
random crops of them with photometric augmentation (`SegFrames.draw`). A fully convolutional net trained on
crops runs on the whole image, at a quarter of the training cost."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ..datasets.format import Dataset, DatasetError, RoundInfo
from ..geometry import Pose
from .samples import PhotometricAugment

# Where the label map a segment CNN sees comes from (`dels3d train segnet --prior`).
PRIORS = ("none", "gt", "pose-cnn", "pose-rnn")


@dataclass
class SegFrames:
    """images (F, H, W, 3) uint8, labels (F, H, W) uint8 (ground truth, 0 = unlabelled) and priors
    (F, S, H, W) uint8: S label maps per frame, each rendered at a pose of one noise simulation (S = 0 for
    `none`, 1 for `gt`). `source` says what rendered the priors (a stale cache is rebuilt)."""

    images: np.ndarray
    labels: np.ndarray
    priors: np.ndarray
    source: str

    def __len__(self) -> int:
        return len(self.images)

    @classmethod
    def build(cls, dataset: Dataset, rounds: Sequence[str], size: tuple[int, int], source: str,
              prior_poses: Callable[[RoundInfo, int], list[Pose]] | None = None, simulations: int = 0,
              render: Callable[[Pose], np.ndarray] | None = None,
              progress: Callable[[int], object] = lambda n: None) -> SegFrames:
        """prior_poses(round, simulation) -> a pose per frame; render(pose) -> label map at `size`."""
        images, labels, priors = [], [], []
        for name in rounds:
            r = dataset.rounds[name]
            keep = dataset.labelled(name)          # a frame without ground truth teaches nothing here
            for k in keep:
                images.append(cv2.resize(dataset.image(name, r.frames[k]), size, interpolation=cv2.INTER_AREA))
                labels.append(cv2.resize(dataset.labels(name, r.frames[k]), size, interpolation=cv2.INTER_NEAREST))
            per_sim = [[render(poses[k]) for k in keep] for poses in (prior_poses(r, s) for s in range(simulations))
                       ] if prior_poses else []
            priors += [np.stack(maps) for maps in zip(*per_sim, strict=True)] if per_sim else \
                [np.zeros((0, size[1], size[0]), np.uint8)] * len(keep)
            progress(1)
        if not images:
            raise DatasetError(f"{dataset.root}: no frame of rounds {list(rounds)} has a label")
        return cls(np.stack(images), np.stack(labels), np.stack(priors), source)

    def save(self, path: Path) -> None:
        np.savez(path, images=self.images, labels=self.labels, priors=self.priors, source=np.array(self.source))

    @classmethod
    def load(cls, path: Path) -> SegFrames:
        """Validated: the arrays' shapes must agree; never unpickled."""
        try:
            with np.load(path, allow_pickle=False) as z:
                frames = cls(z["images"], z["labels"], z["priors"], str(z["source"]))
        except (OSError, KeyError, ValueError) as e:
            raise DatasetError(f"{path}: not a segmentation-frames cache: {e}") from None
        n, h, w = frames.labels.shape if frames.labels.ndim == 3 else (-1, -1, -1)
        if not (frames.images.shape == (n, h, w, 3) and frames.priors.ndim == 4
                and frames.priors.shape[:1] + frames.priors.shape[2:] == (n, h, w)):
            raise DatasetError(f"{path}: array shapes disagree: images {frames.images.shape}, labels "
                               f"{frames.labels.shape}, priors {frames.priors.shape}")
        return frames

    def draw(self, i: int, rng: np.random.Generator | None, crop: tuple[int, int] | None = None,
             augment: PhotometricAugment | None = None) -> dict[str, torch.Tensor]:
        """Frame i (with one of its priors, a random crop of width x height and augmentation when rng is
        given; else whole, with its first prior): image (3, h, w) float, labels and prior (h, w) int64."""
        image, labels = self.images[i], self.labels[i]
        prior = self.priors[i, rng.integers(len(self.priors[i])) if rng is not None else 0] \
            if self.priors.shape[1] else None
        if rng is not None and crop is not None:
            (w, h), (big_h, big_w) = crop, labels.shape
            y, x = int(rng.integers(0, big_h - h + 1)), int(rng.integers(0, big_w - w + 1))
            window = np.s_[y:y + h, x:x + w]
            image, labels = image[window], labels[window]
            prior = prior[window] if prior is not None else None
        image = augment(image, rng) if rng is not None and augment else image.astype(np.float32) / 255.0
        out = {"image": torch.from_numpy(np.ascontiguousarray(image, dtype=np.float32)).permute(2, 0, 1),
               "labels": torch.from_numpy(labels.astype(np.int64))}
        if prior is not None:
            out["prior"] = torch.from_numpy(prior.astype(np.int64))
        return out
