"""`dels3d bench ...`: benchmarks; each prints one JSON object as the last line of stdout."""

from __future__ import annotations

import argparse
import contextlib
import json
import os
import platform
import resource
import struct
import sys
import tempfile
import time
from importlib.metadata import version
from pathlib import Path

import numpy as np

from ..core.stamps import stamp_ns


def add_parser(sub) -> None:
    p = sub.add_parser("bench", help="benchmarks (JSON on the last line of stdout)")
    bsub = p.add_subparsers(dest="bench", required=True, metavar="BENCH")
    m = bsub.add_parser("map", help="map tiling, road grid, tile queries and memory",
                        description="Generate a street-grid map of --points points, then time tiling, the road "
                                    "grid (mask + exact nearest-road-cell transform), tile queries, save and load.")
    m.add_argument("--points", type=int, default=10_000_000)
    m.add_argument("--extent", type=float, default=400.0, help="side of the square area, metres")
    m.add_argument("--tile-size", type=float, default=50.0)
    m.add_argument("--repeats", type=int, default=3, help="runs of each timed step; the median is reported")
    m.add_argument("--queries", type=int, default=1000, help="tile queries timed")
    m.add_argument("--radius", type=float, default=100.0, help="tile query radius, metres")
    m.add_argument("--json", action="store_true", help="print only progress to stderr and the JSON object")
    m.set_defaults(func=cmd_bench_map)

    r = bsub.add_parser("render", help="label / depth rendering along a SynthTown drive",
                        description="Render the map at the ground-truth poses of the dataset's first test round "
                                    "(the map folder must sit inside a dataset) and report per case the median and "
                                    "p95 over --frames frames after --warmup frames.")
    r.add_argument("--map", type=Path, default=Path("data/synthtown-small/map"))
    r.add_argument("--frames", type=int, default=60)
    r.add_argument("--warmup", type=int, default=5)
    r.add_argument("--reference-frames", type=int, default=10, help="frames for the (slow) numpy reference case")
    r.add_argument("--lod-pixels", type=float, default=8.0,
                   help="level of detail of the main cases, as the renderer node's default; the *_full cases draw "
                        "every point")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_bench_render)

    st = bsub.add_parser("stack", help="the graph over DDS: frame rate without drops, latency, memory",
                         description="Bring up params/stack.yaml (separate processes, then --single-process), play "
                                     "SynthTown small's test drive (608x512 images, camera_info, GPS/IMU poses) from "
                                     "this process at rising frame rates, and report the highest rate at which every "
                                     "frame's label map arrived and no queue built up (median latency within 2x that "
                                     "of the first rate), with the latency from publishing the image to receiving "
                                     "its label map. An image_relay node beside the graph takes every image into "
                                     "numpy and sends it back: the floor of moving camera images between processes.")
    st.add_argument("--params", type=Path, default=Path("params/stack.yaml"))
    st.add_argument("--dataset", type=Path, default=Path("data/synthtown-small"))
    st.add_argument("--frames", type=int, default=150, help="frames per rate step")
    st.add_argument("--rates", type=float, nargs="+", default=[10.0, 20.0, 30.0, 40.0, 60.0, 80.0, 120.0, 160.0],
                    help="frames/s to try, rising")
    st.add_argument("--json", action="store_true")
    st.set_defaults(func=cmd_bench_stack)

    sc = bsub.add_parser("render-scale", help="render time and memory as the map grows (out-of-view tiles are free)",
                         description="Street-grid maps of constant density and growing extent; the camera stays on "
                                     "the same street, so only the culled, out-of-view part grows.")
    sc.add_argument("--points", type=int, nargs="+", default=[1_000_000, 5_000_000, 10_000_000, 20_000_000])
    sc.add_argument("--frames", type=int, default=20)
    sc.add_argument("--lod-pixels", type=float, default=8.0, help="level of detail (0: every point)")
    sc.add_argument("--json", action="store_true")
    sc.set_defaults(func=cmd_bench_render_scale)

    from . import bench_pose, bench_seg
    bench_pose.add_parser(bsub)
    bench_seg.add_parser(bsub)


