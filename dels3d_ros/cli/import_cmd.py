"""`dels3d import ...`: bring real datasets into the dels3d formats."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_parser(sub) -> None:
    p = sub.add_parser("import", help="import KITTI-360, ApolloScape, Zpark or a car's rosbag2 recording into the "
                       "dataset and map formats")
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
                        description="Import one road of ApolloScape self-localization, every record of the camera "
                                    "(or --record) a round: pose lines '<image> roll,pitch,yaw,x,y,z' (R = Rz Ry "
                                    "Rx, camera-to-world) sorted by the images' stamps, images, label PNGs where "
                                    "present and Part*.pcd clouds with labels.")
    a.add_argument("root", type=Path, help="ApolloScape root (holds RoadNN/)")
    a.add_argument("--road", type=int, required=True)
    a.add_argument("--record", help="one record folder (default: every record)")
    a.add_argument("--camera", default="Camera_5")
    a.add_argument("--intrinsics", help='"fx fy cx cy" of the camera, pixels (default: from <road>/camera_params)')
    _common(a)
    a.set_defaults(func=cmd_apolloscape)
    z = isub.add_parser("zpark", help="DeLS-3D's Zpark release",
                        description="Import DeLS-3D's Zpark release: every Images/<scene>/<camera> a round "
                                    "(frames in stamp order), camera_pose/ files (x y z roll pitch yaw), "
                                    "semantic_label PNGs by class id or color_v2.lst colour, split/train.txt and "
                                    "val.txt (val is our test split) and the semantic_3D_point clouds, Zpark's "
                                    "class ids mapped to ours. Intrinsics: the release's (fx 1450.317, fy 1451.185, "
                                    "cx 1244.387, cy 1013.146 at 2452 x 2056), scaled to the images' size.")
    z.add_argument("root", type=Path, help="Zpark root (holds Images/, camera_pose/, semantic_label/, split/, ...)")
    z.add_argument("--camera", action="append", choices=("Camera_1", "Camera_2"),
                   help="import only this camera (repeatable; default both)")
    z.add_argument("--intrinsics", help='"fx fy cx cy" at the images\' size, pixels (default: the release\'s)')
    _common(z)
    z.set_defaults(func=cmd_zpark)
    b = isub.add_parser("bag", help="a car's rosbag2 recording (MCAP or sqlite3)",
                        description="Import a car's recording as a round: the camera's images at their own stamps "
                                    "(raw or compressed, rectified through camera_info's lens), the pose topic read "
                                    "at each stamp (interpolated on its own clock, never across a gap) and moved to "
                                    "the camera by /tf_static, the rectified camera as intrinsics, optional labels; "
                                    "with --map's map (e.g. from `dels3d map import`), or --append to a dataset. "
                                    "The poses must be the vehicle's (--base-frame) in the map's frame.")
    b.add_argument("bag", type=Path, help="rosbag2 directory or .mcap file")
    b.add_argument("--map", type=Path, help="the map folder the drive is in (a new dataset needs one)")
    b.add_argument("--name", help="round name (default: the bag's name)")
    b.add_argument("--image-topic", help="sensor_msgs Image or CompressedImage (default: the bag's one image topic)")
    b.add_argument("--camera-info-topic", default="/camera/camera_info")
    b.add_argument("--pose-topic", default="/gnss_imu/pose",
                   help="PoseWithCovarianceStamped, PoseStamped or Odometry of the vehicle (default %(default)s)")
    b.add_argument("--labels-topic", help="mono8 class ids in the rectified camera (default: none)")
    b.add_argument("--labels-from-map", action="store_true",
                   help="label each frame with the map rendered at its recorded pose (for a car without 2D labels: "
                        "the static classes, and the sky where the map leaves the view open above the horizon; "
                        "movers, which the map cannot hold, left void, which the segment CNN's loss ignores); as "
                        "good as the recorded poses are")
    b.add_argument("--base-frame", default="base_link", help="the poses' body frame (default %(default)s)")
    _common(b)
    b.set_defaults(func=cmd_bag)


def _common(p) -> None:
    p.add_argument("--out", type=Path, required=True, help="dataset folder to write")
    p.add_argument("--split", choices=("train", "test"), default="train",
                   help="split of the imported rounds (zpark: from its split lists)")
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


def _intrinsics(text: str | None) -> tuple[float, ...] | None:
    if text is None:
        return None
    try:
        intr = tuple(float(v) for v in text.replace(",", " ").split())
    except ValueError:
        intr = ()
    if len(intr) != 4:
        raise ValueError(f'--intrinsics must be four numbers "fx fy cx cy", got {text!r}')
    return intr


def cmd_apolloscape(args: argparse.Namespace) -> int:
    from ..core.datasets.importers import import_apolloscape

    try:
        intr = _intrinsics(args.intrinsics)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return _run(import_apolloscape, args, root=args.root, road=args.road, intrinsics=intr, record=args.record,
                camera_name=args.camera)


def cmd_bag(args: argparse.Namespace) -> int:
    from ..core.bags import BagError
    from ..core.datasets.bag_import import BagTopics, import_bag
    from ..core.datasets.format import DatasetError
    from ..core.datasets.importers import ImportOptions
    from ..core.map.semantic_map import MapFormatError

    topics = BagTopics(args.image_topic, args.camera_info_topic, args.pose_topic, args.labels_topic, args.base_frame)
    try:
        report = import_bag(args.bag, args.out, args.map, topics,
                            ImportOptions(split=args.split, append=args.append), args.name,
                            labels_from_map=args.labels_from_map)
    except (DatasetError, BagError, MapFormatError, ValueError, OSError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(f"wrote {args.out}: {report.frames} frames, {report.without_pose} images without a pose left out; "
          f"map {report.summary['map']['points']} points")
    return 0


def cmd_zpark(args: argparse.Namespace) -> int:
    from ..core.datasets.importers import ZPARK_CAMERAS, import_zpark

    try:
        intr = _intrinsics(args.intrinsics)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return _run(import_zpark, args, root=args.root, cameras=tuple(args.camera or ZPARK_CAMERAS), intrinsics=intr)
