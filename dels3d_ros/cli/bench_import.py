"""`dels3d bench import`: the KITTI-360 importer's time and peak memory on a sequence written at scale in the
release's layout (core/datasets/layouts.py): a 26 m wide street with facades and poles along x, in windows."""

from __future__ import annotations

import argparse
import resource
import shutil
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import yaml

from .bench_common import machine_info, print_result, progress

WINDOW_M = 100.0          # metres of street per window
OVERLAP_M = 2.0           # each window reaches this far into the next, as the release's do
FRAMES_WITH_IMAGES = 5


def add_parser(bsub) -> None:
    b = bsub.add_parser("import", help="KITTI-360 import of a large sequence: time and peak memory",
                        description="Write a KITTI-360-layout sequence of --points points in windows of "
                                    "--window-points (a street along x), import it with `dels3d import kitti360` "
                                    "in a child process and report its wall time and peak RSS.")
    b.add_argument("--points", type=int, default=100_000_000)
    b.add_argument("--window-points", type=int, default=5_000_000)
    b.add_argument("--voxel", type=float, default=0.05, help="the import's thinning voxel, metres")
    b.add_argument("--workdir", type=Path, help="where the sequence and dataset are written (default: a temporary "
                   "folder, removed after)")
    b.add_argument("--json", action="store_true", help="print only progress to stderr and the JSON object")
    b.set_defaults(func=cmd_bench_import)


def street_window(k: int, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """Window k of the street: n points over x in [k * WINDOW_M, (k + 1) * WINDOW_M + OVERLAP_M), KITTI-360 ids."""
    x0, length = k * WINDOW_M, WINDOW_M + OVERLAP_M
    parts = [  # (KITTI-360 id, share of the points, y range, z range): road, sidewalks, facades, poles
        (7, 0.40, (-10.0, 10.0), (0.0, 0.0)), (8, 0.06, (10.0, 13.0), (0.15, 0.15)),
        (8, 0.06, (-13.0, -10.0), (0.15, 0.15)), (11, 0.23, (15.0, 15.0), (0.0, 12.0)),
        (11, 0.23, (-15.0, -15.0), (0.0, 12.0)), (17, 0.02, (12.0, 12.2), (0.0, 6.0))]
    xyz, ids = [], []
    for kid, share, (y0, y1), (z0, z1) in parts:
        m = int(n * share)
        pts = np.c_[rng.uniform(x0, x0 + length, m), rng.uniform(y0, y1, m), rng.uniform(z0, z1, m)]
        if kid == 17:                                 # poles every 20 m
            pts[:, 0] = x0 + rng.integers(0, int(length // 20) + 1, m) * 20.0 + rng.uniform(0, 0.2, m)
        xyz.append(pts)
        ids.append(np.full(m, kid, np.int32))
    return np.concatenate(xyz).astype(np.float32), np.concatenate(ids)


def write_street(root: Path, points: int, window_points: int, seed: int = 0) -> dict:
    import cv2

    from ..core.datasets.layouts import kitti360_sequence, write_kitti360_windows

    windows = max(1, -(-points // window_points))
    name = kitti360_sequence(0)
    (root / "calibration").mkdir(parents=True)
    (root / "calibration/perspective.txt").write_text("S_rect_00: 64 32\nP_rect_00: 40 0 31.5 0 0 40 15.5 0 0 0 1 0\n")
    looking_along_x = np.array([[0.0, 0, 1], [-1, 0, 0], [0, -1, 0]])    # optical frame: z forward, y down
    frames = int(windows * WINDOW_M)                                    # one a metre
    (root / "data_poses" / name).mkdir(parents=True)
    (root / "data_poses" / name / "cam0_to_world.txt").write_text("".join(
        f"{f} " + " ".join(f"{v:.6f}" for v in np.r_[np.c_[looking_along_x, [f, 0.0, 1.6]], [[0, 0, 0, 1]]].ravel())
        + "\n" for f in range(frames)))
    images = root / "data_2d_raw" / name / "image_00/data_rect"
    images.mkdir(parents=True)
    for f in range(FRAMES_WITH_IMAGES):
        cv2.imwrite(str(images / f"{f:010d}.png"), np.full((32, 64, 3), 100, np.uint8))
    rng = np.random.default_rng(seed)
    sizes = [min(window_points, points - k * window_points) for k in range(windows)]
    t0 = time.perf_counter()
    written = write_kitti360_windows(root, 0, (street_window(k, n, rng) for k, n in enumerate(sizes)))
    return {"windows": written, "frames": frames, "write_s": round(time.perf_counter() - t0, 1),
            "input_bytes": sum(p.stat().st_size for p in (root / "data_3d_semantics").rglob("*.ply"))}


def cmd_bench_import(args: argparse.Namespace) -> int:
    work = Path(args.workdir or tempfile.mkdtemp(prefix="dels3d-bench-import-"))
    try:
        progress(f"bench import: writing a KITTI-360 sequence of {args.points} points into {work} ...")
        layout = write_street(work / "KITTI-360", args.points, args.window_points)
        progress(f"  {layout['windows']} windows, {layout['input_bytes'] / 1e9:.2f} GB in {layout['write_s']} s; "
                 "importing ...")
        t0 = time.perf_counter()
        res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "import", "kitti360", str(work / "KITTI-360"),
                              "--seq", "0", "--out", str(work / "dataset"), "--voxel", str(args.voxel)],
                             stdout=subprocess.PIPE, text=True)
        import_s = time.perf_counter() - t0
        if res.returncode != 0:
            print(f"error: the import failed (exit {res.returncode}): {res.stdout}", file=sys.stderr)
            return 1
        rss_mb = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024.0
        meta = yaml.safe_load((work / "dataset/dataset.yaml").read_text())
    finally:
        if args.workdir is None:
            shutil.rmtree(work, ignore_errors=True)
    result = {"bench": "import", "dataset": "KITTI-360 layout (street_window)", "points": args.points,
              "window_points": args.window_points, "voxel": args.voxel, **layout,
              "import_s": round(import_s, 1), "import_peak_rss_mb": round(rss_mb, 1), "peak_rss_target_mb": 4096,
              "map_points": meta["map"]["points"], "map_tiles": meta["map"]["tiles"], **machine_info()}
    print_result(result, args.json)
    return 0
