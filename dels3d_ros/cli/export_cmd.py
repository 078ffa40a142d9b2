"""`dels3d export tum`: a pose topic of a recording as a TUM trajectory file (read and written by evo)."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("export", help="recordings in other tools' formats")
    esub = p.add_subparsers(dest="export_format", required=True, metavar="FORMAT")
    t = esub.add_parser("tum", help="a pose topic as a TUM trajectory (timestamp tx ty tz qx qy qz qw)",
                        description="Read a pose topic (PoseWithCovarianceStamped, PoseStamped, Odometry ...) of a "
                                    "rosbag2 recording with evo and write it in the TUM text format, the header stamp "
                                    "in seconds. evo reads the recording directly too: evo_ape bag2 RECORDING "
                                    "/ground_truth/pose /dels3d/pose/refined.")
    t.add_argument("recording", type=Path, help="rosbag2 folder (metadata.yaml + MCAP), e.g. data/demo/recording")
    t.add_argument("--topic", default="/dels3d/pose/refined", help="pose topic (default %(default)s)")
    t.add_argument("--out", type=Path, help="file to write (default: standard output)")
    t.set_defaults(func=cmd_export_tum)


def cmd_export_tum(args: argparse.Namespace) -> int:
    from evo.tools import file_interface
    from rosbags.rosbag2 import Reader

    try:
        with Reader(args.recording) as reader:
            traj = file_interface.read_bag_trajectory(reader, args.topic)
    except (file_interface.FileInterfaceException, OSError, ValueError) as e:
        print(f"error: {args.recording}: {e}", file=sys.stderr)
        return 2
    file_interface.write_tum_trajectory_file(args.out or sys.stdout, traj)
    if args.out:
        print(f"wrote {args.out}: {traj.num_poses} poses of {args.topic}", file=sys.stderr)
    return 0
