"""SynthTown `city`: kilometres of SynthTown blocks, its map made tile-parallel on Dask in constant memory.

The town's map needs every round in one process (Eq. 1 compares them); a city's cannot. So the city is surveyed
once, with no movers (nothing for Eq. 1 to remove), and cut into chunks of chunk_tiles x chunk_tiles tiles. A
chunk's task builds the streets within the scanner's range of it (each street from its own generator:
world.static_world's region), drives the mapping van along every street lane there, keeps the hits that fall in
the chunk, and writes the chunk's tiles and spilled road cells straight into the staged map folder. Profiles lie
on a grid of the street's own arc length and no hit lies further than max_range from its van, so the tiles are
those of one survey of the whole city, whatever the chunking; nothing is held but a chunk. The client only
gathers the index, closes the road blocks over their neighbours and renames the folder into place.

A camera drive (the test round) goes across the city and back along two neighbouring streets.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np
from scipy.spatial import cKDTree

from ..geometry import Pose
from ..map.map_writer import (
    MapWriterConfig,
    add_distances,
    move_into_place,
    spill_road_cells,
    write_header,
)
from ..map.road_prior import road_cells
from ..map.semantic_map import road_block_cells, split_into_tiles, voxel_downsample, write_tile
from .lidar import ScannerConfig, raycast_scene, scan_profiles, van_directions
from .mesh import Mesh
from .world import LANE_OFFSET, TownLayout, static_world

# A van on a street meets the odd surface at its own scanner (a neighbouring street's object): hits there are kept
# or not depending on which objects a chunk built, so the blind zone a real scanner has keeps chunks consistent.
MIN_RANGE = 1.0
CAMERA_HEIGHT = 1.6          # m, the camera positions that set Eq. 2's splat sizes: the van's path, this high


@dataclass(frozen=True)
class CityConfig:
    layout: TownLayout = TownLayout((14, 16), (150.0, 125.0))        # 2.1 x 2.0 km
    # one profile every 0.5 m: 1.4 x 10^8 points (small's van samples every 0.1 m, each street three times)
    scanner: ScannerConfig = ScannerConfig(line_spacing=0.5, angle_step_deg=0.5, max_range=60.0)
    tile_size: float = 50.0
    chunk_tiles: int = 5         # a task's square of tiles
    voxel: float = 0.05
    frame_spacing: float = 10.0  # m between the test drive's camera frames
    writer: MapWriterConfig = field(init=False)

    def __post_init__(self) -> None:
        object.__setattr__(self, "writer", MapWriterConfig(tile_size=self.tile_size, voxel=self.voxel))

    @property
    def chunk_size(self) -> float:
        return self.tile_size * self.chunk_tiles

    def chunks(self) -> list[tuple[int, int]]:
        """(cx, cy) of every chunk the city's streets and their sides reach."""
        m = 0.8 * min(self.layout.block_size) + 60.0      # static_world's ground margin
        w, h = self.layout.extent
        lo = np.floor(np.array([-m, -m]) / self.chunk_size).astype(int)
        hi = np.floor(np.array([w + m, h + m]) / self.chunk_size).astype(int)
        return [(cx, cy) for cx in range(lo[0], hi[0] + 1) for cy in range(lo[1], hi[1] + 1)]


@dataclass(frozen=True)
class ChunkResult:
    index: list[dict]                           # write_tile's entries
    distances: dict[int, tuple[float, int]]     # Eq. 2's sums
    rays: int


def street_lanes(layout: TownLayout) -> list[tuple[np.ndarray, np.ndarray]]:
    """Every street's right lane (start, unit direction), both ways, so both sides are seen from nearby."""
    out = []
    for seg in layout.segments():
        a, d = np.array(seg.a, np.float64), seg.direction[:2]
        right = np.array([d[1], -d[0]])
        out.append((a + LANE_OFFSET * right, d, seg.length))
        out.append((np.array(seg.b) - LANE_OFFSET * right, -d, seg.length))
    return out


