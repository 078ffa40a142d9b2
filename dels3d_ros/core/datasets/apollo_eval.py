"""ApolloScape self-localization result files scored as the official toolkit's eval_pose.py does
(github.com/ApolloScapeAuto/dataset-api, self_localization/): per scene, the median translation error (m)
and median rotation angle (deg) over the images of its Camera 5 sequences.

Layout: <root>/<scene>/.../<Record...>/Camera 5.txt, one line per image: "<image> roll,pitch,yaw,x,y,z".
The arithmetic follows the official script (float32 values, quaternions in float32, the angle from
1 - |q1 - q2|^2 / 2), so its res.txt figures come out to the last printed decimal."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from .format import DatasetError

EVAL_CAMERAS = ("Camera 5",)


def read_pose_file(path: Path) -> dict[str, np.ndarray]:
    """Image name -> float32 [roll, pitch, yaw, x, y, z]; DatasetError names the line that is not that."""
    poses = {}
    for n, line in enumerate(Path(path).read_text().splitlines(), 1):
        if not line.strip():
            continue
        try:
            name, values = line.strip().split(" ")
            v = np.array([np.float32(x) for x in values.split(",")], np.float32)
            if v.shape != (6,) or not np.all(np.isfinite(v)):
                raise ValueError("expected 6 finite numbers")
        except ValueError as e:
            raise DatasetError(f"{path}:{n}: expected '<image> roll,pitch,yaw,x,y,z': {e}") from None
        poses[name] = v
    return poses


def euler_to_quaternions(rpy: np.ndarray) -> np.ndarray:
    """(N, 3) roll, pitch, yaw -> (N, 4) quaternions (w, x, y, z) of R = Rz Ry Rx, in the input's precision."""
    roll, pitch, yaw = rpy[:, 0], rpy[:, 1], rpy[:, 2]
    cy, sy = np.cos(yaw * 0.5), np.sin(yaw * 0.5)
    cr, sr = np.cos(roll * 0.5), np.sin(roll * 0.5)
    cp, sp = np.cos(pitch * 0.5), np.sin(pitch * 0.5)
    q = np.zeros((len(rpy), 4))
    q[:, 0] = cy * cr * cp + sy * sr * sp
    q[:, 1] = cy * sr * cp - sy * cr * sp
    q[:, 2] = cy * cr * sp + sy * sr * cp
    q[:, 3] = sy * cr * cp - cy * sr * sp
    return q


def pose_errors(truth: np.ndarray, est: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per image: translation error (m) and rotation angle (deg) between (N, 6) pose arrays."""
    offset = np.linalg.norm(truth[:, 3:] - est[:, 3:], axis=1)
    q1, q2 = euler_to_quaternions(truth[:, :3]), euler_to_quaternions(est[:, :3])
    q1 /= np.linalg.norm(q1, axis=1)[:, None]
    q2 /= np.linalg.norm(q2, axis=1)[:, None]
    # 1 - |q1 - q2|^2 / 2 is q1 . q2; the official script computes it this way, and so do we
    cos_half = np.abs(1 - np.sum(np.square(q1 - q2), axis=1) / 2)
    return offset, 2 * np.arccos(cos_half) * 180 / np.pi


def sequence_files(scene_dir: Path) -> dict[str, Path]:
    """The scene's evaluated sequence files, keyed by their path below the scene."""
    return {str(p.relative_to(scene_dir)): p for cam in EVAL_CAMERAS for p in sorted(scene_dir.rglob(f"{cam}.txt"))
            if any("Record" in part for part in p.relative_to(scene_dir).parts[:-1])}


def score_scenes(gt_dir: Path, est_dir: Path) -> dict[str, tuple[float, float]]:
    """Scene -> (median translation m, median rotation deg); DatasetError names what does not match."""
    gt_dir, est_dir = Path(gt_dir), Path(est_dir)
    for d in (gt_dir, est_dir):
        if not d.is_dir():
            raise DatasetError(f"{d}: not a folder of scenes")
    scenes = sorted(p.name for p in gt_dir.iterdir() if p.is_dir())
    missing = [s for s in scenes if not (est_dir / s).is_dir()]
    if missing or not scenes:
        raise DatasetError(f"{est_dir}: no results for scenes {missing}" if missing else f"{gt_dir}: no scenes")
    out = {}
    for scene in scenes:
        gt_files, est_files = sequence_files(gt_dir / scene), sequence_files(est_dir / scene)
        if set(gt_files) != set(est_files) or not gt_files:
            raise DatasetError(f"scene {scene}: sequences differ: ground truth {sorted(gt_files)}, "
                               f"results {sorted(est_files)}")
        offsets, thetas = [], []
        for key in sorted(gt_files):
            truth, est = read_pose_file(gt_files[key]), read_pose_file(est_files[key])
            absent = [name for name in truth if name not in est]
            if absent or len(est) != len(truth):
                raise DatasetError(f"{est_files[key]}: {len(est)} images, ground truth {len(truth)}"
                                   + (f"; missing {absent[:3]}" if absent else ""))
            offset, theta = pose_errors(np.stack(list(truth.values())), np.stack([est[n] for n in truth]))
            offsets.append(offset)
            thetas.append(theta)
        out[scene] = (float(np.median(np.concatenate(offsets))), float(np.median(np.concatenate(thetas))))
    return out
