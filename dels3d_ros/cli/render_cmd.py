"""`dels3d render`: a label map (and depth) rendered from a map at one pose, for a person to look at."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from .options import parse_size


def add_parser(sub) -> None:
    p = sub.add_parser("render", help="render a label map (and depth) from a map at a pose",
                       description="Render the semantic map at a camera-to-map pose into a colourised label PNG "
                                   "(class ids by the class table's colours) and, with --depth, a 16-bit depth PNG "
                                   "in millimetres next to it.")
    p.add_argument("--map", type=Path, required=True, help="map folder")
    p.add_argument("--pose", required=True, help='camera-to-map pose "x y z qx qy qz qw" (optical frame)')
    p.add_argument("--size", default="608x512", help="WxH (default %(default)s)")
    p.add_argument("--intrinsics", help='"fx fy cx cy" at --size (default: SynthTown\'s camera scaled to --size)')
    p.add_argument("--road-prior", action="store_true", help="move the pose onto the road first (Sec. 4.2)")
    p.add_argument("--depth", action="store_true", help="also write OUT_depth.png (uint16 millimetres)")
    p.add_argument("--out", type=Path, default=Path("label.png"))
    p.set_defaults(func=cmd_render)


def cmd_render(args: argparse.Namespace) -> int:
    import cv2

    from ..core.camera import PinholeCamera
    from ..core.geometry import Pose
    from ..core.labels import DEFAULT_TABLE
    from ..core.map.road_prior import rectify_pose
    from ..core.map.semantic_map import MapFormatError, SemanticMap
    from ..core.render.renderer import renderer_for_map
    from ..core.synth.synthtown import CAMERA

    try:
        w, h = parse_size(args.size)
        v = [float(x) for x in args.pose.replace(",", " ").split()]
        if len(v) != 7:
            raise ValueError(f'--pose needs 7 numbers "x y z qx qy qz qw", got {len(v)}')
        pose = Pose(np.array(v[3:]), np.array(v[:3]))
        if args.intrinsics:
            fx, fy, cx, cy = (float(x) for x in args.intrinsics.replace(",", " ").split())
            cam = PinholeCamera(fx, fy, cx, cy, w, h)
        else:
            cam = CAMERA.scaled(w, h)
        smap = SemanticMap.load(args.map)
    except (ValueError, MapFormatError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    moved = False
    if args.road_prior:
        pose, moved = rectify_pose(pose, smap.road_grid)
    renderer = renderer_for_map(smap)
    result = renderer.render(pose, cam, with_depth=args.depth)
    renderer.release()
    cv2.imwrite(str(args.out), DEFAULT_TABLE.colorize(result.labels)[..., ::-1])
    print(f"wrote {args.out}: {w}x{h}, {result.coverage:.1%} of pixels labelled"
          + (f", pose moved onto the road to {np.round(pose.t, 3).tolist()}" if moved else ""))
    if args.depth:
        depth_path = args.out.with_name(args.out.stem + "_depth.png")
        cv2.imwrite(str(depth_path), np.clip(result.depth * 1000.0, 0, 65535).astype(np.uint16))
        print(f"wrote {depth_path} (uint16 millimetres, 0 = no point)")
    return 0