def machine_info() -> dict:
    versions = {}
    for pkg in ("numpy", "scipy", "plyfile", "ros-rclpy"):
        try:
            versions[pkg] = version(pkg)
        except Exception:
            versions[pkg] = None
    return {"machine": platform.machine(), "processor": _cpu_model(), "cpus": os.cpu_count(),
            "python": platform.python_version(), "versions": versions, "calibration": calibration()}


def calibration(repeats: int = 7) -> dict:
    """Fixed workloads timed in the same run, so that figures of runs on machines of different speed (the same
    machine kind varies 2-3x) compare: a single-thread pure-Python loop and a numpy float32 matmul."""
    def python_loop():
        acc = 0
        for i in range(1_000_000):
            acc = (acc + i * i) % 1_000_003
        return acc

    a = np.random.default_rng(0).standard_normal((512, 512)).astype(np.float32)
    python_s, _ = median_time(python_loop, repeats)
    matmul_s, _ = median_time(lambda: [a @ a for _ in range(10)], repeats)
    return {"python_loop_ms": round(python_s * 1e3, 2), "numpy_matmul_ms": round(matmul_s * 1e3, 2),
            "workloads": "python: 1M iterations of acc = (acc + i*i) % 1000003; numpy: 10 x (512x512 float32 @ "
                         "512x512), numpy's default threads; median of 7 each"}


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


def median_time(fn, repeats: int) -> tuple[float, object]:
    """Median wall time (s) of repeats calls and the last result."""
    times, out = [], None
    for _ in range(repeats):
        t = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times)), out


def peak_rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _progress(msg: str) -> None:
    print(msg, file=sys.stderr, flush=True)


def cmd_bench_map(args: argparse.Namespace) -> int:
    from ..core.road_prior import RoadGrid
    from ..core.semantic_map import SemanticMap, differential_tiles, split_into_tiles
    from ..core.synth.simple_world import SimpleWorld

    _progress(f"bench map: sampling {args.points} points over {args.extent:g} m ...")
    world = SimpleWorld(extent=args.extent, block=80.0, num_points=args.points)
    xyz, labels = world.sample(0)
    rss_input = peak_rss_mb()
    _progress("tiling ...")
    tiling_s, tiles = median_time(lambda: split_into_tiles(xyz, labels, args.tile_size), args.repeats)
    _progress("road grid ...")
    mask_s, grid = median_time(lambda: RoadGrid.build(xyz, labels), args.repeats)

    def transform():
        grid._nearest = None
        return grid.nearest_road_cell
    nearest_s, _ = median_time(transform, args.repeats)
    smap = SemanticMap(tiles, args.tile_size, road_grid=grid)

    _progress(f"{args.queries} tile queries ...")
    rng = np.random.default_rng(0)
    centres = rng.uniform(0, args.extent, (args.queries, 2))
    held: list[str] = []
    lat = []
    for c in centres:
        t = time.perf_counter()
        new, drop = differential_tiles(smap, c, args.radius, held)
        lat.append((time.perf_counter() - t) * 1e3)
        held = sorted((set(held) - set(drop)) | set(new))
    rect = []
    for c in centres[:200]:
        t = time.perf_counter()
        grid.move_onto_road(np.array([c[0], c[1], 1.5]))
        rect.append((time.perf_counter() - t) * 1e6)

    _progress("save + load ...")
    with tempfile.TemporaryDirectory() as tmp:
        save_s, _ = median_time(lambda: smap.save(Path(tmp) / "map"), 1)
        load_s, _ = median_time(lambda: SemanticMap.load(Path(tmp) / "map"), 1)

    h, w = grid.mask.shape
    result = {
        "bench": "map", "points": int(len(labels)), "tiles": len(tiles), "tile_size_m": args.tile_size,
        "tiling_s": round(tiling_s, 4),
        "road_grid_cells": int(h * w), "road_grid_mask_s": round(mask_s, 4),
        "road_grid_offsets_s": round(nearest_s, 4), "road_grid_build_s": round(mask_s + nearest_s, 4),
        "tile_query_median_ms": round(float(np.median(lat)), 4),
        "tile_query_p95_ms": round(float(np.percentile(lat, 95)), 4),
        "tile_query_radius_m": args.radius, "move_onto_road_median_us": round(float(np.median(rect)), 2),
        "save_s": round(save_s, 3), "load_s": round(load_s, 3),
        "peak_rss_mb": round(peak_rss_mb(), 1), "input_rss_mb": round(rss_input, 1),
        "repeats": args.repeats, **machine_info(),
    }
    if not args.json:
        for k, v in result.items():
            if k != "versions":
                print(f"{k:>28}: {v}")
    print(json.dumps(result))
    return 0


