"""`dels3d bench map --dataset D ...`: map_server and the renderer, started as the stack starts them, on each
dataset's map, fed its test drive (image, camera_info, GPS/IMU pose) from this process: how soon the first
complete label map comes, what a frame costs the renderer, and how much memory each holds, map by map in one
run so a city compares with a town as a ratio."""

from __future__ import annotations

import time
from pathlib import Path

import numpy as np

from .bench_common import progress

COARSE = "/dels3d/render/coarse"


def serve_and_render(dataset: Path, frames: int, rate: float, bags: Path, timeout_s: float = 120.0) -> dict:
    """One dataset's figures (first label map, latencies, renderer CPU per frame, peak RSS per node)."""
    import subprocess

    from dels3d_msgs.msg import LabelMap
    from rclpy.serialization import deserialize_message

    from ..core.map.map_store import open_map
    from ..launch.processes import start_node, stop_all
    from ..nodes.drive_player import DrivePlayer, load_frames
    from .bench_stack import NodeMeter
    from .demo import prepare_drive

    _, _, bag = prepare_drive(dataset, bags)
    drive = load_frames(bag, frames)
    smap = open_map(Path(dataset) / "map")
    t_up = time.perf_counter()
    procs = {"map_server": start_node("map_server", {"map_path": str(Path(dataset) / "map")},
                                      Path("params") / "map_server.yaml", stdout=subprocess.PIPE,
                                      stderr=subprocess.STDOUT, text=True)}
    try:
        meter = NodeMeter({"map_server": procs["map_server"].pid})
        wait_for_line(procs["map_server"], "serving", timeout_s, meter)
        up_s = time.perf_counter() - t_up
        procs["renderer"] = start_node("renderer", {}, Path("params") / "renderer.yaml",
                                       stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
        meter = NodeMeter({n: p.pid for n, p in procs.items()}, meter.peak_rss_mb)
        player = DrivePlayer(drive, {COARSE: LabelMap}, "bench_map_player")
        try:
            deadline = time.monotonic() + timeout_s
            # every link matched before the first frame: a frame sent earlier would be lost
            while not (player.node.count_publishers(COARSE) and all(
                    player.pubs[t].get_subscription_count() for t in ("/camera/camera_info", "/gnss_imu/pose"))):
                if time.monotonic() > deadline:
                    raise RuntimeError("the renderer did not come up")
                time.sleep(0.2)
            time.sleep(1.0)                      # the map info latched to the renderer
            sent: dict[int, int] = {}
            cpu0, t0 = meter.cpu_s(), time.perf_counter()
            for k, f in enumerate(drive):
                wait = t0 + k / rate - time.perf_counter()
                if wait > 0:
                    time.sleep(wait)
                sent[f["stamp"]] = time.perf_counter_ns()
                player.publish(f)
                if k % 5 == 0:
                    meter.sample_rss()
            time.sleep(3.0)
            meter.sample_rss()
            cpu1 = meter.cpu_s()
        finally:
            player.close()
    finally:
        stop_all(procs)
    got = player.arrived[COARSE]
    first = next(iter(sent))
    complete = sorted(s for s, data in player.data[COARSE].items()
                      if not deserialize_message(data, LabelMap).tiles_missing)
    lat = [(got[s] - sent[s]) * 1e-6 for s in sent if s in got]
    return {"dataset": str(dataset), "map_points": smap.num_points, "map_tiles": len(smap.tiles),
            "map_server_up_s": round(up_s, 2),
            "frames": len(sent), "label_maps": len(got), "complete_label_maps": len(complete),
            "first_label_map_s": round((got[first] - sent[first]) * 1e-9, 3) if first in got else None,
            "first_complete_label_map_s": round((got[complete[0]] - sent[first]) * 1e-9, 3) if complete else None,
            "latency_median_ms": round(float(np.median(lat)), 2) if lat else None,
            "latency_p95_ms": round(float(np.percentile(lat, 95)), 2) if lat else None,
            "renderer_cpu_ms_per_frame": round((cpu1["renderer"] - cpu0["renderer"]) * 1e3 / len(sent), 2),
            "map_server_cpu_ms_per_frame": round((cpu1["map_server"] - cpu0["map_server"]) * 1e3 / len(sent), 2),
            "peak_rss_mb": {n: round(v, 1) for n, v in meter.peak_rss_mb.items()}}


def wait_for_line(proc, text: str, timeout_s: float, meter) -> None:
    """Until the process prints `text` (its output read on a thread and dropped); RSS sampled meanwhile."""
    import threading

    seen, tail = threading.Event(), []

    def read() -> None:
        for line in proc.stdout:
            tail[:] = [*tail[-20:], line]
            if text in line:
                seen.set()
    threading.Thread(target=read, daemon=True).start()
    deadline = time.monotonic() + timeout_s
    while not seen.wait(0.2):
        meter.sample_rss()
        if time.monotonic() > deadline or proc.poll() is not None:
            raise RuntimeError(f"no {text!r} within {timeout_s:g} s: {''.join(tail)}")


def bench_serving(datasets: list[Path], frames: int, rate: float, bags: Path) -> dict:
    """Every dataset's figures, and the renderer's cost per frame on each over the first's."""
    from .demo import own_domain

    own_domain()
    rows = []
    for d in datasets:
        progress(f"bench map: map_server + renderer on {d}, {frames} frames at {rate:g}/s ...")
        rows.append(serve_and_render(d, frames, rate, bags))
        progress(f"  {rows[-1]}")
    base = rows[0]
    for r in rows:
        r["renderer_cpu_over_first"] = round(r["renderer_cpu_ms_per_frame"] / base["renderer_cpu_ms_per_frame"], 3)
        r["latency_median_over_first"] = (round(r["latency_median_ms"] / base["latency_median_ms"], 3)
                                          if r["latency_median_ms"] and base["latency_median_ms"] else None)
    return {"bench": "map_serving", "rate": rate, "results": rows}
