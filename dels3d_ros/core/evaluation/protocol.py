"""The evaluation protocols, shared by `dels3d eval`, the demo and the benchmarks.

Poses follow the paper's Sec. 5: noise simulated around the ground truth, medians per simulation,
mean +- S.D. over simulations.

Render scores count only ground-truth pixels of classes a map can hold (static, not sky: the
paper's Table 1 "pixel accuracy" of rendered label maps leaves sky out); a pixel the render
leaves empty counts as wrong.
"""

from __future__ import annotations

import hashlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

from ..camera import REFINED_LABEL_MAP_SIZE
from ..datasets.format import RoundInfo
from ..geometry import Pose
from ..labels import DEFAULT_TABLE, ClassTable
from ..noise import GpsImuNoise
from .metrics import (
    TURNING_DEG_S,
    confusion,
    mean_and_sd,
    nees,
    pose_errors,
    segmentation_scores,
    turn_errors,
    yaw_rates_deg_s,
)


@dataclass
class RenderScores:
    """Accumulates rendered label maps against ground-truth labels (rows truth, columns render, 0 = hole)."""

    table: ClassTable = DEFAULT_TABLE
    conf: np.ndarray = field(default_factory=lambda: np.zeros((256, 256), np.int64))
    frames: int = 0

    def add(self, rendered: np.ndarray, truth: np.ndarray) -> None:
        if rendered.shape != truth.shape:
            raise ValueError(f"rendered labels {rendered.shape} and ground truth {truth.shape} differ in size")
        self.conf += confusion(rendered, truth, self.table.map_mask(truth))
        self.frames += 1

    @property
    def pixels(self) -> int:
        return int(self.conf.sum())

    @property
    def coverage(self) -> float:
        """Fraction of map-class pixels the render labels."""
        return 1.0 - float(self.conf[:, 0].sum()) / max(self.pixels, 1)

    @property
    def pixel_accuracy(self) -> float:
        """Fraction of map-class pixels rendered with the right class (holes are wrong)."""
        return float(np.trace(self.conf)) / max(self.pixels, 1)

    @property
    def accuracy_where_rendered(self) -> float:
        return float(np.trace(self.conf)) / max(int(self.conf[:, 1:].sum()), 1)

    def per_class(self) -> dict[str, dict[str, float]]:
        """Share of the map-class pixels, coverage and accuracy where rendered, per class present."""
        out = {}
        for c in self.table.classes:
            row = self.conf[c.id]
            n = int(row.sum())
            if n == 0:
                continue
            rendered = n - int(row[0])
            out[c.name] = {"share": round(n / max(self.pixels, 1), 4), "coverage": round(rendered / n, 4),
                           "accuracy_where_rendered": round(int(row[c.id]) / rendered, 4) if rendered else 0.0}
        return out

    def summary(self) -> dict[str, float]:
        where = self.conf[1:, 1:]
        return {"frames": self.frames, "pixel_accuracy": round(self.pixel_accuracy, 4),
                "pixel_accuracy_where_rendered": round(self.accuracy_where_rendered, 4),
                "coverage_of_static_pixels": round(self.coverage, 4),
                "mean_iou_where_rendered": round(segmentation_scores(where)["mean_iou"], 4)}


class RenderAccuracy:
    """The pixel accuracy of label maps rendered at a set of poses of a dataset's frames (the paper's Table 1
    column), with the renderer node's defaults: every `every`-th labelled frame of each round; ground truth is
    read and resized once. `eval render` and `eval pose` both score through it."""

    def __init__(self, dataset, rounds: list[str], smap, size: tuple[int, int] = REFINED_LABEL_MAP_SIZE, every: int = 1,
                 lod_pixels: float | None = 8.0, splat_range: tuple[float, float] | None = None) -> None:
        import cv2

        from ..render.renderer import map_splat_table, renderer_for_map

        self.lod_pixels = lod_pixels
        self.camera = dataset.camera.scaled(*size)
        self.renderer = renderer_for_map(smap)
        if splat_range is not None:
            self.renderer.set_splat(map_splat_table(smap, splat_range))
        self.scored, first = [], 0          # indices into the rounds' frames, one after the other
        for name in rounds:
            self.scored += [(first + k, name, dataset.rounds[name].frames[k])
                            for k in dataset.labelled(name)[:: max(1, every)]]
            first += len(dataset.rounds[name].frames)
        self.truth = [cv2.resize(dataset.labels(name, frame), size, interpolation=cv2.INTER_NEAREST)
                      for _, name, frame in self.scored]

    def scores(self, poses: Sequence[Pose]) -> RenderScores:
        """The label maps at poses (one per frame of the rounds, one after the other) scored on the map classes."""
        scores = RenderScores()
        for (i, _, _), gt in zip(self.scored, self.truth, strict=True):
            scores.add(self.renderer.render(poses[i], self.camera, lod_pixels=self.lod_pixels).labels, gt)
        return scores

    def __call__(self, poses: Sequence[Pose]) -> float:
        """Pixel accuracy over the map classes (holes count as wrong) at poses, one per frame of the rounds."""
        return self.scores(poses).pixel_accuracy

    def release(self) -> None:
        self.renderer.release()


