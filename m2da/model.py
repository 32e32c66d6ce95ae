"""The M2DA model: DA predictor, encoders, LVAFusion, transformer and heads; `build(config)`.

    model = build(preset("lite"))
    out = model(model.example_inputs(1))          # or real inputs, see M2DA.forward
    out["waypoints"]  # (B, 10, 2) metres, ego frame
"""

from __future__ import annotations

from pathlib import Path

import torch
import torch.nn.functional as F
from torch import nn
from torch.fx.experimental.optimization import fuse

from .attention import DAPredictor, saliency_01, weight_front
from .backbone import ResNetEncoder
from .config import M2DAConfig
from .fusion import LVAFusion
from .heads import BEVCells, ObjectMapHead, SignalFeatures, TrafficHead, WaypointGRU
from .tokens import ViewTokenizer
from .transformer import QueryDecoder, TokenEncoder

CAMERA_VIEWS = ("left", "front", "right", "front_da")


class M2DA(nn.Module):
    def __init__(self, cfg: M2DAConfig):
        super().__init__()
        self.cfg = cfg
        t, views = cfg.transformer, cfg.fusion.views
        self.views = views
        self.camera_views = tuple(v for v in views if v in CAMERA_VIEWS)
        self.register_buffer("mean", torch.tensor(cfg.camera.mean).view(1, 3, 1, 1), persistent=False)
        self.register_buffer("std", torch.tensor(cfg.camera.std).view(1, 3, 1, 1), persistent=False)
        self.attention = DAPredictor(cfg.attention, cfg.backbone.attention_weights) \
            if "front_da" in views else None
        self.camera_encoder = ResNetEncoder(cfg.backbone.camera, 3, t.d_model, cfg.backbone.camera_weights) \
            if self.camera_views else None
        self.lidar_encoder = ResNetEncoder(cfg.backbone.lidar, 2, t.d_model, cfg.backbone.lidar_weights) \
            if "lidar" in views else None
        self.tokenizer = ViewTokenizer({v: self.feature_grid(v) for v in views}, t.d_model)
        self.fusion = LVAFusion(views, t.d_model, t.heads, t.ffn, t.dropout, t.norm_first) \
            if cfg.fusion.lvafusion else None
        self.encoder = TokenEncoder(t.d_model, t.heads, t.ffn, t.encoder_layers, t.dropout, t.token_mask_prob,
                                    t.norm_first)
        self.decoder = QueryDecoder(t.d_model, t.heads, t.ffn, t.decoder_layers, t.dropout,
                                    cfg.heads.waypoints, cfg.objects.grid, t.norm_first)
        self.object_cells = BEVCells(cfg.lidar, cfg.objects, cfg.heads.object_bev) \
            if cfg.heads.object_bev and "lidar" in views else None
        self.object_head = ObjectMapHead(t.d_model, cfg.heads.object_hidden, cfg.objects.grid,
                                         cfg.heads.object_bev if self.object_cells is not None else 0)
        self.signals = SignalFeatures(cfg.heads.traffic_signals) if cfg.heads.traffic_signals else None
        self.traffic_signals = SignalFeatures(cfg.heads.traffic_signals) if cfg.heads.traffic_own_signals else None
        self.waypoint_head = WaypointGRU(t.d_model, cfg.heads.gru_hidden,
                                         self.signals.out_features if cfg.heads.waypoint_signals else 0)
        self.traffic_head = TrafficHead(t.d_model, len(cfg.heads.traffic),
                                        self.signals.out_features if self.signals is not None else 0,
                                        tuple(cfg.heads.traffic.index(name) for name in cfg.heads.signal_only))
        for module in self.modules():  # torch's layers take one dropout for all; the weights' own is set here
            if isinstance(module, nn.MultiheadAttention):
                module.dropout = t.attention_dropout

    def input_names(self) -> tuple[str, ...]:
        """The sensor inputs this model reads, of 'left', 'front', 'right', 'lidar' (DA reads
        'front') and 'front_signals' (the front camera's signal band, with a signal branch)."""
        reads = tuple(v for v in ("left", "front", "right", "lidar")
                      if v in self.views or (v == "front" and "front_da" in self.views))
        return reads + (("front_signals",) if self.signals is not None else ())

    def input_shape(self, view: str) -> tuple[int, int, int]:
        """(channels, height, width) the model expects for an input view."""
        cam = self.cfg.camera
        if view == "lidar":
            return (2, *self.cfg.lidar.grid)
        if view == "front_signals":
            return (3, *cam.signal_size)
        size = cam.side_crop if view in ("left", "right") else cam.front_crop
        return (3, size, size)

    def feature_grid(self, view: str) -> tuple[int, int]:
        """(h, w) of a view's stage-4 feature map: ResNet stride 32, rounded up."""
        _, h, w = self.input_shape(view)
        return (-(-h // 32), -(-w // 32))

    def token_count(self) -> int:
        """Tokens entering the encoder: local tokens plus one global token per view."""
        return sum(h * w + 1 for h, w in map(self.feature_grid, self.views))

    def normalize(self, image: torch.Tensor) -> torch.Tensor:
        """(B, 3, H, W) in [0, 1] -> ImageNet-normalised."""
        return (image - self.mean.to(image.dtype)) / self.std.to(image.dtype)

    def forward(self, inputs: dict[str, torch.Tensor], da_hidden: torch.Tensor | None = None,
                domain: str = "sim") -> dict[str, torch.Tensor]:
        """inputs: 'left', 'right' (B, 3, s, s), 'front' (B, 3, f, f) floats in [0, 1];
        'lidar' (B, 2, rows, cols) BEV histogram; 'target_point' (B, 2) metres, ego frame;
        with a signal branch, 'front_signals' (B, 3, rows, cols) in [0, 1], the front camera's
        signal band. Only the inputs in `input_names()` are needed. da_hidden: the DA ConvGRU state
        returned by the previous frame of the same vehicle, or None.

        Returns 'waypoints' (B, W, 2) m; 'objects' (B, G, G, 7) with channel 0 a logit;
        'traffic' (B, 3) logits; with DA, 'attention' (B, 1, h, w) log-probability at the DA
        input size (cfg.attention.input_size) and 'da_hidden' for the next frame.
        """
        dtype = self.mean.dtype
        inputs = {k: v.to(dtype) for k, v in inputs.items()}
        out = {}
        images = {v: inputs[v] for v in self.camera_views if v != "front_da"}
        if self.attention is not None:
            front = inputs["front"]
            if da_hidden is not None:
                da_hidden = da_hidden.to(dtype)
            da_size = tuple(self.cfg.attention.input_size)
            da_input = front if front.shape[2:] == da_size else \
                F.interpolate(front.float(), size=da_size, mode="bilinear", antialias=True).to(dtype)
            log_prob, out["da_hidden"] = self.attention(self.normalize(da_input), da_hidden, domain)
            out["attention"] = log_prob
            saliency = saliency_01(log_prob.detach()).to(dtype)
            if saliency.shape[2:] != front.shape[2:]:
                saliency = F.interpolate(saliency, size=front.shape[2:], mode="bilinear", align_corners=False)
            images["front_da"] = weight_front(front, saliency, self.cfg.attention.weight)
        features = self.encode_cameras(images)
        if self.lidar_encoder is not None:
            features["lidar"] = self.lidar_encoder(inputs["lidar"])
        tokens = self.tokenizer(features)
        fused = self.fusion(tokens) if self.fusion is not None else torch.cat([tokens[v] for v in self.views], 1)
        wp, perception, traffic = self.decoder(self.encoder(fused))
        band = self.normalize(inputs["front_signals"]) if self.signals is not None else None
        signals = self.signals(band) if band is not None else None
        out["waypoints"] = self.waypoint_head(wp, inputs["target_point"],
                                              signals if self.cfg.heads.waypoint_signals else None)
        cells = self.object_cells(inputs["lidar"]) if self.object_cells is not None else None
        out["objects"] = self.object_head(perception, cells)
        out["traffic"] = self.traffic_head(traffic, self.traffic_signals(band) if self.traffic_signals is not None
                                           else signals)
        return {k: v if k == "da_hidden" else v.float() for k, v in out.items()}

    def encode_cameras(self, images: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        """Run the shared camera ResNet once per image size (front with front_da, left with right)."""
        by_size: dict[tuple, list[str]] = {}
        for view, image in images.items():
            by_size.setdefault(tuple(image.shape[2:]), []).append(view)
        features = {}
        for group in by_size.values():
            batch = torch.cat([self.normalize(images[v]) for v in group], 0)
            for view, f in zip(group, self.camera_encoder(batch).chunk(len(group), 0)):
                features[view] = f
        return features

    def example_inputs(self, batch: int = 1, seed: int = 0) -> dict[str, torch.Tensor]:
        """Random inputs of the right shapes and ranges, for tests and benchmarks."""
        g = torch.Generator().manual_seed(seed)
        inputs = {v: torch.rand(batch, *self.input_shape(v), generator=g) for v in self.input_names()}
        inputs["target_point"] = torch.randn(batch, 2, generator=g) * 5 + torch.tensor([10.0, 0.0])
        return inputs

    def parameter_groups(self) -> dict[str, list[nn.Parameter]]:
        """'backbone' (camera, LiDAR and DA encoders) and 'transformer' (everything else)."""
        backbone_ids = set()
        for encoder in (self.camera_encoder, self.lidar_encoder,
                        self.attention.encoder if self.attention is not None else None):
            if encoder is not None:
                backbone_ids.update(id(p) for p in encoder.parameters())
        groups = {"backbone": [], "transformer": []}
        for p in self.parameters():
            groups["backbone" if id(p) in backbone_ids else "transformer"].append(p)
        return groups


PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16}


def native_bf16(device: str = "cpu") -> bool:
    """Whether bf16 inference is fast here: a GPU, or a CPU with AVX512-BF16 / AMX. Elsewhere
    (most laptops, AMD EPYC without AVX512) bf16 convolutions fall to a slow path: lite took
    950 ms in bf16 against 166 ms in fp32 on such a CPU."""
    if device != "cpu":
        return True
    try:
        flags = Path("/proc/cpuinfo").read_text()
    except OSError:
        return False
    return "avx512_bf16" in flags or "amx_bf16" in flags


def resolve_precision(precision: str, device: str = "cpu") -> str:
    """'auto' -> 'bf16' where `native_bf16`, else 'fp32'; 'fp32' / 'bf16' stay as asked."""
    if precision == "auto":
        return "bf16" if native_bf16(device) else "fp32"
    return precision


def for_inference(model: M2DA, precision: str = "fp32") -> M2DA:
    """Eval mode, channels-last, weights in `precision` ('fp32' or 'bf16'); outputs stay float32.

    bf16 weights (not autocast, which re-casts every weight each call) use AMX/AVX512-BF16
    where the CPU has them; `python -m m2da.bench` reports speed and the accuracy cost.
    Batch norms of the ResNet trunks are folded into their convolutions (the DA encoder's
    domain-adaptive ones stay switchable). The model can no longer be trained afterwards.
    """
    if precision not in PRECISIONS:
        raise ValueError(f"precision={precision!r}: expected one of {sorted(PRECISIONS)}")
    model.eval()
    for encoder in (model.camera_encoder, model.lidar_encoder):
        if encoder is not None:
            encoder.trunk = fuse(encoder.trunk)
    return model.to(PRECISIONS[precision], memory_format=torch.channels_last)


def build(cfg: M2DAConfig) -> M2DA:
    """The model for a config (weights random, or pretrained trunks from local files it names)."""
    return M2DA(cfg)
