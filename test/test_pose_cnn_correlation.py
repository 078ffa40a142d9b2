import pytest

torch = pytest.importorskip("torch")

from dels3d_ros.core.models.correlation import cost_volume, warp  # noqa: E402
from dels3d_ros.core.models.pose_cnn_correlation import (  # noqa: E402
    CorrelationPoseCNN,
    CorrelationPoseCNNConfig,
)


def _shifted(a: torch.Tensor, dx: int, dy: int) -> torch.Tensor:
    """b(x) = a(x - (dx, dy)): a moved right by dx and down by dy."""
    return torch.roll(a, (dy, dx), dims=(2, 3))


def test_the_cost_volume_peaks_at_the_displacement_between_two_feature_maps():
    torch.manual_seed(0)
    a = torch.randn(2, 16, 12, 14)
    b = _shifted(a, 2, -1)
    radius = 3
    volume = cost_volume(a, b, radius)
    assert volume.shape == (2, 49, 12, 14)
    k = 2 * radius + 1
    shift = (-1 + radius) * k + (2 + radius)
    # away from the border the roll wrapped: b(x + shift) is a(x)
    assert torch.allclose(volume[:, shift, 3:9, 3:11], (a * a).mean(1)[:, 3:9, 3:11])
    assert (volume[:, :, 3:9, 3:11].argmax(1) == shift).float().mean() > 0.9
    # one entry by its definition: a(x) . b(x + d) / C
    y, x, dy, dx = 5, 6, 1, -2
    expected = (a[0, :, y, x] * b[0, :, y + dy, x + dx]).sum() / 16
    assert torch.isclose(volume[0, (dy + radius) * k + dx + radius, y, x], expected)
    assert torch.all(cost_volume(a, b, 1)[:, :, 0, :][:, :3] == 0)       # above the top row: zero


def test_warping_by_a_whole_pixel_flow_undoes_the_shift_and_a_half_pixel_one_interpolates():
    torch.manual_seed(1)
    a = torch.randn(1, 4, 10, 12)
    b = _shifted(a, 3, 2)
    flow = torch.zeros(1, 2, 10, 12)
    flow[:, 0], flow[:, 1] = 3.0, 2.0
    assert torch.allclose(warp(b, flow)[..., :8, :9], a[..., :8, :9], atol=1e-5)
    assert torch.all(warp(b, flow)[..., 8:, :] == 0)         # sampled below the image: zero
    flow[:, 0], flow[:, 1] = 0.5, 0.0
    assert torch.allclose(warp(a, flow)[..., :11], (a[..., :11] + a[..., 1:]) / 2, atol=1e-5)


def test_the_correlation_network_starts_at_the_coarse_pose_and_ships_under_10_mb():
    net = CorrelationPoseCNN()
    assert sum(p.numel() for p in net.parameters()) * 2 < 10 * 2**20     # fp16
    for h, w in ((128, 152), (100, 132)):                    # and a size whose 1/4 and 1/8 do not halve evenly
        out = net(torch.rand(2, 3, h, w), torch.randint(0, 30, (2, h, w)))
        assert out.shape == (2, 7) and torch.count_nonzero(out) == 0
    out.sum().backward()
    assert net.head.weight.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="unknown keys"):
        CorrelationPoseCNNConfig.from_dict({"coarse_radius": 3, "stage_channels": [16, 16]})