def evaluate_poses(rounds: Sequence[RoundInfo], estimate: Callable[[RoundInfo, list[Pose]], list],
                   simulations: int = 10, seed: int = 0, noise: GpsImuNoise | None = None,
                   render: Callable[[Sequence[Pose]], float] | None = None, view=None) -> dict[str, float]:
    """The paper's protocol (Sec. 5): GPS/IMU noise simulated around every frame's ground truth (simulation k
    seeded seed + k), estimate(round, noisy poses) -> poses, or (pose, 6 x 6 covariance) pairs whose NEES is
    then scored too; median errors per simulation (and the render pixel accuracy at the estimates), then
    mean and S.D. over the simulations. With a car's `view` (datasets.car_view.CarView) the noise is drawn
    around base_link's truth, the estimator gets the camera poses read off the car's GPS/IMU clock, and the
    errors are base_link's."""
    from ..datasets.car_view import CarView

    noise, view = noise or GpsImuNoise(), view or CarView()
    truth = [p for r in rounds for p in view.truth(r)]
    turning = np.concatenate([yaw_rates_deg_s(r.stamps_ns, view.truth(r)) for r in rounds]) > TURNING_DEG_S
    runs = []
    for k in range(simulations):
        rng = np.random.default_rng(seed + k)
        estimates = [p for r in rounds for p in estimate(r, view.coarse(r, [noise.perturb(q, rng)
                                                                           for q in view.truth(r)]))]
        covariances = None
        if estimates and isinstance(estimates[0], tuple):
            estimates, covariances = zip(*estimates, strict=True)
        accuracy = render(estimates) if render is not None else None      # the camera's poses
        if covariances is None:
            estimates = [view.reported(p) for p in estimates]
        else:
            estimates, covariances = zip(*(view.reported(p, c) for p, c in zip(estimates, covariances,
                                                                               strict=True)), strict=True)
        run = {**pose_errors(estimates, truth), **turn_errors(estimates, truth, turning)}
        if covariances is not None:
            run.update(nees(estimates, covariances, truth))
        if accuracy is not None:
            run["render_pixel_accuracy"] = accuracy
        runs.append(run)
    return {**mean_and_sd(runs), "turning_frames": int(turning.sum())}


# Table 1's rows in the paper's order, with ours around them; `_itN`: the pose CNN iterated N times.
POSE_METHODS = ("noisy", "road-prior", "kalman", "posenet", "cnn_wo_semantic", "cnn_w_semantic",
                "cnn_w_semantic_it2", "cnn_w_semantic_it3", "cnn_correlation", "cnn_correlation_it2", "rnn_wo_cnn",
                "cnn_kf", "cnn_rnn", "cnn_rnn_it2", "cnn_rnn_it3", "align", "cnn_align", "cnn_align_track",
                "cnn_align_rnn")


def alignment_summary(results: Sequence[tuple]) -> dict:
    """What the alignment did over (AlignmentResult, mode) pairs: converged share, modes, refusals by reason,
    renders and milliseconds a frame (median) and its parts."""
    if not results:
        return {}
    modes = [m for _, m in results]
    reasons: dict[str, int] = {}
    for res, _ in results:
        if not res.converged:
            why = res.reason.split(" ")[0] if res.reason[0].isalpha() else res.reason
            reasons[why] = reasons.get(why, 0) + 1
    parts = sorted({k for res, _ in results for k in res.timings_ms})
    return {"frames": len(results), "converged": round(float(np.mean([r.converged for r, _ in results])), 4),
            "modes": {m: round(modes.count(m) / len(modes), 4) for m in sorted(set(modes))},
            "refused": reasons, "renders_median": float(np.median([r.renders for r, _ in results])),
            "ms_median": round(float(np.median([sum(r.timings_ms.values()) for r, _ in results])), 2),
            "ms_parts_median": {k: round(float(np.median([r.timings_ms.get(k, 0.0) for r, _ in results])), 2)
                                for k in parts}}


