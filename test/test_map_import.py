"""The streamed map writer and `dels3d map import` of PCD, PLY and LAS/LAZ surveys with foreign class ids."""

import json
import subprocess
import sys

import laspy
import numpy as np
import plyfile
import pytest
from scipy.spatial import cKDTree

from dels3d_ros.core.labels import DEFAULT_TABLE, LabelMapping
from dels3d_ros.core.map.map_writer import MapWriterConfig, StreamingMapWriter, map_from_files
from dels3d_ros.core.map.semantic_map import MapFormatError, SemanticMap, voxel_downsample
from dels3d_ros.core.synth.simple_world import SimpleWorld

pytestmark = pytest.mark.tools

NAME = {c.name: c.id for c in DEFAULT_TABLE.classes}
# a survey's own class ids (LAS-style numbers), and the mapping a user writes for them
THEIR_IDS = {NAME["car-lane"]: 201, NAME["ped-lane"]: 202, NAME["curb"]: 203, NAME["building"]: 206,
             NAME["light-pole"]: 220, NAME["traffic-sign"]: 221, NAME["plants"]: 205}
CLASS_MAP_YAML = "".join(f"{theirs}: {DEFAULT_TABLE[ours].name}\n" for ours, theirs in THEIR_IDS.items())
UTM = np.array([448_000.0, 4_423_000.0, 30.0])     # a survey in UTM zone 50 (Beijing), metres


@pytest.fixture(scope="module")
def world():
    xyz, labels = SimpleWorld(extent=90.0, num_points=40_000).sample(3)
    keep = np.isin(labels, list(THEIR_IDS))
    return xyz[keep], labels[keep]


def foreign(labels):
    lut = np.zeros(256, np.int64)
    for ours, theirs in THEIR_IDS.items():
        lut[ours] = theirs
    return lut[labels]


def assert_same_tiles(a: SemanticMap, b: SemanticMap):
    assert sorted(a.tiles) == sorted(b.tiles)
    for tid, t in a.tiles.items():
        np.testing.assert_array_equal(t.xyz, b.tiles[tid].xyz, err_msg=tid)
        np.testing.assert_array_equal(t.labels, b.tiles[tid].labels, err_msg=tid)


def test_a_map_streamed_in_chunks_equals_the_map_of_the_whole_cloud(world, tmp_path):
    xyz, labels = world
    xyz = xyz.astype(np.float32).astype(np.float64)        # the map frame's float32 coordinates
    cameras = np.c_[np.linspace(5, 85, 20), np.full(20, 45.0), np.full(20, 1.6)]
    thin_xyz, thin_labels = voxel_downsample(xyz.astype(np.float32), labels, 0.25)
    whole = SemanticMap.from_points(thin_xyz.astype(np.float64), thin_labels, 30.0, camera_positions=cameras)
    with StreamingMapWriter(tmp_path / "map", MapWriterConfig(tile_size=30.0, voxel=0.25),
                            camera_positions=cameras) as writer:
        for part in np.array_split(np.arange(len(labels)), 7):
            writer.add(xyz[part], labels[part])
        written = writer.finish()
    streamed = SemanticMap.load(tmp_path / "map")
    assert written.points == streamed.num_points == whole.num_points < len(labels)
    assert_same_tiles(streamed, whole)
    assert streamed.point_spacing == pytest.approx(whole.point_spacing, abs=1e-5)
    road = [tid for tid in whole.tiles if whole.road_block(tid) is not None]
    assert road and road == [tid for tid in streamed.tiles if streamed.road_block(tid) is not None]
    for tid in road:                 # each tile's gaps closed over its neighbours' cells: the whole grid's
        np.testing.assert_array_equal(streamed.road_block(tid), whole.road_block(tid), err_msg=tid)
    assert streamed.splat_sizes.keys() == whole.splat_sizes.keys()
    for c, size in whole.splat_sizes.items():       # Eq. 2 from a per-tile subsample
        assert streamed.splat_sizes[c] == pytest.approx(size, abs=0.002), DEFAULT_TABLE[c].name
    assert [p.name for p in tmp_path.iterdir()] == ["map"]            # nothing staged left behind


def write_las(path, xyz, ids, offsets):
    header = laspy.LasHeader(point_format=6, version="1.4")
    header.offsets, header.scales = offsets, np.array([0.001, 0.001, 0.001])
    las = laspy.LasData(header)
    las.x, las.y, las.z = xyz.T
    las.classification = ids
    las.write(str(path))


