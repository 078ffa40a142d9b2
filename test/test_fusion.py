import json
import subprocess
import sys

import numpy as np
import pytest

from dels3d_ros.core.labels import DEFAULT_TABLE
from dels3d_ros.core.map.fusion import ConsistencyFilter, temporal_consistency
from dels3d_ros.core.map.semantic_map import SemanticMap, write_ply

pytestmark = pytest.mark.tools

POLE, ROAD, CAR = (DEFAULT_TABLE.by_name(n).id for n in ("light-pole", "car-lane", "car"))


def round_scan(rng, car_at):
    """Dense samples (well under eps_d apart) of a road patch, a 6 cm thin pole, and a car roof."""
    ground = np.c_[rng.uniform(0, 4, (30000, 2)), np.zeros(30000)]
    a, z = rng.uniform(0, 2 * np.pi, 6000), rng.uniform(0, 5, 6000)
    pole = np.c_[2 + 0.03 * np.cos(a), 2 + 0.03 * np.sin(a), z]
    car = np.c_[rng.uniform([car_at, 0.5], [car_at + 1.0, 1.5], (4000, 2)), np.full(4000, 1.3)]   # its roof
    xyz = np.r_[ground, pole, car].astype(np.float32)
    labels = np.r_[np.full(30000, ROAD), np.full(6000, POLE), np.full(4000, CAR)].astype(np.uint8)
    return xyz, labels


def test_eq1_removes_a_planted_mover_and_keeps_a_thin_static_pole():
    rng = np.random.default_rng(0)
    scans = [round_scan(rng, car_at) for car_at in (0.0, 5.0, 10.0)]   # the car moves between rounds
    xyz, labels, report = temporal_consistency(scans, ConsistencyFilter(delta=0.6, eps_d=0.025))
    assert report.mover_points_removed == report.mover_points_in == 12000
    assert (labels == CAR).sum() == 0
    assert (labels == POLE).sum() > 0.97 * 18000
    assert report.static_points_lost < 0.03 * report.static_points_in


def test_a_mover_parked_in_most_rounds_is_kept_as_eq1_says():
    rng = np.random.default_rng(1)
    scans = [round_scan(rng, car_at) for car_at in (0.0, 0.0, 10.0)]
    _, labels, _ = temporal_consistency(scans, ConsistencyFilter(delta=0.6, eps_d=0.025))
    assert (labels == CAR).sum() > 6000   # seen in 2 of 3 rounds >= 0.6


def test_with_same_class_a_mover_touching_the_road_is_not_confirmed_by_the_road():
    rng = np.random.default_rng(3)
    scans = [round_scan(rng, car_at) for car_at in (0.0, 5.0, 10.0)]
    for k, (xyz, labels) in enumerate(scans):     # a wheel on the road: car points 1 cm above it
        wheel = np.c_[rng.uniform([1 + 5 * k, 0.5], [1.5 + 5 * k, 1.0], (500, 2)), np.full(500, 0.01)]
        scans[k] = (np.r_[xyz, wheel].astype(np.float32), np.r_[labels, np.full(500, CAR)].astype(np.uint8))
    geometric = temporal_consistency(scans, ConsistencyFilter(0.6, 0.05))[1]
    semantic = temporal_consistency(scans, ConsistencyFilter(0.6, 0.05, same_class=True))[1]
    assert (geometric == CAR).sum() > 100          # the paper's Eq. 1: the road of other rounds confirms it
    assert (semantic == CAR).sum() == 0 and (semantic == POLE).sum() > 0.97 * 18000


def test_filter_parameters_are_checked():
    with pytest.raises(ValueError):
        ConsistencyFilter(delta=0.0)
    with pytest.raises(ValueError, match="at least 2"):
        temporal_consistency([round_scan(np.random.default_rng(0), 0.0)])


def test_map_build_command_fuses_ply_rounds_into_a_map(tmp_path):
    rng = np.random.default_rng(2)
    files = []
    for k, car_at in enumerate((0.0, 5.0, 10.0)):
        files.append(tmp_path / f"r{k}.ply")
        write_ply(files[-1], *round_scan(rng, car_at))
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "map", "build", *map(str, files),
                          "--out", str(tmp_path / "map"), "--voxel", "0", "--json"],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    report = json.loads(res.stdout.strip().splitlines()[-1])
    assert report["mover_points_removed"] == 12000
    smap = SemanticMap.load(tmp_path / "map")
    assert CAR not in set(smap.points()[1].tolist()) and smap.road_grid is not None
    bad = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "map", "build", str(files[0]),
                          str(tmp_path / "nope.ply"), "--out", str(tmp_path / "m2")], capture_output=True, text=True)
    assert bad.returncode == 2 and "nope.ply" in bad.stderr


def test_eq1_tile_by_tile_on_dask_workers_is_the_single_process_build_bit_for_bit(tmp_path):
    from dels3d_ros.core.map.fusion_tiles import partition

    rng = np.random.default_rng(4)
    scans = []
    for car_at in (0.0, 2.0, 1.0, 0.0):
        xyz, labels = round_scan(rng, car_at)
        xyz[:, 0] *= 6.0                                   # 24 m across: several 5 m tiles and their edges
        scans.append((xyz, labels))
    filt = ConsistencyFilter(0.6, 0.1)
    tiles = partition(scans, 5.0, filt.eps_d)
    assert len(tiles) > 4 and sum(len(c) for t in tiles.values() for c, _ in t) == sum(len(s[1]) for s in scans)
    files = []
    for k, scan in enumerate(scans):
        files.append(tmp_path / f"r{k}.ply")
        write_ply(files[-1], *scan)
    run = lambda out, *extra: subprocess.run(
        [sys.executable, "-m", "dels3d_ros.cli", "map", "build", *map(str, files), "--out", str(tmp_path / out),
         "--eps-d", "0.1", "--tile-size", "5", "--json", *extra], capture_output=True, text=True, timeout=300)
    one, two = run("one"), run("two", "--scheduler", "local", "--workers", "2")
    assert one.returncode == 0 and two.returncode == 0, (one.stderr, two.stderr[-3000:])
    reports = [json.loads(r.stdout.strip().splitlines()[-1]) for r in (one, two)]
    assert reports[0].pop("eq1_s") > 0 and reports[1].pop("eq1_s") > 0 and reports[0] == reports[1]
    a, b = SemanticMap.load(tmp_path / "one"), SemanticMap.load(tmp_path / "two")
    assert sorted(a.tiles) == sorted(b.tiles)
    for tid in a.tiles:
        np.testing.assert_array_equal(a.tiles[tid].xyz, b.tiles[tid].xyz)
        np.testing.assert_array_equal(a.tiles[tid].labels, b.tiles[tid].labels)
    bad = run("three", "--scheduler", "udp://nowhere")
    assert bad.returncode == 2 and "expected 'local' or tcp://HOST:PORT" in bad.stderr
