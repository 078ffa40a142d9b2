"""`dels3d eval restarts`: the whole graph under load, each node SIGKILLed in turn and started again by the
stack (restart: true); how many frames each restart costs and whether the recorder kept everything it got."""

from __future__ import annotations

import argparse
import json
import re
import sys
import tempfile
import threading
import time
from pathlib import Path

from .bag_cmd import add_car_arguments, car_recording
from .bench_common import machine_info, progress
from .bench_stack import OUTPUTS
from .demo import add_drive_arguments

RECORDED = [OUTPUTS["pose"], "/dels3d/pose/cnn"]
REFINED_PUBLISHER = "pose_gru"


def add_parser(esub) -> None:
    r = esub.add_parser("restarts", help="each node killed mid-drive and restarted: frames lost per restart",
                        description="Bring up the stack file's graph with restart: true and a recorder, play "
                                    "SynthTown small's test drive into it in a loop at --rate frames/s, and SIGKILL "
                                    "each node in turn once every frame gets its refined pose and segmentation "
                                    "again; report per node the frames sent between the kill and the recovery "
                                    "that got no refined pose or no segmentation, the seconds to recover, and "
                                    "whether the recording holds every message the recorder counted. JSON on the "
                                    "last line.")
    add_drive_arguments(r)
    add_car_arguments(r)
    r.add_argument("--rate", type=float, default=5.0, help="frames/s (default %(default)s)")
    r.add_argument("--nodes", nargs="+", help="the nodes to kill, in order (default: every node of the stack)")
    r.add_argument("--recovered-after", type=int, default=5,
                   help="recovered: this many frames in a row with both outputs (default %(default)s)")
    r.add_argument("--timeout-s", type=float, default=120.0, help="give up on a node's recovery after this long")
    r.add_argument("--json", action="store_true")
    r.set_defaults(func=cmd_eval_restarts)


class Loop:
    """The drive played in a loop at a fixed rate on a thread of its own; stamps in send order."""

    def __init__(self, player, frames: list[dict], rate: float) -> None:
        self.player, self.frames, self.rate = player, frames, rate
        self.sent: list[tuple[int, float]] = []      # (stamp, time.monotonic())
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)
        self._thread.start()

    def _run(self) -> None:
        from ..nodes.drive_player import looped

        t0, k = time.monotonic(), 0
        while not self._stop.is_set():
            wait = t0 + k / self.rate - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            frame, stamp = looped(self.frames, k)
            self.sent.append((stamp, time.monotonic()))
            self.player.publish(frame, stamp)
            k += 1

    def stop(self) -> None:
        self._stop.set()
        self._thread.join(10)


def complete(player, stamp: int) -> bool:
    return all(stamp in player.arrived[t] for t in OUTPUTS.values())


def healthy_since(loop: Loop, player, n: int, settle_s: float = 1.5) -> int | None:
    """Index in loop.sent of the first of the last n frames (sent settle_s ago or more) if all n are complete."""
    now = time.monotonic()
    done = [i for i, (_, t) in enumerate(loop.sent) if now - t >= settle_s]
    last = done[-n:]
    if len(last) == n and all(complete(player, loop.sent[i][0]) for i in last):
        return last[0]
    return None


def kill_and_recover(stack, loop: Loop, player, name: str, n: int, timeout_s: float) -> dict:
    """SIGKILL node `name`, wait until n frames in a row are complete again; the frames lost in between."""
    k0, t_kill = len(loop.sent), time.monotonic()
    old = stack.procs[name]
    old.kill()
    deadline = t_kill + timeout_s
    while time.monotonic() < deadline:
        time.sleep(0.5)
        start = healthy_since(loop, player, n)
        if start is not None and start >= k0 and stack.procs[name] is not old:
            between = [s for s, _ in loop.sent[k0:start]]
            lost = [s for s in between if not complete(player, s)]
            first_ok = next((t for s, t in loop.sent[k0:] if complete(player, s)), None)
            return {"recovered": True, "sent_before_kill": k0, "frames_lost": len(lost),
                    "frames_lost_pose": sum(s not in player.arrived[OUTPUTS["pose"]] for s in between),
                    "frames_lost_seg": sum(s not in player.arrived[OUTPUTS["seg"]] for s in between),
                    "recovery_s": round((first_ok or time.monotonic()) - t_kill, 2)}
    return {"recovered": False, "sent_before_kill": k0, "frames_lost": None, "recovery_s": None}


def recorder_counts(lines) -> dict[str, int]:
    """The counts of the recorder's last words ('[recorder] wrote DIR: {topic: n}')."""
    for line in reversed(list(lines)):
        m = re.search(r"\[recorder\] wrote .*?: (\{.*\})", line)
        if m:
            return {t: int(c) for t, c in re.findall(r"'([^']+)': (\d+)", m.group(1))}
    return {}


