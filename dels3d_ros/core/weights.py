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


# Suffix of the per-row scales beside a weight matrix stored as int8 (`compact_state`).
INT8_SCALE = ".int8_scale"


def compact_state(state: dict[str, torch.Tensor], int8_from: int = 2**20) -> dict[str, torch.Tensor]:
    """Float tensors as float16; matrices of at least int8_from elements as int8 with a float16 scale per row
    (symmetric, row max / 127): the big fully connected layers, which hold most of a model's bytes."""
    out = {}
    for k, v in state.items():
        if not v.is_floating_point():
            out[k] = v
        elif v.dim() == 2 and v.numel() >= int8_from:
            scale = v.abs().amax(1, keepdim=True).clamp_min(1e-12) / 127
            out[k] = torch.round(v / scale).to(torch.int8)
            out[k + INT8_SCALE] = scale.half()
        else:
            out[k] = v.half()
    return out


def _expand_int8(state: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    scales = {k[: -len(INT8_SCALE)]: state.pop(k) for k in [k for k in state if k.endswith(INT8_SCALE)]}
    for k, scale in scales.items():
        if k in state:
            state[k] = state[k].float() * scale.float()
    return state


def load_weights(model: nn.Module, path: Path) -> dict:
    """Load path into model strictly; its sidecar (or {}). WeightsError names missing, unexpected and misshapen
    tensors, or says how to make a missing file."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file (make them with `make train`, or `dels3d train ...`)")
    try:
        state = _expand_int8(load_file(str(path)))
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


def init_from_narrower(model: nn.Module, path: Path) -> list[str]:
    """Start model from the weights of one with fewer inputs (the segment CNN with a label prior from the one
    without, as the paper fine-tunes): tensors that only grew along their input channels get the old weights
    there and zeros beside them; tensors the old model lacks keep their fresh init. Returns those fresh names."""
    path = Path(path)
    if not path.is_file():
        raise WeightsError(f"{path}: no such weights file to start from (train it first: `dels3d train segnet "
                           f"DATASET --prior none`)")
    old = _expand_int8(load_file(str(path)))
    state = model.state_dict()
    bad = [k for k in old if k not in state]
    for k, v in old.items():
        if k in state and v.shape != state[k].shape:
            if v.dim() < 2 or v.shape[:1] + v.shape[2:] != state[k].shape[:1] + state[k].shape[2:] \
                    or v.shape[1] > state[k].shape[1]:
                bad.append(f"{k} {tuple(v.shape)} -> {tuple(state[k].shape)}")
                continue
            grown = torch.zeros_like(state[k])
            grown[:, : v.shape[1]] = v
            v = grown
        if k in state:
            state[k] = v.to(state[k].dtype)
    if bad:
        raise WeightsError(f"{path}: cannot start {type(model).__name__} from it: {bad[:5]}")
    model.load_state_dict(state)
    return sorted(set(state) - set(old))


# The weights the package ships (made by `make train`), the nodes' and the evaluation's default.
SHIPPED_WEIGHTS = Path(__file__).resolve().parent.parent / "weights"


def weights_path(param: str, default: str) -> str:
    """A node's weights parameter as a file: empty, the shipped `default`; a bare file name that is not in the
    working directory, the shipped file of that name (so a stack file works from anywhere); else as given."""
    if not param:
        return str(SHIPPED_WEIGHTS / default)
    if Path(param).name == param and not Path(param).exists():
        return str(SHIPPED_WEIGHTS / param)
    return param


def folder_mismatches(paths: list[Path]) -> list[str]:
    """What keeps these weights from running together, naming the model and the field: another class table
    (config num_classes), or another image aspect (input_size) than the first model's."""
    sides = {}
    for path in paths:
        sidecar = Path(path).with_suffix(".json")
        try:
            sides[Path(path).stem] = json.loads(sidecar.read_text()) if sidecar.is_file() else {}
        except json.JSONDecodeError as e:
            return [f"{sidecar}: {e}"]
    problems, first = [], {}
    for stem, side in sides.items():
        classes = (side.get("config") or {}).get("num_classes")
        size = side.get("input_size")
        for field, value in (("num_classes", classes), ("aspect", size and round(size[0] / size[1], 3))):
            if value is None:
                continue
            if field not in first:
                first[field] = (stem, value)
            elif first[field][1] != value:
                problems.append(f"{stem}'s {field} {value}, {first[field][0]}'s {first[field][1]}")
    return problems