def _stats(case: str, times_s: list[float]) -> dict:
    ms = np.array(times_s) * 1e3
    return {"case": case, "median_ms": round(float(np.median(ms)), 3),
            "p95_ms": round(float(np.percentile(ms, 95)), 3), "frames": len(ms)}


def cmd_bench_render(args: argparse.Namespace) -> int:
    from ..core.datasets.format import Dataset, DatasetError
    from ..core.render import LabelRenderer, map_splat_table, render_reference
    from ..core.semantic_map import SemanticMap

    try:
        dataset = Dataset.load(args.map.parent)
    except DatasetError as e:
        print(f"error: bench render needs a map inside a dataset folder (for its drive): {e}", file=sys.stderr)
        return 2
    smap = SemanticMap.load(args.map)
    rnd = dataset.rounds[(dataset.split("test") or list(dataset.rounds))[0]]
    poses = [rnd.poses[k % len(rnd.poses)] for k in range(args.warmup + args.frames)]
    _progress(f"bench render: {smap.num_points} points in {len(smap.tiles)} tiles, {len(rnd.poses)} poses ...")
    t0 = time.perf_counter()
    renderer = LabelRenderer.for_map(smap)
    upload_s = time.perf_counter() - t0
    results, visible = [], []
    d = args.lod_pixels
    for case, (w, h), depth, lod in (("label_304x256", (304, 256), False, d),
                                     ("label_608x512", (608, 512), False, d),
                                     ("label_depth_608x512", (608, 512), True, d),
                                     ("label_304x256_full", (304, 256), False, None),
                                     ("label_608x512_full", (608, 512), False, None)):
        cam = dataset.camera.scaled(w, h)
        times = []
        for k, pose in enumerate(poses):
            t = time.perf_counter()
            renderer.render(pose, cam, with_depth=depth, lod_pixels=lod)
            if k >= args.warmup:
                times.append(time.perf_counter() - t)
        results.append(_stats(case, times))
    cam = dataset.camera
    for pose in poses[args.warmup:]:
        tiles = renderer.visible_tiles(cam, pose)
        visible.append(sum(renderer.tiles[t].cpu.count for t in tiles))
    renderer.release()
    xyz, labels = smap.points()
    splat = map_splat_table(smap)
    times = []
    for pose in poses[: args.reference_frames]:
        t = time.perf_counter()
        render_reference(xyz, labels, splat, cam, pose)
        times.append(time.perf_counter() - t)
    results.append(_stats("numpy_label_608x512", times))
    ratio = results[-1]["median_ms"] / results[2]["median_ms"]
    out = {"bench": "render", "results": results, "lod_pixels": args.lod_pixels,
           "splat_range": [round(v, 4) for v in smap.default_splat_range],
           "reference_over_gl_608x512_depth": round(ratio, 1),
           "map_points": smap.num_points, "tiles": len(smap.tiles),
           "visible_points_median": int(np.median(visible)), "upload_s": round(upload_s, 3),
           "peak_rss_mb": round(peak_rss_mb(), 1), **machine_info()}
    out["versions"]["moderngl"] = version("moderngl")
    if not args.json:
        for r in results:
            print(f"{r['case']:>22}: median {r['median_ms']:8.2f} ms   p95 {r['p95_ms']:8.2f} ms")
    print(json.dumps(out))
    return 0


