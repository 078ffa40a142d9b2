"""SynthTown: the embedded default world. One call writes a whole dataset folder: per-round LiDAR
scans fused into the semantic map by Eq. 1, and per-round camera drives with exact poses, RGB
images and ground-truth labels. Deterministic for a seed: the same files, the same bytes."""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from tqdm import tqdm

from ... import __version__
from ..camera import PinholeCamera
from ..datasets.format import RoundInfo, prepare_round, write_frame, write_meta
from ..map.fusion import ConsistencyFilter, temporal_consistency
from ..map.semantic_map import SemanticMap, voxel_downsample, write_ply
from .camera_render import CameraRenderer, Lighting
from .drive import DriveStyle, camera_poses, ego_lanes, lane_centerline, perimeter_route, serpentine_route
from .lidar import ScannerConfig, scan_round
from .world import MoverCounts, TownLayout, movers_for_round, movers_mesh, static_world

# The paper's network input: 608 x 512, with a ~62 deg horizontal field of view.
CAMERA = PinholeCamera(fx=500.0, fy=500.0, cx=303.5, cy=255.5, width=608, height=512)
STAMP_ORIGIN_NS = 1_700_000_000 * 10**9


@dataclass(frozen=True)
class Preset:
    name: str
    layout: TownLayout
    route: str                     # "perimeter" or "serpentine"
    rounds: int
    train_rounds: int              # the first rounds are train (and build the map), the rest test
    frame_spacing: float           # m between camera frames
    movers: MoverCounts = MoverCounts()
    scanner: ScannerConfig = ScannerConfig()
    # Eq. 1's eps_d must exceed the scan's sample spacing: the paper's 0.025 m assumes survey-grade
    # density, and no two rounds sample the same places, so SynthTown uses 1.5 line spacings, and asks
    # the confirming point to carry the same class (fusion.py).
    fusion: ConsistencyFilter = ConsistencyFilter(0.6, 0.15, same_class=True)
    map_voxel: float = 0.05        # m, the fused map is thinned to one point per voxel
    tile_size: float = 40.0


PRESETS = {
    # three mapping rounds at least: with two, Eq. 1 (delta 0.6) loses whatever a mover hid in either
    "tiny": Preset("tiny", TownLayout((1, 1), (60.0, 45.0)), "perimeter", rounds=4, train_rounds=3,
                   frame_spacing=7.0, movers=MoverCounts(4, 4, 2, 6),
                   scanner=ScannerConfig(line_spacing=0.15, angle_step_deg=0.5),
                   fusion=ConsistencyFilter(0.6, 0.225, same_class=True), map_voxel=0.08, tile_size=30.0),
    "small": Preset("small", TownLayout((2, 2), (90.0, 70.0)), "perimeter", rounds=4, train_rounds=3,
                    frame_spacing=2.0),
    "zpark": Preset("zpark", TownLayout((4, 3), (150.0, 120.0)), "serpentine", rounds=6, train_rounds=4,
                    frame_spacing=7.0, movers=MoverCounts(60, 50, 25, 90),
                    scanner=ScannerConfig(line_spacing=0.2, angle_step_deg=0.5),
                    fusion=ConsistencyFilter(0.6, 0.3, same_class=True), map_voxel=0.08, tile_size=50.0),
}


@dataclass
class RoundPlan:
    info: RoundInfo
    movers: list
    light: Lighting
    style: DriveStyle
    times: np.ndarray = field(repr=False)


def _rng(seed: int, *keys: int) -> np.random.Generator:
    return np.random.default_rng([seed, *keys])


