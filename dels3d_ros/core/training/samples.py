"""Pose CNN training samples. What does not change between samples of a frame (the image at the network's
size, the true pose, the loss points back-projected from the depth rendered at the truth) is computed once
per frame (`PoseFrames`, saved as .npz); what does (GPS/IMU noise, drawn fresh for every sample as the
paper does, and the label map rendered at that noisy pose) is made on the fly (`PoseSamples`): a render
costs milliseconds, so no cache of noisy renders could be as good as fresh noise."""

from __future__ import annotations

import os
import sys
from dataclasses import dataclass
from functools import partial
from pathlib import Path

import cv2
import numpy as np
import torch
from scipy.spatial.transform import Rotation

from ..camera import COARSE_LABEL_MAP_SIZE, PinholeCamera
from ..datasets.format import Dataset, DatasetError
from ..geometry import Pose
from ..localization.odometry import OdometryNoise, odometry_motions
from ..map.road_prior import RoadGrid, rectify_pose
from ..noise import GpsImuNoise
from .losses import loss_points


@dataclass(frozen=True)
class PoseSampleConfig:
    size: tuple[int, int] = COARSE_LABEL_MAP_SIZE   # network input, width x height (the renderer node's)
    points: int = 1024                    # loss points per frame
    lod_pixels: float = 8.0               # as the renderer node
    road_prior: bool = True               # render from the noisy pose moved onto the road, as the node does
    class_weights: bool = True            # the class table's loss weights; False: every map point weighs 1


