import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dels3d_ros.core.datasets.format import Dataset, DatasetError  # noqa: E402
from dels3d_ros.core.map.semantic_map import SemanticMap  # noqa: E402
from dels3d_ros.core.render.renderer import renderer_for_map  # noqa: E402
from dels3d_ros.core.training.losses import projection_loss  # noqa: E402
from dels3d_ros.core.training.samples import PoseFrames, PoseSampleConfig, PoseSamples  # noqa: E402


def test_samples_carry_fresh_noise_and_what_the_projection_loss_needs(tiny_dataset, tmp_path):
    ds = Dataset.load(tiny_dataset)
    smap = SemanticMap.load(ds.map_path)
    renderer = renderer_for_map(smap)
    config = PoseSampleConfig(size=(152, 128), points=256)
    try:
        frames = PoseFrames.build(ds, ds.split("test"), renderer, config)
        frames.save(tmp_path / "frames.npz")
        again = PoseFrames.load(tmp_path / "frames.npz")
        assert np.array_equal(again.points, frames.points) and len(again) == len(ds.rounds["round_03"].frames)
        assert (frames.weights > 0).mean() > 0.9 and frames.images.shape[1:] == (128, 152, 3)
        samples = PoseSamples(frames, renderer, ds.camera, smap.road_grid, config, seed=0)
        a, b = samples[3], samples[3]
    finally:
        renderer.release()
    assert a["image"].shape == (3, 128, 152) and a["labels"].shape == (128, 152) and a["points"].shape == (256, 3)
    assert not torch.equal(a["truth_t"], b["truth_t"])                      # noise drawn afresh per sample
    assert 0 < a["truth_t"].norm() <= 7.5 + 1e-3                             # within the paper's 7.5 m
    batch = {k: torch.stack([a[k], b[k]]) for k in a}
    args = (batch["points"], batch["weights"])
    at_truth = projection_loss(*args, batch["truth_r"], batch["truth_t"], batch["truth_r"], batch["truth_t"],
                               batch["k"][0])
    at_coarse = projection_loss(*args, batch["coarse_r"], batch["coarse_t"], batch["truth_r"], batch["truth_t"],
                                batch["k"][0])
    assert at_truth.item() == pytest.approx(0.0, abs=1e-3) and at_coarse.item() > 1.0
    (tmp_path / "bad.npz").write_bytes(b"not an npz")
    with pytest.raises(DatasetError, match="not a pose-frames cache"):
        PoseFrames.load(tmp_path / "bad.npz")


@pytest.mark.tools          # worker processes
def test_batches_made_ahead_by_spawned_workers_are_the_batches_made_here(tiny_dataset, tmp_path):
    from dels3d_ros.core.training.prefetch import Prefetched
    from dels3d_ros.core.training.samples import CameraJitter, PoseBatchSource

    ds = Dataset.load(tiny_dataset)
    renderer = renderer_for_map(SemanticMap.load(ds.map_path))
    config = PoseSampleConfig(size=(152, 128), points=64)
    try:
        frames = PoseFrames.build(ds, ds.split("test"), renderer, config)
    finally:
        renderer.release()
    frames.save(tmp_path / "frames.npz")
    source = PoseBatchSource((tiny_dataset,), (tmp_path / "frames.npz",), config, tuple(range(len(frames))), 3,
                             seed=5, jitter=CameraJitter())
    here = source.open()                            # this process's renderer
    ahead = Prefetched(source, steps=7, workers=2)  # two processes, each its own EGL context
    try:
        for step in (2, 3, 4, 5):
            a, b = ahead(step), here(step)
            assert a.keys() == b.keys() and a["image"].shape == (3, 3, 128, 152)
            for k in a:
                assert torch.equal(a[k], b[k]), (step, k)
        with pytest.raises(RuntimeError, match="step order"):
            ahead(5)
    finally:
        ahead.close()
        here.args[0].release()


