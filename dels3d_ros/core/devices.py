"""Where the networks run: `auto` is CUDA when torch sees a CUDA device, else the CPU; a device that is not
there is a clear error, not a fall-back."""

from __future__ import annotations

import contextlib

import torch

DEVICES = "auto, cpu, cuda or cuda:N"


def resolve_device(name: str) -> torch.device:
    """torch.device for `name`; ValueError saying what torch sees when it names one that is not there."""
    name = (name or "auto").strip().lower()
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except RuntimeError:
        raise ValueError(f"device {name!r}: not a device ({DEVICES})") from None
    if device.type == "cpu":
        return device
    if device.type != "cuda":
        raise ValueError(f"device {name!r}: not a device this package runs on ({DEVICES})")
    if not torch.cuda.is_available():
        raise ValueError(f"device {name!r}: torch {torch.__version__} sees no CUDA device (a CPU build, or no "
                         "driver); use device auto or cpu, or install a CUDA torch (README, GPU)")
    if device.index is not None and device.index >= torch.cuda.device_count():
        raise ValueError(f"device {name!r}: torch sees {torch.cuda.device_count()} CUDA devices")
    return device


def inference_precision(device: torch.device):
    """Mixed precision (float16 autocast) on CUDA, float32 on the CPU: a context for the forward pass."""
    if device.type == "cuda":
        return torch.autocast("cuda", dtype=torch.float16)
    return contextlib.nullcontext()


def on_device(batch, device: torch.device):
    """A batch (tensors in dicts, lists and tuples) moved to `device`."""
    if isinstance(batch, torch.Tensor):
        return batch.to(device, non_blocking=True)
    if isinstance(batch, dict):
        return {k: on_device(v, device) for k, v in batch.items()}
    if isinstance(batch, (list, tuple)):
        return type(batch)(on_device(v, device) for v in batch)
    return batch


def model_device(model: torch.nn.Module) -> torch.device:
    return next(model.parameters()).device
