"""Driver-attention (DA) predictor: where a human driver would look, as a log-probability map.

MobileNetV2 encoder -> concat learned Gaussian priors -> spatial self-attention ->
inverted-residual projection -> ConvGRU (state carried across frames) -> decoder
(self-attention, three inverted-residual blocks with skip connections, channel attention)
-> 1-channel logits -> nearest upsampling to the input size -> domain smoothing -> log-softmax.
Batch norm, priors and smoothing are domain-adaptive (`m2da.domain`).
"""

from __future__ import annotations

from functools import partial

import torch
import torch.nn.functional as F
from torch import nn
from torchvision.models import mobilenet_v2
from torchvision.models.mobilenetv2 import InvertedResidual

from .config import AttentionConfig
from .convgru import ConvGRUCell
from .domain import DomainBatchNorm2d, DomainGaussianPriors, DomainSmoothing, set_domain
from .weights import load_matching, read_state_dict


class SpatialSelfAttention(nn.Module):
    """Non-local attention over positions, added back with a learned gain (starting at 0.1).

    x: (B, C, H, W) -> (B, C, H, W).
    """

    def __init__(self, channels: int):
        super().__init__()
        inner = max(channels // 8, 4)
        self.query = nn.Conv2d(channels, inner, 1)
        self.key = nn.Conv2d(channels, inner, 1)
        self.value = nn.Conv2d(channels, channels, 1)
        self.gamma = nn.Parameter(torch.full((1,), 0.1))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        b, c, h, w = x.shape
        q = self.query(x).flatten(2).transpose(1, 2)  # (B, HW, inner)
        k = self.key(x).flatten(2).transpose(1, 2)
        v = self.value(x).flatten(2).transpose(1, 2)  # (B, HW, C)
        out = F.scaled_dot_product_attention(q, k, v)
        return x + self.gamma * out.transpose(1, 2).reshape(b, c, h, w)


class ChannelAttention(nn.Module):
    """Squeeze-and-excitation: rescale channels by a gate from their global average."""

    def __init__(self, channels: int, reduction: int = 4):
        super().__init__()
        inner = max(channels // reduction, 4)
        self.gate = nn.Sequential(nn.Linear(channels, inner), nn.ReLU(inplace=True),
                                  nn.Linear(inner, channels), nn.Sigmoid())

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return x * self.gate(x.mean((2, 3)))[:, :, None, None]


class DAPredictor(nn.Module):
    """forward(image, hidden=None, domain='sim') -> (log_prob, hidden').

    image: (B, 3, H, W) ImageNet-normalised, H and W multiples of 32.
    hidden: (B, gru_hidden, H/32, W/32) or None for the first frame.
    log_prob: (B, 1, H, W), logsumexp over each map is 0.
    """

    STAGES = (slice(0, 7), slice(7, 14), slice(14, 18))  # MobileNetV2 blocks ending at stride 8, 16, 32

    def __init__(self, cfg: AttentionConfig, encoder_weights: str | None = None):
        super().__init__()
        self.cfg = cfg
        norm = partial(DomainBatchNorm2d, domains=cfg.domains)
        features = mobilenet_v2(weights=None, width_mult=cfg.width_mult, norm_layer=norm).features
        self.encoder = nn.ModuleList(features[s] for s in self.STAGES)  # strides 8, 16, 32
        if encoder_weights:
            load_matching(self.encoder, _encoder_names(read_state_dict(encoder_weights)), encoder_weights)
        c8, c16, c32 = (stage[-1].out_channels for stage in self.encoder)
        self.priors = DomainGaussianPriors(cfg.n_gaussians, cfg.domains)
        self.encoder_attention = SpatialSelfAttention(c32 + cfg.n_gaussians)
        self.project = InvertedResidual(c32 + cfg.n_gaussians, cfg.bottleneck, 1, 2, norm_layer=norm)
        self.gru = ConvGRUCell(cfg.bottleneck, cfg.gru_hidden, cfg.gru_kernel)
        d16, d8, d_out = cfg.decoder_channels
        self.decoder_attention = SpatialSelfAttention(cfg.gru_hidden)
        self.up16 = InvertedResidual(cfg.gru_hidden + c16, d16, 1, 2, norm_layer=norm)
        self.up8 = InvertedResidual(d16 + c8, d8, 1, 2, norm_layer=norm)
        self.refine = InvertedResidual(d8, d_out, 1, 2, norm_layer=norm)
        self.channel_attention = ChannelAttention(d_out)
        self.logits = nn.Conv2d(d_out, 1, 1)
        self.smoothing = DomainSmoothing(cfg.smoothing_kernel, cfg.domains)

    def forward(self, image: torch.Tensor, hidden: torch.Tensor | None = None,
                domain: str = "sim") -> tuple[torch.Tensor, torch.Tensor]:
        set_domain(self, domain)
        b, _, h, w = image.shape
        f8 = self.encoder[0](image)
        f16 = self.encoder[1](f8)
        f32 = self.encoder[2](f16)
        x = torch.cat((f32, self.priors(b, f32.shape[2], f32.shape[3]).to(f32.dtype)), 1)
        x = self.project(self.encoder_attention(x))
        hidden = self.gru(x, hidden)
        x = self.decoder_attention(hidden)
        x = self.up16(torch.cat((F.interpolate(x, size=f16.shape[2:], mode="nearest"), f16), 1))
        x = self.up8(torch.cat((F.interpolate(x, size=f8.shape[2:], mode="nearest"), f8), 1))
        x = self.logits(self.channel_attention(self.refine(x)))
        x = self.smoothing(F.interpolate(x, size=(h, w), mode="nearest"))
        log_prob = torch.log_softmax(x.flatten(1).float(), 1).view(b, 1, h, w)
        return log_prob, hidden


def _encoder_names(state: dict) -> dict:
    """torchvision MobileNetV2 names ('features.9.conv...') -> ours ('1.9.conv...': stage, then the
    block's original index, which a sliced Sequential keeps)."""
    renamed = {}
    for name, tensor in state.items():
        parts = name.removeprefix("features.").split(".", 1)
        if len(parts) == 2 and parts[0].isdigit():
            index = int(parts[0])
            for stage, s in enumerate(DAPredictor.STAGES):
                if s.start <= index < s.stop:
                    renamed[f"{stage}.{index}.{parts[1]}"] = tensor
    return renamed


def saliency_01(log_prob: torch.Tensor) -> torch.Tensor:
    """Log-probability map (B, 1, H, W) -> saliency S in [0, 1], each map's maximum at 1."""
    prob = log_prob.exp()
    return prob / prob.amax((2, 3), keepdim=True).clamp_min(1e-12)


def weight_front(image: torch.Tensor, saliency: torch.Tensor, a: float) -> torch.Tensor:
    """The DA-weighted front image img * (1 - a + a * S).

    image: (B, 3, H, W) in [0, 1]; saliency: (B, 1, H, W) in [0, 1]. With a = 0.5 an
    unattended pixel keeps half its intensity and a fully attended one all of it.
    """
    return image * (1 - a + a * saliency)
