"""The one path from weights to poses (load, preprocess, predict) that the nodes, the evaluation and the
benchmarks all call, so that what is measured offline is what runs online."""

from __future__ import annotations

import json
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from ..camera import COARSE_LABEL_MAP_SIZE, REFINED_LABEL_MAP_SIZE
from ..devices import inference_precision, resolve_device
from ..geometry import Pose
from ..models import pose_cnn_architecture
from ..models.lraspp import LRASPP, LRASPPConfig
from ..models.pose_cnn import PoseCNN, PoseCNNConfig
from ..models.pose_gru import GRUState, PoseGRU, PoseGRUConfig
from ..models.rigid import IDENTITY_QUATERNION
from ..models.segnet import SegCNN, SegCNNConfig
from ..weights import WeightsError, load_weights
from .odometry import Odometry


def _sidecar(path: Path) -> dict:
    side = Path(path).with_suffix(".json")
    try:
        return json.loads(side.read_text()) if side.is_file() else {}
    except json.JSONDecodeError as e:
        raise WeightsError(f"{side}: not JSON: {e}") from None


def load_model(path: Path, config_cls, model_cls, device: torch.device | None = None):
    """(model in eval mode, batch norms folded, on `device`, its sidecar): the architecture from the sidecar's
    config (strictly), the weights from the file (strictly); WeightsError names what does not fit."""
    side = _sidecar(path)
    try:
        config = config_cls.from_dict(side.get("config", {}))
    except (TypeError, ValueError) as e:
        raise WeightsError(f"{path}: sidecar config: {e}") from None
    model = model_cls(config).eval()
    load_weights(model, path)
    return fold_batch_norms(model).to(device or torch.device("cpu")), side


def fold_batch_norms(model: torch.nn.Module) -> torch.nn.Module:
    """Each convolution followed by a batch norm (in eval mode) becomes one convolution: the same outputs
    with one pass less over the feature maps."""
    from torch.nn.utils.fusion import fuse_conv_bn_eval

    for seq in [m for m in model.modules() if isinstance(m, torch.nn.Sequential)]:
        for i in range(len(seq) - 1):
            if isinstance(seq[i], torch.nn.Conv2d) and isinstance(seq[i + 1], torch.nn.BatchNorm2d):
                seq[i], seq[i + 1] = fuse_conv_bn_eval(seq[i], seq[i + 1]), torch.nn.Identity()
    return model


def set_threads(threads: int) -> None:
    """torch's intra-op threads (0: leave torch's default, every core)."""
    if threads:
        torch.set_num_threads(threads)


class PoseCorrector:
    """The pose CNN from a weights file: the camera image and the label map rendered at a coarse pose ->
    the corrected pose (the coarse pose composed with the network's correction, in float64)."""

    def __init__(self, path: Path, threads: int = 0, device: str = "cpu") -> None:
        self.device = resolve_device(device)
        try:
            architecture = pose_cnn_architecture(_sidecar(path).get("architecture", "regression"))
        except ValueError as e:
            raise WeightsError(f"{path}: sidecar: {e}") from None
        self.model, self.sidecar = load_model(path, *architecture, self.device)
        self.input_size = tuple(self.sidecar.get("input_size", COARSE_LABEL_MAP_SIZE))       # width, height
        set_threads(threads)

    def preprocess(self, images: Sequence[np.ndarray], labels: Sequence[np.ndarray]):
        """uint8 RGB images (H, W, 3) and label maps (h, w) of any size -> the network's input tensors."""
        size = self.input_size

        def fit(a: np.ndarray, interpolation: int) -> np.ndarray:
            return a if a.shape[1::-1] == size else cv2.resize(a, size, interpolation=interpolation)
        image = np.stack([fit(im, cv2.INTER_AREA) for im in images]).astype(np.float32) / 255.0
        label = np.stack([fit(lb, cv2.INTER_NEAREST) for lb in labels])
        return (torch.from_numpy(image).permute(0, 3, 1, 2).to(self.device),
                torch.from_numpy(label.astype(np.int64)).to(self.device))

    def correct(self, images: Sequence[np.ndarray], labels: Sequence[np.ndarray],
                coarse: Sequence[Pose]) -> list[Pose]:
        """One pass: each label map was rendered at its coarse pose; T = T_coarse o Delta (rigid.apply_correction)."""
        with torch.inference_mode(), inference_precision(self.device):
            out = self.model(*self.preprocess(images, labels)).double().cpu().numpy()
        q = out[:, :4] + IDENTITY_QUATERNION
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        return [c @ Pose(qk, o[4:]) for c, qk, o in zip(coarse, q, out, strict=True)]

    def refine(self, image: np.ndarray, labels: np.ndarray, coarse: Pose, render: Callable[[Pose], np.ndarray],
               iterations: int = 1) -> Pose:
        """Iterative refinement (after CMRNet): render again at the corrected pose and correct again."""
        pose = self.correct([image], [labels], [coarse])[0]
        for _ in range(iterations - 1):
            pose = self.correct([image], [render(pose)], [pose])[0]
        return pose


