"""Importers on fixtures that follow each dataset's published layout exactly."""

import json
import shutil
import subprocess
import sys
from pathlib import Path

import cv2
import numpy as np
import plyfile
import pytest
from cli_in_process import dels3d
from scipy.spatial import cKDTree

from dels3d_ros.core.datasets.format import Dataset, DatasetError
from dels3d_ros.core.datasets.importers import ImportOptions, import_apolloscape, import_kitti360, import_zpark
from dels3d_ros.core.datasets.layouts import (
    kitti360_ids,
    source_ids,
    write_apolloscape_layout,
    write_kitti360_layout,
    write_zpark_layout,
)
from dels3d_ros.core.geometry import Pose
from dels3d_ros.core.labels import APOLLOSCAPE_TO_NAME, DEFAULT_TABLE, KITTI360_TO_NAME, ZPARK_TO_NAME, LabelMapping
from dels3d_ros.core.map.semantic_map import SemanticMap
from dels3d_ros.core.training.seg_frames import SegFrames

pytestmark = pytest.mark.tools

SEQ = "2013_05_28_drive_0003_sync"
NAME = {c.name: c.id for c in DEFAULT_TABLE.classes}
# The KITTI-360 semantic PLY record: '=fffBBBiiBf' (x y z, rgb, semantic, instanceId, isVisible, confidence)
KITTI_PLY = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"),
             ("semantic", "<i4"), ("instanceId", "<i4"), ("isVisible", "u1"), ("confidence", "<f4")]


def kitti_window(path, xyz, semantic):
    v = np.zeros(len(xyz), KITTI_PLY)
    v["x"], v["y"], v["z"] = xyz.T
    v["semantic"] = semantic
    v["isVisible"] = 1
    v["confidence"] = 1.0
    path.parent.mkdir(parents=True, exist_ok=True)
    plyfile.PlyData([plyfile.PlyElement.describe(v, "vertex")], byte_order="<").write(str(path))


@pytest.fixture
def kitti_root(tmp_path):
    root = tmp_path / "KITTI-360"
    (root / "calibration").mkdir(parents=True)
    (root / "calibration/perspective.txt").write_text(
        "image_00: kitti360_rect\nS_rect_00: 6.400000e+01 3.200000e+01\n"
        "P_rect_00: 4.000000e+01 0.000000e+00 3.150000e+01 0.000000e+00 0.000000e+00 4.000000e+01 "
        "1.550000e+01 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0.000000e+00\n"
        "R_rect_00: 1 0 0 0 1 0 0 0 1\n")
    poses = root / "data_poses" / SEQ
    poses.mkdir(parents=True)
    lines = []
    for f in (3, 4, 5, 6):
        m = Pose.from_euler(0.0, 0.0, 0.1 * f, [f * 1.0, 2.0, 1.7]).as_matrix()
        lines.append(f"{f} " + " ".join(f"{v:.9f}" for v in m.ravel()))
    (poses / "cam0_to_world.txt").write_text("\n".join(lines) + "\n")
    rng = np.random.default_rng(0)
    road = np.c_[rng.uniform(0, 10, (500, 2)), np.zeros(500)]
    car = rng.uniform([4, 4, 0], [6, 5, 1.5], (200, 3))
    static = root / "data_3d_semantics/train" / SEQ / "static"
    kitti_window(static / "0000000000_0000000004.ply", np.r_[road[:300], car], np.r_[np.full(300, 7), np.full(200, 26)])
    kitti_window(static / "0000000004_0000000006.ply", road[200:], np.full(300, 7))    # 100 points overlap
    raw = root / "data_2d_raw" / SEQ / "image_00"
    (raw / "data_rect").mkdir(parents=True)
    sem = root / "data_2d_semantics/train" / SEQ / "image_00/semantic"
    sem.mkdir(parents=True)
    for f in (3, 4, 5):   # frame 6 has a pose but no image
        cv2.imwrite(str(raw / "data_rect" / f"{f:010d}.png"), np.full((32, 64, 3), 20 * f, np.uint8))
        ids = np.full((32, 64), 23, np.uint8)
        ids[16:] = 7
        ids[20:, 10:20] = 26
        cv2.imwrite(str(sem / f"{f:010d}.png"), ids)
    (raw / "timestamps.txt").write_text("".join(f"2013-05-28 08:46:{f:02d}.904295167\n" for f in range(8)))
    return root


