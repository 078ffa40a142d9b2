"""`dels3d bench stack`: the whole graph over DDS, fed SynthTown small's test drive from this process at rising
frame rates; the highest rate at which every frame gets its refined pose and its segmentation without a queue
building up, the latencies from the image's publication, each node's CPU time per frame and memory."""

from __future__ import annotations

import argparse
import contextlib
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import yaml

from ..launch.processes import ros_env, stop
from .bag_cmd import add_car_arguments, car_recording
from .bench_common import machine_info, progress
from .demo import add_drive_arguments

OUTPUTS = {"pose": "/dels3d/pose/refined", "seg": "/dels3d/segmentation"}


def add_parser(bsub) -> None:
    st = bsub.add_parser("stack", help="the whole graph over DDS: frame rate without drops, latencies, CPU, memory",
                         description="Bring up the stack file's graph (separate processes, then --single-process), "
                                     "play SynthTown small's test drive (608x512 images, camera_info, GPS/IMU poses) "
                                     "from this process at rising frame rates, and report the highest rate at which "
                                     "every frame's refined pose and segmentation arrived and no queue built up "
                                     "(median latency within 2x that of the first rate), the latencies from "
                                     "publishing the image to receiving each, and the CPU time per frame of each "
                                     "node (which node takes the cores).")
    add_drive_arguments(st, bags=False)
    add_car_arguments(st)
    st.add_argument("--image-size", metavar="WxH", help="publish the drive's rgb8 images resized to this (a "
                    "5 MP camera: 2592x1944) with camera_info to match (default: as exported, 608x512)")
    st.add_argument("--frames", type=int, default=100, help="frames per rate step")
    st.add_argument("--rates", type=float, nargs="+", default=[5.0, 8.0, 10.0, 12.0, 15.0, 20.0],
                    help="frames/s to try, rising")
    st.add_argument("--idle-seconds", type=float, default=60.0,
                    help="before the first step, how long each node's CPU is measured with no input (default "
                         "%(default)s; 0: not measured)")
    st.add_argument("--every-rate", action="store_true",
                    help="play every rate, also past the first with drops: how the graph sheds when the camera is "
                         "faster than the machine (a 30 frames/s camera: --rates 30 --every-rate); each step gives "
                         "the outputs a second and the latency of those that came")
    st.add_argument("--no-single-process", action="store_true", help="skip the --single-process run")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=cmd_bench_stack)


def latencies(sent: dict[int, int], received: dict[int, int]) -> dict:
    """Frames without an output, and drive_report.latency_ms of the rest (times in ns)."""
    from ..core.evaluation.drive_report import latency_ms

    return {"drops": sum(s not in received for s in sent), **latency_ms(sent, received)}


class NodeMeter:
    """CPU seconds and peak RSS of the graph's processes (by node name), sampled between steps."""

    def __init__(self, pids: dict[str, int], peaks: dict[str, float] | None = None) -> None:
        import psutil

        self.procs = {name: psutil.Process(pid) for name, pid in pids.items()}
        self.peak_rss_mb = {name: (peaks or {}).get(name, 0.0) for name in pids}
        # PSS shares a page among the processes mapping it (torch's libraries in three nodes): the sum is what
        # the graph takes from the machine, where the RSS sum counts a shared page once per process
        self.peak_pss_mb = dict.fromkeys(pids, 0.0)

    def cpu_s(self) -> dict[str, float]:
        out = {}
        for name, p in self.procs.items():
            with contextlib.suppress(Exception):
                t = p.cpu_times()
                out[name] = t.user + t.system      # every thread of the process
        return out

    def rss_mb(self) -> dict[str, float]:
        out = {}
        for name, p in self.procs.items():
            with contextlib.suppress(Exception):
                out[name] = p.memory_info().rss / 2**20
        return out

    def sample_rss(self, pss: bool = False) -> dict[str, float]:
        """The RSS now (peaks kept); with pss, the PSS peaks too (a slower read of every mapping)."""
        now = self.rss_mb()
        for name, mb in now.items():
            self.peak_rss_mb[name] = max(self.peak_rss_mb[name], mb)
        if pss:
            for name, p in self.procs.items():
                with contextlib.suppress(Exception):
                    self.peak_pss_mb[name] = max(self.peak_pss_mb[name], p.memory_full_info().pss / 2**20)
        return now


