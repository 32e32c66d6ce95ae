"""Transformer encoder over the fused tokens, and the decoder with the model's queries."""

from __future__ import annotations

import torch
from torch import nn

from .position import sine_2d


class TokenEncoder(nn.Module):
    """forward(tokens (B, N, d)) -> memory (B, N, d).

    In training, each token is replaced by a learned mask token with probability
    `mask_prob`, so the model learns not to lean on any single view or patch. norm_first:
    pre-norm layers and a final LayerNorm (see `TransformerConfig.norm_first`).
    """

    def __init__(self, d_model: int, heads: int, ffn: int, layers: int, dropout: float, mask_prob: float,
                 norm_first: bool = False):
        super().__init__()
        self.mask_prob = mask_prob
        self.mask_token = nn.Parameter(torch.zeros(d_model))
        layer = nn.TransformerEncoderLayer(d_model, heads, ffn, dropout, batch_first=True, norm_first=norm_first)
        self.layers = nn.TransformerEncoder(layer, layers, norm=nn.LayerNorm(d_model) if norm_first else None,
                                            enable_nested_tensor=False)

    def forward(self, tokens: torch.Tensor) -> torch.Tensor:
        if self.training and self.mask_prob > 0:
            drop = torch.rand(tokens.shape[:2], device=tokens.device) < self.mask_prob
            tokens = torch.where(drop[..., None], self.mask_token.to(tokens.dtype), tokens)
        return self.layers(tokens)


class QueryDecoder(nn.Module):
    """forward(memory (B, N, d)) -> (waypoint (B, W, d), perception (B, G*G, d), traffic (B, 1, d)).

    Queries: W learned waypoint queries, G*G perception queries (learned + sine PE of the
    G x G object grid) and one learned traffic query.
    """

    def __init__(self, d_model: int, heads: int, ffn: int, layers: int, dropout: float,
                 waypoints: int, grid: int, norm_first: bool = False):
        super().__init__()
        self.split = (waypoints, grid * grid, 1)
        self.queries = nn.Parameter(torch.randn(sum(self.split), d_model) * 0.02)
        pe = torch.zeros(sum(self.split), d_model)
        pe[waypoints:waypoints + grid * grid] = sine_2d(grid, grid, d_model).flatten(1).t()
        self.register_buffer("query_pe", pe, persistent=False)
        layer = nn.TransformerDecoderLayer(d_model, heads, ffn, dropout, batch_first=True, norm_first=norm_first)
        self.layers = nn.TransformerDecoder(layer, layers, norm=nn.LayerNorm(d_model) if norm_first else None)

    def forward(self, memory: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        queries = (self.queries + self.query_pe).to(memory.dtype).expand(memory.shape[0], -1, -1)
        out = self.layers(queries, memory)
        return tuple(out.split(self.split, 1))
