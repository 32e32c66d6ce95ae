"""Per-view tokens: local tokens from a feature map, plus one global token per view."""

from __future__ import annotations

import torch
from torch import nn

from .position import sine_2d


class ViewTokenizer(nn.Module):
    """Feature maps of each view -> token sequences.

    local tokens  = features + 2D sine PE + view embedding          (h*w per view)
    global token  = mean-pooled features + sensor embedding + view embedding   (1 per view)
    forward({view: (B, d, h, w)}) -> {view: (B, 1 + h*w, d)}, global token first.
    """

    def __init__(self, grids: dict[str, tuple[int, int]], d_model: int):
        super().__init__()
        self.views = tuple(grids)
        self.view_embed = nn.Parameter(torch.randn(len(self.views), d_model) * 0.02)
        self.sensor_embed = nn.Parameter(torch.randn(2, d_model) * 0.02)  # 0 camera, 1 lidar
        for view, (h, w) in grids.items():
            self.register_buffer(f"pe_{view}", sine_2d(h, w, d_model).flatten(1).t(), persistent=False)

    def forward(self, features: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        tokens = {}
        for i, view in enumerate(self.views):
            f = features[view]
            view_e = self.view_embed[i]
            local = f.flatten(2).transpose(1, 2) + getattr(self, f"pe_{view}") + view_e
            sensor_e = self.sensor_embed[1 if view == "lidar" else 0]
            global_ = f.mean((2, 3)) + sensor_e + view_e
            tokens[view] = torch.cat((global_[:, None], local), 1)
        return tokens
