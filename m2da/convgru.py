"""Convolutional GRU cell whose hidden state is an explicit input and output."""

from __future__ import annotations

import torch
from torch import nn


class ConvGRUCell(nn.Module):
    """h' = (1 - z) * h + z * tanh(W [x, r * h]), with gates r, z = sigmoid(U [x, h]).

    x: (B, in_channels, H, W); h: (B, hidden, H, W) or None (zeros) -> h': (B, hidden, H, W).
    """

    def __init__(self, in_channels: int, hidden: int, kernel: int = 3):
        super().__init__()
        self.hidden = hidden
        self.gates = nn.Conv2d(in_channels + hidden, 2 * hidden, kernel, padding=kernel // 2)
        self.candidate = nn.Conv2d(in_channels + hidden, hidden, kernel, padding=kernel // 2)

    def initial_state(self, x: torch.Tensor) -> torch.Tensor:
        return x.new_zeros(x.shape[0], self.hidden, x.shape[2], x.shape[3])

    def forward(self, x: torch.Tensor, h: torch.Tensor | None = None) -> torch.Tensor:
        if h is None:
            h = self.initial_state(x)
        elif h.shape[0] != x.shape[0] or h.shape[1:] != (self.hidden, *x.shape[2:]):
            raise ValueError(f"hidden state of shape {tuple(h.shape)}: expected "
                             f"({x.shape[0]}, {self.hidden}, {x.shape[2]}, {x.shape[3]})")
        r, z = torch.sigmoid(self.gates(torch.cat((x, h), 1))).chunk(2, 1)
        candidate = torch.tanh(self.candidate(torch.cat((x, r * h), 1)))
        return (1 - z) * h + z * candidate
