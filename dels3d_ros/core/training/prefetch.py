"""Training batches made ahead of the training loop by DataLoader worker processes. A batch is a function of its
step alone (core/training/loop.py's batch_at), so workers can make any step's, and a run with workers trains on the
very batches one without them would. Workers are spawned, not forked: each opens its own EGL context (a forked
GL context is undefined) and its own copy of what it renders from."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import torch


class BatchSource(Protocol):
    def open(self) -> Callable[[int], object]:
        """batch_at(step), built in the process that calls it (its renderer, its map)."""


class StepBatches(torch.utils.data.Dataset):
    """Step start + k's batch as item k, made by the source opened once in each worker."""

    def __init__(self, source: BatchSource, start: int, steps: int) -> None:
        self.source, self.start, self.steps = source, start, steps
        self._batch_at = None

    def __len__(self) -> int:
        return max(0, self.steps - self.start)

    def __getitem__(self, k: int):
        if self._batch_at is None:
            self._batch_at = self.source.open()
        return self._batch_at(self.start + k)


class Prefetched:
    """batch_at(step) for train(): from `workers` spawned processes, two batches ahead each, steps asked for in
    order from the first one asked (a resumed run's)."""

    def __init__(self, source: BatchSource, steps: int, workers: int) -> None:
        self.source, self.steps, self.workers = source, steps, workers
        self._batches = None
        self._next = None

    def __call__(self, step: int):
        if self._batches is None:
            loader = torch.utils.data.DataLoader(StepBatches(self.source, step, self.steps), batch_size=None,
                                                 num_workers=self.workers, multiprocessing_context="spawn",
                                                 prefetch_factor=2)
            self._batches, self._next = iter(loader), step
        if step != self._next:
            raise RuntimeError(f"prefetched batches come in step order: asked for {step}, next is {self._next}")
        self._next += 1
        return next(self._batches)

    def close(self) -> None:
        """Stop the workers (they also stop once every step was taken)."""
        self._batches = None