@dataclass(frozen=True)
class StreamPolicy:
    """When the GRU forgets the past: a gap in time or a measurement that jumps away from the estimate."""

    max_gap_s: float = 1.0
    max_jump_m: float = 15.0


def covariance_in_map(pose: Pose, log_var: np.ndarray) -> np.ndarray:
    """6 x 6 ROS covariance (x, y, z, rot x, rot y, rot z, map axes) from per-axis log variances in the
    pose's own frame: each 3 x 3 block is R diag(exp(log_var)) R^T."""
    r = pose.rotation.as_matrix()
    cov = np.zeros((6, 6))
    for i in (0, 3):
        cov[i:i + 3, i:i + 3] = r @ np.diag(np.exp(log_var[i:i + 3])) @ r.T
    return cov


class PoseSmoother:
    """The pose GRU from a weights file, streaming: update(stamp, measurement, odometry) -> (pose, 6 x 6
    covariance, whether the state was reset first). Positions are kept relative to the stream's first pose
    (float32). odometry: the car's recent odometry (odometry.Odometry), read from the previous measurement's
    stamp to this one's; None, or samples that do not cover that interval: none (a GRU without the input
    ignores it: `uses_odometry`). A GRU that takes odometry may name, in its sidecar's `without_odometry`, a
    GRU file beside it trained without: that one runs alongside and its pose is the answer on frames that have
    no odometry (a car without /vehicle/twist gets what a GRU made for it gives)."""

    def __init__(self, path: Path, threads: int = 0, policy: StreamPolicy = StreamPolicy(),
                 device: str = "cpu") -> None:
        self.device = resolve_device(device)      # float32 always: a GRU step is small, its poses need the bits
        self.model, self.sidecar = load_model(path, PoseGRUConfig, PoseGRU, self.device)
        self.policy = policy
        set_threads(threads)
        # what towns held out from training said of the variances (`dels3d train calibrate`): x scale per block
        scale = self.sidecar.get("variance_scale", {})
        factors = [scale.get("translation", 1.0), scale.get("rotation", 1.0)]
        if not all(isinstance(f, (int, float)) and 0 < f < 1e6 for f in factors):
            raise WeightsError(f"{path}: sidecar variance_scale must hold positive numbers, got {scale}")
        self.log_variance_scale = np.log(np.repeat(np.asarray(factors, np.float64), 3))
        self.without_odometry = None
        if self.uses_odometry and self.sidecar.get("without_odometry"):
            plain = Path(path).parent / self.sidecar["without_odometry"]
            if _sidecar(plain).get("config", {}).get("odometry"):
                raise WeightsError(f"{path}: its GRU without odometry, {plain.name}, takes odometry")
            self.without_odometry = PoseSmoother(plain, threads, policy, device)
        self.reset()

    def reset(self) -> None:
        """Forget the past (both GRUs)."""
        self._forget()
        if self.without_odometry is not None:
            self.without_odometry.reset()

    def _forget(self) -> None:
        self.state: GRUState | None = None
        self.origin = np.zeros(3)
        self.last_stamp = None
        self.last_pose: Pose | None = None

    def _tensors(self, poses: Sequence[Pose]) -> tuple[torch.Tensor, torch.Tensor]:
        r = torch.tensor(np.stack([p.rotation.as_matrix() for p in poses]), dtype=torch.float32)[None]
        t = torch.tensor(np.stack([p.t - self.origin for p in poses]), dtype=torch.float32)[None]
        return r.to(self.device), t.to(self.device)

    def _poses(self, r: torch.Tensor, t: torch.Tensor, log_var: torch.Tensor) -> list[tuple[Pose, np.ndarray]]:
        out = []
        for rk, tk, vk in zip(r[0].double().cpu().numpy(), t[0].double().cpu().numpy(),
                              log_var[0].double().cpu().numpy(), strict=True):
            m = np.eye(4)
            m[:3, :3] = _orthonormal(rk)
            m[:3, 3] = tk + self.origin
            pose = Pose.from_matrix(m)
            out.append((pose, covariance_in_map(pose, vk + self.log_variance_scale)))
        return out

    def needs_reset(self, stamp_s: float, measurement: Pose) -> bool:
        if self.state is None:
            return False
        dt = stamp_s - self.last_stamp
        return (not 0 < dt <= self.policy.max_gap_s
                or np.linalg.norm(measurement.t - self.last_pose.t) > self.policy.max_jump_m)

    @property
    def uses_odometry(self) -> bool:
        return self.model.config.odometry

    def _odometry(self, motions: Sequence[Pose | None]) -> torch.Tensor:
        rows = [np.zeros(7) if m is None else np.concatenate([m.t, m.rotation.as_rotvec(), [1.0]]) for m in motions]
        return torch.tensor(np.stack(rows)[None], dtype=torch.float32, device=self.device)

    def update(self, stamp_s: float, measurement: Pose,
               odometry: Odometry | None = None) -> tuple[Pose, np.ndarray, bool]:
        reset = self.needs_reset(stamp_s, measurement)
        if reset:
            self._forget()          # the GRU without odometry decides for itself: its poses are its own
        if self.state is None:
            self.origin = measurement.t.copy()
        motion = None
        if self.uses_odometry and odometry is not None and self.state is not None:
            motion = odometry.motion(self.last_stamp, stamp_s)
        dt = 0.0 if self.last_stamp is None else stamp_s - self.last_stamp
        r, t = self._tensors([measurement])
        with torch.inference_mode():
            er, et, lv, self.state = self.model(r, t, torch.tensor([[dt]], dtype=torch.float32, device=self.device),
                                                self.state, self._odometry([motion]))
        pose, cov = self._poses(er, et, lv)[0]
        self.last_stamp, self.last_pose = stamp_s, pose
        if self.without_odometry is not None:
            plain, plain_cov, plain_reset = self.without_odometry.update(stamp_s, measurement)
            if motion is None:
                return plain, plain_cov, plain_reset
        return pose, cov, reset

    def smooth(self, stamps_s: Sequence[float], measurements: Sequence[Pose],
               odometry: Sequence[Pose | None] | None = None) -> list[tuple[Pose, np.ndarray]]:
        """A whole sequence at once (no resets inside; the evaluation's path): equal to streaming it. odometry:
        each frame's motion from the one before (the first's is not used), or None."""
        self.reset()
        self.origin = measurements[0].t.copy()
        dt = np.diff(np.asarray(stamps_s, dtype=np.float64), prepend=stamps_s[0])
        r, t = self._tensors(measurements)
        motions = [None] + list(odometry[1:]) if odometry is not None else [None] * len(measurements)
        with torch.inference_mode():
            er, et, lv, _ = self.model(r, t, torch.tensor(dt[None], dtype=torch.float32, device=self.device),
                                       odometry=self._odometry(motions))
        out = self._poses(er, et, lv)
        self.reset()
        if self.without_odometry is not None:
            plain = self.without_odometry.smooth(stamps_s, measurements)
            out = [b if m is None else a for a, b, m in zip(out, plain, motions, strict=True)]
        return out


