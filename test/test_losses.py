import numpy as np
import pytest

torch = pytest.importorskip("torch")

from dels3d_ros.core.camera import PinholeCamera  # noqa: E402
from dels3d_ros.core.geometry import Pose  # noqa: E402
from dels3d_ros.core.labels import DEFAULT_TABLE  # noqa: E402
from dels3d_ros.core.models.rigid import apply_correction, quaternion_to_matrix  # noqa: E402
from dels3d_ros.core.training.losses import alignment_loss, loss_points, pose_cnn_loss, projection_loss  # noqa: E402

CAM = PinholeCamera(250.0, 250.0, 151.5, 127.5, 304, 256)
K = torch.tensor(CAM.matrix, dtype=torch.float64)
ROAD, POLE, CAR = (DEFAULT_TABLE.by_name(n).id for n in ("car-lane", "light-pole", "car"))


def pose_tensors(*poses):
    r = torch.tensor(np.stack([p.rotation.as_matrix() for p in poses]))
    t = torch.tensor(np.stack([p.t for p in poses]))
    return r, t


def scene(rng, n=400):
    """Map points in front of a camera at the origin looking along +x (optical z = map x)."""
    truth = Pose.from_matrix(np.array([[0, 0, 1, 0], [-1, 0, 0, 0], [0, -1, 0, 1.6], [0, 0, 0, 1.0]]))
    pts = np.c_[rng.uniform(5, 40, n), rng.uniform(-8, 8, n), rng.uniform(0, 6, n)]
    return truth, torch.tensor(pts[None])


def test_projection_loss_is_zero_at_the_truth_and_grows_with_the_offset():
    truth, pts = scene(np.random.default_rng(0))
    w = torch.ones(1, pts.shape[1], dtype=torch.float64)
    r_gt, t_gt = pose_tensors(truth)
    assert projection_loss(pts, w, r_gt, t_gt, r_gt, t_gt, K).item() == pytest.approx(0.0, abs=1e-9)
    losses = []
    for offset in (0.1, 0.5, 2.0):
        r, t = pose_tensors(Pose(truth.q, truth.t + [0.0, offset, 0.0]))
        losses.append(projection_loss(pts, w, r, t, r_gt, t_gt, K).item())
    assert 0 < losses[0] < losses[1] < losses[2]
    turned = Pose.from_euler(0.0, 0.0, np.deg2rad(2.0), [0, 0, 0]) @ truth
    r, t = pose_tensors(turned)
    assert projection_loss(pts, w, r, t, r_gt, t_gt, K).item() > 5.0     # 2 deg is ~9 px at f = 250


def test_class_weights_act_and_movers_weigh_nothing():
    rng = np.random.default_rng(1)
    truth, pts = scene(rng)
    near = torch.tensor(np.c_[rng.uniform(3, 6, 50), rng.uniform(-2, 2, 50), rng.uniform(0, 3, 50)][None])
    r_gt, t_gt = pose_tensors(truth)
    r, t = pose_tensors(Pose(truth.q, truth.t + [0.3, 0.2, 0.0]))
    table = DEFAULT_TABLE.loss_weights()
    both = torch.cat([pts, near], 1)

    def loss(far_class, near_class):
        w = torch.tensor(np.r_[np.full(pts.shape[1], table[far_class]), np.full(50, table[near_class])])[None]
        return projection_loss(both, w, r, t, r_gt, t_gt, K).item()

    alone = projection_loss(pts, torch.ones(1, pts.shape[1], dtype=torch.float64), r, t, r_gt, t_gt, K).item()
    assert loss(ROAD, CAR) == pytest.approx(alone)                 # the car's points change nothing
    assert loss(ROAD, POLE) > 2 * loss(ROAD, ROAD)                 # near poles (weight 100) dominate


