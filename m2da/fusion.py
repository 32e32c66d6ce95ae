"""LVAFusion: LiDAR-vision-attention fusion of all views' tokens (the paper's module).

K_concat (every view's tokens) queries the LiDAR tokens (cross-attention 1, residual +
LayerNorm); the result queries the image tokens (cross-attention 2, residual + LayerNorm);
then self-attention and an FFN. The two cross-attentions have their own weights.
"""

from __future__ import annotations

import torch
from torch import nn


class CrossAttention(nn.Module):
    """LayerNorm(query + MHA(query, context, context)), or with norm_first
    query + MHA(LayerNorm(query), context, context). query: (B, Nq, d), context: (B, Nc, d)."""

    def __init__(self, d_model: int, heads: int, dropout: float, norm_first: bool = False):
        super().__init__()
        self.norm_first = norm_first
        self.attn = nn.MultiheadAttention(d_model, heads, dropout=dropout, batch_first=True)
        self.drop = nn.Dropout(dropout)
        self.norm = nn.LayerNorm(d_model)

    def forward(self, query: torch.Tensor, context: torch.Tensor) -> torch.Tensor:
        if self.norm_first:
            out, _ = self.attn(self.norm(query), context, context, need_weights=False)
            return query + self.drop(out)
        out, _ = self.attn(query, context, context, need_weights=False)
        return self.norm(query + self.drop(out))


class LVAFusion(nn.Module):
    """forward({view: (B, n_v, d)}) -> (B, sum n_v, d), tokens in the order of `views`."""

    def __init__(self, views: tuple[str, ...], d_model: int, heads: int, ffn: int, dropout: float,
                 norm_first: bool = False):
        super().__init__()
        self.views = views
        self.image_views = tuple(v for v in views if v != "lidar")
        self.lidar_attention = CrossAttention(d_model, heads, dropout, norm_first)
        self.image_attention = CrossAttention(d_model, heads, dropout, norm_first)
        self.mix = nn.TransformerEncoderLayer(d_model, heads, ffn, dropout, batch_first=True, norm_first=norm_first)

    def forward(self, tokens: dict[str, torch.Tensor]) -> torch.Tensor:
        k_concat = torch.cat([tokens[v] for v in self.views], 1)
        image = torch.cat([tokens[v] for v in self.image_views], 1)
        x = self.lidar_attention(k_concat, tokens["lidar"])
        x = self.image_attention(x, image)
        return self.mix(x)