def _orthonormal(r: np.ndarray) -> np.ndarray:
    """The nearest rotation to a float32-accumulated product of rotations."""
    u, _, vt = np.linalg.svd(r)
    return u @ np.diag([1.0, 1.0, np.linalg.det(u @ vt)]) @ vt


class RenderAndCorrect:
    """What the renderer and pose CNN nodes do to a drive, as one call: for each frame the label map rendered
    at the road-rectified coarse pose, then the CNN, `iterations` times (the evaluation's and the pose GRU
    training's estimator: estimate(round, coarse poses) -> poses)."""

    def __init__(self, dataset, corrector: PoseCorrector, renderer, grid=None, iterations: int = 1,
                 lod_pixels: float = 8.0, batch: int = 32, image_view=None) -> None:
        self.dataset, self.corrector, self.renderer, self.grid = dataset, corrector, renderer, grid
        self.image_view = image_view or (lambda image: image)      # as the node sees it (a car's lens, JPEG)
        self.iterations, self.lod_pixels, self.batch = iterations, lod_pixels, batch
        self.camera = dataset.camera.scaled(*corrector.input_size)
        self._images: dict[str, list[np.ndarray]] = {}

    def images(self, round_name: str) -> list[np.ndarray]:
        """The round's images at the network's size, read once."""
        if round_name not in self._images:
            size = self.corrector.input_size
            self._images[round_name] = [
                cv2.resize(self.image_view(self.dataset.image(round_name, f)), size, interpolation=cv2.INTER_AREA)
                for f in self.dataset.rounds[round_name].frames]
        return self._images[round_name]

    def render(self, pose: Pose) -> np.ndarray:
        return self.renderer.render(pose, self.camera, lod_pixels=self.lod_pixels).labels

    def __call__(self, round_info, coarse: Sequence[Pose]) -> list[Pose]:
        from ..map.road_prior import rectify_pose

        images = self.images(round_info.name)
        poses = [rectify_pose(p, self.grid)[0] for p in coarse]
        for _ in range(self.iterations):
            labels = [self.render(p) for p in poses]
            poses = [q for k in range(0, len(poses), self.batch)
                     for q in self.corrector.correct(images[k:k + self.batch], labels[k:k + self.batch],
                                                     poses[k:k + self.batch])]
        return poses


