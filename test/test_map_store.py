"""The map store: a map folder served from its index with tiles read on demand into a bounded cache."""

import json
import shutil
import subprocess
import sys

import numpy as np
import pytest

from dels3d_ros.core.camera import PinholeCamera
from dels3d_ros.core.geometry import Pose
from dels3d_ros.core.map.map_store import TileWindow, open_map, viewer_cloud
from dels3d_ros.core.map.semantic_map import MapFormatError, SemanticMap, differential_tiles, voxel_downsample
from dels3d_ros.core.render.renderer import ReferenceRenderer, map_splat_table

pytestmark = pytest.mark.tools


def test_an_opened_map_answers_like_the_loaded_one_while_holding_at_most_its_cache(small_map):
    whole = SemanticMap.load(small_map)
    biggest = max(len(t.labels) for t in whole.tiles.values())
    lazy = open_map(small_map, cache_points=2 * biggest)
    assert lazy.tiles.reads == 0 and sorted(lazy.tiles) == sorted(whole.tiles)
    assert lazy.num_points == whole.num_points and lazy.point_spacing == whole.point_spacing
    np.testing.assert_allclose(lazy.bounds()[0][:2], [min(t.cell_bounds(30.0)[0] for t in whole.tiles.values()),
                                                      min(t.cell_bounds(30.0)[1] for t in whole.tiles.values())])
    for center in ((10.0, 10.0), (60.0, 95.0)):
        assert lazy.tiles_in_radius(center, 40.0) == whole.tiles_in_radius(center, 40.0)
        assert differential_tiles(lazy, center, 40.0, ["0_0"]) == differential_tiles(whole, center, 40.0, ["0_0"])
    assert lazy.tiles.reads == 0                          # queries come from the index
    for tid in sorted(whole.tiles):
        np.testing.assert_array_equal(lazy.tiles[tid].xyz, whole.tiles[tid].xyz)
        assert lazy.tiles.held_points <= 2 * biggest
    assert lazy.tiles.reads == len(whole.tiles)
    lazy.tiles[sorted(whole.tiles)[-1]]                   # the most recent is held: no read
    assert lazy.tiles.reads == len(whole.tiles)
    xyz, labels, refused = viewer_cloud(lazy, 1.0, 5000)
    thinned = voxel_downsample(*whole.points(), 1.0)      # tile by tile is the whole map's thinning, strided
    assert 0.8 * 5000 <= len(labels) <= 5000 and refused == []
    assert {tuple(p) for p in xyz.tolist()} <= {tuple(p) for p in thinned[0].tolist()}
    held = {tuple(np.floor(p[:2] / 30.0).astype(int)) for p in xyz}
    assert len(held) == len(whole.tiles)                  # every tile has its share: the cloud covers the map


def test_a_truncated_tile_is_refused_once_and_the_window_renders_without_it(small_map, tmp_path):
    path = tmp_path / "map"
    shutil.copytree(small_map, path)
    lazy = open_map(path)
    victim = lazy.tiles_in_radius((60.0, 60.0), 10.0)[0]
    file = lazy.entries[victim].file
    file.write_bytes(file.read_bytes()[:200])
    with pytest.raises(MapFormatError, match=file.name):
        lazy.tiles[victim]
    with pytest.raises(MapFormatError, match=file.name):   # remembered, not read again
        lazy.tiles[victim]
    assert victim in lazy.tiles.refused
    window = TileWindow(lazy, ReferenceRenderer(map_splat_table(lazy)), radius=40.0)
    pose = Pose.from_euler(-np.pi / 2, 0.0, -np.pi / 2, [60.0, 60.0, 1.6])      # looking along +x
    window.render(pose, PinholeCamera(60.0, 60.0, 32.0, 24.0, 64, 48))
    assert victim not in window.loaded and window.loaded == set(lazy.tiles_in_radius((60.0, 60.0), 40.0)) - {victim}
    far = Pose(pose.q, np.array([5.0, 5.0, 1.6]))
    window.render(far, PinholeCamera(60.0, 60.0, 32.0, 24.0, 64, 48))
    assert window.loaded == set(lazy.tiles_in_radius((5.0, 5.0), 40.0)) - {victim}


def test_bench_memory_reports_each_map_holding_nodes_resident_memory(small_map):
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "bench", "memory", str(small_map), "--settle-s",
                          "0", "--json"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["map_points"] == SemanticMap.load(small_map).num_points
    for node in ("map_server", "pose_cnn"):
        assert 50 < out[node]["rss_mb"] < 4096 and out[node]["up_s"] > 0


def test_a_map_too_large_to_hold_is_rendered_and_road_rectified_around_each_pose_as_the_whole_one(small_map):
    from dels3d_ros.core.map.map_store import RoadWindow, load_map, road_prior
    from dels3d_ros.core.render.renderer import renderer_for_map

    whole, lazy = load_map(small_map), load_map(small_map, whole_points=0)
    assert not whole.entries and lazy.entries and lazy.tiles.reads == 0
    held, window = renderer_for_map(whole), renderer_for_map(lazy)
    assert isinstance(window, TileWindow)
    cam = PinholeCamera(60.0, 60.0, 32.0, 24.0, 64, 48)
    rng = np.random.default_rng(0)
    try:
        for x, y, yaw in zip(rng.uniform(10, 110, 8), rng.uniform(10, 110, 8), rng.uniform(-3, 3, 8), strict=True):
            pose = Pose.from_euler(-np.pi / 2, 0.0, -np.pi / 2 + yaw, [x, y, 1.6])
            # the window's 150 m holds all of this 120 m map: the same label map
            np.testing.assert_array_equal(window.render(pose, cam).labels, held.render(pose, cam).labels)
    finally:
        held.release()
        window.release()
    grid, around = road_prior(whole), road_prior(lazy)
    assert isinstance(around, RoadWindow) and around.held == set()
    for xy in rng.uniform(0, 120, (60, 2)):
        t = np.array([*xy, 1.5])
        np.testing.assert_array_equal(around.move_onto_road(t)[0], grid.move_onto_road(t)[0])
    assert around.held == set(lazy.tiles_in_radius(xy, 150.0))
