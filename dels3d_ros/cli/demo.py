"""`dels3d demo`: SynthTown small's test drive replayed through the whole graph (map_server, renderer,
pose_cnn, pose_gru, segmenter), its outputs recorded, and the figures read back from the recording into
the terminal and an HTML report."""

from __future__ import annotations

import argparse
import json
import os
import random
import shutil
import sys
import tempfile
import time
from pathlib import Path

from ..launch.processes import start_node, stop_all
from .bag_cmd import add_car_arguments, car_recording
from .synth_cmd import ensure_dataset

MAP_PATH_NODES = ("map_server", "pose_cnn")      # the nodes that read the map from disk
CAMERA_NODES = ("renderer", "pose_cnn", "segmenter")    # camera_reliability: the drive comes from a reliable publisher
IMAGE_NODES = ("pose_cnn", "segmenter")
# who in the graph reads each topic the demo plays (the node table in the README): the replay waits for them all
DRIVE_READERS = {"/camera/image_raw": IMAGE_NODES, "/camera/image_raw/compressed": IMAGE_NODES,
                 "/camera/camera_info": ("renderer",), "/gnss_imu/pose": ("renderer", "pose_gru", "recorder"),
                 "/ground_truth/pose": ("recorder",), "/tf_static": ("renderer", "pose_gru"),
                 "/vehicle/twist": ("renderer", "pose_gru")}      # the car's odometry: the GRU takes it


def add_parser(sub) -> None:
    p = sub.add_parser("demo", help="replay a SynthTown drive through the whole graph, record it, report",
                       description="Generate (first run, about 2 minutes) or reuse SynthTown small, export its test "
                                   "round as a drive bag, bring up the whole graph of the stack file, replay the "
                                   "drive, record the poses, label maps and segmentations, and print from the "
                                   "recording the pose errors, the label maps' pixel accuracy, the segmentation "
                                   "mIoU, the frame rate and the latencies; writes OUT/report.html. Exits by itself.")
    add_drive_arguments(p)
    add_car_arguments(p)
    p.add_argument("--rate", type=float, default=1.0,
                   help="replay speed factor (default %(default)s: real time; 0: as fast as the lockstep lets it, "
                        "the GNSS between two frames at once)")
    p.add_argument("--realtime", action="store_true",
                   help="play at the bag's pace, as a car would, whatever the graph keeps up with; default: lockstep, "
                        "each frame sent once the graph has answered the one before (its refined pose and "
                        "segmentation, or 10 s, counted), so a busy machine gives a calm one's figures")
    p.add_argument("--out", type=Path, default=Path("data/demo"),
                   help="folder for the recording and the report, replaced (default %(default)s)")
    p.add_argument("--settle", type=float, default=10.0,
                   help="after the replay, the graph's outputs are awaited until every frame's are recorded or none "
                        "came for this many seconds (default %(default)s)")
    p.add_argument("--json", action="store_true", help="also print the figures as JSON on the last line")
    p.set_defaults(func=cmd_demo)


def add_drive_arguments(p, bags: bool = True) -> None:
    """--dataset, --params, --weights and --bags: the graph and the drive of every command that plays one into it."""
    p.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"),
                   help="SynthTown dataset folder (generated as preset small when missing; default %(default)s)")
    p.add_argument("--params", type=Path, default=None,
                   help="stack file (default: the package's params/stack.yaml, wherever this runs from)")
    p.add_argument("--weights", type=Path, default=None,
                   help="a weights folder every network loads from (`train chain --out`; default: the stack file's)")
    if bags:
        p.add_argument("--bags", type=Path, default=Path("data/bags"),
                       help="where the drive bag is exported once and reused (default %(default)s)")


def prepare_drive(dataset: Path, bags: Path = Path("data/bags"), round_name: str | None = None, car=None):
    """The dataset (SynthTown small generated when missing), a round (default: its first test round) and that
    round's drive bag (exported once into `bags`, as the CarRecording `car` records it if given)."""
    from ..core.bags import BagSource
    from ..core.datasets.bag_export import CarRecording, export_round
    from ..core.datasets.format import Dataset

    ds = Dataset.load(ensure_dataset("small", out=dataset))
    test_round = round_name or ds.split("test")[0]
    if test_round not in ds.rounds:
        raise SystemExit(f"error: {dataset} has no round {test_round!r} (it has {', '.join(ds.rounds)})")
    car = car or CarRecording()
    bag = Path(bags) / "-".join([Path(dataset).name, test_round, *([car.name] if car.name else [])])
    if not (bag / "metadata.yaml").is_file() or set(BagSource(bag).topics) != set(car.topics):   # or older
        print(f"exporting {test_round} to {bag} ...", flush=True)
        shutil.rmtree(bag, ignore_errors=True)
        bag.parent.mkdir(parents=True, exist_ok=True)
        export_round(ds, test_round, bag, seed=0, show_progress=False, car=car)
    return ds, test_round, bag