def test_kitti360_import_maps_poses_intrinsics_labels_and_dedups_windows(kitti_root, tmp_path):
    summary = import_kitti360(kitti_root, 3, tmp_path / "out", ImportOptions(map_voxel=0.0, show_progress=False))
    ds = Dataset.load(tmp_path / "out")
    r = ds.rounds[SEQ]
    assert r.frames == [3, 4, 5]
    np.testing.assert_allclose(r.poses[1].as_matrix(), Pose.from_euler(0, 0, 0.4, [4.0, 2.0, 1.7]).as_matrix(),
                               atol=1e-8)
    assert (ds.camera.fx, ds.camera.cx, ds.camera.width, ds.camera.height) == (40.0, 31.5, 64, 32)
    assert r.stamps_ns[0] == 1369730763 * 10**9 + 904295167
    lab = ds.labels(SEQ, 4)
    assert lab[0, 0] == NAME["sky"] and lab[17, 0] == NAME["car-lane"] and lab[25, 15] == NAME["car"]
    assert np.array_equal(ds.image(SEQ, 5), np.full((32, 64, 3), 100, np.uint8))
    smap = SemanticMap.load(tmp_path / "out/map")
    assert smap.num_points == 700 == summary["map"]["points"]          # 800 points, 100 duplicated
    assert set(np.unique(smap.points()[1]).tolist()) == {NAME["car-lane"], NAME["car"]}


def test_kitti360_bad_pose_line_is_named(kitti_root, tmp_path):
    path = kitti_root / "data_poses" / SEQ / "cam0_to_world.txt"
    path.write_text(path.read_text() + "7 1 2 3\n")
    with pytest.raises(DatasetError, match=r"cam0_to_world.txt:5: expected frame \+ 16 values"):
        import_kitti360(kitti_root, 3, tmp_path / "out", ImportOptions(show_progress=False))


def write_pcd(path, xyz, labels, binary):
    header = ("# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS x y z label\nSIZE 4 4 4 4\n"
              f"TYPE F F F U\nCOUNT 1 1 1 1\nWIDTH {len(xyz)}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\n"
              f"POINTS {len(xyz)}\nDATA {'binary' if binary else 'ascii'}\n")
    if binary:
        rec = np.zeros(len(xyz), [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("label", "<u4")])
        rec["x"], rec["y"], rec["z"] = xyz.T
        rec["label"] = labels
        path.write_bytes(header.encode() + rec.tobytes())
    else:
        path.write_text(header + "".join(f"{x:.4f} {y:.4f} {z:.4f} {int(lab)}\n"
                                         for (x, y, z), lab in zip(xyz, labels, strict=True)))


# the two layouts: ours, and the self-localization release's (pose/<date>/<record>/Camera 5.txt)
APOLLO_LAYOUTS = {"record/camera/pose.txt": ("Record001/Camera_5", "pose.txt", "Record001/Camera_5"),
                  "date/record/Camera 5.txt": ("BJ20170901A/Record001", "Camera 5.txt",
                                               "BJ20170901A/Record001/Camera 5")}


