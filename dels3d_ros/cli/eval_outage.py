"""`dels3d eval outage`: the whole graph over DDS on SynthTown small's test drive with the GPS/IMU pose
withheld for a while in its middle; how well the refined pose holds during the outage (the renderer draws
at the refined pose predicted to each frame, the pose CNN corrects it)."""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from .demo import add_drive_arguments

if TYPE_CHECKING:
    from ..core.localization.coarse_pose import CoarsePolicy


def add_parser(esub) -> None:
    o = esub.add_parser("outage", help="the refined pose through a GPS/IMU outage (the graph over DDS)",
                        description="Bring up the stack file's graph, play SynthTown small's test drive into it in "
                                    "real time from this process, withholding /gnss_imu/pose for --outage-s seconds "
                                    "in the middle, and report the refined pose during the outage against the "
                                    "ground truth: frames with a pose, median translation error, NEES, and the "
                                    "noisy GPS/IMU poses' error over the same frames. JSON on the last line.")
    add_drive_arguments(o)
    o.add_argument("--outage-s", type=float, default=10.0, help="seconds without GPS/IMU (default %(default)s)")
    o.add_argument("--rate", type=float, default=1.0, help="replay speed factor (default %(default)s)")
    o.add_argument("--round", help="the drive (default: the dataset's first test round)")
    o.add_argument("--calibrate", action="store_true",
                   help="run without odometry and with pose_gru's outage drift off, and print the drift rates "
                        "(of map-only tracking, pose_gru's fallback without odometry) that bring the outage's mean "
                        "NEES to 3 (measure them on a train round, not the one you evaluate on)")
    o.add_argument("--no-odometry", action="store_true",
                   help="withhold /vehicle/twist too: map-only tracking at constant velocity, the pose GRU's poses "
                        "with the outage drift")
    o.add_argument("--offline", action="store_true",
                   help="no DDS: the graph's pose path as one loop in this process (the same core calls, in frame "
                        "order, no timing; seconds instead of the drive's length)")
    o.add_argument("--cnn-inflation", type=float,
                   help="pose_gru's outage_cnn_inflation for this run (default: the params file's)")
    o.add_argument("--trace", type=Path, help="also write one CSV row per frame of the drive: stamp, whether in "
                                              "the outage, the refined pose's errors and standard deviations")
    o.add_argument("--json", action="store_true")
    o.set_defaults(func=cmd_eval_outage)


def play_with_outage(frames: list[dict], window_ns: tuple[int, int], rate: float, outputs: dict,
                     withheld: tuple[str, ...] = (), inside: tuple[str, ...] = ("/gnss_imu/pose",)) -> dict:
    """Play the frames at the drive's pace, `inside` withheld inside window_ns and `withheld` throughout; the
    outputs raw by stamp."""
    from ..nodes.drive_player import DrivePlayer

    player = DrivePlayer(frames, outputs, "outage_player")
    try:
        player.warm_up(frames[0])
        t0 = time.perf_counter()
        for f in frames:
            wait = t0 + (f["stamp"] - frames[0]["stamp"]) / 1e9 / rate - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
            skip = withheld + (inside if window_ns[0] <= f["stamp"] < window_ns[1] else ())
            player.publish(f, skip=skip)
        time.sleep(3.0)
        return {t: dict(d) for t, d in player.data.items()}
    finally:
        player.close()


def dead_reckoning(frames: list[dict], during: list[int], start, odometry_input) -> list | None:
    """The outage's frames dead-reckoned over the drive's odometry alone from `start` (stamp, the last refined
    pose message before the outage): what the map and the camera add is measured against this."""
    from ..core.localization.odometry import Odometry
    from ..nodes import conversions as conv

    odometry = Odometry()
    for f in frames:
        twist = frame_inputs(f, odometry_input)[1]
        if twist is not None:
            odometry.add(f["stamp"] * 1e-9, *twist)
    if start is None or not during or not odometry.covers(start[0] * 1e-9, during[-1] * 1e-9):
        return None
    t0, pose = start[0] * 1e-9, conv.msg_to_pose(start[1].pose.pose)
    return [odometry.integrate(pose, t0, s * 1e-9)[0] for s in during]


