"""Output heads: waypoints (GRU), object map (MLP, optionally with a LiDAR branch), traffic state
(linear, optionally with a camera branch for the signals, whose features the GRU may read too)."""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F
from torch import nn

from .config import ConfigError, LidarConfig, ObjectMapConfig


class WaypointGRU(nn.Module):
    """forward(features (B, W, d), target_point (B, 2) m, signals (B, s) or None) -> waypoints
    (B, W, 2) m, ego frame.

    The GRU's hidden state starts as a linear embedding of the target point, plus one of the
    signal branch's features (`SignalFeatures`) when built with signal_features = s > 0; each
    step outputs an increment and the waypoints are their running sum. The signal embedding
    starts at zero, so adding it to a trained head leaves its plans as they were.
    """

    def __init__(self, d_model: int, hidden: int, signal_features: int = 0):
        super().__init__()
        self.signal_features = signal_features
        self.embed_target = nn.Linear(2, hidden)
        self.embed_signals = nn.Linear(signal_features, hidden) if signal_features else None
        if self.embed_signals is not None:
            nn.init.zeros_(self.embed_signals.weight)
            nn.init.zeros_(self.embed_signals.bias)
        self.gru = nn.GRU(d_model, hidden, batch_first=True)
        self.increment = nn.Linear(hidden, 2)

    def forward(self, features: torch.Tensor, target_point: torch.Tensor,
                signals: torch.Tensor | None = None) -> torch.Tensor:
        check_signals("waypoint", self.signal_features, signals)
        h0 = self.embed_target(target_point.to(features.dtype))
        if signals is not None:
            h0 = h0 + self.embed_signals(signals.to(features.dtype))
        out, _ = self.gru(features, h0[None])
        return self.increment(out).cumsum(1)


def check_signals(head: str, signal_features: int, signals: torch.Tensor | None) -> None:
    """Raise ValueError unless a head built for `signal_features` is given signals exactly when > 0."""
    if (signals is None) != (signal_features == 0):
        raise ValueError(f"{head} head built for {signal_features} signal features, "
                         f"given {None if signals is None else tuple(signals.shape)}")