# What the residual covariance's variances are multiplied by (translation, rotation) for the pose CNN's poses
# after 1, 2, 3 passes: the errors left by later passes follow the scene and are correlated from frame to
# frame, which second differences do not see. Measured on the train split, not the test round:
# `dels3d eval pose --split train --method cnn_w_semantic[_itN] --simulations 3 --no-render` gave NEES 4.33 / 5.37,
# 4.47 / 8.55 and 5.20 / 13.96 without it: these are those / 3.
CORRELATED_ERROR_INFLATION = {1: (1.44, 1.79), 2: (1.49, 2.85), 3: (1.73, 4.65)}


@dataclass
class ResidualCovariance:
    """A per-frame covariance for a stream of poses whose errors are independent from frame to frame (the
    pose CNN's): each pose is compared with the constant-velocity prediction from the two before it; that
    residual is e_k - (1 + a) e_{k-1} + a e_{k-2} (a: the ratio of the time steps), so its variance is
    (1 + (1 + a)^2 + a^2) sigma^2. The recent residuals' spread, shrunk towards a prior while few, gives
    sigma^2 per map axis for translation and rotation. A gap in time restarts it."""

    window: int = 30
    prior_sigma_m: float = 1.0
    prior_sigma_rad: float = 0.02
    prior_weight: float = 3.0          # in residuals' worth
    max_gap_s: float = 1.0
    inflation: tuple[float, float] = (1.0, 1.0)     # translation, rotation variance multipliers

    @classmethod
    def for_passes(cls, passes: int) -> ResidualCovariance:
        """The covariance of the pose CNN's poses after that many passes (CORRELATED_ERROR_INFLATION)."""
        return cls(inflation=CORRELATED_ERROR_INFLATION[min(max(passes, 1), max(CORRELATED_ERROR_INFLATION))])

    def __post_init__(self) -> None:
        self.reset()

    def reset(self) -> None:
        self.history: list[tuple[float, Pose]] = []
        self.residuals: list[np.ndarray] = []

    def update(self, stamp_s: float, pose: Pose) -> tuple[np.ndarray, bool]:
        """The covariance (6 x 6, map axes) to publish with pose, and whether the stream restarted first."""
        reset = bool(self.history) and not 0 < stamp_s - self.history[-1][0] <= self.max_gap_s
        if reset:
            self.reset()
        if len(self.history) == 2:
            (t2, p2), (t1, p1) = self.history
            a = (stamp_s - t1) / max(t1 - t2, 1e-6)
            predicted_t = p1.t + a * (p1.t - p2.t)
            turn = (p1.rotation * p2.rotation.inv()).as_rotvec()
            predicted_r = p1.rotation.from_rotvec(a * turn) * p1.rotation
            residual = np.r_[pose.t - predicted_t, (pose.rotation * predicted_r.inv()).as_rotvec()]
            self.residuals = (self.residuals + [residual ** 2 / (1 + (1 + a) ** 2 + a ** 2)])[-self.window:]
        self.history = (self.history + [(stamp_s, pose)])[-2:]
        n = len(self.residuals)
        prior = np.r_[[self.prior_sigma_m ** 2] * 3, [self.prior_sigma_rad ** 2] * 3]
        variance = (np.sum(self.residuals, axis=0) + self.prior_weight * prior) / (n + self.prior_weight)
        return np.diag(variance * np.repeat(self.inflation, 3)), reset