def survey_chunk(config: CityConfig, seed: int, chunk: tuple[int, int], stage: Path) -> ChunkResult:
    """One chunk's tiles of the city's survey, written to stage/tiles, its road cells to stage/road-spill."""
    size, reach = config.chunk_size, config.scanner.max_range
    x0, y0 = chunk[0] * size, chunk[1] * size
    region = (x0 - reach, y0 - reach, x0 + size + reach, y0 + size + reach)
    mesh = static_world(config.layout, seed, region)
    scene = raycast_scene(mesh)
    van_dirs = van_directions(config.scanner)
    spacing = config.scanner.line_spacing
    pts, labs, cams, rays = [], [], [], 0
    for k, (start, d, length) in enumerate(street_lanes(config.layout)):
        s = np.arange(0.0, length, spacing)                     # the street's own profile grid
        xy = start + s[:, None] * d
        near = np.all((xy >= np.array(region[:2])) & (xy <= np.array(region[2:])), axis=1)
        if not near.any():
            continue
        rng = np.random.default_rng([seed, 2, k, chunk[0] + 2**16, chunk[1] + 2**16])     # seeds are >= 0
        xy = xy[near]
        cams.append(xy[:: max(1, int(2.0 / spacing))])
        for part in np.array_split(np.arange(len(xy)), max(1, len(xy) // 50)):   # ~65 000 rays a cast
            p, lab = scan_profiles(mesh, scene, Mesh.empty(), xy[part], np.tile(d, (len(part), 1)), van_dirs,
                                   config.scanner, rng, MIN_RANGE)
            pts.append(p)
            labs.append(lab)
            rays += len(part) * len(van_dirs)
    if not pts:
        return ChunkResult([], {}, 0)
    xyz = np.concatenate(pts).astype(np.float32)
    labels = np.concatenate(labs)
    cell = np.floor(xyz[:, :2] / config.tile_size)        # split_into_tiles' own cells, so no tile leaves the chunk
    lo = np.array(chunk) * config.chunk_tiles
    mine = np.all((cell >= lo) & (cell < lo + config.chunk_tiles), axis=1)
    xyz, labels = voxel_downsample(xyz[mine], labels[mine], config.voxel)
    if not len(labels):
        return ChunkResult([], {}, rays)
    cameras = cKDTree(np.c_[np.concatenate(cams), np.full(sum(map(len, cams)), CAMERA_HEIGHT)])
    index, distances = [], {}
    n = road_block_cells(config.tile_size, config.writer.road_resolution)
    part = f".{chunk[0]}_{chunk[1]}"
    for tile in split_into_tiles(xyz, labels, config.tile_size).values():
        index.append(write_tile(stage, tile, config.tile_size))
        spill_road_cells(stage / "road-spill", road_cells(tile.xyz, tile.labels, config.writer.classes,
                                                          config.writer.road_resolution), n, part)
        add_distances(distances, tile, cameras, config.writer.splat_samples_per_tile)
    return ChunkResult(index, distances, rays)


def build_city_map(config: CityConfig, seed: int, out: Path, run_chunks, progress=lambda done, total: None) -> dict:
    """The city's map folder at `out`, its chunks computed by run_chunks(fn, chunks) (an iterator of results in
    any order: a Dask cluster's, or map()); nothing is at `out` unless every chunk succeeded."""
    import shutil
    import tempfile

    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    stage = Path(tempfile.mkdtemp(prefix=f".{out.name}.partial-", dir=out.parent))
    try:
        (stage / "tiles").mkdir()
        (stage / "road-spill").mkdir()
        chunks = config.chunks()
        index, distances, rays = [], {}, 0
        for k, result in enumerate(run_chunks(lambda c: survey_chunk(config, seed, c, stage), chunks)):
            index += result.index
            rays += result.rays
            for c, (total, count) in result.distances.items():
                t0, n0 = distances.get(c, (0.0, 0))
                distances[c] = (t0 + total, n0 + count)
            progress(k + 1, len(chunks))
        sizes_of = {e["id"]: e["points"] for e in index}
        header = write_header(stage, index, sizes_of, distances, config.writer, np.zeros(3))
        move_into_place(stage, out)
    except BaseException:
        shutil.rmtree(stage, ignore_errors=True)
        raise
    return {"points": int(sum(sizes_of.values())), "tiles": len(index), "chunks": len(chunks), "rays": int(rays),
            "road_tiles": sum("road" in e for e in index), "point_spacing": round(header.point_spacing, 4)}


def drive_route(config: CityConfig) -> list[tuple[int, int]]:
    """Grid nodes of the test drive: east along the middle street, back west along the next one."""
    nx, ny = config.layout.blocks
    j = ny // 2
    return [(i, j) for i in range(nx + 1)] + [(i, j + 1) for i in range(nx, -1, -1)]


def drive_corridor(config: CityConfig, margin: float = 200.0) -> tuple[float, float, float, float]:
    """The region of the city the test drive's camera sees (its images are rendered from this much)."""
    by = config.layout.block_size[1]
    j = config.layout.blocks[1] // 2
    return (-margin, j * by - margin, config.layout.extent[0] + margin, (j + 1) * by + margin)


def drive_poses(config: CityConfig, seed: int) -> tuple[list[Pose], np.ndarray]:
    from .drive import DriveStyle, camera_poses, lane_centerline

    centerline = lane_centerline(config.layout, drive_route(config))
    return camera_poses(centerline, config.frame_spacing, DriveStyle(), np.random.default_rng([seed, 3]))


def generate_city(config: CityConfig, seed: int, out: Path, run_chunks, show_progress: bool = True) -> dict:
    """A city dataset at `out`: the map (build_city_map) and the test drive's frames; the summary."""
    from tqdm import tqdm

    from ... import __version__
    from ..datasets.format import RoundInfo, prepare_round, write_frame, write_meta
    from .camera_render import CameraRenderer, Lighting
    from .synthtown import CAMERA, STAMP_ORIGIN_NS

    out = Path(out)
    with tqdm(desc="city map chunks", unit="chunk", disable=None if show_progress else True) as bar:
        def progress(done: int, total: int) -> None:
            bar.total = total
            bar.update(done - bar.n)
        summary_map = build_city_map(config, seed, out / "map", run_chunks, progress)
    poses, times = drive_poses(config, seed)
    info = RoundInfo("round_00", "test", list(range(len(poses))),
                     [STAMP_ORIGIN_NS + int(round(t * 1e9)) for t in times], poses)
    renderer = CameraRenderer(static_world(config.layout, seed, drive_corridor(config)), CAMERA)
    try:
        prepare_round(out, info.name)
        light, noise = Lighting.random(np.random.default_rng([seed, 4])), np.random.default_rng([seed, 5])
        for frame, pose in tqdm(zip(info.frames, poses, strict=True), total=len(poses), desc="camera frames",
                                unit="frame", disable=None if show_progress else True):
            rgb, lab = renderer.render(pose, Mesh.empty(), light, noise)
            write_frame(out, info.name, frame, rgb, lab)
    finally:
        renderer.release()
    nx, ny = config.layout.blocks
    summary = {
        "generator": {"command": f"dels3d synth --preset city --seed {seed} --blocks {nx} {ny}", "seed": seed,
                      "preset": "city",
                      "dels3d_version": __version__},
        "world": {"blocks": list(config.layout.blocks), "block_size_m": list(config.layout.block_size),
                  "route": "across and back", "route_length_m": round(float(np.sum(np.linalg.norm(
                      np.diff([p.t[:2] for p in poses], axis=0), axis=1))), 1)},
        "map": {**summary_map, "voxel_m": config.voxel, "scanner": asdict(config.scanner)},
    }
    write_meta(out, CAMERA, [info], summary)
    return summary