@pytest.fixture(params=sorted(APOLLO_LAYOUTS))
def apollo_root(tmp_path, request):
    road = tmp_path / "apollo" / "Road11"
    pose_rel, pose_name, image_rel = APOLLO_LAYOUTS[request.param]
    pose_dir = road / "pose" / pose_rel
    img_dir = road / "image" / image_rel
    lab_dir = road / "label" / image_rel
    for d in (pose_dir, img_dir, lab_dir, road / "pcd"):
        d.mkdir(parents=True)
    names = [f"170908_0615{s:02d}408_Camera_5.jpg" for s in (2, 3, 4)]
    lines = [f"{n} 0.01,-0.02,{1.5 + 0.1 * k},{10.0 + k},20.0,1.5\n" for k, n in enumerate(names)]
    (pose_dir / pose_name).write_text("".join(lines[k] for k in (2, 0, 1)))     # not in time order, as the release
    for n in names:
        cv2.imwrite(str(img_dir / n), np.full((40, 48, 3), 128, np.uint8))
    ids = np.full((40, 48), 17, np.uint8)
    ids[20:] = 49
    ids[30:, :8] = 161                       # a car group
    cv2.imwrite(str(lab_dir / (names[0][:-4] + ".png")), ids)
    rng = np.random.default_rng(1)
    write_pcd(road / "pcd/Part01.pcd", np.c_[rng.uniform(0, 20, (300, 2)), np.zeros(300)], np.full(300, 49), False)
    write_pcd(road / "pcd/Part02.pcd", rng.uniform(0, 20, (200, 3)), np.full(200, 97), True)
    return tmp_path / "apollo"


def test_apolloscape_import_reads_euler_poses_pcd_labels_and_stamps(apollo_root, tmp_path):
    import_apolloscape(apollo_root, 11, tmp_path / "out", (50.0, 51.0, 23.5, 19.5),
                       opts=ImportOptions(map_voxel=0.0, show_progress=False))
    ds = Dataset.load(tmp_path / "out")
    r = ds.rounds["Record001_Camera_5"]
    assert len(r.frames) == 3 and (ds.camera.width, ds.camera.height, ds.camera.fy) == (48, 40, 51.0)
    roll, pitch, yaw = 0.01, -0.02, 1.6
    cr, sr, cp, sp, cy, sy = np.cos(roll), np.sin(roll), np.cos(pitch), np.sin(pitch), np.cos(yaw), np.sin(yaw)
    rz = np.array([[cy, -sy, 0], [sy, cy, 0], [0, 0, 1]])
    ry = np.array([[cp, 0, sp], [0, 1, 0], [-sp, 0, cp]])
    rx = np.array([[1, 0, 0], [0, cr, -sr], [0, sr, cr]])
    np.testing.assert_allclose(r.poses[1].as_matrix()[:3, :3], rz @ ry @ rx, atol=1e-9)
    np.testing.assert_allclose(r.poses[1].t, [11.0, 20.0, 1.5])
    assert r.stamps_ns[1] - r.stamps_ns[0] == 10**9
    lab = ds.labels("Record001_Camera_5", 0)
    assert lab[0, 0] == NAME["sky"] and lab[25, 20] == NAME["car-lane"] and lab[35, 2] == NAME["car"]
    pts, labels = SemanticMap.load(tmp_path / "out/map").points()
    assert len(pts) == 500 and set(np.unique(labels).tolist()) == {NAME["car-lane"], NAME["building"]}


def test_apolloscape_imports_every_record_with_intrinsics_from_camera_params(apollo_root, tmp_path):
    road = apollo_root / "Road11"
    first = next(road.rglob("Camera*5.txt"), None) or next(road.rglob("pose.txt"))
    second = Path(str(first).replace("Record001", "Record002"))
    second.parent.mkdir(parents=True)
    second.write_text(first.read_text().splitlines()[0] + "\n")
    images = next(p for p in road.glob("image/**/Record001") if p.is_dir())
    shutil.copytree(images, Path(str(images).replace("Record001", "Record002")))
    (road / "camera_params").mkdir()
    (road / "camera_params/Camera_5.txt").write_text("fx: 1.0\nfy: 1.25\ncx: 0.5\ncy: 0.5\n")   # of width, height
    import_apolloscape(apollo_root, 11, tmp_path / "out", opts=ImportOptions(show_progress=False))
    ds = Dataset.load(tmp_path / "out")
    assert {n: len(r.frames) for n, r in ds.rounds.items()} == {"Record001_Camera_5": 3, "Record002_Camera_5": 1}
    assert (ds.camera.fx, ds.camera.fy, ds.camera.cx, ds.camera.cy) == (48.0, 50.0, 24.0, 20.0)
    r = ds.rounds["Record001_Camera_5"]
    assert np.all(np.diff(r.stamps_ns) > 0) and r.poses[0].t[0] == 10.0      # frames in stamp order


