"""The one training loop every model uses: NAdam (the paper's optimiser), seeded, a progress bar, a
checkpoint every `validate_every` steps that a later run resumes from, and the best weights by the
validation figure kept apart. Batches come from batch_at(step), so a resumed run sees exactly the
batches an uninterrupted one would have."""

from __future__ import annotations

import copy
import math
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import torch
from torch import nn
from tqdm import tqdm


@dataclass(frozen=True)
class TrainConfig:
    steps: int = 10_000
    lr: float = 1e-3                 # the paper's NAdam learning rate
    final_lr_fraction: float = 0.05  # cosine decay to lr x this by the last step (sub-pixel poses need it)
    validate_every: int = 500
    seed: int = 0
    threads: int = 0                 # 0: every core

    def __post_init__(self) -> None:
        if self.steps < 1 or self.validate_every < 1 or not self.lr > 0 or not 0 < self.final_lr_fraction <= 1:
            raise ValueError(f"train config: steps, validate_every and lr must be positive and final_lr_fraction "
                             f"in (0, 1], got {asdict(self)}")

    def lr_at(self, step: int) -> float:
        f = self.final_lr_fraction
        return self.lr * (f + (1 - f) * 0.5 * (1 + math.cos(math.pi * step / self.steps)))


@dataclass
class TrainResult:
    step: int                                    # steps done (all of them unless stopped)
    best_step: int
    best_validation: float                       # lower is better
    history: list[tuple[int, float, float]] = field(default_factory=list)   # (step, train loss, validation)


def train(model: nn.Module, batch_at: Callable[[int], object], loss_of: Callable[[nn.Module, object], torch.Tensor],
          validate: Callable[[nn.Module], float], config: TrainConfig, checkpoint: Path,
          show_progress: bool = True) -> tuple[TrainResult, dict[str, torch.Tensor]]:
    """Train (resuming from `checkpoint` when it exists); the result and the best weights (a state dict)."""
    if config.threads:
        torch.set_num_threads(config.threads)
    torch.manual_seed(config.seed)
    opt = torch.optim.NAdam(model.parameters(), lr=config.lr)
    result = TrainResult(0, 0, math.inf)
    best = copy.deepcopy(model.state_dict())
    checkpoint = Path(checkpoint)
    if checkpoint.is_file():
        state = torch.load(checkpoint, weights_only=True)
        model.load_state_dict(state["model"])
        opt.load_state_dict(state["optimizer"])
        best = state["best"]
        result = TrainResult(int(state["step"]), int(state["best_step"]), float(state["best_validation"]),
                             [tuple(h) for h in state["history"].tolist()])
    bar = tqdm(total=config.steps, initial=result.step, desc="train", unit="step",
               disable=None if show_progress else True)
    model.train()
    running = []
    for step in range(result.step, config.steps):
        torch.manual_seed(config.seed * 1_000_003 + step)          # dropout & co. the same after a resume
        for group in opt.param_groups:
            group["lr"] = config.lr_at(step)
        loss = loss_of(model, batch_at(step))
        opt.zero_grad()
        loss.backward()
        opt.step()
        running.append(loss.item())
        bar.update(1)
        if (step + 1) % config.validate_every == 0 or step + 1 == config.steps:
            model.eval()
            with torch.no_grad():
                score = float(validate(model))
            model.train()
            result.history.append((step + 1, sum(running) / len(running), score))
            running.clear()
            if score < result.best_validation:
                result.best_step, result.best_validation = step + 1, score
                best = copy.deepcopy(model.state_dict())
            result.step = step + 1
            bar.set_postfix(loss=f"{result.history[-1][1]:.3g}", val=f"{score:.3g}", best=result.best_step)
            _save(checkpoint, model, opt, best, result)
    bar.close()
    return result, best


def _save(path: Path, model: nn.Module, opt: torch.optim.Optimizer, best: dict, result: TrainResult) -> None:
    """Written to a temporary file and renamed: a run stopped mid-write leaves the previous checkpoint."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_suffix(path.suffix + ".partial")
    torch.save({"model": model.state_dict(), "optimizer": opt.state_dict(), "best": best, "step": result.step,
                "best_step": result.best_step, "best_validation": result.best_validation,
                "history": torch.tensor(result.history, dtype=torch.float64).reshape(-1, 3)}, tmp)
    tmp.replace(path)