def idle_cpu_pct(meter: NodeMeter, seconds: float) -> dict[str, float]:
    """Each node's CPU use (percent of a core) over `seconds` with no input."""
    cpu0, t0 = meter.cpu_s(), time.monotonic()
    time.sleep(seconds)
    cpu1, dt = meter.cpu_s(), time.monotonic() - t0
    return {n: round(100 * (cpu1[n] - cpu0[n]) / dt, 2) for n in cpu1 if n in cpu0}


def play_and_measure(frames: list[dict], rates: list[float], meter: NodeMeter, idle_s: float = 0.0,
                     every_rate: bool = False) -> dict:
    """Each node's idle CPU after the warm-up (when idle_s > 0); then whole frames published at each rate (up to
    the first with drops, or every_rate): the highest rate with every output back, with its latencies."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import Image

    from ..nodes.drive_player import DrivePlayer

    player = DrivePlayer(frames, {OUTPUTS["pose"]: PoseWithCovarianceStamped, OUTPUTS["seg"]: Image},
                         "bench_stack_player")
    received = {k: player.arrived[t] for k, t in OUTPUTS.items()}

    # every step plays the drive under stamps of its own (a stamp seen before is a duplicate to the nodes);
    # the gap between steps restarts the GRU, as a new drive would
    step_offset = 1000 * 10**9
    try:
        player.warm_up(frames[0])
        idle = idle_cpu_pct(meter, idle_s) if idle_s > 0 else None
        if idle is not None:
            progress(f"  idle CPU over {idle_s:g} s, percent of a core: {idle}")
        best, steps = None, []
        for j, rate in enumerate(rates):
            if j:
                time.sleep(2.0)           # let the last step drain
                player.clear()
            sent = {}
            cpu0, t0 = meter.cpu_s(), time.perf_counter()
            for k, f in enumerate(frames):
                wait = t0 + k / rate - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                stamp = f["stamp"] + j * step_offset
                sent[stamp] = time.perf_counter_ns()
                player.publish(f, stamp)
                if k % 10 == 0:
                    meter.sample_rss(pss=k % 30 == 0)
            time.sleep(3.0)
            cpu1 = meter.cpu_s()
            lat = {k: latencies(sent, received[k]) for k in OUTPUTS}
            played_s = len(frames) / rate
            step = {"rate": rate, "drops": max(v["drops"] for v in lat.values()),
                    **{f"{k}_per_s": round((len(sent) - v["drops"]) / played_s, 2) for k, v in lat.items()},
                    **{f"latency_{k}_{m}": v[m] for k, v in lat.items() for m in ("median_ms", "p95_ms")},
                    "cpu_ms_per_frame": {n: round((cpu1[n] - cpu0[n]) * 1e3 / len(frames), 1)
                                         for n in cpu1 if n in cpu0}}
            progress(f"  {rate:g} frames/s: {step}")
            steps.append(step)
            first = steps[0]
            queue = any(step[f"latency_{k}_median_ms"] is None or step[f"latency_{k}_median_ms"]
                        > 2 * first[f"latency_{k}_median_ms"] for k in OUTPUTS)
            if step["drops"] or queue:
                if every_rate:
                    continue
                break
            best = step
        return {"best": best, "steps": steps, "idle_cpu_pct": idle,
                "peak_rss_mb": {n: round(v, 1) for n, v in meter.peak_rss_mb.items()},
                "peak_pss_mb": {n: round(v, 1) for n, v in meter.peak_pss_mb.items()}}
    finally:
        player.close()


def _stack_file(config, folder: Path) -> Path:
    """The graph as a stack file, for `dels3d stack --single-process` in a child process."""
    doc = {"nodes": [{"name": s.name, **({"params": str(s.params_file)} if s.params_file else {}),
                      "parameters": s.parameters} for s in config.nodes]}
    path = folder / "stack.yaml"
    path.write_text(yaml.safe_dump(doc))
    return path


def resized(frames: list[dict], size: str) -> list[dict]:
    """The frames with their rgb8 images resized to WxH and camera_info scaled to match (a larger camera)."""
    import cv2
    from rclpy.serialization import deserialize_message, serialize_message
    from sensor_msgs.msg import CameraInfo, Image

    from ..nodes import conversions as conv

    try:
        w, h = (int(v) for v in size.lower().split("x"))
    except ValueError:
        raise SystemExit(f"error: --image-size {size!r}: expected WxH, e.g. 2592x1944") from None

    def one(topic: str, data: bytes) -> bytes:
        if topic == "/camera/image_raw":
            msg = deserialize_message(data, Image)
            image = cv2.resize(conv.msg_to_image(msg), (w, h), interpolation=cv2.INTER_LINEAR)
            return serialize_message(conv.image_to_msg(image, msg.encoding, msg.header))
        if topic == "/camera/camera_info":
            msg = deserialize_message(data, CameraInfo)
            return serialize_message(conv.camera_to_msg(conv.msg_to_camera(msg).scaled(w, h), msg.header))
        if topic == "/camera/image_raw/compressed":
            raise SystemExit("error: --image-size takes raw images (not --compressed)")
        return data
    return [{**f, "msgs": [(t, one(t, d)) for t, d in f["msgs"]]} for f in frames]


def cmd_bench_stack(args: argparse.Namespace) -> int:
    from ..launch.stack import ProcessStack
    from ..nodes.drive_player import load_frames
    from .demo import own_domain, prepare_drive, stack_for

    car = car_recording(args)
    _, _, bag = prepare_drive(args.dataset, car=car)
    own_domain()
    frames = load_frames(bag, args.frames)
    if args.image_size:
        frames = resized(frames, args.image_size)
    config = stack_for(args.params, args.dataset, car=car, weights=args.weights)
    with tempfile.TemporaryDirectory(prefix="dels3d-bench-") as tmp:
        progress("separate processes ...")
        stack = ProcessStack(config, Path(tmp), echo=False)
        try:
            multi = play_and_measure(frames, args.rates, NodeMeter({n: p.pid for n, p in stack.procs.items()}),
                                     args.idle_seconds, args.every_rate)
        finally:
            stack.stop()
        progress(f"  stopped in {stack.stop_s:.1f} s: {stack.ended}")
        single = {"best": None, "steps": []}
        if not args.no_single_process:
            progress("single process ...")
            proc = subprocess.Popen([sys.executable, "-m", "dels3d_ros.cli", "stack", "--single-process",
                                     "--params", str(_stack_file(config, Path(tmp)))],
                                    env=ros_env(), stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
            try:
                single = play_and_measure(frames, args.rates, NodeMeter({"stack": proc.pid}), 0.0, args.every_rate)
            finally:
                stop(proc)
    best = multi["best"] or {"rate": 0.0, "drops": None}
    out = {"bench": "stack", "fps": best["rate"], "drops": best["drops"],
           **{k: best.get(k) for k in ("latency_pose_median_ms", "latency_pose_p95_ms", "latency_seg_median_ms",
                                       "latency_seg_p95_ms")},
           "peak_rss_mb": round(sum(multi["peak_rss_mb"].values()), 1), "peak_rss_mb_per_node": multi["peak_rss_mb"],
           "peak_pss_mb": round(sum(multi["peak_pss_mb"].values()), 1), "peak_pss_mb_per_node": multi["peak_pss_mb"],
           "cpu_ms_per_frame": best.get("cpu_ms_per_frame"), "idle_cpu_pct": multi["idle_cpu_pct"],
           "shutdown_s": round(stack.stop_s, 2), "stopped_cleanly": stack.stopped_cleanly,
           "single_process_fps": (single["best"] or {"rate": 0.0})["rate"],
           "single_process_latency_pose_median_ms": (single["best"] or {}).get("latency_pose_median_ms"),
           "single_process_peak_rss_mb": round(sum(single.get("peak_rss_mb", {}).values()), 1),
           "single_process_peak_pss_mb": round(sum(single.get("peak_pss_mb", {}).values()), 1),
           "frames_per_step": len(frames), "steps": multi["steps"], "single_process_steps": single["steps"],
           **machine_info()}
    if not args.json:
        for s in multi["steps"]:
            print(f"{s['rate']:5g} frames/s: drops {s['drops']}, pose {s['latency_pose_median_ms']} ms, "
                  f"segmentation {s['latency_seg_median_ms']} ms, CPU ms/frame {s['cpu_ms_per_frame']}")
    print(json.dumps(out))
    return 0
