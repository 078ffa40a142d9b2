"""`dels3d soak`: the whole graph over DDS fed SynthTown small's test drive in a loop at a fixed frame rate for
minutes; whether it keeps up (no drop), keeps its memory (RSS per node flat over the second half) and its
latency (first half against second half)."""

from __future__ import annotations

import argparse
import json
import tempfile
import time
from pathlib import Path

import numpy as np

from .bag_cmd import add_car_arguments, car_recording
from .bench_common import machine_info, progress
from .bench_stack import OUTPUTS, NodeMeter, latencies
from .demo import add_drive_arguments


def add_parser(sub) -> None:
    p = sub.add_parser("soak", help="the whole graph for minutes: drops, memory growth, latency drift",
                       description="Bring up the stack file's graph as processes, play SynthTown small's test drive "
                                   "into it in a loop at --rate frames/s for --minutes, and report the frames "
                                   "without a refined pose or segmentation, each node's RSS growth over the second "
                                   "half, and the median latencies (image published -> output received) of the "
                                   "first and the second half. JSON on the last line.")
    p.add_argument("--minutes", type=float, default=10.0, help="how long to play (default %(default)s)")
    p.add_argument("--rate", type=float, default=10.0, help="frames/s (default %(default)s)")
    add_drive_arguments(p)
    add_car_arguments(p)
    p.add_argument("--json", action="store_true", help="only the JSON line on stdout")
    p.set_defaults(func=cmd_soak)


def rss_growth_pct(samples: list[dict[str, float]]) -> dict[str, float]:
    """Per node: RSS at the end against RSS at half time, in percent (medians of 3 samples, against noise)."""
    if len(samples) < 6:
        return {}
    mid, end = samples[len(samples) // 2 - 1:len(samples) // 2 + 2], samples[-3:]
    out = {}
    for name in samples[-1]:
        a = np.median([s[name] for s in mid if name in s])
        b = np.median([s[name] for s in end if name in s])
        out[name] = round(float((b - a) / a * 100.0), 2)
    return out


def soak(stack, frames: list[dict], rate: float, seconds: float, sample_every_s: float = 5.0) -> dict:
    """Play frames in a loop at `rate` for `seconds`: the send times, the arrival times, RSS samples, node exits."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import Image

    from ..nodes.drive_player import DrivePlayer, looped

    meter = NodeMeter({n: p.pid for n, p in stack.procs.items()})
    player = DrivePlayer(frames, {OUTPUTS["pose"]: PoseWithCovarianceStamped, OUTPUTS["seg"]: Image},
                         "soak_player", keep_data=False)
    sent: dict[int, int] = {}
    samples: list[dict[str, float]] = []
    exits: dict[str, int] = {}
    try:
        player.warm_up(frames[0])
        t0 = next_sample = next_report = time.perf_counter()
        k = 0
        while time.perf_counter() - t0 < seconds:
            wait = t0 + k / rate - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            frame, stamp = looped(frames, k)
            sent[stamp] = time.perf_counter_ns()
            player.publish(frame, stamp)
            k += 1
            now = time.perf_counter()
            if now >= next_sample:
                samples.append(meter.rss_mb())
                exits.update({n: p.returncode for n, p in stack.procs.items() if p.poll() is not None})
                next_sample += sample_every_s
            if now >= next_report:
                got = len(player.arrived[OUTPUTS["pose"]])
                progress(f"  {now - t0:6.0f} s: {k} frames sent, {got} refined poses, RSS MB "
                         f"{ {n: round(v) for n, v in samples[-1].items()} }")
                next_report += 30.0
        time.sleep(3.0)               # the last frames' outputs
        return {"sent": sent, "received": {k: dict(player.arrived[t]) for k, t in OUTPUTS.items()},
                "samples": samples, "exits": exits}
    finally:
        player.close()


def halves(sent: dict[int, int]) -> tuple[dict[int, int], dict[int, int]]:
    order = sorted(sent, key=sent.get)
    mid = len(order) // 2
    return {s: sent[s] for s in order[:mid]}, {s: sent[s] for s in order[mid:]}


def cmd_soak(args: argparse.Namespace) -> int:
    from ..launch.stack import ProcessStack
    from ..nodes.drive_player import load_frames
    from .demo import own_domain, prepare_drive, stack_for

    car = car_recording(args)
    _, _, bag = prepare_drive(args.dataset, args.bags, car=car)
    own_domain()
    frames = load_frames(bag)
    with tempfile.TemporaryDirectory(prefix="dels3d-soak-") as tmp:
        stack = ProcessStack(stack_for(args.params, args.dataset, car=car, weights=args.weights), Path(tmp), echo=False)
        try:
            progress(f"soak: {len(frames)} frames in a loop at {args.rate:g} frames/s for {args.minutes:g} min ...")
            run = soak(stack, frames, args.rate, args.minutes * 60.0)
        finally:
            stack.stop()
    first, second = halves(run["sent"])
    lat = {k: [latencies(h, run["received"][k]) for h in (first, second)] for k in OUTPUTS}
    out = {"soak": "stack", "minutes": args.minutes, "rate": args.rate, "frames": len(run["sent"]),
           "drops": sum(any(s not in run["received"][k] for k in OUTPUTS) for s in run["sent"]),
           "drops_per_output": {k: sum(s not in run["received"][k] for s in run["sent"]) for k in OUTPUTS},
           "rss_growth_pct": rss_growth_pct(run["samples"]),
           "rss_mb_start_mid_end": {n: [round(run["samples"][i][n]) for i in (0, len(run["samples"]) // 2, -1)]
                                    for n in (run["samples"] or [{}])[-1]},
           **{f"latency_{k}_{m}_ms": [h[f"{m}_ms"] for h in v] for k, v in lat.items() for m in ("median", "p95")},
           "node_exits": run["exits"], **machine_info()}
    if not args.json:
        print(f"{out['frames']} frames, {out['drops']} without both outputs; RSS growth over the second half "
              f"{out['rss_growth_pct']} %; refined pose latency median {out['latency_pose_median_ms']} ms "
              f"(first half, second half)")
    print(json.dumps(out))
    return 0 if not run["exits"] else 1