def test_import_command_reports_a_missing_road_clearly(tmp_path):
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "import", "apolloscape", str(tmp_path),
                          "--road", "7", "--intrinsics", "1 1 1 1", "--out", str(tmp_path / "o")],
                         capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "Road07: missing" in res.stderr


def add_sequence(root, seq, frames, shift):
    """A second KITTI-360 sequence in the same root: its poses, one window, images without labels."""
    name = f"2013_05_28_drive_{seq:04d}_sync"
    (root / "data_poses" / name).mkdir(parents=True)
    (root / "data_poses" / name / "cam0_to_world.txt").write_text("".join(
        f"{f} " + " ".join(f"{v:.9f}" for v in Pose.from_euler(0, 0, 0, [shift + f, 3.0, 1.7]).as_matrix().ravel())
        + "\n" for f in frames))
    rng = np.random.default_rng(seq)
    road = np.c_[rng.uniform(shift, shift + 10, (400, 2)), np.zeros(400)]
    kitti_window(root / "data_3d_semantics/train" / name / "static" / "0000000000_0000000009.ply", road,
                 np.full(400, 7))
    raw = root / "data_2d_raw" / name / "image_00" / "data_rect"
    raw.mkdir(parents=True)
    for f in frames:
        cv2.imwrite(str(raw / f"{f:010d}.png"), np.full((32, 64, 3), 9, np.uint8))


def test_kitti360_append_adds_a_sequence_and_a_camera_to_one_dataset_and_map(kitti_root, tmp_path):
    perspective = kitti_root / "calibration/perspective.txt"
    perspective.write_text(perspective.read_text() + "S_rect_01: 6.400000e+01 3.200000e+01\n"
                           "P_rect_01: 4.000000e+01 0.000000e+00 3.150000e+01 -2.400000e+01 0.000000e+00 "
                           "4.000000e+01 1.550000e+01 0.000000e+00 0.000000e+00 0.000000e+00 1.000000e+00 0\n")
    right = kitti_root / "data_2d_raw" / SEQ / "image_01" / "data_rect"
    right.mkdir(parents=True)
    for f in (3, 4):
        cv2.imwrite(str(right / f"{f:010d}.png"), np.full((32, 64, 3), 7, np.uint8))
    add_sequence(kitti_root, 7, [0, 1, 2], 30.0)
    out = tmp_path / "out"
    opts = ImportOptions(map_voxel=0.0, show_progress=False)
    import_kitti360(kitti_root, 3, out, opts)
    first = SemanticMap.load(out / "map")
    append = ImportOptions(map_voxel=0.0, show_progress=False, append=True)
    summary = import_kitti360(kitti_root, 7, out, ImportOptions(split="test", map_voxel=0.0, show_progress=False,
                                                                 append=True))
    assert summary["frames_without_labels"] == 3
    import_kitti360(kitti_root, 3, out, append, camera_name="image_01")
    ds = Dataset.load(out)
    assert list(ds.rounds) == [SEQ, "2013_05_28_drive_0007_sync", f"{SEQ}_image_01"]
    assert ds.split("test") == ["2013_05_28_drive_0007_sync"]
    np.testing.assert_allclose(ds.rounds["2013_05_28_drive_0007_sync"].poses[2].t, [32.0, 3.0, 1.7], atol=1e-9)
    left, stereo = ds.rounds[SEQ].poses[0], ds.rounds[f"{SEQ}_image_01"].poses[0]   # 0.6 m to the right
    np.testing.assert_allclose(stereo.t, left.transform(np.array([[0.6, 0.0, 0.0]]))[0], atol=1e-9)
    assert ds.labelled("2013_05_28_drive_0007_sync") == [] and ds.labelled(SEQ) == [0, 1, 2]
    smap = SemanticMap.load(out / "map")
    assert smap.num_points == first.num_points + 400                # the first map's points, then the new ones
    dist, _ = cKDTree(smap.points()[0]).query(first.points()[0])
    assert dist.max() == 0.0                                           # every point of the first map kept
    frames = SegFrames.build(ds, list(ds.rounds), (32, 16), "none")      # segmentation skips unlabelled frames
    assert len(frames) == 3 and frames.labels.max() > 0
    with pytest.raises(DatasetError, match="has a round 2013_05_28_drive_0007_sync already"):
        import_kitti360(kitti_root, 7, out, append)
    with pytest.raises(DatasetError, match="exists .--append adds a round to it"):
        import_kitti360(kitti_root, 7, out, opts)
    assert sorted(p.name for p in tmp_path.iterdir()) == ["KITTI-360", "out"]    # nothing staged left behind