def test_a_jittered_camera_sees_its_image_warped_the_way_the_map_renders_it(tiny_dataset):
    from dels3d_ros.core.geometry import Pose
    from dels3d_ros.core.training.samples import CameraJitter

    ds = Dataset.load(tiny_dataset)
    renderer = renderer_for_map(SemanticMap.load(ds.map_path))
    camera = ds.camera.scaled(152, 128)
    pose = ds.rounds["round_03"].poses[5]
    try:
        labels = renderer.render(pose, camera).labels
        image = np.repeat(labels[..., None].astype(np.uint8), 3, axis=2)     # the label map as the "image"
        jitter = CameraJitter(yaw_deg=8, pitch_deg=3, roll_deg=3, probability=1.0)
        for seed in range(3):
            warped, turned = jitter(image, pose, camera, np.random.default_rng(seed))
            assert np.array_equal(turned.t, pose.t)
            turn = turned.rotation * pose.rotation.inv()
            assert 1.0 < np.rad2deg(turn.magnitude()) < 9.5
            backwards = Pose.from_rotation(turn.inv() * pose.rotation, pose.t)
            seen = renderer.render(turned, camera).labels
            agree = (warped[..., 0] == seen).mean()
            assert agree > 0.75                                            # borders, splats and edges aside
            assert agree > (image[..., 0] == seen).mean() + 0.1
            assert agree > (warped[..., 0] == renderer.render(backwards, camera).labels).mean() + 0.2
    finally:
        renderer.release()
    untouched = CameraJitter(probability=0.0)(image, pose, camera, np.random.default_rng(0))
    assert untouched[0] is image and untouched[1] is pose


def test_turning_frames_are_drawn_at_the_share_asked_for():
    from dels3d_ros.core.training.samples import turn_weighted

    turning = np.zeros(100, bool)
    turning[:10] = True
    p = turn_weighted(turning, 0.3)
    assert p.sum() == pytest.approx(1.0) and p[turning].sum() == pytest.approx(0.3)
    draws = np.random.default_rng(0).choice(100, 20000, p=p)
    assert abs((draws < 10).mean() - 0.3) < 0.02
    assert turn_weighted(np.zeros(5, bool), 0.3) is None and turn_weighted(np.ones(5, bool), 0.3) is None
    with pytest.raises(ValueError, match="turn fraction"):
        turn_weighted(turning, 1.0)


def test_gru_windows_carry_the_odometry_composed_over_the_frames_they_skip():
    from types import SimpleNamespace

    from dels3d_ros.core.geometry import Pose
    from dels3d_ros.core.localization.odometry import OdometryNoise
    from dels3d_ros.core.training.samples import PoseSequences

    poses = [Pose.from_euler(-np.pi / 2, 0.0, 0.05 * k, [3.0 * k, 0.2 * k * k, 1.5]) for k in range(12)]
    drive = SimpleNamespace(poses=poses, stamps_ns=[k * 100_000_000 for k in range(12)])
    exact = OdometryNoise(0.0, 0.0, 0.0, 0.0)
    seqs = PoseSequences.simulate([drive], lambda r, noisy: noisy, 2, seed=0, source="test", odometry_noise=exact)
    w = seqs.window(1, start=2, length=4, stride=3)             # frames 2, 5, 8, 11 of the second simulation
    odo = w["odometry"].numpy()
    assert odo[0, 6] == 0 and np.all(odo[1:, 6] == 1)           # nothing before the window's first row
    for row, frame in enumerate((5, 8, 11), start=1):
        moved = poses[frame - 3].inverse() @ poses[frame]
        assert np.allclose(odo[row, :3], moved.t, atol=1e-4)
        assert np.allclose(odo[row, 3:6], moved.rotation.as_rotvec(), atol=1e-5)
    noisy = PoseSequences.simulate([drive], lambda r, noisy: noisy, 2, seed=0, source="test")
    assert np.array_equal(noisy.measured, seqs.measured)        # the GPS/IMU draws do not depend on the odometry's
    assert not np.allclose(noisy.odometry, seqs.odometry)
