"""Training losses. The pose CNN's is the paper's geometric projection loss: 3D points back-projected
from a depth map rendered at the ground-truth pose, projected under the estimated and the true pose,
the image-plane distance weighted by each point's class (DESIGN.md, method step 4)."""

from __future__ import annotations

import numpy as np
import torch

from ..camera import PinholeCamera
from ..geometry import Pose
from ..labels import DEFAULT_TABLE, ClassTable
from ..models.rigid import project, so3_log


def projection_loss(points: torch.Tensor, weights: torch.Tensor, r_est: torch.Tensor, t_est: torch.Tensor,
                    r_gt: torch.Tensor, t_gt: torch.Tensor, k: torch.Tensor) -> torch.Tensor:
    """sum_x w_x |pi(x, T_est) - pi(x, T_gt)|_2 / sum_x w_x, pixels, averaged over the batch.

    points (B, N, 3) in the map frame, weights (B, N) (the class weights; 0 for padding), poses camera-to-map
    as rotation (B, 3, 3) and translation (B, 3), k the intrinsics of the image the pixels are measured in."""
    distance = (project(points, r_est, t_est, k) - project(points, r_gt, t_gt, k)).norm(dim=-1)
    return ((weights * distance).sum(-1) / weights.sum(-1).clamp_min(1e-9)).mean()


def alignment_loss(points: torch.Tensor, weights: torch.Tensor, r_est: torch.Tensor, t_est: torch.Tensor,
                   r_gt: torch.Tensor, t_gt: torch.Tensor) -> torch.Tensor:
    """sum_x w_x |T_est^-1 x - T_gt^-1 x|_2 / sum_x w_x, metres: the same points compared in 3D, in the camera.

    The projection loss alone has a way out when the pose is far off (metres): a camera pushed far back
    projects every point near the principal point, which beats the coarse pose's pixel distances while the
    pose gets no better (measured on SynthTown small: 59 -> 20 px, 4.9 m / 8.4 deg -> 4.8 m / 9.2 deg).
    Distances in 3D leave no such way out; far points still weigh rotation by their lever arm."""
    cam_est = (points - t_est[:, None, :]) @ r_est
    cam_gt = (points - t_gt[:, None, :]) @ r_gt
    distance = (cam_est - cam_gt).norm(dim=-1)
    return ((weights * distance).sum(-1) / weights.sum(-1).clamp_min(1e-9)).mean()


def pose_cnn_loss(points: torch.Tensor, weights: torch.Tensor, r_est: torch.Tensor, t_est: torch.Tensor,
                  r_gt: torch.Tensor, t_gt: torch.Tensor, k: torch.Tensor,
                  metres_per_pixel: float = 0.05) -> torch.Tensor:
    """The pose CNN's training loss: the 3D alignment of the loss points plus the paper's projection loss
    (pixels, at metres_per_pixel), which sharpens the pose in the image once it is close."""
    return (alignment_loss(points, weights, r_est, t_est, r_gt, t_gt)
            + metres_per_pixel * projection_loss(points, weights, r_est, t_est, r_gt, t_gt, k))


def loss_points(depth: np.ndarray, labels: np.ndarray, camera: PinholeCamera, camera_to_map: Pose, count: int,
                rng: np.random.Generator, table: ClassTable = DEFAULT_TABLE) -> tuple[np.ndarray, np.ndarray]:
    """count map points (count, 3) float32 back-projected from a depth map rendered at the true pose, and their
    class weights (count,); drawn among the rendered pixels, weight 0 (padding) where there are too few."""
    v, u = np.nonzero(depth > 0)
    xyz = np.zeros((count, 3), np.float32)
    w = np.zeros(count, np.float32)
    if len(u):
        pick = rng.choice(len(u), size=min(count, len(u)), replace=False)
        u, v = u[pick], v[pick]
        z = depth[v, u].astype(np.float64)
        cam = np.stack([(u - camera.cx) / camera.fx * z, (v - camera.cy) / camera.fy * z, z], axis=1)
        xyz[: len(u)] = camera_to_map.transform(cam)
        w[: len(u)] = table.loss_weights()[labels[v, u]]
    return xyz, w


def pose_sequence_loss(est_r: torch.Tensor, est_t: torch.Tensor, log_var: torch.Tensor, truth_r: torch.Tensor,
                       truth_t: torch.Tensor, metres_per_radian: float = 40.0,
                       nll_weight: float = 0.1) -> tuple[torch.Tensor, torch.Tensor]:
    """The pose GRU's loss: |e_t| + metres_per_radian |e_r| per frame (errors in the estimate's frame) plus the
    Gaussian negative log-likelihood of those errors under the predicted variances, which sees the errors
    but cannot move them (detached). Returns (total, the pose part) averaged over frames."""
    e_t = ((truth_t - est_t)[..., None, :] @ est_r).squeeze(-2)
    e_r = so3_log(est_r.transpose(-1, -2) @ truth_r)
    pose = (_norm(e_t) + metres_per_radian * _norm(e_r)).mean()
    e = torch.cat([e_t, e_r], -1).detach()
    nll = 0.5 * (e * e * torch.exp(-log_var) + log_var).sum(-1).mean()
    return pose + nll_weight * nll, pose


def _norm(v: torch.Tensor) -> torch.Tensor:
    """Euclidean norm with a finite gradient at zero."""
    return (v * v).sum(-1).add(1e-12).sqrt()


def absolute_pose_loss(q_est: torch.Tensor, t_est: torch.Tensor, q_gt: torch.Tensor, t_gt: torch.Tensor,
                       beta: float = 100.0) -> torch.Tensor:
    """PoseNet's loss (Kendall et al. 2015): |t_est - t|_2 + beta |q_est / |q_est| - q|_2, metres, with the
    quaternion's sign (q and -q are one rotation) taken as the nearer one."""
    q_est = q_est / q_est.norm(dim=-1, keepdim=True).clamp_min(1e-9)
    q_err = torch.minimum((q_est - q_gt).norm(dim=-1), (q_est + q_gt).norm(dim=-1))
    return (_norm(t_est - t_gt) + beta * q_err).mean()


def segmentation_loss(scores: torch.Tensor, labels: torch.Tensor, intermediate: list[torch.Tensor] = (),
                      intermediate_weight: float = 0.4) -> torch.Tensor:
    """Softmax cross-entropy over the labelled pixels (id 0, unlabelled, is ignored), plus the intermediate
    heads' (paper Sec. 4.3) against the labels taken down to their size (nearest)."""
    loss = torch.nn.functional.cross_entropy(scores, labels, ignore_index=0)
    for s in intermediate:
        small = torch.nn.functional.interpolate(labels[:, None].float(), size=s.shape[-2:], mode="nearest")
        loss = loss + intermediate_weight * torch.nn.functional.cross_entropy(s, small[:, 0].long(), ignore_index=0)
    return loss
