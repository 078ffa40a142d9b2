import hashlib
import subprocess
import sys

import numpy as np
import pytest
import yaml

from dels3d_ros.core.datasets.format import Dataset, DatasetError, read_poses
from dels3d_ros.core.labels import DEFAULT_TABLE
from dels3d_ros.core.map.semantic_map import SemanticMap
from dels3d_ros.core.synth.drive import lane_centerline, perimeter_route
from dels3d_ros.core.synth.lidar import ScannerConfig, body_blocks, profile_directions, scan_round
from dels3d_ros.core.synth.mesh import FACADE, GLASS, Mesh, box, quad
from dels3d_ros.core.synth.preview import contact_sheet, project_labels
from dels3d_ros.core.synth.synthtown import PRESETS
from dels3d_ros.core.synth.world import MoverCounts, TownLayout, movers_for_round, movers_mesh, static_world

pytestmark = pytest.mark.tools

ID = {c.name: c.id for c in DEFAULT_TABLE.classes}


def tree_hashes(root):
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file() and p.name != "preview.png"}


def test_same_seed_gives_the_same_bytes_and_preview_is_written(tiny_dataset, tmp_path):
    out = tmp_path / "again"
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "synth", "--preset", "tiny", "--seed", "0",
                          "--out", str(out), "--preview", "--quiet"], capture_output=True, text=True, timeout=300)
    assert res.returncode == 0, res.stderr
    assert tree_hashes(out) == tree_hashes(tiny_dataset)
    assert (out / "preview.png").stat().st_size > 10_000


def test_another_seed_gives_another_world():
    a, b = static_world(TownLayout((1, 1), (60.0, 45.0)), 0), static_world(TownLayout((1, 1), (60.0, 45.0)), 1)
    assert len(a.triangles) != len(b.triangles) or not np.array_equal(a.vertices, b.vertices)


