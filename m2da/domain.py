"""Domain-adaptive layers: one set of parameters per named dataset, chosen per batch.

A module holding such layers switches them all with `set_domain(module, name)`; the
DA predictor does so at the start of each forward, so one batch is one domain.
"""

from __future__ import annotations

import math

import torch
from torch import nn

SIGMA_MIN, SIGMA_MAX = 0.02, 2.0  # prior widths as fractions of the image (keeps training finite)


class DomainAdaptive(nn.Module):
    """Base for layers that keep one copy of their parameters per domain."""

    def __init__(self, domains: tuple[str, ...]):
        super().__init__()
        self.domains = tuple(domains)
        self.domain = self.domains[0]

    def use(self, domain: str) -> None:
        if domain not in self.domains:
            raise ValueError(f"domain={domain!r}: expected one of {self.domains}")
        self.domain = domain


def set_domain(module: nn.Module, domain: str) -> None:
    """Switch every domain-adaptive layer inside `module` to `domain`. The layers are
    found once per module (walking a MobileNetV2's modules each batch costs ~3 ms)."""
    layers = module.__dict__.get("_domain_layers")
    if layers is None:
        layers = module.__dict__["_domain_layers"] = [m for m in module.modules() if isinstance(m, DomainAdaptive)]
    for m in layers:
        m.use(domain)


class DomainBatchNorm2d(DomainAdaptive):
    """BatchNorm2d with separate statistics and affine parameters per domain."""

    def __init__(self, num_features: int, domains: tuple[str, ...]):
        super().__init__(domains)
        self.norms = nn.ModuleDict({d: nn.BatchNorm2d(num_features) for d in self.domains})

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.norms[self.domain](x)


class DomainGaussianPriors(DomainAdaptive):
    """Learned Gaussian prior maps (UNISAL): n anisotropic Gaussians per domain.

    forward(batch, height, width) -> (batch, n, height, width), each map peaking at 1.
    Means start spread over the image, widths at a quarter of it.
    """

    def __init__(self, n: int, domains: tuple[str, ...]):
        super().__init__(domains)
        grid = torch.linspace(0.2, 0.8, math.ceil(math.sqrt(n)))
        mu = torch.cartesian_prod(grid, grid)[:n]
        self.mu = nn.ParameterDict({d: nn.Parameter(mu.clone()) for d in self.domains})
        self.log_sigma = nn.ParameterDict(
            {d: nn.Parameter(torch.full((n, 2), math.log(0.25))) for d in self.domains})

    def forward(self, batch: int, height: int, width: int) -> torch.Tensor:
        mu = self.mu[self.domain]
        sigma = self.log_sigma[self.domain].clamp(math.log(SIGMA_MIN), math.log(SIGMA_MAX)).exp()
        ys = torch.linspace(0, 1, height, device=mu.device)
        xs = torch.linspace(0, 1, width, device=mu.device)
        gy = ((ys[None, :] - mu[:, :1]) / sigma[:, :1]) ** 2  # (n, height)
        gx = ((xs[None, :] - mu[:, 1:]) / sigma[:, 1:]) ** 2  # (n, width)
        maps = torch.exp(-0.5 * (gy[:, :, None] + gx[:, None, :]))
        return maps.unsqueeze(0).expand(batch, -1, -1, -1)


class DomainSmoothing(DomainAdaptive):
    """A k x k single-channel convolution per domain, initialised to a Gaussian (sigma = k/6)."""

    def __init__(self, kernel: int, domains: tuple[str, ...]):
        super().__init__(domains)
        r = torch.arange(kernel, dtype=torch.float32) - kernel // 2
        g = torch.exp(-0.5 * (r / (kernel / 6)) ** 2)
        g2 = torch.outer(g, g)
        g2 = (g2 / g2.sum()).view(1, 1, kernel, kernel)
        self.convs = nn.ModuleDict()
        for d in self.domains:
            conv = nn.Conv2d(1, 1, kernel, padding=kernel // 2, bias=False, padding_mode="replicate")
            conv.weight.data.copy_(g2)
            self.convs[d] = conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.convs[self.domain](x)