@dataclass(frozen=True)
class PhotometricAugment:
    """Changes that keep the geometry (the pose stays the truth): per-channel gain, brightness, contrast,
    Gaussian blur, sensor noise. The ranges cover SynthTown's lighting presets with room to spare."""

    gain: float = 0.25          # per channel, x U(1 - gain, 1 + gain)
    brightness: float = 0.12    # + U(-b, b)
    contrast: float = 0.3       # about the mean, x U(1 - c, 1 + c)
    blur_sigma: float = 1.2     # pixels at the network's size, U(0, s) half the time
    noise_sigma: float = 0.03   # U(0, s)

    def __call__(self, image: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """uint8 (H, W, 3) -> float32 (H, W, 3) in [0, 1]."""
        x = image.astype(np.float32) / 255.0
        if rng.random() < 0.5:
            x = cv2.GaussianBlur(x, (0, 0), rng.uniform(0.2, self.blur_sigma))
        x = x * rng.uniform(1 - self.gain, 1 + self.gain, 3).astype(np.float32)
        mean = x.mean()
        x = (x - mean) * rng.uniform(1 - self.contrast, 1 + self.contrast) + mean
        x = x + rng.uniform(-self.brightness, self.brightness)
        x = x + rng.standard_normal(x.shape).astype(np.float32) * rng.uniform(0, self.noise_sigma)
        return np.clip(x, 0.0, 1.0)


@dataclass(frozen=True)
class CameraJitter:
    """The camera turned about its own centre by a random yaw, pitch and roll, its image warped to match: a
    pure rotation moves pixels by the homography K R K^-1, exactly, whatever the depth. Without it every true
    heading in a drive lies along its street, and the pose CNN learns to snap the heading onto the street
    axis the label map shows instead of reading it off the image: on turns that prior is wrong (issue 25).
    Edge pixels the turned camera sees beyond the old image repeat the border."""

    yaw_deg: float = 8.0        # about the optical y axis (down), U(-yaw, yaw)
    pitch_deg: float = 3.0      # about x (right): other mountings, braking, hills
    roll_deg: float = 3.0       # about z (forward)
    probability: float = 0.5    # of a sample being turned at all (the rest keep the drive's own headings)

    def __call__(self, image: np.ndarray, camera_to_map: Pose, camera: PinholeCamera,
                 rng: np.random.Generator) -> tuple[np.ndarray, Pose]:
        """The image (at `camera`'s size) and the pose of a camera turned at random; often the two unchanged."""
        if rng.random() >= self.probability:
            return image, camera_to_map
        angles = rng.uniform(-1, 1, 3) * np.array([self.pitch_deg, self.yaw_deg, self.roll_deg])
        turn = Rotation.from_euler("xyz", angles, degrees=True)       # new camera -> old camera
        k = camera.matrix
        old_from_new = k @ turn.as_matrix() @ np.linalg.inv(k)
        warped = cv2.warpPerspective(image, old_from_new, (camera.width, camera.height),
                                     flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP, borderMode=cv2.BORDER_REPLICATE)
        return warped, Pose.from_rotation(camera_to_map.rotation * turn, camera_to_map.t)


@dataclass
class PoseFrames:
    """Per frame: images (F, H, W, 3) uint8, poses (F, 4, 4) camera-to-map, loss points (F, N, 3) float64 and
    their class weights (F, N) float32 (0 = padding)."""

    images: np.ndarray
    poses: np.ndarray
    points: np.ndarray
    weights: np.ndarray

    def __len__(self) -> int:
        return len(self.images)

    @classmethod
    def build(cls, dataset: Dataset, rounds: list[str], renderer, config: PoseSampleConfig = PoseSampleConfig(),
              seed: int = 0) -> PoseFrames:
        cam = dataset.camera.scaled(*config.size)
        rng = np.random.default_rng(seed)
        images, poses, points, weights = [], [], [], []
        for name in rounds:
            r = dataset.rounds[name]
            for frame, pose in zip(r.frames, r.poses, strict=True):
                images.append(cv2.resize(dataset.image(name, frame), config.size, interpolation=cv2.INTER_AREA))
                truth = renderer.render(pose, cam, with_depth=True, lod_pixels=config.lod_pixels)
                xyz, w = loss_points(truth.depth, truth.labels, cam, pose, config.points, rng)
                poses.append(pose.as_matrix())
                points.append(xyz.astype(np.float64))
                weights.append(w)
        return cls(np.stack(images), np.stack(poses), np.stack(points), np.stack(weights))

    def save(self, path: Path) -> None:
        """Written beside and renamed: processes saving the same cache at once never leave half of one."""
        path = Path(path)
        tmp = path.with_name(f".{path.stem}.{os.getpid()}.partial.npz")
        np.savez(tmp, images=self.images, poses=self.poses, points=self.points, weights=self.weights)
        tmp.replace(path)

    @classmethod
    def load(cls, path: Path) -> PoseFrames:
        """Validated: the arrays' shapes must agree; never unpickled."""
        try:
            with np.load(path, allow_pickle=False) as z:
                frames = cls(z["images"], z["poses"], z["points"], z["weights"])
        except (OSError, KeyError, ValueError) as e:
            raise DatasetError(f"{path}: not a pose-frames cache: {e}") from None
        n = len(frames.images)
        if not (frames.images.ndim == 4 and frames.poses.shape == (n, 4, 4) and frames.points.shape[:1] == (n,)
                and frames.points.shape[2:] == (3,) and frames.weights.shape == frames.points.shape[:2]):
            raise DatasetError(f"{path}: array shapes disagree: images {frames.images.shape}, poses "
                               f"{frames.poses.shape}, points {frames.points.shape}, weights {frames.weights.shape}")
        return frames


class PoseSamples(torch.utils.data.Dataset):
    """One sample per frame and call, with fresh noise: image, label map at the (road-rectified) noisy pose,
    and everything the projection loss needs. Positions are relative to the noisy camera (float32 keeps
    centimetres there, not 200 m away). Renders on the calling thread: use DataLoader(num_workers=0)."""

    def __init__(self, frames: PoseFrames, renderer, camera: PinholeCamera, grid: RoadGrid | None = None,
                 config: PoseSampleConfig = PoseSampleConfig(), noise: GpsImuNoise | None = None,
                 seed: int = 0, augment: PhotometricAugment | None = None, jitter: CameraJitter | None = None) -> None:
        self.frames, self.renderer, self.config, self.augment, self.jitter = frames, renderer, config, augment, jitter
        self.camera = camera.scaled(*config.size)
        self.grid = grid if config.road_prior else None
        self.noise = noise or GpsImuNoise()
        self.rng = np.random.default_rng(seed)

    def __len__(self) -> int:
        return len(self.frames)

    def __getitem__(self, i: int) -> dict[str, torch.Tensor]:
        return self.draw(i, self.rng)

    def draw(self, i: int, rng: np.random.Generator, augment: bool = True) -> dict[str, torch.Tensor]:
        """Frame i with noise (and augmentation unless augment=False) from rng: a per-step generator makes a
        resumed training see the same samples."""
        truth, image = Pose.from_matrix(self.frames.poses[i]), self.frames.images[i]
        if augment and self.jitter:
            image, truth = self.jitter(image, truth, self.camera, rng)
        coarse, _ = rectify_pose(self.noise.perturb(truth, rng), self.grid)
        labels = self.renderer.render(coarse, self.camera, lod_pixels=self.config.lod_pixels).labels
        origin = coarse.t
        image = self.augment(image, rng) if augment and self.augment else image.astype(np.float32) / 255.0
        weights = self.frames.weights[i] if self.config.class_weights else self.frames.weights[i] > 0

        def f32(a) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
        return {"image": f32(image).permute(2, 0, 1),
                "labels": torch.from_numpy(labels.astype(np.int64)),
                "points": f32(self.frames.points[i] - origin), "weights": f32(weights),
                "coarse_r": f32(coarse.rotation.as_matrix()), "coarse_t": torch.zeros(3),
                "truth_r": f32(truth.rotation.as_matrix()), "truth_t": f32(truth.t - origin),
                "k": f32(self.camera.matrix)}


@dataclass
class PoseSequences:
    """Measured poses along whole drives with their truth, for the pose GRU: measured and truth (M, 4, 4),
    stamps (M,) seconds, sequence k being rows offsets[k]:offsets[k + 1]; `source` says what measured them
    (a stale cache is rebuilt). odometry (M, 4, 4): the motion the (simulated) wheel speed and gyro measured
    from the frame before, in its camera frame (identity on a drive's first frame)."""

    measured: np.ndarray
    truth: np.ndarray
    stamps: np.ndarray
    offsets: np.ndarray
    source: str
    odometry: np.ndarray

    @classmethod
    def simulate(cls, rounds, estimate, simulations: int, seed: int, source: str,
                 noise: GpsImuNoise | None = None, progress=None,
                 odometry_noise: OdometryNoise | None = None) -> PoseSequences:
        """Per simulation k (seeded [seed, k]) and round: fresh GPS/IMU noise, then estimate(round, noisy poses);
        the odometry drawn around the truth (seeded [seed, k, 1]: the GPS/IMU draws stay those without it)."""
        noise, odometry_noise = noise or GpsImuNoise(), odometry_noise or OdometryNoise()
        measured, truth, stamps, offsets, odometry = [], [], [], [0], []
        for k in range(simulations):
            rng, odometry_rng = np.random.default_rng([seed, k]), np.random.default_rng([seed, k, 1])
            for r in rounds:
                poses = estimate(r, [noise.perturb(p, rng) for p in r.poses])
                measured += [p.as_matrix() for p in poses]
                truth += [p.as_matrix() for p in r.poses]
                seconds = np.asarray(r.stamps_ns, dtype=np.float64) / 1e9
                stamps += list(seconds)
                odometry += odometry_motions(r.poses, seconds, odometry_noise, odometry_rng)
                offsets.append(len(measured))
                if progress:
                    progress(1)
        return cls(np.stack(measured), np.stack(truth), np.asarray(stamps), np.asarray(offsets), source,
                   np.stack(odometry))

    def __len__(self) -> int:
        return len(self.offsets) - 1

    @classmethod
    def concat(cls, parts: list[PoseSequences]) -> PoseSequences:
        """Several sets of drives as one (several towns'): sequence k of the k-th part follows those before."""
        offsets = [np.asarray(parts[0].offsets)]
        for p in parts[1:]:
            offsets.append(np.asarray(p.offsets[1:]) + offsets[-1][-1])
        return cls(*(np.concatenate([getattr(p, f) for p in parts]) for f in ("measured", "truth", "stamps")),
                   np.concatenate(offsets), "; ".join(dict.fromkeys(p.source for p in parts)),
                   np.concatenate([p.odometry for p in parts]))

    def save(self, path: Path) -> None:
        np.savez(path, measured=self.measured, truth=self.truth, stamps=self.stamps, offsets=self.offsets,
                 source=np.array(self.source), odometry=self.odometry)

    @classmethod
    def load(cls, path: Path) -> PoseSequences:
        """Validated: the arrays' shapes must agree; never unpickled."""
        try:
            with np.load(path, allow_pickle=False) as z:
                seqs = cls(z["measured"], z["truth"], z["stamps"], z["offsets"], str(z["source"]), z["odometry"])
        except (OSError, KeyError, ValueError) as e:
            raise DatasetError(f"{path}: not a pose-sequences cache: {e}") from None
        m = len(seqs.measured)
        if not (seqs.measured.shape == (m, 4, 4) and seqs.truth.shape == (m, 4, 4) and seqs.stamps.shape == (m,)
                and seqs.odometry.shape == (m, 4, 4)
                and seqs.offsets[0] == 0 and seqs.offsets[-1] == m and np.all(np.diff(seqs.offsets) > 0)):
            raise DatasetError(f"{path}: array shapes disagree: measured {seqs.measured.shape}, truth "
                               f"{seqs.truth.shape}, stamps {seqs.stamps.shape}, odometry {seqs.odometry.shape}, "
                               f"offsets {seqs.offsets.shape}")
        return seqs

    def window(self, k: int, start: int, length: int, stride: int = 1) -> dict[str, torch.Tensor]:
        """length rows of sequence k from start, every stride-th (a faster vehicle or a lower frame rate), as
        the pose GRU's tensors, positions relative to the first measurement (float32 keeps millimetres); the
        odometry from row to row composed over the frames skipped (none before the first row)."""
        first = self.offsets[k] + start
        rows = slice(first, first + (length - 1) * stride + 1, stride)
        meas, truth = self.measured[rows], self.truth[rows]
        origin = meas[0, :3, 3]
        dt = np.diff(self.stamps[rows], prepend=self.stamps[rows][0])
        motion = np.repeat(np.eye(4)[None], length, axis=0)
        ends = np.arange(first, first + (length - 1) * stride + 1, stride)
        for back in range(stride - 1, -1, -1):       # u = u_{i-s+1} ... u_i, oldest first
            motion[1:] = motion[1:] @ self.odometry[ends[1:] - back]
        odometry = np.concatenate([motion[:, :3, 3], Rotation.from_matrix(motion[:, :3, :3]).as_rotvec(),
                                   (np.arange(length) > 0)[:, None]], axis=1)

        def f32(a) -> torch.Tensor:
            return torch.from_numpy(np.ascontiguousarray(a, dtype=np.float32))
        return {"meas_r": f32(meas[:, :3, :3]), "meas_t": f32(meas[:, :3, 3] - origin), "dt": f32(dt),
                "truth_r": f32(truth[:, :3, :3]), "truth_t": f32(truth[:, :3, 3] - origin),
                "odometry": f32(odometry)}


def collate(items: list[dict]) -> dict[str, torch.Tensor]:
    return {k: torch.stack([it[k] for it in items]) for k in items[0]}


def turn_weighted(turning: np.ndarray, turn_fraction: float) -> np.ndarray | None:
    """Probabilities that draw turning frames (a boolean per frame) turn_fraction of the time, the rest evenly;
    None (evenly) when there are no turning or no straight frames."""
    n_turn = int(turning.sum())
    if not 0 <= turn_fraction < 1:
        raise ValueError(f"the turn fraction must be in [0, 1), got {turn_fraction}")
    if n_turn in (0, len(turning)):
        return None
    return np.where(turning, turn_fraction / n_turn, (1 - turn_fraction) / (len(turning) - n_turn))


def pose_batch_at(samples: PoseSamples | SampleMix, train_ids: np.ndarray, batch_size: int, seed: int, step: int,
                  probabilities: np.ndarray | None = None) -> dict:
    """The pose CNN's training batch of a step: frames (with `probabilities`, else evenly) and noise drawn from
    the step's own generator."""
    rng = np.random.default_rng([seed, 0, step])
    return collate([samples.draw(int(i), rng) for i in rng.choice(train_ids, batch_size, p=probabilities)])


class SampleMix:
    """Several datasets' samples as one (training on many towns): frame i of the mix is frame i - offsets[k] of
    the k-th part, the k-th dataset's."""

    def __init__(self, parts: list[PoseSamples]) -> None:
        self.parts = parts
        self.offsets = np.cumsum([0] + [len(p) for p in parts])

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def draw(self, i: int, rng: np.random.Generator, augment: bool = True) -> dict[str, torch.Tensor]:
        k = int(np.searchsorted(self.offsets, i, side="right")) - 1
        return self.parts[k].draw(i - int(self.offsets[k]), rng, augment)

    def release(self) -> None:
        for part in self.parts:
            part.renderer.release()


def cache_name(kind: str, dataset: Path, detail: str = "") -> str:
    """The file a dataset's cached training inputs of a kind go to: the dataset folder's name and a digest of its
    whole path (two towns' caches never meet), then `detail`."""
    import hashlib

    path = Path(dataset).resolve()
    return f"{kind}_{path.name}_{hashlib.sha256(str(path).encode()).hexdigest()[:8]}{detail}.npz"


def open_pose_samples(dataset: Path, cache: Path, config: PoseSampleConfig, jitter: CameraJitter | None = None,
                      seed: int = 0, save: bool = True) -> tuple[PoseSamples, np.ndarray]:
    """A dataset's training samples from its train rounds (the frames cache read, or built and, when `save`,
    saved), on a map and renderer of their own; and which of its frames are on a turn."""
    from ..evaluation.metrics import TURNING_DEG_S, yaw_rates_deg_s
    from ..map.map_store import load_map, road_prior
    from ..render.renderer import renderer_for_map

    ds = Dataset.load(dataset)
    rounds = ds.split("train")
    if not rounds:
        raise DatasetError(f"{dataset}: no train rounds to train on")
    smap = load_map(ds.map_path)
    renderer = renderer_for_map(smap)
    if Path(cache).is_file():
        frames = PoseFrames.load(cache)
    else:
        print(f"{dataset}: rendering the loss points of {sum(len(ds.rounds[n].frames) for n in rounds)} train "
              f"frames ...", file=sys.stderr, flush=True)
        frames = PoseFrames.build(ds, rounds, renderer, config, seed)
        if save:
            frames.save(cache)
    turning = np.concatenate([yaw_rates_deg_s(ds.rounds[n].stamps_ns, ds.rounds[n].poses) for n in rounds])
    samples = PoseSamples(frames, renderer, ds.camera, road_prior(smap), config, augment=PhotometricAugment(),
                          jitter=jitter)
    return samples, turning > TURNING_DEG_S


@dataclass(frozen=True)
class PoseBatchSource:
    """What a process needs to make the pose CNN's batches (prefetch.py): the datasets, their cached frames
    and the sampling; each worker opens the maps and renderers of its own."""

    datasets: tuple[Path, ...]
    frames_caches: tuple[Path, ...]
    config: PoseSampleConfig
    train_ids: tuple[int, ...]
    batch_size: int
    seed: int
    probabilities: tuple[float, ...] | None = None
    jitter: CameraJitter | None = None

    def open(self):
        mix = SampleMix([open_pose_samples(d, c, self.config, self.jitter, save=False)[0]
                         for d, c in zip(self.datasets, self.frames_caches, strict=True)])
        p = None if self.probabilities is None else np.array(self.probabilities)
        return partial(pose_batch_at, mix, np.array(self.train_ids), self.batch_size, self.seed, probabilities=p)