def test_kitti360_bad_inputs_are_named_and_nothing_is_written(kitti_root, tmp_path):
    poses = kitti_root / "data_poses" / SEQ / "cam0_to_world.txt"
    good = poses.read_text()
    poses.write_text(good + good.splitlines()[0] + "\n")
    with pytest.raises(DatasetError, match=r"cam0_to_world.txt:5: frame 3 repeats"):
        import_kitti360(kitti_root, 3, tmp_path / "out", ImportOptions(show_progress=False))
    poses.write_text(good)
    (kitti_root / "data_2d_raw" / SEQ / "image_00/data_rect/0000000004.png").write_bytes(b"not a png")
    with pytest.raises(DatasetError, match=r"0000000004.png: not a readable image"):
        import_kitti360(kitti_root, 3, tmp_path / "out", ImportOptions(show_progress=False))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["KITTI-360"]


def test_synthtown_written_in_the_kitti360_layout_imports_back(tiny_dataset, tmp_path):
    ds = Dataset.load(tiny_dataset)
    name = ds.split("test")[0]
    write_kitti360_layout(ds, name, tmp_path / "KITTI-360", 3, window_m=40.0, overlap_m=3.0)
    smap = SemanticMap.load(ds.map_path)
    import_kitti360(tmp_path / "KITTI-360", 3, tmp_path / "back",
                    ImportOptions(map_voxel=0.0, tile_size=smap.tile_size, show_progress=False))
    back = Dataset.load(tmp_path / "back")
    r, b = ds.rounds[name], back.rounds[SEQ]
    assert b.frames == r.frames and b.stamps_ns == r.stamps_ns and back.camera == ds.camera
    for p, q in zip(r.poses, b.poses, strict=True):
        np.testing.assert_allclose(q.as_matrix(), p.as_matrix(), atol=1e-6)
    kitti = LabelMapping.from_names(KITTI360_TO_NAME, "KITTI-360", strict=False)
    as_kitti = lambda ours: kitti(kitti360_ids()[ours], "labels").reshape(ours.shape)   # what KITTI-360 can say
    for f in r.frames[::10]:
        np.testing.assert_array_equal(back.labels(SEQ, f), as_kitti(ds.labels(name, f)))
    xyz, labels = smap.points()
    kept = as_kitti(labels) > 0
    got_xyz, got_labels = SemanticMap.load(back.map_path).points()
    assert len(got_labels) == int(kept.sum())             # each point once, although the windows overlap
    dist, nearest = cKDTree(xyz[kept]).query(got_xyz)
    assert dist.max() < 1e-4 and len(np.unique(nearest)) == len(got_labels)
    np.testing.assert_array_equal(got_labels, as_kitti(labels[kept])[nearest])


ZPARK_ROUNDS = [("round_00", "Record001", "Camera_1"), ("round_01", "Record001", "Camera_2"),
                ("round_02", "Record002", "Camera_1"), ("round_03", "Record003", "Camera_1")]