def write_trace(path: Path, stamps: list[int], window: tuple[int, int], refined: dict, truth: dict) -> None:
    """One CSV row per frame with a refined pose: its errors (m, deg) and standard deviations (trace of each
    covariance block, square-rooted: m, deg) against the ground truth."""
    import csv

    from ..nodes import conversions as conv

    with open(path, "w", newline="") as f:
        out = csv.writer(f)
        out.writerow(["stamp_ns", "outage", "translation_m", "rotation_deg", "sigma_translation_m",
                      "sigma_rotation_deg"])
        for s in (s for s in stamps if s in refined):
            est, gt = conv.msg_to_pose(refined[s].pose.pose), truth[s]
            cov = np.asarray(refined[s].pose.covariance).reshape(6, 6)
            out.writerow([s, int(window[0] <= s < window[1]), round(float(np.linalg.norm(est.t - gt.t)), 4),
                          round(float(np.degrees(np.linalg.norm((gt.rotation * est.rotation.inv()).as_rotvec()))), 4),
                          round(float(np.sqrt(np.trace(cov[:3, :3]))), 4),
                          round(float(np.degrees(np.sqrt(np.trace(cov[3:, 3:])))), 4)])


def print_calibration(during: list[int], refined: dict, truth: dict, lead_ns: int, args) -> int:
    """The drift rates (localization/outage.fit_drift_rate) of the outage's refined poses, as pose_gru parameters."""
    from ..core.localization.outage import fit_drift_rate
    from ..nodes import conversions as conv

    have = [s for s in during if s in refined]
    last_gnss = during[0] - lead_ns
    ages = np.array([(s - last_gnss) / 1e9 for s in have])
    ages = np.where(ages > 0.5, ages, 0.0)            # pose_gru's gnss_timeout_s: no drift before it
    est = [conv.msg_to_pose(refined[s].pose.pose) for s in have]
    cov = np.array([np.asarray(refined[s].pose.covariance).reshape(6, 6) for s in have])
    e_t = np.array([p.t - truth[s].t for p, s in zip(est, have, strict=True)])
    e_r = np.array([(truth[s].rotation * p.rotation.inv()).as_rotvec() for p, s in zip(est, have, strict=True)])
    out = {"eval": "outage_calibration", "round": args.round, "frames_during": len(during),
           "frames_with_pose_during": len(have),
           "outage_drift_m_per_s": round(fit_drift_rate(e_t, cov[:, :3, :3], ages), 4),
           "outage_drift_deg_per_s": round(float(np.degrees(fit_drift_rate(e_r, cov[:, 3:, 3:], ages))), 4)}
    if not args.json:
        print(f"pose_gru parameters for a mean NEES of 3 through this outage: outage_drift_m_per_s: "
              f"{out['outage_drift_m_per_s']}, outage_drift_deg_per_s: {out['outage_drift_deg_per_s']}")
    print(json.dumps(out))
    return 0


def frame_inputs(frame: dict, odometry, skip: tuple[str, ...] = ()) -> tuple:
    """A drive frame's GPS/IMU pose with its covariance (None: unknown) and the camera's odometry (linear,
    angular; decoded by odometry, pose_gru's nodes/odometry_input.OdometryInput); None where it has none (or
    skipped)."""
    from geometry_msgs.msg import PoseWithCovarianceStamped, TwistWithCovarianceStamped
    from rclpy.serialization import deserialize_message

    from ..nodes import conversions as conv

    msgs = {t: d for t, d in frame["msgs"] if t not in skip}
    gnss = twist = None
    if "/gnss_imu/pose" in msgs:
        msg = deserialize_message(msgs["/gnss_imu/pose"], PoseWithCovarianceStamped)
        gnss = conv.msg_to_pose(msg.pose.pose), conv.msg_to_covariance(msg.pose.covariance)
    if "/vehicle/twist" in msgs:
        twist = odometry(deserialize_message(msgs["/vehicle/twist"], TwistWithCovarianceStamped))[1:]
    return gnss, twist


def coarse_policy(config) -> CoarsePolicy:
    """The renderer's coarse-pose choice as the stack file configures it (its declared defaults elsewhere)."""
    from ..core.localization.coarse_pose import CoarsePolicy
    from ..core.localization.gnss_gate import GnssGatePolicy
    from ..core.localization.outage import OutagePolicy
    from ..core.localization.pose_track import TrackLimits
    from ..launch.stack import merged_params

    p, d = merged_params(next(n for n in config.nodes if n.name == "renderer")), CoarsePolicy()
    return CoarsePolicy(
        TrackLimits(float(p.get("gnss_max_gap_s", d.limits.max_gap_s)),
                    float(p.get("gnss_max_extrapolation_s", d.limits.max_extrapolation_s))),
        OutagePolicy(float(p.get("gnss_timeout_s", d.outage.timeout_s)),
                     float(p.get("gnss_error_after_s", d.outage.error_after_s))),
        GnssGatePolicy(float(p.get("gnss_gate", d.gate.gate)), float(p.get("gnss_lost_after_s", d.gate.lost_after_s))),
        float(p.get("gnss_wait_s", d.wait_s)))