def test_dataset_holds_rounds_split_by_round_with_exact_labels_and_intrinsics(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    assert (ds.camera.width, ds.camera.height) == (608, 512)
    assert ds.split("train") == ["round_00", "round_01", "round_02"] and ds.split("test") == ["round_03"]
    r = ds.rounds["round_03"]
    img, lab = ds.image("round_03", r.frames[3]), ds.labels("round_03", r.frames[3])
    assert img.shape == (512, 608, 3) and lab.shape == (512, 608) and lab.dtype == np.uint8
    assert DEFAULT_TABLE.valid_mask(lab).all()
    seen = set()
    for f in r.frames:
        seen |= set(np.unique(ds.labels("round_03", f)).tolist())
    names = {DEFAULT_TABLE[i].name for i in seen}
    assert {"sky", "car-lane", "building", "light-pole", "plants"} <= names
    assert names & {"car", "truck", "bus", "person", "bicycle"}, "movers appear in the images"
    stamps = np.array(r.stamps_ns)
    assert np.all(np.diff(stamps) > 0)
    train = (tiny_dataset / "splits/train.txt").read_text().split()
    assert train[0] == "round_00/000000" and not any(s.startswith("round_03") for s in train)


def test_map_seen_from_the_ground_truth_pose_agrees_with_the_ground_truth_labels(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    xyz, labels = SemanticMap.load(ds.map_path).points()
    assert DEFAULT_TABLE.static_mask(labels).mean() > 0.995, "Eq. 1 left movers in the map"
    r = ds.rounds["round_02"]
    agree = covered = 0
    for k in range(0, len(r.frames), 5):
        rendered = project_labels(xyz, labels, ds.camera, r.poses[k])
        gt = ds.labels(r.name, r.frames[k])
        mask = (rendered > 0) & DEFAULT_TABLE.static_mask(gt)
        agree += int((rendered[mask] == gt[mask]).sum())
        covered += int(mask.sum())
    assert covered > 0 and agree / covered > 0.8


def test_the_survey_van_scans_the_lane_it_drives_on(tiny_dataset):
    from scipy.spatial import cKDTree

    preset = PRESETS["tiny"]
    path = lane_centerline(preset.layout, perimeter_route(preset.layout))
    xyz, labels = SemanticMap.load(tiny_dataset / "map").points()
    road = cKDTree(xyz[DEFAULT_TABLE.road_mask(labels), :2])
    gap, _ = road.query(path)
    assert gap.max() < 0.5, f"no road point within {gap.max():.2f} m of the mapping path"


def test_the_van_body_hides_the_road_ahead_of_the_scanners_but_not_behind():
    config = ScannerConfig()
    dirs = profile_directions(config)                       # (2, A, 3) forward, left, up
    assert dirs.shape[0] == 2 and np.allclose(np.linalg.norm(dirs, axis=-1), 1.0)
    blocked = body_blocks(dirs.reshape(-1, 3), config)
    down = dirs.reshape(-1, 3)[:, 2] < -0.3
    ahead = dirs.reshape(-1, 3)[:, 0] > 0.3
    assert blocked[down & ahead].all() and not blocked[down & ~ahead & (dirs.reshape(-1, 3)[:, 0] < -0.1)].any()
    # the planes cross in an X: their horizontal axes point forward-right and backward-right
    horizontal = dirs[:, np.argmin(np.abs(np.arange(dirs.shape[1]) - dirs.shape[1] // 4))]
    assert np.sign(horizontal[0, 0]) != np.sign(horizontal[1, 0])


def test_lidar_returns_nothing_from_glass_and_density_falls_with_range():
    wall = box((0.0, 10.5, 5.0), (40.0, 1.0, 10.0), ID["building"], (0.5, 0.5, 0.5), FACADE)
    window = quad((-2.0, 9.98, 2.0), (4.0, 0, 0), (0, 0, 3.0), ID["building"], (0.2, 0.3, 0.4), GLASS)
    far = box((0.0, -40.5, 5.0), (40.0, 1.0, 10.0), ID["building"], (0.5, 0.5, 0.5), FACADE)
    world = Mesh.concat([wall, window, far])
    # the scan planes are turned 45 deg: a wall D m to the side is scanned D m ahead of and behind the van
    line = np.stack([np.linspace(-60, 60, 481), np.zeros(481)], 1)
    xyz, labels = scan_round(world, [], np.r_[line, line[::-1]], 8.0, ScannerConfig(line_spacing=0.1),
                             np.random.default_rng(0))
    near = xyz[xyz[:, 1] > 9.0]
    behind_window = (np.abs(near[:, 0]) < 1.9) & (near[:, 2] > 2.1) & (near[:, 2] < 4.9)
    around_window = (np.abs(near[:, 0]) < 1.9) & (near[:, 2] > 5.5) & (near[:, 2] < 8.0)
    assert behind_window.sum() == 0 and around_window.sum() > 100
    # two walls of the same size, 10 m and 40 m from the drive
    assert len(near) > 3 * int((xyz[:, 1] < -39.0).sum()) > 0


def test_movers_move_within_a_round_and_differ_between_rounds():
    layout = TownLayout((1, 1), (60.0, 45.0))
    a = movers_for_round(layout, MoverCounts(3, 2, 1, 2), 1, set())
    b = movers_for_round(layout, MoverCounts(3, 2, 1, 2), 2, set())
    m0, m5 = movers_mesh(a, 0.0), movers_mesh(a, 5.0)
    assert not np.allclose(m0.vertices, m5.vertices)
    assert not np.allclose(movers_mesh(b, 0.0).vertices[:50], m0.vertices[:50])
    assert set(np.unique(m0.labels).tolist()) <= {c.id for c in DEFAULT_TABLE.classes if not c.is_static}


def test_contact_sheet_shows_rgb_labels_and_projected_map(tiny_dataset):
    sheet = contact_sheet(Dataset.load(tiny_dataset), count=2)
    assert sheet.shape == (2 * 256, 3 * 304, 3)
    assert sheet[:, 608:].max() > 0, "the projected map is not empty"


def test_broken_dataset_files_are_named(tiny_dataset, tmp_path):
    poses = tmp_path / "poses.txt"
    poses.write_text("0 1 2 3\n")
    with pytest.raises(DatasetError, match=r"poses.txt:1: expected 14 fields"):
        read_poses(poses)
    with pytest.raises(DatasetError, match="dataset.yaml: missing"):
        Dataset.load(tmp_path)
    doc = yaml.safe_load((tiny_dataset / "dataset.yaml").read_text())
    assert doc["map"]["fusion"]["mover_points_removed"] > 0.9 * doc["map"]["fusion"]["mover_points_in"]
