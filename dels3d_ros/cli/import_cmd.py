"""`dels3d import ...`: bring real datasets into the dels3d formats."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("import", help="import KITTI-360 or ApolloScape data into the dataset and map formats")
    isub = p.add_subparsers(dest="import_command", required=True, metavar="DATASET")
    k = isub.add_parser("kitti360", help="a KITTI-360 sequence",
                        description="Import one KITTI-360 sequence and camera as a round: semantic PLY windows "
                                    "streamed one at a time into the map's tiles (thinned to --voxel, overlaps kept "
                                    "once), cam0_to_world.txt poses, perspective.txt intrinsics, rectified images "
                                    "and data_2d_semantics labels, class ids mapped to ours. Frames without a label "
                                    "are kept for localization (and counted). --append adds another sequence or "
                                    "camera to the same dataset and map.")
    k.add_argument("root", type=Path, help="KITTI-360 root (holds data_3d_semantics/, data_poses/, calibration/)")
    k.add_argument("--seq", type=int, required=True, help="sequence number N of 2013_05_28_drive_N_sync")
    k.add_argument("--camera", choices=("image_00", "image_01"), default="image_00",
                   help="the rectified perspective camera (default %(default)s; image_01 is a round of its own)")
    _common(k)
    k.set_defaults(func=cmd_kitti360)
    a = isub.add_parser("apolloscape", help="an ApolloScape self-localization road",
                        description="Import one road of ApolloScape self-localization: pose.txt lines "
                                    "'<image> roll,pitch,yaw,x,y,z' (R = Rz Ry Rx, camera-to-world), images, "
                                    "label PNGs where present and Part*.pcd clouds with labels.")
    a.add_argument("root", type=Path, help="ApolloScape root (holds RoadNN/)")
    a.add_argument("--road", type=int, required=True)
    a.add_argument("--record", help="record folder (default: the first)")
    a.add_argument("--camera", default="Camera_5")
    a.add_argument("--intrinsics", required=True, help='"fx fy cx cy" of the camera, pixels')
    _common(a)
    a.set_defaults(func=cmd_apolloscape)


def _common(p) -> None:
    p.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    p.add_argument("--split", choices=("train", "test"), default="train", help="split of the imported round")
    p.add_argument("--voxel", type=float, default=0.05, help="map thinning voxel, metres (default %(default)s)")
    p.add_argument("--append", action="store_true",
                   help="add the round to the dataset at --out and its points to that dataset's map")


def _run(fn, args, **kw) -> int:
    from ..core.datasets.format import DatasetError
    from ..core.datasets.importers import ImportOptions

    opts = ImportOptions(split=args.split, map_voxel=args.voxel, append=args.append)
    try:
        summary = fn(out=args.out, opts=opts, **kw)
    except (DatasetError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: map {summary['map']['points']} points in {summary['map']['tiles']} tiles; "
          f"{summary['frames_without_labels']} frames without a label (kept for localization)")
    return 0


def cmd_kitti360(args: argparse.Namespace) -> int:
    from ..core.datasets.importers import import_kitti360

    return _run(import_kitti360, args, root=args.root, seq=args.seq, camera_name=args.camera)


def cmd_apolloscape(args: argparse.Namespace) -> int:
    from ..core.datasets.importers import import_apolloscape

    try:
        intr = tuple(float(v) for v in args.intrinsics.replace(",", " ").split())
        if len(intr) != 4:
            raise ValueError
    except ValueError:
        print(f'error: --intrinsics must be four numbers "fx fy cx cy", got {args.intrinsics!r}', file=sys.stderr)
        return 2
    return _run(import_apolloscape, args, root=args.root, road=args.road, intrinsics=intr, record=args.record,
                camera_name=args.camera)
