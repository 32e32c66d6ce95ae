"""Output heads: waypoints (GRU), object map (MLP), traffic state (linear)."""

from __future__ import annotations

import torch
from torch import nn


class WaypointGRU(nn.Module):
    """forward(features (B, W, d), target_point (B, 2) m) -> waypoints (B, W, 2) m, ego frame.

    The GRU's hidden state starts as a linear embedding of the target point; each step
    outputs an increment and the waypoints are their running sum.
    """

    def __init__(self, d_model: int, hidden: int):
        super().__init__()
        self.embed_target = nn.Linear(2, hidden)
        self.gru = nn.GRU(d_model, hidden, batch_first=True)
        self.increment = nn.Linear(hidden, 2)

    def forward(self, features: torch.Tensor, target_point: torch.Tensor) -> torch.Tensor:
        h0 = self.embed_target(target_point.to(features.dtype))[None]
        out, _ = self.gru(features, h0)
        return self.increment(out).cumsum(1)


class ObjectMapHead(nn.Module):
    """forward(features (B, G*G, d)) -> object map (B, G, G, 7).

    Channel 0 is the occupancy logit; 1-6 are dx, dy, yaw, length, width, speed as in
    `m2da.config.ObjectMapConfig`.
    """

    def __init__(self, d_model: int, hidden: int, grid: int):
        super().__init__()
        self.grid = grid
        self.mlp = nn.Sequential(nn.Linear(d_model, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 7))

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        return self.mlp(features).view(features.shape[0], self.grid, self.grid, 7)


class TrafficHead(nn.Module):
    """forward(feature (B, 1, d)) -> logits (B, 3): red light, stop sign, junction."""

    def __init__(self, d_model: int, outputs: int = 3):
        super().__init__()
        self.linear = nn.Linear(d_model, outputs)

    def forward(self, feature: torch.Tensor) -> torch.Tensor:
        return self.linear(feature[:, 0])