# the alignment's rows (localization/alignment.py): from the GPS/IMU pose, from the CNN's (2 passes) frame by frame, the
# node's tracker over the drive, and the GRU over the tracker's poses; each segments the images itself
ALIGN_CNN_PASSES = 2
ALIGN_METHODS = ("align", "cnn_align", "cnn_align_track", "cnn_align_rnn")
ALIGN_RESULTS_OF = {"cnn_align_rnn": "cnn_align_track"}      # a row whose alignment another row ran
WEIGHT_FILES = {"cnn_w_semantic": "pose_cnn.safetensors", "cnn_wo_semantic": "pose_cnn_no_semantic.safetensors",
                "cnn_correlation": "pose_cnn_correlation.safetensors",
                "posenet": "posenet.safetensors", "cnn_rnn": "pose_gru.safetensors",
                "rnn_wo_cnn": "pose_gru_no_cnn.safetensors", "segnet": "segnet.safetensors",
                "cnn_align_rnn": "pose_gru_align.safetensors"}


class PoseMethods:
    """Each pose method as estimate(round, noisy poses) -> poses (or (pose, covariance) pairs), built on first
    use from the weights in weights_dir. The pose CNN's poses are computed once per drive and noise draw and
    shared by the rows built on them (cnn_kf, cnn_rnn)."""

    def __init__(self, dataset, smap, weights_dir, threads: int = 0, kalman=None, cnn_kalman=None,
                 image_view: Callable[[np.ndarray], np.ndarray] | None = None, device: str = "cpu",
                 odometry: bool = True) -> None:
        from ..models.kalman import ConstantVelocityKalman

        self.dataset, self.smap, self.weights_dir, self.threads = dataset, smap, weights_dir, threads
        self.odometry = odometry            # False: a GRU that takes odometry gets none (a car without it)
        self.device = device
        self.image_view = image_view        # an image as the nodes see it (a car's lens, JPEG; None: as stored)
        self.kalman = kalman or ConstantVelocityKalman()
        # the CNN's errors are centimetres to a metre, not GPS/IMU's metres: the filter is told so
        self.cnn_kalman = cnn_kalman or ConstantVelocityKalman(position_sigma=0.5, rotation_sigma=np.deg2rad(0.5))
        self._renderer = None
        self._models: dict[str, object] = {}
        self._cnn_poses: dict[tuple, list[Pose]] = {}
        self._segmentations: dict[str, list[np.ndarray]] = {}
        self._aligned: dict[tuple, list] = {}
        self.alignments: dict[str, list] = {}     # per alignment row: (AlignmentResult, mode) of every frame run

    def weights(self, method: str):
        from pathlib import Path

        from ..weights import SHIPPED_WEIGHTS

        return Path(self.weights_dir or SHIPPED_WEIGHTS) / WEIGHT_FILES[method]

    def weight_files(self, method: str) -> list:
        """The weights files a method needs (none for the unlearned ones)."""
        base = method.rsplit("_it", 1)[0]
        needs = {"cnn_kf": ["cnn_w_semantic"], "cnn_rnn": ["cnn_w_semantic", "cnn_rnn"], "align": ["segnet"],
                 "cnn_align": ["cnn_w_semantic", "segnet"], "cnn_align_track": ["cnn_w_semantic", "segnet"],
                 "cnn_align_rnn": ["cnn_w_semantic", "segnet", "cnn_align_rnn"]}.get(base, [base])
        return [self.weights(m) for m in needs if m in WEIGHT_FILES]

    def _model(self, method: str, make):
        if method not in self._models:
            self._models[method] = make(self.weights(method), self.threads, device=self.device)
        return self._models[method]

    @property
    def renderer(self):
        from ..render.renderer import renderer_for_map

        if self._renderer is None:
            self._renderer = renderer_for_map(self.smap)
        return self._renderer

    def _cnn(self, method: str, iterations: int, r: RoundInfo, noisy: list[Pose]) -> list[Pose]:
        from ..localization.inference import PoseCorrector, RenderAndCorrect
        from ..map.map_store import road_prior

        key = (method, iterations, r.name, noisy[0].t.tobytes(), noisy[-1].q.tobytes())
        if key not in self._cnn_poses:
            corrector = self._model(method, PoseCorrector)
            grid = None if method == "cnn_wo_semantic" else road_prior(self.smap)
            self._cnn_poses[key] = RenderAndCorrect(self.dataset, corrector, self.renderer, grid, iterations,
                                                    image_view=self.image_view)(r, noisy)
        return self._cnn_poses[key]

    def _odometry(self, r: RoundInfo, noisy: list[Pose]) -> list[Pose] | None:
        """The car's odometry (each frame's camera motion from the one before) drawn around the truth, its generator
        seeded by this drive's GPS/IMU draw: each simulation has its own, a rerun the same, and the GPS/IMU draws
        stay those of the other rows; None where the car has none (`odometry` False)."""
        from ..localization.odometry import OdometryNoise, odometry_motions

        if not self.odometry:
            return None
        seed = int.from_bytes(hashlib.sha256(noisy[0].t.tobytes() + noisy[-1].q.tobytes()).digest()[:8])
        stamps = np.asarray(r.stamps_ns) / 1e9
        return [Pose.from_matrix(m) for m in odometry_motions(r.poses, stamps, OdometryNoise(),
                                                               np.random.default_rng(seed))]

    def _gru(self, method: str, r: RoundInfo, noisy: list[Pose], measured: list[Pose]) -> list[tuple[Pose, np.ndarray]]:
        from ..localization.inference import PoseSmoother

        smoother = self._model(method, PoseSmoother)
        odometry = self._odometry(r, noisy) if smoother.uses_odometry else None
        return smoother.smooth(np.asarray(r.stamps_ns) / 1e9, measured, odometry)

    def __call__(self, method: str) -> Callable[[RoundInfo, list[Pose]], list]:
        from ..map.map_store import road_prior
        from ..map.road_prior import rectify_pose

        if method not in POSE_METHODS:
            raise ValueError(f"unknown pose method {method!r} (known: {', '.join(POSE_METHODS)})")
        iterations = int(method.rsplit("_it", 1)[1]) if "_it" in method else 1
        base = method.rsplit("_it", 1)[0]
        stamps = lambda r: np.asarray(r.stamps_ns) / 1e9          # noqa: E731
        road = road_prior(self.smap)

        def cnn_alone(r: RoundInfo, noisy: list[Pose]) -> list[tuple[Pose, np.ndarray]]:
            return self._with_covariance(r, self._cnn(base, iterations, r, noisy), iterations)
        return {
            "noisy": lambda r, noisy: noisy,
            "road-prior": lambda r, noisy: [rectify_pose(p, road)[0] for p in noisy],
            "kalman": lambda r, noisy: self.kalman.filter(stamps(r), noisy),
            "posenet": lambda r, noisy: self._posenet(r),
            "cnn_wo_semantic": lambda r, noisy: self._cnn("cnn_wo_semantic", 1, r, noisy),
            "cnn_w_semantic": cnn_alone,
            "cnn_correlation": cnn_alone,
            "rnn_wo_cnn": lambda r, noisy: self._gru("rnn_wo_cnn", r, noisy, noisy),
            "cnn_kf": lambda r, noisy: self.cnn_kalman.filter(stamps(r), self._cnn("cnn_w_semantic", 1, r, noisy)),
            "cnn_rnn": lambda r, noisy: self._gru("cnn_rnn", r, noisy,
                                                  self._cnn("cnn_w_semantic", iterations, r, noisy)),
            "align": lambda r, noisy: self._align("align", r, noisy),
            "cnn_align": lambda r, noisy: self._align("cnn_align", r, noisy),
            "cnn_align_track": lambda r, noisy: self._align("cnn_align_track", r, noisy),
            "cnn_align_rnn": lambda r, noisy: self._gru("cnn_align_rnn", r, noisy, [
                p for p, _ in self._align("cnn_align_track", r, noisy)]),
        }[base]

    def segmentation(self, r: RoundInfo) -> list[np.ndarray]:
        """The segment CNN without a prior (Table 2's segcnn_wo_pose) on each image of the round, once: what the
        alignment registers."""
        from ..localization.inference import Segmenter

        if r.name not in self._segmentations:
            model = self._model("segnet", Segmenter)
            self._segmentations[r.name] = [model.segment([self.image(r.name, f)])[0] for f in r.frames]
        return self._segmentations[r.name]

    def aligner_render(self, pose: Pose, camera, lod_pixels: float) -> tuple[np.ndarray, np.ndarray]:
        out = self.renderer.render(pose, camera, with_depth=True, lod_pixels=lod_pixels)
        return out.labels, out.depth

    def _align(self, method: str, r: RoundInfo, noisy: list[Pose]) -> list[tuple[Pose, np.ndarray]]:
        """The alignment's (pose, covariance) per frame; its results (AlignmentResult, mode) kept in `alignments`."""
        from ..localization.align_track import AlignmentTrack, configs_for
        from ..localization.alignment import Aligner
        from ..localization.inference import Segmenter
        from ..map.map_store import road_prior
        from ..map.road_prior import rectify_pose
        from ..render.renderer import map_splat_table

        key = (method, r.name, noisy[0].t.tobytes(), noisy[-1].q.tobytes())
        if key in self._aligned:
            return self._aligned[key]
        labels = self.segmentation(r)
        camera = self.dataset.camera
        configs = configs_for(self._model("segnet", Segmenter).input_size, camera)
        splat = map_splat_table(self.smap)
        if method == "align":
            road = road_prior(self.smap)
            starts = [(rectify_pose(p, road)[0], GpsImuNoise().covariance()) for p in noisy]
        else:
            starts = self._with_covariance(r, self._cnn("cnn_w_semantic", ALIGN_CNN_PASSES, r, noisy), ALIGN_CNN_PASSES)
        if method == "cnn_align_track":
            track = AlignmentTrack(self.aligner_render, camera, *configs, splat=splat)
            stamps = np.asarray(r.stamps_ns) / 1e9
            motions = self._odometry(r, noisy) or [None] * len(starts)
            motions[0] = None                       # the first frame's is from no frame
            results = [(o.result, o.mode) for o in (track.update(t, lb, p, c, u) for t, lb, (p, c), u in
                                                    zip(stamps, labels, starts, motions, strict=True))]
        else:
            aligner = Aligner(self.aligner_render, camera, configs.search, splat=splat)
            results = [(aligner.align(lb, p, c), "search") for lb, (p, c) in zip(labels, starts, strict=True)]
        self.alignments.setdefault(method, []).extend(results)
        self._aligned[key] = [(res.pose, res.covariance) for res, _ in results]
        return self._aligned[key]

    @staticmethod
    def _with_covariance(r: RoundInfo, poses: list[Pose], passes: int) -> list[tuple[Pose, np.ndarray]]:
        """The pose CNN node's covariance (from its recent residuals) beside each pose."""
        from ..localization.inference import ResidualCovariance

        cov = ResidualCovariance.for_passes(passes)
        return [(p, cov.update(s, p)[0]) for s, p in zip(np.asarray(r.stamps_ns) / 1e9, poses, strict=True)]

    def image(self, round_name: str, frame: int) -> np.ndarray:
        image = self.dataset.image(round_name, frame)
        return image if self.image_view is None else self.image_view(image)

    def _posenet(self, r: RoundInfo) -> list[Pose]:
        """The image alone: the same poses in every simulation (no GPS/IMU input)."""
        from ..localization.inference import PoseRegressor

        key = ("posenet", r.name)
        if key not in self._cnn_poses:
            model = self._model("posenet", PoseRegressor)
            images = [self.image(r.name, f) for f in r.frames]
            self._cnn_poses[key] = [p for k in range(0, len(images), 32) for p in model.predict(images[k:k + 32])]
        return self._cnn_poses[key]

    def release(self) -> None:
        if self._renderer is not None:
            self._renderer.release()


