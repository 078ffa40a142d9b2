"""`dels3d import bag`: a car's recording (its own GPS/IMU clock, a mounting on /tf_static, a distorting lens,
JPEG images) becomes a dataset round that matches the drive it was exported from."""

import subprocess
import sys

import numpy as np
import pytest

from dels3d_ros.core.datasets.bag_export import CarRecording, GnssClock, export_round
from dels3d_ros.core.datasets.bag_import import BagTopics, import_bag
from dels3d_ros.core.datasets.format import Dataset, DatasetError
from dels3d_ros.core.datasets.importers import ImportOptions
from dels3d_ros.core.distortion import Lens
from dels3d_ros.core.labels import DEFAULT_TABLE
from dels3d_ros.core.localization.mounting import Mounting
from dels3d_ros.core.map.semantic_map import SemanticMap
from dels3d_ros.core.noise import GpsImuNoise

pytestmark = pytest.mark.tools

# as `bag export --car` records it: 50 Hz GPS/IMU 13 ms after the camera, the camera 1.6 m ahead, 1.4 m up
CAR = CarRecording(GnssClock(50.0, 13.0), Mounting.from_list([1.6, 0, 1.4, 0.512917, -0.512917, 0.486740, -0.486740]),
                   compressed=True, lens=Lens("plumb_bob", (-0.25, 0.0, 0.0, 0.0, 0.0)))


@pytest.fixture(scope="module")
def car_bag(tiny_dataset, tmp_path_factory):
    ds = Dataset.load(tiny_dataset)
    name = ds.split("test")[0]
    path = tmp_path_factory.mktemp("bags") / "drive"
    export_round(ds, name, path, noise=GpsImuNoise(0.0, 0.0), show_progress=False, car=CAR)   # a perfect INS
    return ds, name, path


def angle_deg(a, b):
    return np.degrees((a.inverse() @ b).rotation.magnitude())


def test_a_car_recording_imports_as_the_round_it_was_recorded_from(car_bag, tmp_path):
    ds, name, bag = car_bag
    report = import_bag(bag, tmp_path / "ds", ds.map_path, BagTopics(labels="/ground_truth/labels"),
                        ImportOptions(show_progress=False), name="drive")
    back, r = Dataset.load(tmp_path / "ds"), ds.rounds[name]
    b = back.rounds["drive"]
    assert report.frames == len(r.frames) and report.without_pose == 0
    assert b.stamps_ns == r.stamps_ns and back.camera == ds.camera        # the rectified camera: P = K
    # the 50 Hz stream read at each frame, moved to the camera: its samples either side of a frame lie on the
    # motions to and from it (tiny's frames are 0.6-1.2 s apart), so a turn's corner is cut by centimetres
    err_t = [np.linalg.norm(p.t - q.t) for p, q in zip(r.poses, b.poses, strict=True)]
    err_r = [angle_deg(p, q) for p, q in zip(r.poses, b.poses, strict=True)]
    assert np.median(err_t) < 0.01 and max(err_t) < 0.1 and max(err_r) < 0.5, (max(err_t), max(err_r))
    for k in (0, 15, 30):
        np.testing.assert_array_equal(back.labels("drive", k), ds.labels(name, r.frames[k]))
        original, imported = ds.image(name, r.frames[k]), back.image("drive", k)   # rectified, after JPEG twice
        inside = np.s_[40:-40, 40:-40]                       # rectification leaves the corners black
        assert np.abs(original[inside].astype(int) - imported[inside]).mean() < 12
    assert SemanticMap.load(back.map_path).num_points == SemanticMap.load(ds.map_path).num_points


def test_the_ground_truth_topic_gives_the_camera_poses_exactly_and_a_second_bag_appends(car_bag, tmp_path):
    ds, name, bag = car_bag
    topics = BagTopics(pose="/ground_truth/pose")
    import_bag(bag, tmp_path / "ds", ds.map_path, topics, ImportOptions(show_progress=False), name="a")
    import_bag(bag, tmp_path / "ds", None, topics, ImportOptions(split="test", show_progress=False, append=True),
               name="b")
    back = Dataset.load(tmp_path / "ds")
    assert back.split("train") == ["a"] and back.split("test") == ["b"]
    for p, q in zip(ds.rounds[name].poses, back.rounds["b"].poses, strict=True):
        np.testing.assert_allclose(q.as_matrix(), p.as_matrix(), atol=1e-6)
    assert back.labelled("a") == []                           # no labels topic named: kept for localization


def test_bad_recordings_are_named(car_bag, tmp_path):
    ds, _, bag = car_bag
    with pytest.raises(DatasetError, match=r"/tf_static links camera_optical up to base_link, not to body"):
        import_bag(bag, tmp_path / "ds", ds.map_path, BagTopics(base_frame="body"), ImportOptions(show_progress=False))
    with pytest.raises(Exception, match=r"topics \['/odom'\] are not in the bag"):
        import_bag(bag, tmp_path / "ds", ds.map_path, BagTopics(pose="/odom"), ImportOptions(show_progress=False))
    res = subprocess.run([sys.executable, "-m", "dels3d_ros.cli", "import", "bag", str(bag), "--out",
                          str(tmp_path / "ds")], capture_output=True, text=True, timeout=120)
    assert res.returncode == 2 and "a new dataset needs a map (--map)" in res.stderr
    assert not (tmp_path / "ds").exists()


def test_without_labels_the_map_rendered_at_each_recorded_pose_labels_the_static_classes_and_the_sky(
        car_bag, tmp_path):
    ds, name, bag = car_bag
    import_bag(bag, tmp_path / "ds", ds.map_path, BagTopics(), ImportOptions(show_progress=False), name="drive",
               labels_from_map=True)
    back, r = Dataset.load(tmp_path / "ds"), ds.rounds[name]
    assert back.labelled("drive") == list(range(len(r.frames)))
    agree = labelled = sky = sky_labelled = sky_right = 0
    for k in range(0, len(r.frames), 5):
        mine, truth = back.labels("drive", k), ds.labels(name, r.frames[k])
        static = DEFAULT_TABLE.map_mask(truth)
        agree += int(np.sum((mine == truth) & static))
        labelled += int(np.sum(static))
        sky += int(np.sum(truth == 1))
        sky_labelled += int(np.sum(mine == 1))
        sky_right += int(np.sum((mine == 1) & (truth == 1)))
    assert agree / labelled > 0.75, agree / labelled
    assert sky_right > 0.85 * sky and sky_right > 0.8 * sky_labelled, (sky_right, sky_labelled, sky)
    with pytest.raises(DatasetError, match="not both"):
        import_bag(bag, tmp_path / "ds2", ds.map_path, BagTopics(labels="/ground_truth/labels"),
                   ImportOptions(show_progress=False), labels_from_map=True)