class BEVCells(nn.Module):
    """forward(bev (B, 2, rows, cols)) -> (B, G*G, channels): LiDAR features per object cell.

    A small CNN at the BEV's own resolution over the object map's area (with a margin of
    context), max-pooled to the G x G grid, cell (row, col) as in `ObjectMapConfig`. The
    encoder's LiDAR tokens (stride 32: 8 m at lite's 0.25 m) are too coarse to place a car
    in a 1 m cell; this branch is what lets the map find agents.
    """

    def __init__(self, lidar: LidarConfig, objects: ObjectMapConfig, channels: int):
        super().__init__()
        self.grid = objects.grid
        self.rows, self.cols = object_area(lidar, objects)
        self.net = nn.Sequential(nn.Conv2d(2, channels // 2, 3, padding=1), nn.ReLU(inplace=True),
                                 nn.Conv2d(channels // 2, channels, 3, padding=2, dilation=2), nn.ReLU(inplace=True),
                                 nn.Conv2d(channels, channels, 3, padding=2, dilation=2), nn.ReLU(inplace=True))

    def forward(self, bev: torch.Tensor) -> torch.Tensor:
        area = self.net(bev)[:, :, self.rows[0]:self.rows[1], self.cols[0]:self.cols[1]]
        return F.adaptive_max_pool2d(area, self.grid).flatten(2).transpose(1, 2)


def object_area(lidar: LidarConfig, objects: ObjectMapConfig) -> tuple[tuple[int, int], tuple[int, int]]:
    """(first, last + 1) BEV rows and columns covering the object map's area exactly."""
    ratio = objects.cell / lidar.resolution
    r0, c0 = (lidar.x_max - objects.x_max) / lidar.resolution, (lidar.y_max - objects.y_max) / lidar.resolution
    side = objects.grid * ratio
    rows, cols = lidar.grid
    if not all(abs(v - round(v)) < 1e-6 for v in (ratio, r0, c0)) or r0 < 0 or c0 < 0 \
            or r0 + side > rows or c0 + side > cols:
        raise ConfigError(f"heads.object_bev: the object map (x <= {objects.x_max}, y <= {objects.y_max}, "
                          f"{objects.grid} cells of {objects.cell} m) must lie inside the LiDAR BEV "
                          f"(x <= {lidar.x_max}, y <= {lidar.y_max}, {rows} x {cols} of {lidar.resolution} m) "
                          "on whole BEV cells")
    r0, c0, side = round(r0), round(c0), round(side)
    return (r0, r0 + side), (c0, c0 + side)


class ObjectMapHead(nn.Module):
    """forward(features (B, G*G, d), cells (B, G*G, c) or None) -> object map (B, G, G, 7).

    Each cell's MLP reads its perception query and, with a LiDAR branch (`BEVCells`), that
    cell's BEV features. Channel 0 is the occupancy logit; 1-6 are dx, dy, yaw, length,
    width, speed as in `m2da.config.ObjectMapConfig`.
    """

    def __init__(self, d_model: int, hidden: int, grid: int, bev_channels: int = 0):
        super().__init__()
        self.grid = grid
        self.mlp = nn.Sequential(nn.Linear(d_model + bev_channels, hidden), nn.ReLU(inplace=True), nn.Linear(hidden, 7))

    def forward(self, features: torch.Tensor, cells: torch.Tensor | None = None) -> torch.Tensor:
        if cells is not None:
            features = torch.cat([features, cells.to(features.dtype)], -1)
        return self.mlp(features).view(features.shape[0], self.grid, self.grid, 7)


class SignalFeatures(nn.Module):
    """forward(band (B, 3, rows, cols) ImageNet-normalised) -> (B, 2 * channels).

    A small CNN on the front camera's signal band (`m2da.preprocess.signal_band`) at close
    to the camera's resolution, max- and mean-pooled over the band. The encoder sees the
    front camera at stride 32 of a 160-pixel crop (lite), where a traffic light's lamp is
    about one pixel: the traffic head then learnt where the car stands (at a stop line)
    rather than what the light shows. This branch is what lets it read the colour. Group
    norm, not batch norm: a batch's frames come from a few episodes (`ShardBatches`).
    """

    def __init__(self, channels: int):
        super().__init__()
        widths = (channels // 4, channels // 2, channels, channels)
        layers, cin = [], 3
        for i, width in enumerate(widths):
            layers += [nn.Conv2d(cin, width, 3, 1 if i == 0 else 2, 1, bias=False),
                       nn.GroupNorm(math.gcd(4, width), width), nn.ReLU(inplace=True)]
            if i == 0:
                layers.append(nn.MaxPool2d(2))
            cin = width
        self.net = nn.Sequential(*layers)
        self.out_features = 2 * channels

    def forward(self, band: torch.Tensor) -> torch.Tensor:
        h = self.net(band)
        return torch.cat([h.amax((2, 3)), h.mean((2, 3))], 1)


class TrafficHead(nn.Module):
    """forward(feature (B, 1, d), signals (B, s) or None) -> logits (B, 3): red light, stop
    sign, junction. `signals`: the signal branch's features (`SignalFeatures`), when built
    with signal_features = s > 0.

    signal_only: indices of the outputs read from the signals alone. The decoder's traffic
    query knows where the car stands, not what a light shows: with it, a car standing a few
    metres before a line at a green light (which the expert never does) read as a red light.
    """

    def __init__(self, d_model: int, outputs: int = 3, signal_features: int = 0, signal_only: tuple[int, ...] = ()):
        super().__init__()
        if signal_only and not signal_features:
            raise ValueError(f"traffic outputs {signal_only} read from the signals alone need signal features")
        self.signal_features = signal_features
        self.linear = nn.Linear(d_model + signal_features, outputs)
        mask = torch.ones(outputs, d_model + signal_features)
        mask[list(signal_only), :d_model] = 0
        self.register_buffer("mask", mask, persistent=False)

    def forward(self, feature: torch.Tensor, signals: torch.Tensor | None = None) -> torch.Tensor:
        check_signals("traffic", self.signal_features, signals)
        x = feature[:, 0] if signals is None else torch.cat([feature[:, 0], signals.to(feature.dtype)], 1)
        return F.linear(x, self.linear.weight * self.mask.to(x.dtype), self.linear.bias)