def replay_over_dds(frames: list[dict], window: tuple[int, int], withheld: tuple[str, ...], config,
                    rate: float) -> dict:
    """The refined poses (stamp -> message) of the graph brought up as processes, the drive played into it."""
    from geometry_msgs.msg import PoseWithCovarianceStamped
    from rclpy.serialization import deserialize_message

    from ..launch.stack import ProcessStack
    from .demo import own_domain

    own_domain()
    outputs = {"/dels3d/pose/refined": PoseWithCovarianceStamped}
    with tempfile.TemporaryDirectory(prefix="dels3d-outage-") as tmp:
        stack = ProcessStack(config, Path(tmp), echo=False)
        try:
            got = play_with_outage(frames, window, rate, outputs, withheld=withheld)
        finally:
            stack.stop()
    return {s: deserialize_message(d, PoseWithCovarianceStamped) for s, d in got["/dels3d/pose/refined"].items()}


def replay_offline(ds, round_name: str, frames: list[dict], window: tuple[int, int], withheld: tuple[str, ...],
                   config, gru: dict, odometry) -> dict:
    """The same, with the graph's pose path as one loop in this process (localization/pose_path.py): no DDS, no timing;
    gru: pose_gru's parameters (complete)."""
    from tqdm import tqdm

    from ..core.localization.inference import PoseCorrector, PoseSmoother, StreamPolicy
    from ..core.localization.pose_path import GraphPosePath
    from ..core.map.semantic_map import SemanticMap
    from ..core.render.renderer import renderer_for_map
    from ..core.weights import weights_path
    from ..launch.stack import merged_params
    from ..nodes import conversions as conv
    from ..nodes.pose_gru import outage_tracker

    cnn = merged_params(next(n for n in config.nodes if n.name == "pose_cnn"))
    corrector = PoseCorrector(weights_path(cnn.get("weights", ""), "pose_cnn.safetensors"))
    smoother = PoseSmoother(weights_path(gru["weights"], "pose_gru.safetensors"), 0,
                            StreamPolicy(float(gru["max_gap_s"]), float(gru["max_jump_m"])))
    smap = SemanticMap.load(Path(cnn["map_path"]))
    renderer = renderer_for_map(smap)
    path = GraphPosePath(corrector, smoother, renderer, ds.camera.scaled(*corrector.input_size), smap.road_grid,
                         int(cnn.get("iterations", 1)), coarse_policy(config),
                         outage_tracker(gru, smoother.uses_odometry))
    r = ds.rounds[round_name]
    images = dict(zip(r.stamps_ns, r.frames, strict=True))
    refined = {}
    try:
        for f in tqdm(frames, desc="offline", unit="frame", disable=None):
            skip = withheld + (("/gnss_imu/pose",) if window[0] <= f["stamp"] < window[1] else ())
            gnss, twist = frame_inputs(f, odometry, skip)
            out = path.step(f["stamp"] * 1e-9, ds.image(round_name, images[f["stamp"]]), gnss, twist)
            if out is not None:
                sec, ns = divmod(f["stamp"], 10**9)
                refined[f["stamp"]] = conv.pose_with_covariance_to_msg(*out, conv.header(conv.Time(sec=sec, nanosec=ns),
                                                                                        "map"))
    finally:
        renderer.release()
    return refined


