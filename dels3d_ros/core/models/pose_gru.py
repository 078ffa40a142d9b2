"""The pose GRU (DESIGN.md, method step 5): a sequence of measured poses (the pose CNN's, or GPS/IMU's
alone for the paper's "Pose RNN w/o CNN") in, smoothed poses and their per-axis variances out.

Everything the network sees and says is relative to its previous estimate E_{k-1} (so it works anywhere on
any map): the measurement M_k enters as x_k = log(E_{k-1}^-1 M_k) (translation in E_{k-1}'s frame and a
rotation vector), with the time step; the GRU adds a residual d_k and E_k = E_{k-1} o exp(x_k + d_k).
An untrained net (zero head) returns the measurements as they are.

With odometry (`PoseGRUConfig.odometry`; wheel speed and gyro, what a car has besides GPS/IMU), the motion
u_k it measured since the previous frame enters too, and the step starts from it instead:
E_k = E_{k-1} o exp(u_k + d_k). A frame without odometry (flag 0) steps from the measurement as above."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import nn

from . import config_from_dict
from .rigid import so3_exp, so3_log


@dataclass(frozen=True)
class PoseGRUConfig:
    """The paper's 2 layers of 32 hidden units with residual connections."""

    hidden: int = 32
    layers: int = 2
    metres_per_unit: float = 1.0        # input scaling: a typical frame-to-frame offset is about one unit
    radians_per_unit: float = 0.05
    seconds_per_unit: float = 0.1
    initial_sigma_m: float = 1.0        # the variance head's starting point
    initial_sigma_rad: float = 0.02
    odometry: bool = False              # the relative motion odometry measured is an input (and the step's base)

    @classmethod
    def from_dict(cls, doc: dict) -> PoseGRUConfig:
        """Strict: an unknown key is an error naming it."""
        return config_from_dict(cls, doc, "pose GRU")


@dataclass
class GRUState:
    """What streaming carries from frame to frame: the last estimate (rotation (B, 3, 3), translation (B, 3))
    and the hidden state (layers, B, hidden)."""

    r: torch.Tensor
    t: torch.Tensor
    h: torch.Tensor


class PoseGRU(nn.Module):
    """forward(meas_r (B, T, 3, 3), meas_t (B, T, 3), dt (B, T) seconds, state, odometry (B, T, 7)) ->
    (est_r (B, T, 3, 3), est_t (B, T, 3), log_var (B, T, 6), state). log_var: translation x, y, z then rotation
    about x, y, z, in the estimate's own frame. Without a state the first measurement starts the sequence.
    odometry: the motion since the previous frame in that frame (translation, rotation vector) and a flag, 1
    where it was measured; None: none anywhere."""

    def __init__(self, config: PoseGRUConfig = PoseGRUConfig()) -> None:
        super().__init__()
        self.config = config
        self.embed = nn.Linear(14 if config.odometry else 7, config.hidden)
        self.cells = nn.ModuleList(nn.GRUCell(config.hidden, config.hidden) for _ in range(config.layers))
        self.head = nn.Linear(config.hidden, 12)
        nn.init.zeros_(self.head.weight)
        with torch.no_grad():
            self.head.bias.zero_()
            self.head.bias[6:9] = 2 * torch.log(torch.tensor(config.initial_sigma_m))
            self.head.bias[9:] = 2 * torch.log(torch.tensor(config.initial_sigma_rad))
        motion = [config.metres_per_unit] * 3 + [config.radians_per_unit] * 3
        self.register_buffer("scale", torch.tensor(motion + [config.seconds_per_unit]
                                                   + (motion + [1.0] if config.odometry else [])), persistent=False)

    def initial_state(self, r: torch.Tensor, t: torch.Tensor) -> GRUState:
        return GRUState(r, t, r.new_zeros(self.config.layers, len(r), self.config.hidden))

    def forward(self, meas_r: torch.Tensor, meas_t: torch.Tensor, dt: torch.Tensor,
                state: GRUState | None = None, odometry: torch.Tensor | None = None):
        state = state or self.initial_state(meas_r[:, 0], meas_t[:, 0])
        if self.config.odometry and odometry is None:
            odometry = meas_t.new_zeros(*meas_t.shape[:2], 7)
        r, t, h = state.r, state.t, list(state.h.unbind(0))
        out_r, out_t, out_var = [], [], []
        for k in range(meas_r.shape[1]):
            rel_t = ((meas_t[:, k] - t)[:, None, :] @ r).squeeze(1)        # x_k = log(E_{k-1}^-1 M_k)
            rel_w = so3_log(r.transpose(1, 2) @ meas_r[:, k])
            measured = torch.cat([rel_t, rel_w], 1)
            base = measured
            x = torch.cat([measured, dt[:, k, None]], 1)
            if self.config.odometry:
                u, known = odometry[:, k, :6], odometry[:, k, 6:]
                base = known * u + (1 - known) * measured                    # the step starts from u_k
                x = torch.cat([x, u, known], 1)
            z = self.embed(x / self.scale)
            for i, cell in enumerate(self.cells):                          # residual connections between layers
                h[i] = cell(z, h[i])
                z = z + h[i]
            y = self.head(z)
            step = base + y[:, :6] * self.scale[:6]                        # E_k = E_{k-1} o exp(x_k + d_k)
            t = t + (r @ step[:, :3, None]).squeeze(-1)
            r = r @ so3_exp(step[:, 3:])
            out_r.append(r)
            out_t.append(t)
            out_var.append(y[:, 6:])
        return (torch.stack(out_r, 1), torch.stack(out_t, 1), torch.stack(out_var, 1),
                GRUState(r, t, torch.stack(h, 0)))