def cmd_bench_render_scale(args: argparse.Namespace) -> int:
    from ..core.geometry import Pose
    from ..core.render import LabelRenderer, splat_table
    from ..core.semantic_map import split_into_tiles
    from ..core.synth.simple_world import SimpleWorld
    from ..core.synth.synthtown import CAMERA

    cam = CAMERA.scaled(304, 256)
    # on the first street (y = 30), looking along +x
    look = np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1.0]])
    rows = []
    for n in args.points:
        extent = 120.0 * np.sqrt(n / 1_000_000)
        xyz, labels = SimpleWorld(extent=extent, block=60.0, num_points=n).sample(0)
        tiles = split_into_tiles(xyz, labels, 40.0)
        del xyz, labels
        t0 = time.perf_counter()
        renderer = LabelRenderer(splat_table({}))
        for tid, tile in tiles.items():
            renderer.add_tile(tid, tile.xyz, tile.labels)
        upload = time.perf_counter() - t0
        times, visible = [], 0
        for k in range(args.frames + 3):
            m = look.copy()
            m[:3, 3] = [10.0 + k, 28.25, 1.5]
            pose = Pose.from_matrix(m)
            t = time.perf_counter()
            renderer.render(pose, cam, lod_pixels=args.lod_pixels or None)
            if k >= 3:
                times.append(time.perf_counter() - t)
            visible = sum(renderer.tiles[i].cpu.count for i in renderer.visible_tiles(cam, pose))
        rows.append({"map_points": n, "extent_m": round(extent, 1), "tiles": len(tiles),
                     "visible_points": int(visible), "upload_s": round(upload, 3),
                     **{k: v for k, v in _stats("label_304x256", times).items() if k != "case"},
                     "peak_rss_mb": round(peak_rss_mb(), 1)})
        _progress(f"{n} points: {rows[-1]['median_ms']} ms, {rows[-1]['visible_points']} visible")
        renderer.release()
        del tiles
    print(json.dumps({"bench": "render_scale", "results": rows, **machine_info()}))
    return 0


def _cdr_stamp_ns(data: bytes) -> int:
    """Header stamp of a serialized message that starts with a std_msgs/Header (after the 4-byte CDR header)."""
    sec, nanosec = struct.unpack_from("<iI", data, 4)
    return sec * 10**9 + nanosec


def _latencies(sent: dict[int, float], received: dict[int, float]) -> dict:
    lat = [(received[s] - t) * 1e3 for s, t in sent.items() if s in received]
    return {"drops": len(sent) - len(lat),
            "median_ms": round(float(np.median(lat)), 2) if lat else None,
            "p95_ms": round(float(np.percentile(lat, 95)), 2) if lat else None}


def _play_and_measure(frames, rates, stamp_of, procs, relay: bool = False) -> dict:
    """Publish whole frames at each rate; the highest rate with every label map back, and its latencies
    (with `relay`, also those of the images coming back through image_relay)."""
    import threading

    import psutil
    import rclpy
    from dels3d_msgs.msg import LabelMap
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from sensor_msgs.msg import Image

    from ..nodes.bag_replay import message_class

    rclpy.init()
    node = rclpy.create_node("bench_stack_player")
    qos = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
    pubs = {t: node.create_publisher(message_class(m), t, qos) for t, m in frames[0]["types"].items()}
    received: dict[int, float] = {}
    relayed: dict[int, float] = {}
    node.create_subscription(LabelMap, "/dels3d/render/coarse",
                             lambda m: received.setdefault(stamp_of(m), time.perf_counter()), qos)
    if relay:   # raw: the relay's own conversions are the floor measured, not this process's
        node.create_subscription(Image, "/dels3d/image_relay",
                                 lambda d: relayed.setdefault(_cdr_stamp_ns(d), time.perf_counter()), qos, raw=True)
    ex = SingleThreadedExecutor()
    ex.add_node(node)
    threading.Thread(target=ex.spin, daemon=True).start()
    peak = [0.0]

    def sample_rss():
        rss = 0
        for p in procs():
            with contextlib.suppress(psutil.Error):
                rss += psutil.Process(p).memory_info().rss
        peak[0] = max(peak[0], rss / 2**20)

    try:
        deadline = time.monotonic() + 60
        waited = [pubs["/gnss_imu/pose"]] + ([pubs["/camera/image_raw"]] if relay else [])
        while any(p.get_subscription_count() < 1 for p in waited) and time.monotonic() < deadline:
            time.sleep(0.1)
        for f in frames[:5]:          # warm-up: the first tiles
            for topic, data in f["msgs"]:
                pubs[topic].publish(data)
            time.sleep(1.0)
        best, steps = None, []
        for rate in rates:
            received.clear()
            relayed.clear()
            sent = {}
            t0 = time.perf_counter()
            for k, f in enumerate(frames):
                wait = t0 + k / rate - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                sent[f["stamp"]] = time.perf_counter()
                for topic, data in f["msgs"]:
                    pubs[topic].publish(data)
                if k % 10 == 0:
                    sample_rss()
            time.sleep(3.0)
            lat = _latencies(sent, received)
            step = {"rate": rate, "drops": lat["drops"], "latency_render_median_ms": lat["median_ms"],
                    "latency_render_p95_ms": lat["p95_ms"]}
            if relay:
                step.update({f"image_relay_{k}": v for k, v in _latencies(sent, relayed).items()})
            _progress(f"  {rate:g} frames/s: {step}")
            steps.append(step)
            # keeping up: nothing dropped, and no queue building (median latency within 2x the slowest rate's)
            median = step["latency_render_median_ms"]
            if step["drops"] or median is None or median > 2 * steps[0]["latency_render_median_ms"]:
                break
            best = step
        return {"best": best, "steps": steps, "peak_rss_mb": round(peak[0], 1)}
    finally:
        ex.shutdown()
        node.destroy_node()
        rclpy.try_shutdown()