def test_synthtown_written_in_zparks_layout_imports_back(tiny_dataset, tmp_path):
    ds = Dataset.load(tiny_dataset)
    write_zpark_layout(ds, tmp_path / "zpark", ZPARK_ROUNDS, val_scenes={"Record003"})
    cam = ds.camera
    summary = import_zpark(tmp_path / "zpark", tmp_path / "back",
                           ImportOptions(map_voxel=0.0, tile_size=SemanticMap.load(ds.map_path).tile_size,
                                         show_progress=False), intrinsics=(cam.fx, cam.fy, cam.cx, cam.cy))
    back = Dataset.load(tmp_path / "back")
    assert [(n, r.split) for n, r in back.rounds.items()] == [("Record001_Camera_1", "train"), (
        "Record001_Camera_2", "train"), ("Record002_Camera_1", "train"), ("Record003_Camera_1", "test")]
    assert back.camera == cam and summary["frames_without_labels"] == 0
    zpark = LabelMapping.from_names(ZPARK_TO_NAME, "Zpark", strict=False)
    as_zpark = lambda ours: zpark(source_ids(ZPARK_TO_NAME)[ours], "labels").reshape(ours.shape)
    for name, scene, camera in ZPARK_ROUNDS:
        r, b = ds.rounds[name], back.rounds[f"{scene}_{camera}"]
        assert b.frames == list(range(len(r.frames)))         # in time order, though the image list is not
        np.testing.assert_allclose(b.stamps_ns, r.stamps_ns, atol=1e6)          # the names hold milliseconds
        for p, q in zip(r.poses, b.poses, strict=True):
            np.testing.assert_allclose(q.as_matrix(), p.as_matrix(), atol=1e-6)
        for k in (0, 17):                                      # Camera_1 labels by id, Camera_2 by colour
            np.testing.assert_array_equal(back.labels(b.name, k), as_zpark(ds.labels(name, r.frames[k])))
    xyz, labels = SemanticMap.load(ds.map_path).points()
    kept = as_zpark(labels) > 0
    got_xyz, got_labels = SemanticMap.load(back.map_path).points()
    assert len(got_labels) == int(kept.sum())
    dist, nearest = cKDTree(xyz[kept]).query(got_xyz)        # the cloud's colours decoded to classes
    assert dist.max() < 1e-4 and len(np.unique(nearest)) == len(got_labels)
    np.testing.assert_array_equal(got_labels, as_zpark(labels[kept])[nearest])
    # every class of tiny's map is one Zpark has: the same map, images and poses give the same Table 1 row
    rows = []
    for dataset in (tiny_dataset, tmp_path / "back"):
        res = dels3d("eval", "pose", "--dataset", str(dataset), "--method", "cnn_w_semantic", "--simulations", "2",
                     "--render-every", "8", "--threads", "2", "--json")
        assert res.returncode == 0, res.stderr
        rows.append(json.loads(res.stdout.strip().splitlines()[-1]))
    # the renders agree; the CNN's medians within their spread over the simulations (the imported map's points are
    # the same, its level-of-detail order inside a tile and its Eq. 2 splat sizes, from a subsample, are not)
    assert rows[1]["render_pixel_accuracy"] == pytest.approx(rows[0]["render_pixel_accuracy"], abs=0.005)
    for key in ("median_translation_m", "median_rotation_deg"):
        assert abs(rows[1][key] - rows[0][key]) <= rows[0][f"{key}_sd"], (key, rows)


def test_zpark_bad_inputs_are_named(tiny_dataset, tmp_path):
    ds = Dataset.load(tiny_dataset)
    write_zpark_layout(ds, tmp_path / "zpark", ZPARK_ROUNDS[1:2], val_scenes=set())
    label = next((tmp_path / "zpark/semantic_label/Record001/Camera_2").glob("*.png"))
    img = cv2.imread(str(label))
    img[:2, :2] = (1, 2, 3)                                   # a colour color_v2.lst does not have
    cv2.imwrite(str(label), img)
    with pytest.raises(ValueError, match=rf"{label.name}: label ids \[197121\] \(4 points\) have no entry in "
                                           "color_v2.lst"):
        import_zpark(tmp_path / "zpark", tmp_path / "back", ImportOptions(show_progress=False))
    pose = next((tmp_path / "zpark/camera_pose/Record001/Camera_2").glob("*.txt"))
    pose.write_text("1 2 3\n")
    with pytest.raises(DatasetError, match=rf"{pose.name}: expected 6 finite numbers"):
        import_zpark(tmp_path / "zpark", tmp_path / "back", ImportOptions(show_progress=False))
    (tmp_path / "zpark/split/val.txt").unlink()
    with pytest.raises(DatasetError, match=r"val.txt: missing \(Zpark split\)"):
        import_zpark(tmp_path / "zpark", tmp_path / "back", ImportOptions(show_progress=False))
    assert sorted(p.name for p in tmp_path.iterdir()) == ["zpark"]


