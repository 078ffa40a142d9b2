"""The offline evaluations' view of a drive a car recorded (`dels3d eval pose --car`): the pose read at each frame
off the car's GPS/IMU clock is the one the graph reads from the car's bag, the image is what pose_cnn gets after
the lens and JPEG, and the errors are base_link's."""

import numpy as np
import pytest
from rosbags.typesys import Stores, get_typestore

from dels3d_ros.core.bags import BagSource
from dels3d_ros.core.datasets.bag_export import CarRecording, GnssClock, export_round
from dels3d_ros.core.datasets.car_view import CarView
from dels3d_ros.core.datasets.format import Dataset
from dels3d_ros.core.distortion import Lens, remap
from dels3d_ros.core.evaluation.drive_report import pose_of
from dels3d_ros.core.evaluation.protocol import evaluate_poses
from dels3d_ros.core.localization.mounting import Mounting
from dels3d_ros.core.localization.pose_track import TrackLimits, resample
from dels3d_ros.core.noise import GpsImuNoise
from dels3d_ros.core.stamps import stamp_ns

# the camera 1.6 m ahead of base_link and 1.4 m above it, facing forward, pitched 3 deg down (bag_cmd.CAR's)
MOUNT = Mounting.from_list([1.6, 0, 1.4, 0.512917, -0.512917, 0.486740, -0.486740])


def test_the_pose_read_at_each_frame_is_the_one_the_graph_reads_from_the_car_bag(tiny_dataset, tmp_path):
    ds = Dataset.load(tiny_dataset)
    r = ds.rounds[ds.split("test")[0]]
    car = CarRecording(GnssClock(50.0, 13.0), MOUNT)
    export_round(ds, r.name, tmp_path / "bag", seed=0, show_progress=False, car=car)
    ts = get_typestore(Stores.ROS2_KILTED)
    msgs = [ts.deserialize_cdr(m.data, m.msgtype) for m in BagSource(tmp_path / "bag").messages(["/gnss_imu/pose"])]
    from_bag = resample([stamp_ns(m.header.stamp) for m in msgs], [pose_of(m.pose.pose) for m in msgs],
                        list(r.stamps_ns), TrackLimits())
    view = CarView(car, ds.camera)
    rng = np.random.default_rng(0)               # the bag's draws: simulation 0's
    coarse = view.coarse(r, [GpsImuNoise().perturb(p, rng) for p in view.truth(r)])
    for got, base in zip(coarse, from_bag, strict=True):
        want = MOUNT.camera_pose(base)
        assert np.abs(got.t - want.t).max() < 1e-6 and abs(np.dot(got.q, want.q)) == pytest.approx(1.0, abs=1e-12)


def test_on_a_car_the_errors_are_base_links_and_the_noise_is_drawn_around_it(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    rounds = [ds.rounds[n] for n in ds.split("test")]
    view = CarView(CarRecording(None, MOUNT), ds.camera)
    at_camera = evaluate_poses(rounds, lambda r, coarse: coarse, simulations=2)
    on_car = evaluate_poses(rounds, lambda r, coarse: coarse, simulations=2, view=view)
    # the same draws around base_link's truth as around the camera's: the same errors, measured at base_link
    assert on_car == pytest.approx(at_camera, abs=1e-9)
    # the camera's true pose reported as base_link's is base_link's truth; unmoved, it is 1.6 m off and more
    assert evaluate_poses(rounds, lambda r, coarse: r.poses, simulations=1, view=view)["median_translation_m"] \
        == pytest.approx(0.0, abs=1e-9)
    unmoved = CarView(CarRecording(None, MOUNT), ds.camera)
    unmoved.reported = lambda pose, covariance=None: pose
    assert evaluate_poses(rounds, lambda r, coarse: r.poses, simulations=1, view=unmoved)["median_translation_m"] > 2.0


def test_the_image_after_the_lens_and_jpeg_is_rectified_back_to_the_ideal_camera(tiny_dataset):
    ds = Dataset.load(tiny_dataset)
    r = ds.rounds[ds.split("test")[0]]
    image = ds.image(r.name, r.frames[3])
    lens = Lens("plumb_bob", (-0.25, 0.0, 0.0, 0.0, 0.0))
    seen = CarView(CarRecording(lens=lens, compressed=True), ds.camera).image(image)
    raw = remap(image, lens.distort_maps(ds.camera))          # what the car's camera gives
    assert seen.shape == image.shape and seen.dtype == np.uint8
    h, w = image.shape[:2]
    inner = (slice(h // 8, -h // 8), slice(w // 8, -w // 8))   # the rectified border is black: the lens saw nothing
    error = np.abs(seen.astype(np.float32) - image)[inner].mean()
    unrectified = np.abs(raw.astype(np.float32) - image)[inner].mean()
    assert error < 6.0 and error < 0.5 * unrectified, (error, unrectified)
