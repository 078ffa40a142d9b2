"""Plays a drive bag into a running graph at a fixed rate and prints, as JSON, how many frames got a refined
pose and the latency from the image's publication (run as its own process, e.g. inside a network namespace)."""

import json
import sys
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PoseWithCovarianceStamped

from dels3d_ros.core.evaluation.drive_report import latency_ms
from dels3d_ros.nodes.dds import use_project_profile
from dels3d_ros.nodes.drive_player import DrivePlayer, load_frames

REFINED = "/dels3d/pose/refined"


def main(bag: str, rate: float) -> None:
    use_project_profile()
    frames = load_frames(Path(bag))
    player = DrivePlayer(frames, {REFINED: PoseWithCovarianceStamped}, "drive_client", keep_data=False)
    heard: dict[str, str] = {}          # the graph's last /diagnostics per status: what a failure prints
    player.node.create_subscription(DiagnosticArray, "/diagnostics", lambda m: heard.update(
        {s.name: " ".join(f"{kv.key}={kv.value}" for kv in s.values) for s in m.status}), 10)
    try:
        try:
            player.warm_up(frames[0], timeout_s=90.0)
        except RuntimeError:
            print("\n".join(f"{k}: {v}" for k, v in sorted(heard.items())), file=sys.stderr)
            raise
        sent = {}
        t0 = time.perf_counter()
        for k, f in enumerate(frames):
            time.sleep(max(0.0, t0 + k / rate - time.perf_counter()))
            sent[f["stamp"]] = time.perf_counter_ns()
            player.publish(f)
        time.sleep(3.0)
        got = player.arrived[REFINED]
        print(json.dumps({"frames": len(sent), "refined": sum(s in got for s in sent), **latency_ms(sent, got)}))
    finally:
        player.close()


if __name__ == "__main__":
    main(sys.argv[1], float(sys.argv[2]))