def write_pcd(path, xyz, ids):
    rec = np.zeros(len(xyz), [("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("class_id", "<i4")])
    rec["x"], rec["y"], rec["z"] = xyz.T
    rec["class_id"] = ids
    path.write_bytes(("VERSION 0.7\nFIELDS x y z class_id\nSIZE 8 8 8 4\nTYPE F F F I\nCOUNT 1 1 1 1\n"
                      f"WIDTH {len(xyz)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {len(xyz)}\nDATA binary\n"
                      ).encode() + rec.tobytes())


def write_ply(path, xyz, ids):
    v = np.zeros(len(xyz), [("intensity", "u2"), ("x", "<f8"), ("y", "<f8"), ("z", "<f8"), ("semantic", "<i4")])
    v["x"], v["y"], v["z"] = xyz.T
    v["semantic"] = ids
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")]).write(str(path))


# writer, extension, the label field's name where it is not one `map import` tries by itself
WRITERS = {"laz": (write_las, ".laz", []), "pcd": (write_pcd, ".pcd", ["--label-field", "class_id"]),
           "ply": (write_ply, ".ply", [])}


@pytest.mark.parametrize("kind", sorted(WRITERS))
def test_map_import_of_a_utm_survey_with_its_own_class_ids_gives_back_its_points(kind, world, tmp_path):
    xyz, labels = world
    write, ext, field = WRITERS[kind]
    halves = np.array_split(np.arange(len(labels)), 2)
    files = []
    for k, part in enumerate(halves):           # a survey in two files
        files.append(tmp_path / f"part{k}{ext}")
        if kind == "laz":
            write(files[-1], xyz[part] + UTM, foreign(labels[part]), UTM)
        else:
            write(files[-1], xyz[part] + UTM, foreign(labels[part]))
    (tmp_path / "classes.yaml").write_text(CLASS_MAP_YAML)
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "map", "import", *map(str, files),
                          "--out", str(tmp_path / "map"), "--class-map", str(tmp_path / "classes.yaml"),
                          "--voxel", "0", "--tile-size", "30", *field], capture_output=True, text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    smap = SemanticMap.load(tmp_path / "map")
    got_xyz, got_labels = smap.points()
    assert len(got_labels) == len(labels) and smap.road_grid is not None
    back = np.asarray(got_xyz, np.float64) + smap.origin
    assert smap.origin[0] != 0 and np.abs(got_xyz).max() < 200       # stored small, relative to the origin
    dist, nearest = cKDTree(xyz + UTM).query(back)
    assert dist.max() < 1e-3 and len(np.unique(nearest)) == len(labels)   # LAS's 1 mm scale; each point once
    np.testing.assert_array_equal(got_labels, labels[nearest])            # with its class


def test_map_import_refuses_ids_without_a_mapping_and_leaves_nothing_written(world, tmp_path):
    xyz, labels = world
    ids = foreign(labels)
    ids[:5] = 99
    write_pcd(tmp_path / "a.pcd", xyz, ids)
    mapping = LabelMapping.from_names({k: DEFAULT_TABLE[v].name for v, k in THEIR_IDS.items()}, "classes.yaml")
    with pytest.raises(ValueError, match=r"a.pcd: label ids \[99\] \(5 points\) have no entry in classes.yaml"):
        map_from_files([tmp_path / "a.pcd"], tmp_path / "map", mapping, "class_id", MapWriterConfig(voxel=0.0))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a.pcd"]


def test_map_import_names_a_missing_label_field_and_a_bad_class_map(world, tmp_path):
    xyz, labels = world
    write_ply(tmp_path / "a.ply", xyz, foreign(labels))
    (tmp_path / "bad.yaml").write_text("7: car-lanes\n")
    run = lambda *extra: subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "map", "import",
                                         str(tmp_path / "a.ply"), "--out", str(tmp_path / "map"), *extra],
                                        capture_output=True, text=True, timeout=120)
    res = run("--label-field", "class_id")
    assert res.returncode == 2 and "a.ply: no field 'class_id' (has ['intensity', 'x', 'y', 'z', 'semantic'])" \
        in res.stderr
    res = run("--class-map", str(tmp_path / "bad.yaml"))
    assert res.returncode == 2 and "bad.yaml: 7: 'car-lanes' is not a class name" in res.stderr
    res = run()                                           # their ids taken as ours: 201, 202, ... are not
    assert res.returncode == 2 and "not in the class table" in res.stderr
    assert not (tmp_path / "map").exists()


def test_a_map_without_road_classes_loads_with_the_road_prior_off(world, tmp_path, caplog):
    xyz, labels = world
    walls = labels == NAME["building"]
    write_ply(tmp_path / "walls.ply", xyz[walls], labels[walls])
    written = map_from_files([tmp_path / "walls.ply"], tmp_path / "map", config=MapWriterConfig(voxel=0.1))
    assert written.header.road_grid is None and "no road-class points" in caplog.text
    smap = SemanticMap.load(tmp_path / "map")
    assert smap.road_grid is None and smap.num_points == written.points > 0
    with pytest.raises(FileExistsError, match="exists"):
        map_from_files([tmp_path / "walls.ply"], tmp_path / "map", config=MapWriterConfig(voxel=0.1))
    with pytest.raises(MapFormatError, match=r"walls.las: missing"):
        map_from_files([tmp_path / "walls.las"], tmp_path / "map2")


def test_bench_import_reports_the_importers_time_and_peak_memory_as_json(tmp_path):
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "bench", "import", "--points", "300000",
                          "--window-points", "100000", "--workdir", str(tmp_path / "w"), "--json"],
                         capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    out = json.loads(res.stdout.strip().splitlines()[-1])
    assert out["bench"] == "import" and out["windows"] == 3 and 0 < out["map_points"] <= 300_000
    assert 0 < out["import_peak_rss_mb"] < out["peak_rss_target_mb"] and out["import_s"] > 0
    assert "calibration" in out and (tmp_path / "w/dataset/dataset.yaml").is_file()