def cmd_bench_stack(args: argparse.Namespace) -> int:
    import os
    import subprocess
    import tempfile

    from ..core.bags import BagSource
    from .demo import own_domain, prepare_drive
    from .processes import start_node, stop
    from .stack_cmd import ProcessStack, StackConfig

    _, _, bag = prepare_drive(args.dataset)
    own_domain()
    topics = ["/camera/image_raw", "/camera/camera_info", "/gnss_imu/pose"]
    source = BagSource(bag)
    by_stamp: dict[int, dict] = {}
    for m in source.messages(topics):
        f = by_stamp.setdefault(m.log_time_ns, {"stamp": m.log_time_ns, "msgs": [], "types": {}})
        f["msgs"].append((m.topic, m.data))
        f["types"][m.topic] = m.msgtype
    frames = [by_stamp[s] for s in sorted(by_stamp)][: args.frames]
    for f in frames:      # the image first: latency counts from its publication
        f["msgs"].sort(key=lambda tm: topics.index(tm[0]))

    def stamp_of(msg) -> int:
        return stamp_ns(msg.header.stamp)

    config = StackConfig.load(args.params)
    with tempfile.TemporaryDirectory(prefix="dels3d-bench-") as tmp:
        _progress("separate processes ...")
        stack = ProcessStack(config, Path(tmp))
        # images really travel: no node of the graph takes them yet, so a relay stands in and is measured
        relay = start_node("image_relay", stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            multi = _play_and_measure(frames, args.rates, stamp_of, lambda: [p.pid for p in stack.procs.values()],
                                      relay=True)
        finally:
            stop(relay)
            stack.stop()
        _progress("single process ...")
        single_proc = subprocess.Popen([sys.executable, "-m", "dels3d_ros.cli", "stack", "--single-process",
                                        "--params", str(args.params)], env=dict(os.environ),
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        try:
            single = _play_and_measure(frames, args.rates, stamp_of, lambda: [single_proc.pid])
        finally:
            single_proc.send_signal(2)
            single_proc.wait(30)
    best = multi["best"] or {"rate": 0.0, "drops": None, "latency_render_median_ms": None,
                             "latency_render_p95_ms": None}
    out = {"bench": "stack", "fps": best["rate"], "drops": best["drops"],
           "latency_render_median_ms": best["latency_render_median_ms"],
           "latency_render_p95_ms": best["latency_render_p95_ms"], "peak_rss_mb": multi["peak_rss_mb"],
           **{k: v for k, v in best.items() if k.startswith("image_relay_")},
           "single_process_fps": (single["best"] or {"rate": 0.0})["rate"],
           "single_process_latency_median_ms": (single["best"] or {}).get("latency_render_median_ms"),
           "frames_per_step": len(frames), "steps": multi["steps"], "single_process_steps": single["steps"],
           **machine_info()}
    print(json.dumps(out))
    return 0