def own_domain() -> None:
    """A graph of its own: another running stack on this machine must not answer our requests."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(random.randint(1, 100)))
    print(f"ROS_DOMAIN_ID={os.environ['ROS_DOMAIN_ID']} (export it to watch the topics: dels3d topic list)", flush=True)


def stack_for(params: Path, dataset: Path, recording: Path | None = None, car=None, weights: Path | None = None):
    """The stack file's graph reading `dataset`'s map, taking the images reliably (a replay or a drive player
    publishes them, reliable; JPEG ones when the CarRecording `car` has them; the mounting comes on the drive's
    /tf_static), its networks from the `weights` folder if given (SystemExit naming what it lacks), plus a
    recorder of the demo's topics when asked."""
    from ..core.evaluation.drive_report import RECORDED_TOPICS
    from ..launch.stack import NodeSpec, StackConfig, with_weights

    config = StackConfig.load(params)
    if weights is not None:
        try:
            config = with_weights(config, weights)
        except ValueError as e:
            raise SystemExit(f"error: {e}") from None
    for spec in config.nodes:
        if spec.name in MAP_PATH_NODES:
            spec.parameters["map_path"] = str(Path(dataset) / "map")
        if spec.name in CAMERA_NODES:      # a best-effort reader lost the first frame under load
            spec.parameters.setdefault("camera_reliability", "reliable")
        if spec.name in IMAGE_NODES and car is not None and car.compressed:
            spec.parameters["image_transport"] = "compressed"
    if recording is not None:
        config.nodes.append(NodeSpec("recorder", None, {"output": str(recording), "topics": RECORDED_TOPICS}))
    return config


# what answers a frame in lockstep (bag_replay's lockstep_answers): the refined pose and the segmentation
LOCKSTEP_ANSWERS = ("/dels3d/pose/refined", "/dels3d/segmentation")


def replay_through_stack(config, bag: Path, frames: int, rate: float, settle_s: float, echo: bool = True,
                         lockstep: bool = False) -> bool:
    """Bring up the graph, wait until the recorder (if any) holds the graph's topics, replay the drive once the
    renderer has the tiles around its first pose (with lockstep, each frame once the graph answered the one
    before), wait until the recorder has each of the frames' outputs (or none came for settle_s), stop. True if
    it played."""
    from ..core.bags import BagSource
    from ..core.evaluation.drive_report import RECORDED_TOPICS
    from ..launch.stack import ProcessStack
    from ..nodes.recorder import wait_for_recorded

    with tempfile.TemporaryDirectory(prefix="dels3d-stack-") as tmp:
        stack = ProcessStack(config, Path(tmp), echo=echo)
        replay = None
        try:
            if "recorder" in stack.procs:
                # the graph's own topics exist once every node is up (weights loaded); the drive's topics
                # appear with the replay, which waits for its subscribers
                for topic in (t for t in RECORDED_TOPICS if t.startswith("/dels3d/")):
                    if not stack.wait_for_line("recorder", f"recording {topic}", 120.0):
                        print(f"error: the graph never published {topic} (see the node logs above)", file=sys.stderr)
                        return False
            names = list(stack.procs)
            # the graph's own readers by name: a count would be met by a viewer or recorder beside the graph
            readers = [f"{t}:={','.join(n for n in nodes if n in names)}" for t, nodes in DRIVE_READERS.items()]
            topics = [t for t in DRIVE_READERS if t in BagSource(bag).topics]
            steps = {}
            if lockstep:
                camera = next(t for t in topics if t.startswith("/camera/image_raw"))
                steps = {"lockstep_topic": camera, "lockstep_answers": json.dumps(list(LOCKSTEP_ANSWERS))}
            replay = start_node("bag_replay", {
                "bag_path": str(bag), "rate": rate, "wait_for_subscribers": 1,
                "topic_readers": json.dumps(readers),
                "wait_for_ready": "/dels3d/render/ready", "initial_pose_from": "/gnss_imu/pose",
                "topics": json.dumps(topics), **steps})
            if replay.wait() != 0:
                print("error: the replay failed (see its log above)", file=sys.stderr)
                return False
            if "recorder" in stack.procs:
                t_played = time.monotonic()
                counts, statuses = wait_for_recorded(frames, RECORDED_TOPICS, settle_s)
                short = {t: n for t, n in counts.items() if n < frames}
                if not short:
                    print(f"every frame's outputs recorded {time.monotonic() - t_played:.1f} s after the replay "
                          "ended", flush=True)
                else:
                    print(f"warning: {frames} frames played, but after {settle_s:g} s without a new output the "
                          f"recording holds only {short}; the nodes' last /diagnostics:", file=sys.stderr)
                    for name, values in sorted(statuses.items()):
                        print(f"  {name}: {values}", file=sys.stderr)
            else:
                time.sleep(settle_s)
            return True
        finally:
            if replay is not None and replay.poll() is None:
                stop_all({"bag_replay": replay})
            stack.stop()