def plan_rounds(preset: Preset, seed: int, centerline: np.ndarray, lanes) -> list[RoundPlan]:
    plans = []
    for r in range(preset.rounds):
        rng = _rng(seed, r, 0)
        style = DriveStyle(speed=float(rng.uniform(6.0, 10.0)), lateral_amplitude=float(rng.uniform(0.1, 0.4)))
        poses, times = camera_poses(centerline, preset.frame_spacing, style, _rng(seed, r, 1))
        stamps = [STAMP_ORIGIN_NS + r * 10_000 * 10**9 + int(round(t * 1e9)) for t in times]
        info = RoundInfo(f"round_{r:02d}", "train" if r < preset.train_rounds else "test",
                         list(range(len(poses))), stamps, poses)
        movers = movers_for_round(preset.layout, preset.movers, int(rng.integers(2**31)), lanes)
        plans.append(RoundPlan(info, movers, Lighting.random(_rng(seed, r, 2)), style, times))
    return plans


def generate(preset: Preset, seed: int, out: Path, show_progress: bool = True) -> dict:
    """Write a SynthTown dataset to `out`; returns the summary also stored in dataset.yaml."""
    out = Path(out)
    static = static_world(preset.layout, seed)
    route = serpentine_route(preset.layout) if preset.route == "serpentine" else perimeter_route(preset.layout)
    centerline = lane_centerline(preset.layout, route)
    plans = plan_rounds(preset, seed, centerline, ego_lanes(preset.layout, route))

    # The map: LiDAR rounds of the training drives, fused by Eq. 1.
    (out / "scans").mkdir(parents=True, exist_ok=True)
    scans = []
    train = [p for p in plans if p.info.split == "train"]
    # disable=None: tqdm shows bars on a terminal only, so CI logs stay readable
    for plan in tqdm(train, desc="lidar rounds", unit="round", disable=None if show_progress else True):
        xyz, labels = scan_round(static, plan.movers, centerline, plan.style.speed, preset.scanner,
                                 _rng(seed, int(plan.info.name[-2:]), 3))
        write_ply(out / "scans" / f"{plan.info.name}.ply", xyz, labels)
        scans.append((xyz, labels))
    xyz, labels, report = temporal_consistency(scans, preset.fusion)
    xyz, labels = voxel_downsample(xyz, labels, preset.map_voxel)
    cameras = np.array([p.t for plan in plans if plan.info.split == "train" for p in plan.info.poses])
    smap = SemanticMap.from_points(xyz, labels, preset.tile_size, camera_positions=cameras)
    smap.save(out / "map")

    renderer = CameraRenderer(static, CAMERA)
    try:
        total = sum(len(p.info.frames) for p in plans)
        bar = tqdm(total=total, desc="camera frames", unit="frame", disable=None if show_progress else True)
        for plan in plans:
            prepare_round(out, plan.info.name)
            noise_rng = _rng(seed, int(plan.info.name[-2:]), 4)
            for frame, pose, t in zip(plan.info.frames, plan.info.poses, plan.times, strict=True):
                rgb, lab = renderer.render(pose, movers_mesh(plan.movers, float(t)), plan.light, noise_rng)
                write_frame(out, plan.info.name, frame, rgb, lab)
                bar.update(1)
        bar.close()
    finally:
        renderer.release()
    summary = {
        "generator": {"command": f"dels3d synth --preset {preset.name} --seed {seed}", "seed": seed,
                      "preset": preset.name, "dels3d_version": __version__},
        "world": {"blocks": list(preset.layout.blocks), "block_size_m": list(preset.layout.block_size),
                  "route": preset.route, "route_length_m": round(float(len(centerline) * 0.25), 1),
                  "static_triangles": int(len(static.triangles))},
        "map": {"points": smap.num_points, "tiles": len(smap.tiles), "voxel_m": preset.map_voxel,
                "fusion": {**asdict(preset.fusion), **report.as_dict()},
                "scanner": asdict(preset.scanner)},
        "lighting": {p.info.name: {k: list(v) if isinstance(v, tuple) else round(v, 4)
                                   for k, v in asdict(p.light).items()} for p in plans},
    }
    write_meta(out, CAMERA, [p.info for p in plans], summary)
    return summary