class PoseRegressor:
    """The PoseNet baseline from a weights file: the camera image alone -> an absolute pose in the map."""

    def __init__(self, path: Path, threads: int = 0, device: str = "cpu") -> None:
        self.device = resolve_device(device)
        self.model, self.sidecar = load_model(path, PoseCNNConfig, PoseCNN, self.device)
        try:
            self.center = np.asarray(self.sidecar["frame"]["center"], dtype=np.float64)
            self.scale = float(self.sidecar["frame"]["scale_m"])
        except (TypeError, ValueError, KeyError) as e:
            raise WeightsError(f"{path}: sidecar without the map frame PoseNet regresses in: {e!r}") from None
        self.input_size = tuple(self.sidecar.get("input_size", COARSE_LABEL_MAP_SIZE))
        set_threads(threads)

    def predict(self, images: Sequence[np.ndarray]) -> list[Pose]:
        size = self.input_size
        x = np.stack([cv2.resize(im, size, interpolation=cv2.INTER_AREA) if im.shape[1::-1] != size else im
                      for im in images]).astype(np.float32) / 255.0
        with torch.inference_mode(), inference_precision(self.device):
            out = self.model(torch.from_numpy(x).permute(0, 3, 1, 2).to(self.device)).double().cpu().numpy()
        q = out[:, :4] + IDENTITY_QUATERNION
        q /= np.linalg.norm(q, axis=1, keepdims=True)
        return [Pose(qk, self.center + self.scale * o[4:]) for qk, o in zip(q, out, strict=True)]


# sidecar "model" -> (config, network) of the segmentation models
SEGMENTATION_MODELS = {"segnet": (SegCNNConfig, SegCNN), "lraspp": (LRASPPConfig, LRASPP)}


class Segmenter:
    """A segmentation model from a weights file (the segment CNN, with or without a label prior, or the
    LR-ASPP baseline): camera images (+ label maps rendered at their poses) -> class ids at the input size."""

    def __init__(self, path: Path, threads: int = 0, device: str = "cpu") -> None:
        self.device = resolve_device(device)
        kind = _sidecar(path).get("model", "segnet")
        if kind not in SEGMENTATION_MODELS:
            raise WeightsError(f"{path}: sidecar model {kind!r} is not a segmentation model "
                               f"({', '.join(SEGMENTATION_MODELS)})")
        self.model, self.sidecar = load_model(path, *SEGMENTATION_MODELS[kind], self.device)
        self.model = self.model.to(memory_format=torch.channels_last)     # faster convolutions on CPU, both models
        self.input_size = tuple(self.sidecar.get("input_size", REFINED_LABEL_MAP_SIZE))          # width, height
        self.uses_prior = bool(getattr(self.model.config, "with_prior", False))
        set_threads(threads)

    def segment(self, images: Sequence[np.ndarray], priors: Sequence[np.ndarray] | None = None) -> np.ndarray:
        """uint8 RGB images (H, W, 3) and label maps of any size -> class ids (B, h, w) uint8 at the input size;
        void (0) is never predicted. A model without a prior ignores priors."""
        size = self.input_size
        x = np.stack([im if im.shape[1::-1] == size else cv2.resize(im, size, interpolation=cv2.INTER_AREA)
                      for im in images]).astype(np.float32) / 255.0
        prior = None
        if self.uses_prior:
            if priors is None:
                raise ValueError("this segment CNN needs a label map per image")
            prior = torch.from_numpy(np.stack([
                lb if lb.shape[1::-1] == size else cv2.resize(lb, size, interpolation=cv2.INTER_NEAREST)
                for lb in priors]).astype(np.int64)).to(self.device)
        image = torch.from_numpy(x).permute(0, 3, 1, 2).to(self.device)   # channels-last already
        with torch.inference_mode(), inference_precision(self.device):
            if isinstance(self.model, SegCNN):
                return self.model.labels(image, prior).to(torch.uint8).cpu().numpy()
            scores = self.model(image)
        return (scores[:, 1:].argmax(1) + 1).to(torch.uint8).cpu().numpy()