def cmd_eval_outage(args: argparse.Namespace) -> int:

    from ..core.evaluation.metrics import nees, pose_errors
    from ..launch.stack import merged_params
    from ..nodes import conversions as conv
    from ..nodes.drive_player import load_frames
    from ..nodes.odometry_input import MountingSource, OdometryInput
    from ..nodes.pose_gru import with_defaults
    from .demo import prepare_drive, stack_for

    ds, round_name, bag = prepare_drive(args.dataset, args.bags, args.round)
    frames = load_frames(bag)
    mid = (frames[0]["stamp"] + frames[-1]["stamp"]) // 2
    window = (mid - int(args.outage_s * 5e8), mid + int(args.outage_s * 5e8))
    # the drift calibration is of map-only tracking (what pose_gru falls back to without odometry)
    no_odometry = ("/vehicle/twist",) if args.no_odometry or args.calibrate else ()
    config = stack_for(args.params, args.dataset, weights=args.weights)
    for spec in config.nodes:
        if spec.name == "pose_gru" and args.calibrate:
            spec.parameters.update(outage_drift_m_per_s=0.0, outage_drift_deg_per_s=0.0)
        if spec.name == "pose_gru" and args.cnn_inflation is not None:
            spec.parameters["outage_cnn_inflation"] = args.cnn_inflation
    gru = with_defaults(merged_params(next(n for n in config.nodes if n.name == "pose_gru")))
    odometry = OdometryInput(gru, MountingSource(None, gru))
    print(f"playing {len(frames)} frames, no GPS/IMU for {args.outage_s:g} s in the middle"
          f"{' (offline)' if args.offline else ''} ...", file=sys.stderr, flush=True)
    if args.offline:
        refined = replay_offline(ds, round_name, frames, window, no_odometry, config, gru, odometry)
    else:
        refined = replay_over_dds(frames, window, no_odometry, config, args.rate)
    r = ds.rounds[round_name]
    truth = dict(zip(r.stamps_ns, r.poses, strict=True))
    noisy = {f["stamp"]: frame_inputs(f, odometry)[0][0] for f in frames}
    during = [f["stamp"] for f in frames if window[0] <= f["stamp"] < window[1]]
    after = [f["stamp"] for f in frames if f["stamp"] >= window[1]]
    have = [s for s in during if s in refined]

    def figures(stamps: list[int]) -> dict:
        have = [s for s in stamps if s in refined]
        if not have:
            return {}
        est = [conv.msg_to_pose(refined[s].pose.pose) for s in have]
        cov = [np.asarray(refined[s].pose.covariance).reshape(6, 6) for s in have]
        gt = [truth[s] for s in have]
        return {**pose_errors(est, gt), **nees(est, cov, gt)}

    if args.calibrate:
        return print_calibration(during, refined, truth, window[0] - max(f["stamp"] for f in frames
                                                                           if f["stamp"] < window[0]), args)
    if args.trace:
        write_trace(args.trace, [f["stamp"] for f in frames], window, refined, truth)
    inside, later = figures(during), figures(after)
    before = [s for s in refined if s < window[0]]
    reckoned = dead_reckoning(frames, during, (max(before), refined[max(before)]) if before else None, odometry)
    dr = pose_errors(reckoned, [truth[s] for s in during]) if reckoned else {}
    out = {"eval": "outage", "outage_s": args.outage_s, "frames": len(frames),
           "frames_with_pose": sum(f["stamp"] in refined for f in frames), "frames_during": len(during),
           "frames_with_pose_during": len(have),
           "median_translation_m_during": round(inside.get("median_translation_m", float("nan")), 3),
           "median_rotation_deg_during": round(inside.get("median_rotation_deg", float("nan")), 3),
           "noisy_median_translation_m": round(pose_errors([noisy[s] for s in during],
                                                           [truth[s] for s in during])["median_translation_m"], 3),
           "nees_translation_during": round(inside.get("nees_translation", float("nan")), 2),
           "nees_rotation_during": round(inside.get("nees_rotation", float("nan")), 2),
           "odometry": not no_odometry, "offline": args.offline,
           "dead_reckoning_median_translation_m_during": round(dr["median_translation_m"], 3) if dr else None,
           "dead_reckoning_median_rotation_deg_during": round(dr["median_rotation_deg"], 3) if dr else None,
           "median_translation_m_after": round(later.get("median_translation_m", float("nan")), 3),
           "dataset": str(args.dataset), "round": round_name}
    if not args.json:
        print(f"outage of {args.outage_s:g} s: {out['frames_with_pose_during']} of {out['frames_during']} frames "
              f"got a refined pose; median translation {out['median_translation_m_during']} m (the GPS/IMU poses "
              f"withheld: {out['noisy_median_translation_m']} m; odometry alone: "
              f"{out['dead_reckoning_median_translation_m_during']} m), NEES {out['nees_translation_during']} / "
              f"{out['nees_rotation_during']}; after it: "
              f"{out['median_translation_m_after']} m")
    print(json.dumps(out))
    return 0