def image_only_segmentation(image_of, stamps: list[int], weights: Path | None = None) -> dict:
    """The image-only segment CNN (the segmenter's fallback; from `weights`, else the shipped one) on each frame:
    class ids by stamp."""
    from ..core.localization.inference import Segmenter
    from ..core.weights import SHIPPED_WEIGHTS

    model = Segmenter(Path(weights or SHIPPED_WEIGHTS) / "segnet.safetensors")
    return {s: model.segment([image_of(s)])[0] for s in stamps}


def cmd_demo(args: argparse.Namespace) -> int:
    from ..core.evaluation.drive_report import DriveRecording, drive_figures, segmentation_figures
    from ..core.evaluation.report_html import write_report
    from ..core.map.semantic_map import SemanticMap
    from ..nodes.recorder import interface_msg_dirs

    car = car_recording(args)
    ds, test_round, bag = prepare_drive(args.dataset, args.bags, car=car)
    own_domain()
    recording = args.out / "recording"
    shutil.rmtree(recording, ignore_errors=True)
    args.out.mkdir(parents=True, exist_ok=True)
    t0 = time.monotonic()
    r = ds.rounds[test_round]
    lockstep = not args.realtime
    mode = ("in lockstep: each frame once the graph answered the one before (--realtime: at the bag's pace)"
            if lockstep else "at the bag's pace (--realtime)")
    print(f"demo: replaying {mode}", flush=True)
    config = stack_for(args.params, args.dataset, recording, car, args.weights)
    if not replay_through_stack(config, bag, len(r.frames), args.rate, args.settle, lockstep=lockstep):
        return 1
    frame_of = dict(zip(r.stamps_ns, r.frames, strict=True))
    rec = DriveRecording.read(recording, interface_msg_dirs())
    rec.mounting = car.mounting
    truth_of = lambda s: ds.labels(test_round, frame_of[s])
    figures = {"replay": "lockstep" if lockstep else "real time", **drive_figures(rec, list(r.stamps_ns), truth_of)}
    # the segmenter's image-only model on the same frames: what the prior adds, class by class
    alone = image_only_segmentation(lambda s: ds.image(test_round, frame_of[s]), list(r.stamps_ns), args.weights)
    without = segmentation_figures(alone, list(r.stamps_ns), truth_of)
    figures.update(segmentation_miou_without_prior=without["miou"],
                   segmentation_per_class_iou_without_prior=without["per_class"])
    _print_figures(figures, time.monotonic() - t0)
    if figures["frames_with_refined"] == 0:
        print("error: no refined pose was recorded", file=sys.stderr)
        return 1
    smap = SemanticMap.load(args.dataset / "map")
    title = f"dels3d demo: {args.dataset.name}, {test_round}"
    report = write_report(args.out, figures, rec, list(r.stamps_ns), smap.points(),
                          lambda s: ds.image(test_round, frame_of[s]), title)
    print(f"  recording: {recording}\n  report: {report}")
    if args.json:
        print(json.dumps({"demo": str(args.dataset), "round": test_round, **figures}))
    return 0


def _print_figures(f: dict, wall_s: float) -> None:
    print(f"demo: {f['frames']} frames replayed ({f['replay']}) through the graph in {wall_s:.0f} s; "
          f"{f['frames_with_refined']} got "
          f"a refined pose, {f['frames_with_segmentation']} a segmentation")
    if "refined_translation_m" in f:
        print("  median pose error  translation  rotation   (frames holding all three poses)")
        for key, name in (("noisy", "GPS/IMU"), ("cnn", "pose CNN"), ("refined", "refined")):
            print(f"    {name:15s} {f[key + '_translation_m']:8.3f} m {f[key + '_rotation_deg']:8.3f} deg")
        print(f"  NEES of the refined pose: translation {f['refined_nees_translation']}, rotation "
              f"{f['refined_nees_rotation']} (3 is ideal)")
    for key, name in (("coarse", "GPS/IMU"), ("refined", "refined")):
        acc = f[f"render_{key}_pixel_accuracy"]
        print(f"  label map at the {name} pose: pixel accuracy " + (f"{acc:.1%}" if acc is not None else "-"))
    print(f"  segmentation mIoU: {f['segmentation_miou']}")
    print(f"  {f['fps']} refined poses/s; latency from the GPS/IMU pose's arrival to the refined pose: median "
          f"{f['latency_pose_median_ms']} ms, p95 {f['latency_pose_p95_ms']} ms; to the segmentation: median "
          f"{f['latency_segmentation_median_ms']} ms, p95 {f['latency_segmentation_p95_ms']} ms")