def test_loss_points_come_from_the_depth_at_the_truth_with_class_weights():
    truth, pts = scene(np.random.default_rng(2))
    uv = CAM.project_world(pts[0].numpy(), truth)
    depth = np.zeros((CAM.height, CAM.width), np.float32)
    labels = np.zeros((CAM.height, CAM.width), np.uint8)
    u, v = np.round(uv[0]).astype(int).T
    ok = (u >= 0) & (u < CAM.width) & (v >= 0) & (v < CAM.height)
    depth[v[ok], u[ok]] = uv[1][ok]
    labels[v[ok], u[ok]] = POLE
    xyz, w = loss_points(depth, labels, CAM, truth, 1000, np.random.default_rng(0))
    real = w > 0
    assert real.sum() == len(np.unique(v[ok] * CAM.width + u[ok])) and np.all(w[real] == 100.0)
    back_uv, back_z = CAM.project_world(xyz[real], truth)
    assert np.allclose(back_uv, np.round(back_uv), atol=1e-3) and np.all(back_z > 0)


def test_the_network_output_corrects_the_coarse_pose_in_se3():
    rng = np.random.default_rng(3)
    coarse = Pose.from_euler(*rng.uniform(-0.3, 0.3, 3), rng.uniform(-50, 50, 3))
    truth = Pose.from_euler(*rng.uniform(-0.3, 0.3, 3), coarse.t + rng.uniform(-3, 3, 3))
    delta = coarse.inverse() @ truth
    r_c, t_c = pose_tensors(coarse)
    zero = torch.zeros(1, 7, dtype=torch.float64)
    r, t = apply_correction(r_c, t_c, zero)
    assert torch.allclose(r, r_c) and torch.allclose(t, t_c)           # an all-zero output changes nothing
    out = torch.tensor(np.r_[delta.q - [0, 0, 0, 1], delta.t][None])
    r, t = apply_correction(r_c, t_c, out)
    assert np.allclose(r[0].numpy(), truth.rotation.as_matrix(), atol=1e-9)
    assert np.allclose(t[0].numpy(), truth.t, atol=1e-9)
    q = torch.tensor(rng.normal(size=(5, 4)))
    m = quaternion_to_matrix(q)
    assert torch.allclose(m @ m.transpose(1, 2), torch.eye(3, dtype=torch.float64).expand(5, 3, 3), atol=1e-9)
    assert torch.allclose(torch.det(m), torch.ones(5, dtype=torch.float64))


def test_alignment_loss_is_zero_at_the_truth_grows_with_the_offset_and_a_far_camera_does_not_pay():
    truth, pts = scene(np.random.default_rng(4))
    w = torch.ones(1, pts.shape[1], dtype=torch.float64)
    r_gt, t_gt = pose_tensors(truth)
    assert alignment_loss(pts, w, r_gt, t_gt, r_gt, t_gt).item() == pytest.approx(0.0, abs=1e-9)
    shifted = [alignment_loss(pts, w, *pose_tensors(Pose(truth.q, truth.t + [0.0, d, 0.0])), r_gt, t_gt).item()
               for d in (0.1, 0.5, 2.0)]
    assert shifted == pytest.approx([0.1, 0.5, 2.0])                   # a pure shift moves every point by it
    # the projection loss's way out: a camera 500 m behind sees every point near the principal point
    offset = Pose(truth.q, truth.t + [5.0, 0.0, 0.0])
    far = Pose(truth.q, truth.t + [-500.0, 0.0, 0.0])
    proj = [projection_loss(pts, w, *pose_tensors(p), r_gt, t_gt, K).item() for p in (offset, far)]
    align = [alignment_loss(pts, w, *pose_tensors(p), r_gt, t_gt).item() for p in (offset, far)]
    assert proj[1] < proj[0] and align[1] > 50 * align[0]
    both = pose_cnn_loss(pts, w, *pose_tensors(far), r_gt, t_gt, K).item()
    assert both == pytest.approx(align[1] + 0.05 * proj[1])
