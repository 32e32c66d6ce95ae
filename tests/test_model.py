import copy
import dataclasses

import numpy as np
import pytest
import torch

from m2da.attention import saliency_01, weight_front
from m2da.config import PRESETS, ConfigError, HeadsConfig, preset
from m2da.heads import BEVCells, TrafficHead, WaypointGRU, object_area
from m2da.losses import m2da_loss
from m2da.model import build, for_inference
from m2da.objects import encode
from m2da.preprocess import lidar_bev
from m2da.train import example_targets

# (views' feature grids) -> tokens: paper = left 4x4, front 7x7, right 4x4, front_da 7x7, lidar 8x8, +1 each
TOKENS = {"paper": 17 + 50 + 17 + 50 + 65, "lite": 10 + 26 + 10 + 26 + 17, "tiny": 2 + 5 + 2 + 5 + 5}


@pytest.mark.parametrize("name", PRESETS)
def test_output_shapes_and_token_counts(name):
    torch.manual_seed(0)
    model = build(preset(name)).eval()
    assert model.token_count() == TOKENS[name]
    inputs = model.example_inputs(2)
    with torch.no_grad():
        out = model(inputs)
    da = model.cfg.attention.input_size
    assert out["waypoints"].shape == (2, 10, 2)
    assert out["objects"].shape == (2, 20, 20, 7)
    assert out["traffic"].shape == (2, 3)
    assert out["attention"].shape == (2, 1, *da)
    assert out["da_hidden"].shape == (2, model.cfg.attention.gru_hidden, da[0] // 32, da[1] // 32)
    assert torch.allclose(out["attention"].exp().sum((2, 3)), torch.ones(2, 1), atol=1e-4)
    assert model.decoder.queries.shape[0] == 10 + 400 + 1


def test_gradients_reach_every_trainable_parameter(tiny_model):
    inputs, targets = tiny_model.example_inputs(2), example_targets(tiny_model, 2)
    tiny_model.train()
    terms = m2da_loss(tiny_model(inputs), targets, tiny_model.cfg.loss)
    terms["total"].backward()
    # Only the active domain's domain-adaptive parameters take part in a batch.
    dead = [n for n, p in tiny_model.named_parameters()
            if p.requires_grad and (p.grad is None or p.grad.abs().sum() == 0)
            and not any(f".{d}." in n or n.endswith(f".{d}") for d in tiny_model.cfg.attention.domains[1:])]
    assert dead == []


def test_da_hidden_state_carries(tiny_model):
    # Train-mode batch norm: an untrained net's running statistics would flatten the map.
    da = tiny_model.attention.train()
    x = tiny_model.normalize(tiny_model.example_inputs(1)["front"])
    with torch.no_grad():
        first, h1 = da(x)
        second, h2 = da(x, h1)
        fresh, _ = da(x, None)
    assert not torch.allclose(h1, h2)
    assert (first - second).abs().max() > 1e-4
    assert torch.allclose(first, fresh)
    with pytest.raises(ValueError, match="hidden state of shape"):
        da(x, torch.zeros(1, 3, 2, 2))


def test_da_weighting_follows_saliency():
    image = torch.full((1, 3, 8, 8), 0.8)
    saliency = torch.linspace(0, 1, 64).view(1, 1, 8, 8)
    weighted = weight_front(image, saliency, 0.5)
    change = (image - weighted)[0, 0]
    # change per pixel = a * (1 - S) * img: linear in S, largest where S is lowest
    expected = 0.5 * (1 - saliency[0, 0]) * 0.8
    assert torch.allclose(change, expected)
    assert change.max() == pytest.approx(0.4) and change.min() == pytest.approx(0.0)
    assert torch.corrcoef(torch.stack([change.flatten(), saliency.flatten()]))[0, 1] < -0.999


def test_saliency_scaled_to_unit_range():
    log_prob = torch.log_softmax(torch.randn(2, 1, 16 * 16), -1).view(2, 1, 16, 16)
    s = saliency_01(log_prob)
    assert torch.allclose(s.amax((2, 3)), torch.ones(2, 1)) and s.min() >= 0


def test_domains_have_their_own_parameters(tiny_model):
    da = tiny_model.attention.train()
    x = tiny_model.normalize(tiny_model.example_inputs(1)["front"])
    with torch.no_grad():
        before = da(x, domain="sim")[0]
        assert torch.allclose(da(x, domain="bdda")[0], before)  # same init, same map
        da.smoothing.convs["bdda"].weight.mul_(3.0)
        da.priors.mu["bdda"].add_(0.2)
        assert torch.allclose(da(x, domain="sim")[0], before)
        assert (da(x, domain="bdda")[0] - before).abs().max() > 1e-4
    with pytest.raises(ValueError, match="domain='kitti'"):
        da(x, domain="kitti")


def test_two_cross_attentions_have_their_own_weights(tiny_model):
    a, b = tiny_model.fusion.lidar_attention, tiny_model.fusion.image_attention
    assert a.attn.in_proj_weight.data_ptr() != b.attn.in_proj_weight.data_ptr()
    assert not torch.equal(a.attn.in_proj_weight, b.attn.in_proj_weight)


def test_token_masking_only_in_training(tiny_model):
    tokens = torch.randn(1, 50, tiny_model.cfg.transformer.d_model)
    enc = tiny_model.encoder
    enc.eval()
    with torch.no_grad():
        assert torch.equal(enc(tokens), enc(tokens))


@pytest.mark.parametrize("views, lvafusion", [
    (("front",), False),
    (("left", "front", "right"), False),
    (("left", "front", "right", "front_da"), False),
    (("left", "front", "right", "front_da", "lidar"), False),
    (("front", "lidar"), True),
])
def test_ablation_variants_run(views, lvafusion):
    cfg = preset("tiny").replace(fusion={"views": views, "lvafusion": lvafusion})
    model = build(cfg).eval()
    with torch.no_grad():
        out = model(model.example_inputs(1))
    assert out["waypoints"].shape == (1, 10, 2)
    assert ("attention" in out) == ("front_da" in views)


def test_bf16_inference_is_close_to_fp32(tiny_model):
    tiny_model.eval()
    x = tiny_model.example_inputs(1)
    with torch.no_grad():
        ref = tiny_model(x)
        fast = for_inference(copy.deepcopy(tiny_model), "bf16")(x)
        fused = for_inference(copy.deepcopy(tiny_model), "fp32")(x)
    assert fast["waypoints"].dtype == torch.float32
    assert torch.allclose(fused["waypoints"], ref["waypoints"], atol=1e-4)
    assert (fast["waypoints"] - ref["waypoints"]).abs().max() < 0.25
    with pytest.raises(ValueError, match="precision='fp16'"):
        for_inference(tiny_model, "fp16")


@pytest.mark.parametrize("name", ["lite", "tiny"])
def test_the_object_maps_lidar_branch_reads_the_bev_under_each_cell(name):
    cfg = preset(name)
    agents = np.array([[12.3, -4.6, 0, 4.5, 2, 0], [0.4, 9.7, 0, 4.5, 2, 0]])
    cells = encode(agents, cfg.objects)[..., 0] > 0.5
    (r0, r1), (c0, c1) = object_area(cfg.lidar, cfg.objects)
    bev = lidar_bev(np.array([[x, y, 1.0, 0.0] for x, y in agents[:, :2]]), cfg.lidar)[1]
    ratio = (r1 - r0) // cfg.objects.grid
    pooled = bev[r0:r1, c0:c1].reshape(cfg.objects.grid, ratio, cfg.objects.grid, ratio).max((1, 3)) > 0
    assert (pooled == cells).all()  # the BEV pixels of a cell's area are that cell's, edge cells too
    branch = BEVCells(cfg.lidar, cfg.objects, 8)
    assert branch(torch.from_numpy(np.stack([bev * 0, bev]))[None]).shape == (1, cfg.objects.grid ** 2, 8)


def test_an_object_map_outside_the_lidar_area_is_refused():
    cfg = preset("lite")
    with pytest.raises(ConfigError, match="object map .* must lie inside the LiDAR BEV"):
        BEVCells(cfg.lidar, dataclasses.replace(cfg.objects, x_max=40.0), 8)
    with pytest.raises(ConfigError, match="heads.object_bev=-1"):
        dataclasses.replace(cfg.heads, object_bev=-1)


def test_the_paper_has_no_lidar_branch_and_old_checkpoints_keep_theirs():
    assert build(preset("paper")).object_cells is None
    assert preset("lite").heads.object_bev > 0 and build(preset("lite")).object_cells is not None
    assert HeadsConfig().object_bev == 0  # a stored config without the field builds the model it was trained as


def test_the_traffic_and_waypoint_heads_read_the_signal_band_and_the_object_map_does_not(tiny_model):
    tiny_model.eval()
    inputs = tiny_model.example_inputs(2)
    assert inputs["front_signals"].shape == (2, 3, *tiny_model.cfg.camera.signal_size)
    other = dict(inputs, front_signals=torch.rand_like(inputs["front_signals"]))
    with torch.no_grad():
        a, b = tiny_model(inputs), tiny_model(other)
        assert torch.equal(a["waypoints"], b["waypoints"])  # the GRU's signal embedding starts at zero
        torch.nn.init.normal_(tiny_model.waypoint_head.embed_signals.weight)
        c, d = tiny_model(inputs), tiny_model(other)
    assert not torch.allclose(a["traffic"], b["traffic"]) and not torch.allclose(c["waypoints"], d["waypoints"])
    assert torch.equal(a["objects"], b["objects"]) and torch.equal(c["objects"], d["objects"])


def test_a_signal_only_output_ignores_the_decoder_and_the_others_do_not():
    head = TrafficHead(32, 3, signal_features=16, signal_only=(0,))
    torch.nn.init.normal_(head.linear.weight)
    signals, feature = torch.randn(2, 16), torch.randn(2, 1, 32)
    with torch.no_grad():
        a, b = head(feature, signals), head(torch.randn(2, 1, 32), signals)
        c = head(feature, torch.randn(2, 16))
    assert torch.equal(a[:, 0], b[:, 0]) and not torch.allclose(a[:, 1:], b[:, 1:])
    assert not torch.allclose(a[:, 0], c[:, 0])
    with pytest.raises(ValueError, match=r"outputs \(0,\) read from the signals alone need signal features"):
        TrafficHead(32, 3, signal_only=(0,))


def test_the_paper_has_no_signal_branch_and_old_checkpoints_keep_theirs():
    paper = build(preset("paper"))
    assert paper.signals is None and "front_signals" not in paper.input_names()
    assert paper.waypoint_head.embed_signals is None
    # a stored config without the fields builds the model it was trained as
    assert HeadsConfig().traffic_signals == 0 and not HeadsConfig().waypoint_signals
    head = TrafficHead(32, 3, signal_features=16)
    assert paper.traffic_head.mask.all()
    with pytest.raises(ValueError, match="traffic head built for 16 signal features, given None"):
        head(torch.zeros(1, 1, 32))
    with pytest.raises(ValueError, match=r"waypoint head built for 0 signal features, given \(1, 16\)"):
        WaypointGRU(32, 8)(torch.zeros(1, 4, 32), torch.zeros(1, 2), torch.zeros(1, 16))
