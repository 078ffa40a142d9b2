"""`dels3d bag ...`: drive bags from datasets."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("bag", help="write drive bags (rosbag2 + MCAP)")
    bsub = p.add_subparsers(dest="bag_command", required=True, metavar="BAG_COMMAND")
    e = bsub.add_parser(
        "export", help="export one dataset round as a rosbag2/MCAP drive bag",
        description="Write /camera/image_raw, /camera/camera_info, /gnss_imu/pose (ground truth plus the paper's "
                    "simulated GPS/IMU noise, seeded, with the covariance it implies), /ground_truth/pose and "
                    "/ground_truth/labels for every frame of a round.")
    e.add_argument("dataset", type=Path)
    e.add_argument("--round", help="round name (default: the first test round)")
    e.add_argument("--out", type=Path, required=True, help="bag directory to create")
    e.add_argument("--seed", type=int, default=0, help="seed of the GPS/IMU noise (default %(default)s)")
    e.add_argument("--max-translation", type=float, default=7.5, help="noise bound, metres (default %(default)s)")
    e.add_argument("--max-rotation-deg", type=float, default=15.0, help="noise bound, degrees (default %(default)s)")
    add_car_arguments(e)
    e.set_defaults(func=cmd_export)


# issue 22's car: GNSS/INS at 50 Hz, 13 ms off the camera; the camera 1.6 m ahead of base_link and 1.4 m above,
# facing forward and pitched 3 deg down; radial distortion k1 = -0.25; JPEG images
CAR = {"gnss_rate": 50.0, "gnss_offset_ms": 13.0, "camera_mount": "1.6 0 1.4 0.512917 -0.512917 0.486740 -0.486740",
       "distortion": "-0.25 0 0 0 0", "compressed": True}


def add_car_arguments(p) -> None:
    """--gnss-rate, --gnss-offset-ms, --camera-mount, --distortion and --compressed: the drive as a car records
    it."""
    p.add_argument("--car", action="store_true",
                   help="as issue 22's car records it: these options' values unless given: "
                        + ", ".join(f"--{k.replace('_', '-')} {v}" for k, v in CAR.items() if v is not True)
                        + ", --compressed")
    p.add_argument("--gnss-rate", type=float, metavar="HZ",
                   help="GPS/IMU poses a second on their own clock, the frames' noisy poses interpolated to it "
                        "(default: one with every camera frame, with its stamp)")
    p.add_argument("--gnss-offset-ms", type=float, metavar="MS",
                   help="with --gnss-rate: the GPS/IMU clock's stamps this far after the camera's (default 0)")
    p.add_argument("--camera-mount", metavar="'X Y Z QX QY QZ QW'",
                   help="the camera optical frame's pose in base_link (m, unit quaternion): the GPS/IMU poses, the "
                        "odometry and the ground truth are base_link's (default: the camera's own)")
    p.add_argument("--distortion", metavar="'K1 K2 P1 P2 K3'",
                   help="the images distorted by this plumb_bob lens, camera_info's D (its P the ideal camera's K); "
                        "the ground-truth labels stay in the rectified camera (default: none)")
    p.add_argument("--compressed", action="store_true",
                   help="JPEG images on /camera/image_raw/compressed (sensor_msgs/CompressedImage, as "
                        "image_transport's compressed publisher sends them) instead of rgb8 on /camera/image_raw")


def car_recording(args: argparse.Namespace):
    """The CarRecording the arguments ask for; SystemExit naming a bad --camera-mount."""
    from ..core.datasets.bag_export import CarRecording, GnssClock
    from ..core.distortion import Lens
    from ..core.localization.mounting import IDENTITY, Mounting

    if args.car:
        for key, value in CAR.items():
            if getattr(args, key) in (None, False):
                setattr(args, key, value)
    gnss = GnssClock(args.gnss_rate, args.gnss_offset_ms or 0.0) if args.gnss_rate is not None else None
    try:
        mounting = Mounting.from_list([float(v) for v in (args.camera_mount or "").split()] or IDENTITY)
    except ValueError as e:
        raise SystemExit(f"error: --camera-mount {args.camera_mount!r}: {e}") from None
    try:
        lens = Lens("plumb_bob", tuple(float(v) for v in args.distortion.split())) if args.distortion else Lens()
    except ValueError as e:
        raise SystemExit(f"error: --distortion {args.distortion!r}: {e}") from None
    return CarRecording(gnss, mounting, args.compressed, lens)


def cmd_export(args: argparse.Namespace) -> int:
    from ..core.datasets.bag_export import export_round
    from ..core.datasets.format import Dataset, DatasetError
    from ..core.noise import GpsImuNoise

    try:
        dataset = Dataset.load(args.dataset)
        name = args.round or (dataset.split("test") or list(dataset.rounds))[0]
        report = export_round(dataset, name, args.out, args.seed,
                              GpsImuNoise(args.max_translation, args.max_rotation_deg), car=car_recording(args))
    except (DatasetError, FileExistsError, ValueError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {report.path}: {report.frames} frames of {name}, {sum(report.topics.values())} messages")
    return 0
