"""2D sine positional encoding (DETR's), for feature maps and the 20x20 perception queries."""

from __future__ import annotations

import math

import torch


def sine_2d(height: int, width: int, dim: int, temperature: float = 10000.0) -> torch.Tensor:
    """Encoding of a height x width grid -> (dim, height, width).

    The first dim/2 channels encode the row, the rest the column; each half alternates
    sine and cosine over geometric frequencies, positions normalised to (0, 2*pi].
    """
    if dim % 4:
        raise ValueError(f"dim={dim}: expected a multiple of 4")
    half = dim // 2
    rows = torch.arange(1, height + 1, dtype=torch.float32) / height * 2 * math.pi
    cols = torch.arange(1, width + 1, dtype=torch.float32) / width * 2 * math.pi
    freq = temperature ** (2 * (torch.arange(half) // 2) / half)

    def encode(pos: torch.Tensor) -> torch.Tensor:  # (n,) -> (n, half)
        angle = pos[:, None] / freq
        return torch.stack((angle[:, 0::2].sin(), angle[:, 1::2].cos()), dim=2).flatten(1)

    pe_r = encode(rows)[:, None, :].expand(height, width, half)
    pe_c = encode(cols)[None, :, :].expand(height, width, half)
    return torch.cat((pe_r, pe_c), dim=2).permute(2, 0, 1).contiguous()
