"""`dels3d bench runtimes`: the project's CNNs on four CPU runtimes side by side in one run (torch eager as the
nodes run them, torch.compile, ONNX Runtime, OpenVINO), each checked against eager's outputs. ONNX Runtime and
OpenVINO are optional: a runtime that is not installed, or that cannot export or run a model, is reported
unavailable with the reason."""

from __future__ import annotations

import argparse
import contextlib
import importlib
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np

from .bench_common import case_stats, machine_info, progress

RUNTIMES = ("eager", "compile", "onnxruntime", "openvino")
# case -> shipped weights stem
MODELS = {"pose_cnn": "pose_cnn", "segcnn": "segnet_pose_rnn", "segcnn_wo_pose": "segnet"}
# What "agrees with eager" means: float32 outputs reassociated by another runtime's kernels differ in the last
# bits; a different graph (a wrong export, a lowered precision) shows as far more than these.
TOLERANCE = {"max_abs": 1e-3,                  # any float output (pose CNN's 7 numbers, segment CNN's scores)
             "label_mismatch_share": 1e-3,     # segment CNN: share of pixels whose class (argmax) differs
             "translation_m": 1e-3,            # pose CNN: the correction's translation
             "rotation_deg": 1e-3}             # pose CNN: the correction's rotation
FRAMES = 4                                     # distinct inputs, cycled through the repetitions
VERSIONED = ("torch", "onnxruntime", "openvino", "onnx", "onnxscript")


def add_parser(bsub) -> None:
    b = bsub.add_parser("runtimes", help="the CNNs on torch eager, torch.compile, ONNX Runtime and OpenVINO",
                        description="The pose CNN (as PoseCorrector runs it) and the segment CNN with its label "
                                    "prior (segcnn, segnet_pose_rnn) and without (segcnn_wo_pose, segnet), as "
                                    "Segmenter runs them (batch norms folded, channels-last, the node's labels() "
                                    "path), each on torch eager, torch.compile, ONNX Runtime and OpenVINO "
                                    "(exported to a temporary directory), all with the same thread count. Only "
                                    "the network is timed, on inputs preprocessed as the wrappers do it, the "
                                    "runtimes interleaved repetition by repetition (their order rotated); median "
                                    "and p95, the ratio to eager, and each runtime's outputs against eager's "
                                    "(max abs difference, label or pose difference) within the stated tolerance. "
                                    "A runtime that is not installed or cannot run a model is reported "
                                    "unavailable with the reason.")
    b.add_argument("--weights", type=Path, default=None, help="weights folder (default: the shipped ones)")
    b.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"),
                   help="inputs: the first test round's images and label maps (default %(default)s); "
                        "synthetic street scenes where it is not there")
    b.add_argument("--threads", type=int, default=1,
                   help="threads of every runtime (default %(default)s, the nodes')")
    b.add_argument("--repeats", type=int, default=30)
    b.add_argument("--warmup", type=int, default=3)
    b.add_argument("--models", nargs="+", choices=list(MODELS), default=list(MODELS))
    b.add_argument("--runtimes", nargs="+", choices=RUNTIMES, default=list(RUNTIMES))
    b.add_argument("--json", action="store_true")
    b.set_defaults(func=cmd_bench_runtimes)


def _reason(e: BaseException) -> str:
    """An exception as one short line (export errors can carry a whole graph)."""
    text = str(e).strip().splitlines()
    return f"{type(e).__name__}: {text[0][:300] if text else ''}"


def _version(pkg: str) -> str | None:
    try:
        return version(pkg)
    except Exception:
        return None


# --- the networks as the wrappers run them ---------------------------------------------------------------------