def test_a_model_trains_on_one_appended_sequence_and_is_evaluated_on_the_other(tiny_dataset, tmp_path):
    ds = Dataset.load(tiny_dataset)
    for seq, name in ((0, "round_00"), (3, "round_03")):
        write_kitti360_layout(ds, name, tmp_path / "KITTI-360", seq)
    out = tmp_path / "two"
    import_kitti360(tmp_path / "KITTI-360", 0, out, ImportOptions(show_progress=False))
    import_kitti360(tmp_path / "KITTI-360", 3, out, ImportOptions(split="test", show_progress=False, append=True))
    assert Dataset.load(out).split("test") == ["2013_05_28_drive_0003_sync"]
    res = dels3d("train", "pose-cnn", str(out), "--out", str(tmp_path / "w"), "--steps", "2", "--batch-size", "2",
                 "--size", "96x80", "--validate-every", "2", "--threads", "2", "--quiet")
    assert res.returncode == 0, res.stderr
    res = dels3d("eval", "pose", "--dataset", str(out), "--method", "cnn_w_semantic", "--weights", str(tmp_path / "w"),
                 "--simulations", "1", "--no-render", "--threads", "2", "--json")
    assert res.returncode == 0, res.stderr
    row = json.loads(res.stdout.strip().splitlines()[-1])
    assert row["frames"] == len(ds.rounds["round_03"].frames) and row["median_translation_m"] > 0


def test_synthtown_written_as_an_apolloscape_road_imports_back(tiny_dataset, tmp_path):
    ds = Dataset.load(tiny_dataset)
    write_apolloscape_layout(ds, tmp_path / "apollo", 1, [("round_00", "BJ20170901A", "Record001"),
                                                          ("round_03", "BJ20170901A", "Record002")])
    import_apolloscape(tmp_path / "apollo", 1, tmp_path / "back", opts=ImportOptions(map_voxel=0.0,
                       show_progress=False))                 # intrinsics from camera_params
    back = Dataset.load(tmp_path / "back")
    assert list(back.rounds) == ["Record001_Camera_5", "Record002_Camera_5"] and back.camera == ds.camera
    apollo = LabelMapping.from_names(APOLLOSCAPE_TO_NAME, "ApolloScape", strict=False)
    as_apollo = lambda ours: apollo(source_ids(APOLLOSCAPE_TO_NAME)[ours], "labels").reshape(ours.shape)
    r, b = ds.rounds["round_03"], back.rounds["Record002_Camera_5"]
    np.testing.assert_allclose(b.stamps_ns, r.stamps_ns, atol=1e6)          # sorted, though the file is not
    for p, q in zip(r.poses, b.poses, strict=True):
        np.testing.assert_allclose(q.as_matrix(), p.as_matrix(), atol=1e-6)
    np.testing.assert_array_equal(back.labels(b.name, 5), as_apollo(ds.labels("round_03", r.frames[5])))
    xyz, labels = SemanticMap.load(ds.map_path).points()
    kept = as_apollo(labels) > 0
    got_xyz, got_labels = SemanticMap.load(back.map_path).points()
    dist, nearest = cKDTree(xyz[kept]).query(got_xyz)
    assert len(got_labels) == int(kept.sum()) and dist.max() < 1e-4
    np.testing.assert_array_equal(got_labels, as_apollo(labels[kept])[nearest])
