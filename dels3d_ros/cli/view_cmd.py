"""`dels3d view`: the viewer node in this process, serving the running graph to the Foxglove app."""

from __future__ import annotations

import argparse
import json


def add_parser(sub) -> None:
    p = sub.add_parser("view", help="serve the running graph live to the Foxglove app (WebSocket)",
                       description="Serve the graph's topics (camera, label maps as colour images, segmentation "
                                   "overlay, map cloud, poses, the refined path, diagnostics) over the Foxglove "
                                   "WebSocket protocol until Ctrl-C. In the Foxglove app: Open connection -> "
                                   "Foxglove WebSocket -> ws://localhost:8765. Run it beside `dels3d stack` or "
                                   "`make demo` with the same ROS_DOMAIN_ID. Recordings (MCAP) open in Foxglove "
                                   "as they are.")
    p.add_argument("--host", default="127.0.0.1", help="listen address (0.0.0.0 to serve other machines)")
    p.add_argument("--port", type=int, default=8765, help="WebSocket port (default %(default)s)")
    p.add_argument("--topics", nargs="+", help="topics to serve (default: the graph's)")
    p.add_argument("--layout", action="store_true",
                   help="print the path of the Foxglove layout shipped for these topics (3D view of the map, path "
                        "and poses with TF; camera, label maps and segmentation; the refined pose's standard "
                        "deviations; diagnostics), then exit; import it in Foxglove: Layouts -> Import from file")
    p.set_defaults(func=cmd_view)


def cmd_view(args: argparse.Namespace) -> int:
    from ..nodes.runner import run_node
    from ..nodes.viewer import LAYOUT, Viewer

    if args.layout:
        print(LAYOUT)
        return 0

    ros_args = ["--ros-args", "-p", f"host:={args.host}", "-p", f"port:={args.port}"]
    if args.topics:
        ros_args += ["-p", f"topics:={json.dumps(args.topics)}"]
    return run_node(Viewer, ros_args)
