import numpy as np
import pytest

from dels3d_ros.core.camera import PinholeCamera
from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.geometry import Pose
from dels3d_ros.core.labels import DEFAULT_TABLE
from dels3d_ros.core.map.road_prior import RoadGrid, rectify_pose
from dels3d_ros.core.map.semantic_map import SemanticMap
from dels3d_ros.core.render.renderer import LabelRenderer, map_splat_table, render_reference, splat_table

pytestmark = pytest.mark.tools

CAM = PinholeCamera(200.0, 200.0, 79.5, 59.5, 160, 120)
LOOK_X = Pose.from_matrix(np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.5], [0, 0, 0, 1.0]]))  # z along +x


@pytest.fixture(scope="module")
def gl():
    r = LabelRenderer(splat_table({9: 0.05, 15: 0.1}))
    yield r
    r.release()


def test_gl_renderer_agrees_with_the_numpy_reference(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    smap = SemanticMap.load(ds.map_path)
    renderer = LabelRenderer.for_map(smap)
    xyz, labels = smap.points()
    splat = map_splat_table(smap)            # what the renderer uses: the map's spacing sets the range
    r = ds.rounds["round_02"]
    try:
        for k in (3, 17, 28):
            got = renderer.render(r.poses[k], ds.camera, with_depth=True)
            ref = render_reference(xyz, labels, splat, ds.camera, r.poses[k], with_depth=True)
            both = (got.labels > 0) & (ref.labels > 0)
            assert both.sum() > 0.1 * both.size
            assert (got.labels[both] == ref.labels[both]).mean() > 0.99
            assert ((got.labels > 0) != (ref.labels > 0)).mean() < 0.01      # edges may differ
            assert np.median(np.abs(got.depth[both] - ref.depth[both])) < 1e-3
            assert set(renderer.visible_tiles(ds.camera, r.poses[k])) < set(smap.tiles)
    finally:
        renderer.release()


def test_two_renderers_in_one_process_each_draw_their_own_map(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    smap = SemanticMap.load(ds.map_path)
    cam, pose = ds.camera.scaled(152, 128), ds.rounds["round_02"].poses[3]
    first = LabelRenderer.for_map(smap)
    alone = first.render(pose, cam).labels
    second = LabelRenderer.for_map(smap)          # makes its own context current
    try:
        assert np.array_equal(first.render(pose, cam).labels, alone)
        assert np.array_equal(second.render(pose, cam).labels, alone)
        assert np.array_equal(first.render(pose, cam).labels, alone)
    finally:
        second.release()
        first.release()


@pytest.mark.parametrize("distance", [4.0, 10.0])
def test_splats_are_squares_of_the_class_size_in_pixels(gl, distance):
    for label, size in ((9, 0.05), (15, 0.1)):
        gl.add_tile("t", np.array([[distance, 0.0, 1.5]], np.float32), np.array([label], np.uint8))
        out = gl.render(LOOK_X, CAM, with_depth=True)
        side = max(1, int(np.floor(size * CAM.fx / distance + 0.5)))
        assert (out.labels == label).sum() == side * side
        assert out.depth[out.labels == label] == pytest.approx(distance, abs=1e-4)
    gl.drop_tile("t")


def test_nearest_point_wins_and_points_behind_the_camera_are_not_drawn(gl):
    xyz = np.array([[8.0, 0.0, 1.5], [5.0, 0.0, 1.5], [-5.0, 0.0, 1.5]], np.float32)
    gl.add_tile("t", xyz, np.array([15, 9, 15], np.uint8))
    out = gl.render(LOOK_X, CAM)
    assert out.labels[59, 79] == 9 and (out.labels == 15).sum() > 0     # the far one shows around the near one
    ref = render_reference(xyz, np.array([15, 9, 15], np.uint8), splat_table({9: 0.05, 15: 0.1}), CAM, LOOK_X)
    assert np.array_equal(ref.labels, out.labels)
    gl.drop_tile("t")
    assert gl.render(LOOK_X, CAM).coverage == 0.0


def test_road_prior_moves_an_off_road_pose_and_keeps_an_on_road_one():
    xs, ys = np.meshgrid(np.arange(0, 20, 0.02), np.arange(0, 4, 0.02))
    road = np.c_[xs.ravel(), ys.ravel(), np.zeros(xs.size)]
    grid = RoadGrid.build(road, np.full(len(road), DEFAULT_TABLE.by_name("car-lane").id, np.uint8))
    off = Pose(LOOK_X.q, [10.0, 7.0, 1.5])
    moved, was_moved = rectify_pose(off, grid)
    assert was_moved and moved.t[1] == pytest.approx(4.0, abs=0.06) and np.array_equal(moved.q, off.q)
    on = Pose(LOOK_X.q, [10.0, 2.0, 1.5])
    same, was_moved = rectify_pose(on, grid)
    assert not was_moved and same is on


def test_render_and_eval_commands_write_what_they_say(tiny_dataset, tmp_path):
    import json
    import subprocess
    import sys

    import cv2

    ds = Dataset.load(tiny_dataset)
    p = ds.rounds["round_02"].poses[10]
    pose = " ".join(str(v) for v in (*p.t, *p.q))
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "render", "--map", str(ds.map_path), "--pose", pose,
                          "--size", "304x256", "--depth", "--out", str(tmp_path / "l.png")], capture_output=True,
                         text=True, timeout=120)
    assert res.returncode == 0, res.stderr
    assert cv2.imread(str(tmp_path / "l.png")).shape == (256, 304, 3)
    depth = cv2.imread(str(tmp_path / "l_depth.png"), cv2.IMREAD_UNCHANGED)
    assert depth.dtype == np.uint16 and 0 < depth.max() < 200_000
    bad = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "render", "--map", str(ds.map_path), "--pose",
                          "1 2 3 0 0 0 5", "--out", str(tmp_path / "x.png")], capture_output=True, text=True)
    assert bad.returncode == 2 and "quaternion norm" in bad.stderr
    ev = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "eval", "render", "--dataset", str(tiny_dataset),
                         "--every", "6", "--per-class"], capture_output=True, text=True, timeout=120)
    out = json.loads(ev.stdout.strip().splitlines()[-1])
    assert out["frames"] == 6 and out["pixel_accuracy_where_rendered"] > 0.75
    assert 0.05 < out["coverage_of_static_pixels"] < 1.0
    assert out["pixel_accuracy"] <= out["coverage_of_static_pixels"]
    classes = out["per_class"]
    assert {"car-lane", "building", "light-pole"} <= set(classes) and "sky" not in classes and "car" not in classes
    assert sum(c["share"] for c in classes.values()) == pytest.approx(1.0, abs=1e-3)
    assert all(0 <= c["coverage"] <= 1 and 0 <= c["accuracy_where_rendered"] <= 1 for c in classes.values())
    assert "car-lane" in ev.stdout.split("{")[0], "the table is printed too"


def test_without_egl_the_reference_renderer_stands_in_with_a_warning(monkeypatch, caplog, tiny_dataset):
    from dels3d_ros.core.render import renderer as render
    from dels3d_ros.core.render.gl import GLUnavailable

    def no_egl():
        raise GLUnavailable("no EGL here")

    monkeypatch.setattr(render, "create_context", no_egl)
    ds = Dataset.load(tiny_dataset)
    smap = SemanticMap.load(ds.map_path)
    with caplog.at_level("WARNING"):
        fallback = render.renderer_for_map(smap)
    assert isinstance(fallback, render.ReferenceRenderer) and "numpy reference" in caplog.text
    monkeypatch.undo()
    gl = render.renderer_for_map(smap)
    pose = ds.rounds["round_02"].poses[9]
    a, b = fallback.render(pose, ds.camera), gl.render(pose, ds.camera)
    both = (a.labels > 0) & (b.labels > 0)
    assert (a.labels[both] == b.labels[both]).mean() > 0.99 and abs(a.coverage - b.coverage) < 0.01
    gl.release()
