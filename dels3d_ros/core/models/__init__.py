"""The learned models and their baselines."""

from __future__ import annotations

from dataclasses import fields


def config_from_dict(cls, doc: dict, what: str):
    """A frozen config dataclass from a dict, strictly: an unknown key is an error naming it; lists become
    tuples (JSON has no tuples)."""
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(doc) - known)
    if unknown:
        raise ValueError(f"{what} config: unknown keys {unknown} (known: {sorted(known)})")
    return cls(**{k: tuple(v) if isinstance(v, list) else v for k, v in doc.items()})


POSE_CNN_ARCHITECTURES = ("regression", "correlation")


def pose_cnn_architecture(name: str) -> tuple[type, type]:
    """(config class, model class) of a pose CNN architecture: a sidecar's `architecture` (absent: regression)."""
    from .pose_cnn import PoseCNN, PoseCNNConfig
    from .pose_cnn_correlation import CorrelationPoseCNN, CorrelationPoseCNNConfig

    known = {"regression": (PoseCNNConfig, PoseCNN), "correlation": (CorrelationPoseCNNConfig, CorrelationPoseCNN)}
    if name not in known:
        raise ValueError(f"unknown pose CNN architecture {name!r} (known: {', '.join(POSE_CNN_ARCHITECTURES)})")
    return known[name]