def _seg_labels_module(net):
    """SegCNN.labels() (the segmenter node's call) as a module that also returns the scores it takes the argmax
    of: (scores (B, h, w, classes) at 1/2 of the input, class ids (B, H, W)). The same steps without labels()'
    in-place write (void's scores set to -inf: the argmax is taken over the other classes instead), so that
    every runtime gets one graph; the bench checks its class ids equal labels()' on eager."""
    import torch

    class SegLabels(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.net = net

        def forward(self, image: torch.Tensor, prior: torch.Tensor | None = None):
            cells, _ = self.net._cells(image, prior)
            best, arg = cells[..., 1:].max(-1)              # void (0) is never predicted
            arg = arg + 1
            size = image.shape[-2:]

            def up(a: torch.Tensor) -> torch.Tensor:
                return a.repeat_interleave(2, 1).repeat_interleave(2, 2)[:, : size[0], : size[1]]
            if self.net.prior_gain is None:
                return cells, up(arg)
            b, h, w, n = cells.shape
            ids = prior.long().clamp(0, n - 1)
            cell = (torch.arange(size[0]) // 2)[:, None] * w + (torch.arange(size[1]) // 2)[None, :]
            own = cells.reshape(b, h * w * n).gather(1, (cell[None] * n + ids).flatten(1)).view(ids.shape)
            boosted = own + self.net.residual_gain()[ids]
            return cells, torch.where((ids > 0) & (boosted >= up(best)), ids, up(arg))

    return SegLabels().eval()


def _synthetic_frames(size: tuple[int, int], count: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """Street-like (image, label map) pairs at size (width, height): sky, buildings and plants, poles, road and
    sidewalks, each class in its colour with noise and blur, so that the networks see scenes, not noise."""
    import cv2

    from ..core.labels import CLASSES

    colors = np.array([c.color for c in CLASSES], dtype=np.float32)
    w, h = size
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(count):
        lb = np.full((h, w), 1, np.uint8)                               # sky
        horizon, road = int(h * rng.uniform(0.35, 0.5)), int(h * rng.uniform(0.6, 0.7))
        x = 0
        while x < w:                                                    # facades: building, wall, plants
            x1 = min(w, x + int(rng.integers(w // 10, w // 3)))
            lb[int(horizon * rng.uniform(0.2, 0.9)):road, x:x1] = rng.choice([15, 15, 19, 17, 14])
            x = x1
        rows = np.arange(road, h)[:, None]
        cols = np.arange(w)[None, :]
        spread = (rows - road + 1) / (h - road) * w * 0.6                # the road widens towards the camera
        lb[road:] = np.where(np.abs(cols - w / 2) < spread, 2, 3)
        lb[road:][np.abs(np.abs(cols - w / 2) - spread) < 2] = 5         # curbs
        for px in rng.integers(0, w, 3):                                 # poles and a sign
            lb[int(horizon * 0.5):road, px:px + 2] = 9
            lb[int(horizon * 0.5):int(horizon * 0.5) + 6, px - 3:px + 5] = 12
        image = colors[lb] + rng.normal(0, 12, (h, w, 3)).astype(np.float32)
        image = cv2.GaussianBlur(image, (5, 5), 1.0)
        out.append((np.clip(image, 0, 255).astype(np.uint8), lb))
    return out


def _frames(dataset: Path, size: tuple[int, int]) -> tuple[list[tuple[np.ndarray, np.ndarray]], dict]:
    """FRAMES (image, label map) pairs: the dataset's first test round's labelled frames (images and their
    ground-truth labels standing in for the rendered label maps) or synthetic ones."""
    from ..core.datasets.format import Dataset, DatasetError

    try:
        ds = Dataset.load(dataset)
        r = ds.split("test")[0]
        labelled = ds.labelled(r)
        if not labelled:
            raise DatasetError(f"{dataset}: round {r} has no label images")
    except (DatasetError, IndexError, OSError) as e:
        return (_synthetic_frames(size, FRAMES),
                {"source": "synthetic street scenes", "size": list(size), "frames": FRAMES, "why": _reason(e)})
    ks = [labelled[int(i)] for i in np.linspace(0, len(labelled) - 1, FRAMES)]
    frames = ds.rounds[r].frames
    return ([(ds.image(r, frames[k]), ds.labels(r, frames[k])) for k in ks],
            {"source": f"{dataset} round {r} frames {[frames[k] for k in ks]} (ground-truth labels as label maps)",
             "frames": FRAMES})


def _load(case: str, path: Path, threads: int, frames):
    """(network module, its inputs per frame as the wrapper builds them, names of the inputs and outputs)."""
    import cv2
    import torch

    from ..core.localization.inference import PoseCorrector, Segmenter

    if case == "pose_cnn":
        pc = PoseCorrector(path, threads, "cpu")
        inputs = [pc.preprocess([im], [lb]) for im, lb in frames]
        return pc.model, inputs, ("image", "labels"), ("correction",), pc.input_size
    seg = Segmenter(path, threads, "cpu")
    size = seg.input_size
    inputs = []
    for im, lb in frames:                                    # Segmenter.segment's preprocessing
        x = (im if im.shape[1::-1] == size else cv2.resize(im, size, interpolation=cv2.INTER_AREA))
        x = torch.from_numpy(x[None].astype(np.float32) / 255.0).permute(0, 3, 1, 2)
        p = lb if lb.shape[1::-1] == size else cv2.resize(lb, size, interpolation=cv2.INTER_NEAREST)
        inputs.append((x, torch.from_numpy(p[None].astype(np.int64))) if seg.uses_prior else (x,))
    module = _seg_labels_module(seg.model)
    with torch.inference_mode():                            # the one graph every runtime gets is the node's
        for xs in inputs:
            if not torch.equal(module(*xs)[1], seg.model.labels(*xs)):
                raise RuntimeError(f"{case}: the bench's labels() module disagrees with SegCNN.labels()")
    names = ("image", "prior") if seg.uses_prior else ("image",)
    return module, inputs, names, ("scores", "labels"), size


# --- the runtimes: each a callable from the torch inputs to numpy outputs --------------------------------------

def _as_tuple(out) -> tuple:
    return out if isinstance(out, tuple) else (out,)


def _torch_runner(module):
    import torch

    def run(xs):
        with torch.inference_mode():
            return [o.numpy() for o in _as_tuple(module(*xs))]
    return run


def _export_onnx(module, example, names, out_names, path: Path) -> dict:
    """module to an ONNX file: the dynamo exporter (torch's default), else the TorchScript one; what was used."""
    import torch

    errors = []
    for dynamo in (True, False):
        try:
            with contextlib.redirect_stdout(sys.stderr):
                torch.onnx.export(module, example, str(path), dynamo=dynamo, input_names=list(names),
                                  output_names=list(out_names), verbose=False)
            return {"exporter": "dynamo" if dynamo else "torchscript", "failed": errors}
        except Exception as e:
            errors.append(f"{'dynamo' if dynamo else 'torchscript'}: {_reason(e)}")
    raise RuntimeError("; ".join(errors))


def _feeds(xs) -> list[np.ndarray]:
    return [np.ascontiguousarray(x.numpy()) for x in xs]     # the images are channels-last views: NCHW copies


def _ort_runner(onnx_path: Path, names, threads: int):
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads, so.inter_op_num_threads = threads, 1
    so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    so.add_session_config_entry("session.intra_op.allow_spinning", "0")   # no spinning into the next runtime
    session = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])

    def run(xs):
        return session.run(None, dict(zip(names, _feeds(xs), strict=True)))
    return run


OPENVINO_CONFIG = {"PERFORMANCE_HINT": "LATENCY", "INFERENCE_PRECISION_HINT": "f32"}


def _openvino_runner(onnx_path: Path, threads: int):
    """From the ONNX file, the graph ONNX Runtime runs (ov.convert_model straight from the torch module gave the
    segment CNN with its prior wrong outputs, OpenVINO 2026.5.1)."""
    import openvino as ov

    core = ov.Core()
    compiled = core.compile_model(core.read_model(str(onnx_path)), "CPU",
                                  {**OPENVINO_CONFIG, "INFERENCE_NUM_THREADS": threads})
    request = compiled.create_infer_request()
    outputs = compiled.outputs

    def run(xs):
        result = request.infer(_feeds(xs))
        return [np.array(result[o]) for o in outputs]     # copies: the request reuses its output buffers
    return run


def _cxx() -> str | None:
    """The C++ compiler torch.compile's CPU backend calls, and its version."""
    try:
        from torch._inductor import config

        cxx = config.cpp.cxx[0] if isinstance(config.cpp.cxx, tuple) else config.cpp.cxx
    except Exception:
        cxx = "g++"
    path = shutil.which(cxx or "g++")
    if path is None:
        return None
    try:
        return subprocess.run([path, "--version"], capture_output=True, text=True, timeout=10).stdout.splitlines()[0]
    except (OSError, subprocess.SubprocessError, IndexError):
        return path


def _runners(case: str, module, inputs, names, out_names, wanted, threads: int, tmp: Path):
    """{runtime: (callable, setup dict)} for those that could be built; {runtime: reason} for the others. The
    first call (torch.compile's compilation) happens in the agreement check, not here."""
    import torch

    runners, unavailable = {}, {}
    for rt in ("eager", "compile"):
        if rt in wanted:
            try:
                runners[rt] = (_torch_runner(module if rt == "eager" else torch.compile(module)), {})
            except Exception as e:
                unavailable[rt] = _reason(e)
    for rt in ("onnxruntime", "openvino"):
        if rt in wanted:
            try:
                importlib.import_module(rt)
            except Exception as e:             # ImportError, or a broken install
                unavailable[rt] = _reason(e)
    onnx_path, export = None, None
    if {"onnxruntime", "openvino"} & set(wanted) - set(unavailable):
        t = time.perf_counter()
        try:
            progress(f"  {case}: ONNX export ...")
            export = _export_onnx(module, inputs[0], names, out_names, tmp / f"{case}.onnx")
            onnx_path = tmp / f"{case}.onnx"
            export.update(export_s=round(time.perf_counter() - t, 3),          # with its external data
                          bytes=sum(f.stat().st_size for f in tmp.glob(f"{case}.onnx*")))
        except Exception as e:                 # RuntimeError: each exporter's reason
            export = {"error": str(e) if isinstance(e, RuntimeError) else _reason(e)}
    for rt in ("onnxruntime", "openvino"):
        if rt not in wanted or rt in unavailable:
            continue
        t = time.perf_counter()
        try:
            if onnx_path is None:
                raise RuntimeError(f"ONNX export failed: {export['error']}")
            if rt == "onnxruntime":
                run = _ort_runner(onnx_path, names, threads)
            else:
                run = _openvino_runner(onnx_path, threads)
            runners[rt] = (run, {"setup_s": round(time.perf_counter() - t, 3)})
        except Exception as e:
            unavailable[rt] = _reason(e)
    return runners, unavailable, export


# --- agreement with eager --------------------------------------------------------------------------------------

def _rotation_deg(a: np.ndarray, b: np.ndarray) -> float:
    """The angle between the corrections' rotations (quaternion offsets from the identity, rigid.py)."""
    from ..core.models.rigid import IDENTITY_QUATERNION

    qa, qb = (np.asarray(q, np.float64)[:4] + IDENTITY_QUATERNION for q in (a, b))
    qa, qb = qa / np.linalg.norm(qa), qb / np.linalg.norm(qb)
    qb = qb if qa @ qb >= 0 else -qb
    return float(np.degrees(4 * np.arcsin(min(1.0, np.linalg.norm(qa - qb) / 2))))   # |qa - qb| = 2 sin(angle/4)


def _agreement(case: str, ref: list[list[np.ndarray]], out: list[list[np.ndarray]]) -> dict:
    """Per runtime against eager, the worst over the frames."""
    shapes = [(r.shape, o.shape) for rs, os_ in zip(ref, out, strict=True) for r, o in zip(rs, os_, strict=True)]
    if len(out[0]) != len(ref[0]) or any(a != b for a, b in shapes):
        return {"agrees": False, "shapes": [[list(a), list(b)] for a, b in shapes[: len(ref[0])]]}
    floats = [np.abs(o.astype(np.float64) - r).max() for rs, os_ in zip(ref, out, strict=True)
              for r, o in zip(rs, os_, strict=True) if np.issubdtype(r.dtype, np.floating)]
    row = {"max_abs": float(max(floats))}
    if case == "pose_cnn":
        row["translation_m"] = float(max(np.linalg.norm(o[0][0, 4:].astype(np.float64) - r[0][0, 4:])
                                         for r, o in zip(ref, out, strict=True)))
        row["rotation_deg"] = float(max(_rotation_deg(r[0][0], o[0][0]) for r, o in zip(ref, out, strict=True)))
    else:
        row["label_mismatch_share"] = float(max(np.mean(o[1] != r[1]) for r, o in zip(ref, out, strict=True)))
    row["agrees"] = bool(all(np.isfinite(v) and v <= TOLERANCE[k] for k, v in row.items()))
    return row


def _prepared(case: str, path: Path, args: argparse.Namespace, frames, tmp: Path, unavailable: list) -> tuple:
    """((runners, inputs, agreement with eager), the model's JSON) of one model on every runtime that runs it;
    the others appended to unavailable with the reason."""
    module, inputs, names, out_names, size = _load(case, path, args.threads, frames)
    progress(f"bench runtimes: {case} ({path.name}, input {size[0]}x{size[1]}), {', '.join(args.runtimes)} ...")
    runners, failed, export = _runners(case, module, inputs, names, out_names, args.runtimes, args.threads, tmp)
    ref = [runners["eager"][0](xs) for xs in inputs] if "eager" in runners else None
    agreement = {}
    for rt, (run, setup) in list(runners.items()):
        t = time.perf_counter()
        try:                                           # the first calls: torch.compile compiles here
            out = [run(xs) for xs in inputs]
        except Exception as e:
            failed[rt] = _reason(e)
            del runners[rt]
            continue
        setup["first_calls_s"] = round(time.perf_counter() - t, 3)
        if ref is not None:
            agreement[rt] = _agreement(case, ref, out)
    for rt, reason in failed.items():
        unavailable.append({"model": case, "runtime": rt, "reason": reason})
        progress(f"  {case} on {rt}: unavailable: {reason}")
    info = {"weights": str(path), "input_size": list(size),
            "inputs": {n: [list(x.shape), str(x.dtype).removeprefix("torch.")] for n, x in zip(names, inputs[0],
                                                                                               strict=True)},
            "outputs": list(out_names), "onnx": export}
    return (runners, inputs, agreement), info


def _timed(models: dict, warmup: int, repeats: int, threads: int) -> dict:
    """Seconds a call, per (model, runtime): the runtimes interleaved call by call, their order rotated."""
    total = warmup + repeats
    progress(f"bench runtimes: {total} repetitions ({warmup} warm-up), {threads} thread(s) ...")
    times = {(case, rt): [] for case, (runners, _, _) in models.items() for rt in runners}
    for i in range(total):
        for case, (runners, inputs, _) in models.items():
            xs = inputs[i % len(inputs)]
            order = list(runners)
            for rt in order[i % len(order):] + order[: i % len(order)]:
                t = time.perf_counter()
                runners[rt][0](xs)
                if i >= warmup:
                    times[case, rt].append(time.perf_counter() - t)
    return times


def _rows(models: dict, times: dict) -> list[dict]:
    rows = []
    for case, (runners, _, agreement) in models.items():
        eager = case_stats("eager", times[case, "eager"])["median_ms"] if "eager" in runners else None
        for rt, (_, setup) in runners.items():
            row = {**case_stats(f"{case}/{rt}", times[case, rt]), "model": case, "runtime": rt}
            row["ratio_to_eager"] = round(row["median_ms"] / eager, 3) if eager else None
            row["agreement"] = agreement.get(rt)
            row["setup"] = setup
            rows.append(row)
    return rows


def cmd_bench_runtimes(args: argparse.Namespace) -> int:
    import torch

    from ..core.weights import SHIPPED_WEIGHTS, WeightsError

    if args.threads < 1 or args.repeats < 1 or args.warmup < 0:
        print("error: --threads and --repeats must be at least 1, --warmup at least 0", file=sys.stderr)
        return 2
    weights = args.weights or SHIPPED_WEIGHTS
    torch.set_num_threads(args.threads)
    load = [os.getloadavg()[0]]                 # other work on the machine shows here
    frames, input_info = _frames(args.dataset, (304, 256))
    models, unavailable, model_info = {}, [], {}
    with tempfile.TemporaryDirectory(prefix="dels3d-bench-runtimes-") as tmp:
        for case in args.models:
            path = weights / f"{MODELS[case]}.safetensors"
            try:
                models[case], model_info[case] = _prepared(case, path, args, frames, Path(tmp), unavailable)
            except (WeightsError, RuntimeError) as e:
                print(f"error: {e}", file=sys.stderr)
                return 2
        times = _timed(models, args.warmup, args.repeats, args.threads)
    load.append(os.getloadavg()[0])
    rows = _rows(models, times)
    versions = {pkg: _version(pkg) for pkg in VERSIONED}
    out = {"bench": "runtimes", "results": rows, "unavailable": unavailable,
           "all_agree": all(r["agreement"] is None or r["agreement"]["agrees"] for r in rows),
           "tolerance": TOLERANCE, "threads": args.threads, "repeats": args.repeats, "warmup": args.warmup,
           "inputs": input_info, "models": model_info,
           "settings": {"torch": f"torch.set_num_threads({args.threads}), torch.inference_mode",
                        "compile": "torch.compile(module) (inductor, default mode)",
                        "onnxruntime": f"CPUExecutionProvider, intra_op_num_threads {args.threads}, inter_op 1, "
                                       "sequential, ORT_ENABLE_ALL, no spinning",
                        "openvino": {**OPENVINO_CONFIG, "INFERENCE_NUM_THREADS": args.threads, "device": "CPU"},
                        "ratio_to_eager": "median / eager's median of the same model (< 1: faster)"},
           "load_average_1min": {"start": round(load[0], 2), "end": round(load[1], 2)}, "cxx": _cxx(),
           **machine_info()}
    out["versions"].update(versions)
    if not args.json:
        for row in rows:
            a = row["agreement"] or {}
            print(f"{row['case']:>27}: median {row['median_ms']:8.2f} ms   p95 {row['p95_ms']:8.2f} ms   "
                  f"x{row['ratio_to_eager'] or float('nan'):.2f}   max abs {a.get('max_abs', float('nan')):.2g}"
                  f"{'' if a.get('agrees', True) else '   DISAGREES'}")
        for u in unavailable:
            print(f"{u['model'] + '/' + u['runtime']:>27}: unavailable: {u['reason']}")
    print(json.dumps(out))
    return 0