# Table 2's rows: the baseline, the label map alone, and the segment CNN without and with a label prior.
SEG_METHODS = ("lraspp", "render_pose_rnn", "segcnn_wo_pose", "segcnn_gt_pose", "segcnn_pose_cnn",
               "segcnn_pose_rnn", "segcnn_pose_align_rnn")
SEG_WEIGHT_FILES = {"lraspp": "lraspp.safetensors", "segcnn_wo_pose": "segnet.safetensors",
                    "segcnn_gt_pose": "segnet_gt.safetensors", "segcnn_pose_cnn": "segnet_pose_cnn.safetensors",
                    "segcnn_pose_rnn": "segnet_pose_rnn.safetensors",
                    "segcnn_pose_align_rnn": "segnet_pose_rnn.safetensors"}
# where each row's label maps are rendered: none, the truth, or a localization row's poses under noise
SEG_PRIOR_POSES = {"lraspp": None, "segcnn_wo_pose": None, "segcnn_gt_pose": "gt",
                   "segcnn_pose_cnn": "cnn_w_semantic_it2", "segcnn_pose_rnn": "cnn_rnn_it2",
                   "render_pose_rnn": "cnn_rnn_it2",
                   # the same segment CNN with the label map at the refined pose of the graph with the alignment
                   "segcnn_pose_align_rnn": "cnn_align_rnn"}


