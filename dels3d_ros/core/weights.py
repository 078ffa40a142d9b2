"""Model weights on disk: safetensors (never pickle) with a JSON sidecar saying how they were made."""

from __future__ import annotations

import json
from pathlib import Path

import torch
from safetensors.torch import load_file, save_file
from torch import nn


class WeightsError(ValueError):
    """A weights file that is missing or does not fit the model; the message names the file and tensors."""


def save_weights(path: Path, state: dict[str, torch.Tensor], sidecar: dict) -> None:
    """path (.safetensors) and path.json beside it."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    save_file({k: v.detach().contiguous().cpu() for k, v in state.items()}, str(path))
    path.with_suffix(".json").write_text(json.dumps(sidecar, indent=2) + "\n")


def load_weights(model: nn.Module, path: Path) -> dict:
    """Load path into model strictly; its sidecar (or {}). WeightsError names missing, unexpected and misshapen
    tensors, or says how to make a missing file."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file (make them with `make train`, or `dels3d train ...`)")
    try:
        state = load_file(str(path))
    except Exception as e:
        raise WeightsError(f"{path}: not a safetensors file: {e}") from None
    own = model.state_dict()
    missing, unexpected = sorted(set(own) - set(state)), sorted(set(state) - set(own))
    misshapen = [f"{k} {tuple(state[k].shape)} != {tuple(own[k].shape)}" for k in sorted(set(own) & set(state))
                 if state[k].shape != own[k].shape]
    if missing or unexpected or misshapen:
        raise WeightsError(f"{path}: does not fit {type(model).__name__}: missing {missing[:5]}, unexpected "
                           f"{unexpected[:5]}, shapes {misshapen[:5]}")
    model.load_state_dict(state)
    side = path.with_suffix(".json")
    return json.loads(side.read_text()) if side.is_file() else {}


# The weights the package ships (made by `make train`), the nodes' and the evaluation's default.
SHIPPED_WEIGHTS = Path(__file__).resolve().parent.parent / "weights"
