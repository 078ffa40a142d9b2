"""Calibrating the pose GRU's variances (the covariance it publishes beside the pose): the chain run on the test
rounds of towns neither network trained on, under the paper's noise, and the predicted variances scaled,
translation and rotation apart, so that their NEES there is 3 (a 3-dof error's chi-square mean). The CNN is
biased in a town it never saw, and its covariance cannot know that. `dels3d train calibrate` only parses."""

from __future__ import annotations

import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from ...datasets.format import Dataset
from ...evaluation.protocol import PoseMethods, evaluate_poses
from ...map.map_store import load_map
from ...provenance import git_commit
from . import CALIBRATED_CHAINS

TARGET_NEES = 3.0


@dataclass(frozen=True)
class CalibrationRecipe:
    datasets: tuple[Path, ...]            # towns neither network trained on
    weights: Path                         # the folder holding the pose CNN and the GRU
    gru: str = "pose_gru"                 # CALIBRATED_CHAINS
    simulations: int = 10
    split: str = "test"                   # the rounds of each dataset it runs on
    seed: int = 0
    threads: int = 0
    command: str = ""

    @property
    def sidecar_path(self) -> Path:
        return self.weights / f"{self.gru}.json"


def calibrate_variances(recipe: CalibrationRecipe, sidecar: dict) -> dict:
    """The GRU's `sidecar` with its variance_scale measured anew (ValueError, DatasetError, WeightsError: an input
    that does not fit, named)."""
    if recipe.gru not in CALIBRATED_CHAINS:
        raise ValueError(f"--gru {recipe.gru!r} (known: {', '.join(sorted(CALIBRATED_CHAINS))})")
    if recipe.simulations < 1:
        raise ValueError(f"--simulations must be >= 1, got {recipe.simulations}")
    datasets = [Dataset.load(d) for d in recipe.datasets]
    for path, ds in zip(recipe.datasets, datasets, strict=True):
        if not ds.split(recipe.split):
            raise ValueError(f"{path}: no {recipe.split!r} rounds to calibrate on")
    nees_t, nees_r = [], []
    for path, ds in zip(recipe.datasets, datasets, strict=True):
        methods = PoseMethods(ds, load_map(ds.map_path), recipe.weights, recipe.threads)
        try:
            row = evaluate_poses([ds.rounds[n] for n in ds.split(recipe.split)],
                                 methods(CALIBRATED_CHAINS[recipe.gru]), recipe.simulations, recipe.seed)
        finally:
            methods.release()
        nees_t.append(row["nees_translation"])
        nees_r.append(row["nees_rotation"])
        print(f"{path}: NEES {row['nees_translation']:.2f} / {row['nees_rotation']:.2f} with the variances as they "
              "are", file=sys.stderr)
    old = sidecar.get("variance_scale", {})
    measured = [float(np.mean(nees_t)), float(np.mean(nees_r))]
    scale = {"translation": round(float(old.get("translation", 1.0)) * measured[0] / TARGET_NEES, 4),
             "rotation": round(float(old.get("rotation", 1.0)) * measured[1] / TARGET_NEES, 4),
             "calibrated_on": [str(d) for d in recipe.datasets], "split": recipe.split,
             "nees_before": [round(v, 3) for v in measured],
             "command": recipe.command, "commit": git_commit()}
    return {**sidecar, "variance_scale": scale}