def lost_once_matched(sent: list[int], received: set[int], recorded: set[int], restarts: list[int]) -> list[int]:
    """Stamps the player received and the recording lacks although the recorder already had the publisher: after
    the first recorded stamp since the last restart of the publisher (sent[k] for k >= a restart's index)."""
    lost, matched, cuts = [], False, set(restarts)
    for k, stamp in enumerate(sent):
        if k in cuts:
            matched = False      # a new publisher: the recorder matches it some discovery time later
        if stamp in recorded:
            matched = True
        elif matched and stamp in received:
            lost.append(stamp)
    return lost


def recording_check(path: Path, said: dict[str, int], received_by_player: set[int], sent: list[int],
                    restarts: list[int]) -> dict:
    """The recording read back (CRCs checked): its counts against the recorder's, the refined poses of the
    player's that it lacks, and those it lacks although its subscription had matched the publisher."""
    from ..core.bags import BagSource
    from ..nodes.drive_player import cdr_stamp_ns

    counts: dict[str, int] = {}
    refined = set()
    for m in BagSource(path).messages(RECORDED):
        counts[m.topic] = counts.get(m.topic, 0) + 1
        if m.topic == OUTPUTS["pose"]:
            refined.add(cdr_stamp_ns(m.data))
    return {"counts": counts, "recorder_said": said, "matches": counts == said and bool(said),
            "refined_received_by_player": len(received_by_player),
            "refined_missing": len(received_by_player - refined),
            "refined_lost_once_matched": len(lost_once_matched(sent, received_by_player, refined, restarts))}


def cmd_eval_restarts(args: argparse.Namespace) -> int:
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from sensor_msgs.msg import Image

    from ..launch.stack import NodeSpec, ProcessStack
    from ..nodes.drive_player import DrivePlayer, load_frames
    from .demo import own_domain, prepare_drive, stack_for

    car = car_recording(args)
    _, _, bag = prepare_drive(args.dataset, args.bags, car=car)
    own_domain()
    frames = load_frames(bag)
    config = stack_for(args.params, args.dataset, car=car, weights=args.weights)
    config.restart = True
    victims = args.nodes or [s.name for s in config.nodes]
    unknown = set(victims) - {s.name for s in config.nodes}
    if unknown:
        print(f"error: --nodes: {sorted(unknown)} not in {args.params or 'the stack file'}", file=sys.stderr)
        return 2
    results: dict[str, dict] = {}
    with tempfile.TemporaryDirectory(prefix="dels3d-restarts-") as tmp:
        rec = Path(tmp) / "recording"
        config.nodes.append(NodeSpec("recorder", None, {"output": str(rec), "topics": RECORDED}))
        stack = ProcessStack(config, Path(tmp), echo=False)
        watcher = threading.Thread(target=stack.watch, args=(0.0,), daemon=True)
        watcher.start()
        player = DrivePlayer(frames, {OUTPUTS["pose"]: PoseWithCovarianceStamped, OUTPUTS["seg"]: Image},
                             "restarts_player", keep_data=False)
        try:
            for topic in RECORDED:
                if not stack.wait_for_line("recorder", f"recording {topic}", 120.0):
                    raise RuntimeError(f"the recorder never saw {topic}")
            player.warm_up(frames[0])
            loop = Loop(player, frames, args.rate)
            try:
                for name in victims:
                    deadline = time.monotonic() + args.timeout_s
                    while healthy_since(loop, player, args.recovered_after) is None:
                        if time.monotonic() > deadline:
                            raise RuntimeError(f"the graph did not settle before killing {name}")
                        time.sleep(0.5)
                    progress(f"killing {name} ...")
                    results[name] = kill_and_recover(stack, loop, player, name, args.recovered_after,
                                                     args.timeout_s)
                    progress(f"  {name}: {results[name]}")
                    if not results[name]["recovered"]:       # what the restarted node said: why it did not
                        progress(f"  {name}'s last words:\n    " + "\n    ".join(list(stack.output[name])[-40:]))
            finally:
                loop.stop()
            time.sleep(3.0)
            refined = set(player.arrived[OUTPUTS["pose"]])
        finally:
            player.close()
            stack.stop()      # the recorder first (started last): it closes the recording
        check = recording_check(rec, recorder_counts(stack.output["recorder"]), refined,
                                [stamp for stamp, _ in loop.sent],
                                [r["sent_before_kill"] for n, r in results.items() if n == REFINED_PUBLISHER])
    out = {"eval": "restarts", "rate": args.rate, "frames_sent": len(loop.sent), "restarts": results,
           "frames_lost_total": sum(r["frames_lost"] or 0 for r in results.values()),
           "all_recovered": all(r["recovered"] for r in results.values()), "recording": check, **machine_info()}
    if not args.json:
        for name, r in results.items():
            print(f"{name:12s} killed: {r['frames_lost']} frames lost, recovered in {r['recovery_s']} s")
        print(f"recording: {check}")
    print(json.dumps(out))
    # refined poses the player got and the recorder did not are reported, not failed, until the recorder has
    # matched the restarted publisher: it cannot have received what was sent before (volatile, as ROS defaults)
    return 0 if out["all_recovered"] and check["matches"] and not check["refined_lost_once_matched"] else 1
