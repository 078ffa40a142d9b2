"""SynthTown's city: its map surveyed chunk by chunk (tile-parallel on Dask), the same however it is cut or run."""

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from dels3d_ros.core.dask_run import dask_map
from dels3d_ros.core.map.semantic_map import SemanticMap
from dels3d_ros.core.synth.city import CityConfig, build_city_map
from dels3d_ros.core.synth.lidar import ScannerConfig
from dels3d_ros.core.synth.world import TownLayout

# two blocks, a coarse scanner: seconds, not minutes
TOWN = CityConfig(TownLayout((2, 1), (60.0, 45.0)),
                  ScannerConfig(line_spacing=1.0, angle_step_deg=2.0, max_range=25.0), tile_size=15.0, chunk_tiles=2)


def in_process(fn, items):
    return map(fn, items)


def assert_same_map(a: Path, b: Path) -> None:
    ma, mb = SemanticMap.load(a), SemanticMap.load(b)
    assert sorted(ma.tiles) == sorted(mb.tiles)
    for tid, t in ma.tiles.items():
        np.testing.assert_array_equal(t.xyz, mb.tiles[tid].xyz, err_msg=tid)
        np.testing.assert_array_equal(t.labels, mb.tiles[tid].labels, err_msg=tid)
        ra, rb = ma.road_block(tid), mb.road_block(tid)
        assert (ra is None and rb is None) or np.array_equal(ra, rb), tid
    assert ma.splat_sizes == mb.splat_sizes


def test_a_citys_tiles_are_one_survey_however_the_city_is_cut_into_chunks(tmp_path):
    quiet = replace(TOWN, scanner=replace(TOWN.scanner, range_noise=0.0))   # the noise is drawn per chunk
    one = build_city_map(replace(quiet, chunk_tiles=1), 0, tmp_path / "one", in_process)
    four = build_city_map(replace(quiet, chunk_tiles=4), 0, tmp_path / "four", in_process)
    assert one["chunks"] > four["chunks"] and one["road_tiles"] == four["road_tiles"] > 0
    # one survey, but for rays that graze an edge (a window's top at the scanner's height): Embree decides
    # those by its BVH, which differs with the region a chunk builds
    assert abs(one["points"] - four["points"]) < 1e-4 * one["points"] and one["points"] > 100_000
    a, b = SemanticMap.load(tmp_path / "one"), SemanticMap.load(tmp_path / "four")
    assert sorted(a.tiles) == sorted(b.tiles)
    same = sum(len({tuple(p) for p in a.tiles[t].xyz.tolist()} & {tuple(p) for p in b.tiles[t].xyz.tolist()})
               for t in a.tiles)
    assert same > (1 - 1e-3) * one["points"]


@pytest.mark.tools          # worker processes
def test_a_city_built_on_dask_workers_equals_one_built_in_process_even_when_a_worker_dies(tmp_path):
    build_city_map(TOWN, 3, tmp_path / "here", in_process)
    marker = tmp_path / "killed"
    run = dask_map("local", 2, "city-chunk")
    victim = TOWN.chunks()[len(TOWN.chunks()) // 2]

    def dies_once(fn, items):
        def task(chunk):
            if chunk == victim and not marker.exists():
                marker.touch()
                os._exit(1)                           # the worker process is lost mid-task
            return fn(chunk)
        return run(task, items)

    build_city_map(TOWN, 3, tmp_path / "dask", dies_once)
    assert marker.exists()
    assert_same_map(tmp_path / "here", tmp_path / "dask")


def test_a_failing_chunk_leaves_no_map_and_names_the_chunk(tmp_path):
    def fails(fn, items):
        for k, chunk in enumerate(items):
            if k == 2:
                raise RuntimeError(f"city-chunk {chunk} failed")
            yield fn(chunk)

    with pytest.raises(RuntimeError, match="city-chunk"):
        build_city_map(TOWN, 0, tmp_path / "map", fails)
    assert list(tmp_path.iterdir()) == []
