import cv2
import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dels3d_ros.core.datasets.format import Dataset  # noqa: E402
from dels3d_ros.core.geometry import Pose  # noqa: E402
from dels3d_ros.core.map.semantic_map import SemanticMap  # noqa: E402
from dels3d_ros.core.models.pose_cnn import PoseCNN, PoseCNNConfig  # noqa: E402
from dels3d_ros.core.models.pose_cnn_correlation import CorrelationPoseCNN, CorrelationPoseCNNConfig  # noqa: E402
from dels3d_ros.core.models.rigid import apply_correction  # noqa: E402
from dels3d_ros.core.render.renderer import renderer_for_map  # noqa: E402
from dels3d_ros.core.training.losses import loss_points, projection_loss  # noqa: E402


def test_the_default_network_reads_like_the_paper_and_starts_at_the_coarse_pose():
    net = PoseCNN()
    convs = [m.out_channels for m in net.modules() if isinstance(m, torch.nn.Conv2d)][::2]
    linears = [m.out_features for m in net.modules() if isinstance(m, torch.nn.Linear)]
    assert convs[1:] == [32, 32, 64, 128, 256] and linears == [1024, 128, 7]
    assert sum(p.numel() for p in net.parameters()) * 2 < 10 * 2**20     # ships in fp16 under 10 MB
    out = net(torch.rand(2, 3, 256, 304), torch.randint(0, 30, (2, 256, 304)))
    assert out.shape == (2, 7) and torch.count_nonzero(out) == 0
    with pytest.raises(ValueError, match="unknown keys"):
        PoseCNNConfig.from_dict({"stage_channels": [16, 16], "dropout": 0.5})


# each architecture at a quarter of its widths, so that 120 steps take seconds on 2 cores
NARROW = {"regression": lambda: PoseCNN(PoseCNNConfig(stage_channels=(8, 8, 16, 32, 64), fc_channels=(128, 32))),
          "correlation": lambda: CorrelationPoseCNN(CorrelationPoseCNNConfig(
              encoder_channels=(8, 8, 16), decoder_channels=16, head_channels=(32, 64), fc_channels=(128, 32)))}


@pytest.mark.parametrize("architecture", sorted(NARROW))
def test_the_network_overfits_one_tiny_batch_through_the_projection_loss(tiny_dataset, architecture):
    torch.manual_seed(0)
    ds = Dataset.load(tiny_dataset)
    renderer = renderer_for_map(SemanticMap.load(ds.map_path))
    cam = ds.camera.scaled(152, 128)
    r = ds.rounds[ds.split("test")[0]]
    rng = np.random.default_rng(0)
    images, labels, points, weights, coarse, truth = [], [], [], [], [], []
    try:
        for k in (4, 12):
            gt = r.poses[k]
            off = Pose.from_euler(0.02, -0.03, 0.05, [0.8, -0.3, 1.0])       # in the camera frame
            noisy = gt @ off
            images.append(cv2.resize(ds.image(r.name, r.frames[k]), (152, 128), interpolation=cv2.INTER_AREA))
            labels.append(renderer.render(noisy, cam, lod_pixels=8.0).labels)
            at_gt = renderer.render(gt, cam, with_depth=True, lod_pixels=8.0)
            xyz, w = loss_points(at_gt.depth, at_gt.labels, cam, gt, 512, rng)
            points.append(xyz)
            weights.append(w)
            coarse.append(noisy)
            truth.append(gt)
    finally:
        renderer.release()
    image = torch.tensor(np.stack(images)).permute(0, 3, 1, 2).float() / 255.0
    label = torch.tensor(np.stack(labels))
    pts, w = torch.tensor(np.stack(points)), torch.tensor(np.stack(weights))
    k = torch.tensor(cam.matrix, dtype=torch.float32)

    def rt(poses):
        return (torch.tensor(np.stack([p.rotation.as_matrix() for p in poses]), dtype=torch.float32),
                torch.tensor(np.stack([p.t for p in poses]), dtype=torch.float32))

    (r_c, t_c), (r_g, t_g) = rt(coarse), rt(truth)
    net = NARROW[architecture]()
    steps = 120
    opt = torch.optim.NAdam(net.parameters(), lr=2e-3)
    decay = torch.optim.lr_scheduler.LambdaLR(opt, lambda s: 1 - s / steps)
    # the map is far from the origin: points relative to the coarse camera keep float32 precise
    first = None
    for _ in range(steps):
        r_e, t_e = apply_correction(r_c, t_c - t_c, net(image, label))
        loss = projection_loss(pts - t_c[:, None], w, r_e, t_e, r_g, t_g - t_c, k)
        first = loss.item() if first is None else first
        opt.zero_grad()
        loss.backward()
        opt.step()
        decay.step()
    assert first > 5.0 and loss.item() < 0.1 * first, (first, loss.item())