def segmentation_row(conf: np.ndarray, table: ClassTable = DEFAULT_TABLE) -> dict:
    """mIoU, pixel accuracy, mean class accuracy (percent) and the IoU of each class in the truth."""
    scores = segmentation_scores(conf)
    tp = np.diag(conf).astype(np.float64)
    union = conf.sum(0) + conf.sum(1) - tp
    per_class = {c.name: round(100 * tp[c.id] / union[c.id], 2) for c in table.classes if conf[c.id].sum() > 0}
    return {"miou": 100 * scores["mean_iou"], "pix_acc": 100 * scores["pixel_accuracy"],
            "mean_acc": 100 * scores["mean_class_accuracy"], "per_class": per_class}


class SegEvaluation:
    """Table 2's protocol on a dataset's rounds: each row's class ids against the ground truth over its
    labelled pixels, at the segmenter's size. Rows with a prior from noisy poses run `simulations` noise
    draws (simulation k seeded seed + k, as `eval pose`) and report mean +- S.D."""

    def __init__(self, dataset, rounds: Sequence[str], pose_methods: PoseMethods,
                 size: tuple[int, int] = REFINED_LABEL_MAP_SIZE, every: int = 1, lod_pixels: float = 8.0) -> None:
        import cv2

        self.dataset, self.pose_methods, self.size, self.lod_pixels = dataset, pose_methods, size, lod_pixels
        self.rounds = [dataset.rounds[n] for n in rounds]
        self.every = max(1, every)
        self.camera = dataset.camera.scaled(*size)
        # every-th frame of each round that has a label (an imported drive may lack some)
        self.scored = {r.name: [k for k in dataset.labelled(r.name) if k % self.every == 0] for r in self.rounds}
        self.images = [cv2.resize(dataset.image(r.name, r.frames[k]), size, interpolation=cv2.INTER_AREA)
                       for r in self.rounds for k in self.scored[r.name]]
        self.truth = [cv2.resize(dataset.labels(r.name, r.frames[k]), size, interpolation=cv2.INTER_NEAREST)
                      for r in self.rounds for k in self.scored[r.name]]

    def _priors(self, source: str | None, rng: np.random.Generator | None, noise: GpsImuNoise):
        if source is None:
            return None
        poses = []
        for r in self.rounds:
            if source == "gt":
                est = r.poses
            else:
                est = self.pose_methods(source)(r, [noise.perturb(q, rng) for q in r.poses])
                est = [p[0] if isinstance(p, tuple) else p for p in est]
            poses += [est[k] for k in self.scored[r.name]]
        renderer = self.pose_methods.renderer
        return [renderer.render(p, self.camera, lod_pixels=self.lod_pixels).labels for p in poses]

    def run(self, method: str, segment: Callable | None, simulations: int = 10, seed: int = 0,
            noise: GpsImuNoise | None = None, batch: int = 16) -> dict:
        """segment(images, priors) -> class ids (None for `render_pose_rnn`, the label map itself)."""
        noise = noise or GpsImuNoise()
        source = SEG_PRIOR_POSES[method]
        runs = []
        for k in range(simulations if source not in (None, "gt") else 1):
            priors = self._priors(source, np.random.default_rng(seed + k), noise)
            conf = np.zeros((256, 256), np.int64)
            for i in range(0, len(self.images), batch):
                pred = priors[i:i + batch] if segment is None else \
                    segment(self.images[i:i + batch], priors[i:i + batch] if priors is not None else None)
                for p, gt in zip(pred, self.truth[i:i + batch], strict=True):
                    conf += confusion(p, gt, gt > 0)
            runs.append(segmentation_row(conf))
        per_class = {name: round(float(np.mean([r["per_class"].get(name, 0.0) for r in runs])), 2)
                     for name in runs[0]["per_class"]}
        summary = mean_and_sd([{k: v for k, v in r.items() if k != "per_class"} for r in runs])
        return {**summary, "per_class": per_class, "simulations": len(runs)}
