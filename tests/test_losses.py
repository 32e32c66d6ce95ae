import math

import numpy as np
import pytest
import torch

from m2da import saliency
from m2da.config import ConfigError, LossConfig, ObjectMapConfig
from m2da.losses import ATTRIBUTES, attention_terms, m2da_loss, object_map_loss


def _case(seed=0):
    g = torch.Generator().manual_seed(seed)
    targets = {"waypoints": torch.randn(2, 10, 2, generator=g),
               "objects": torch.zeros(2, 20, 20, 7),
               "traffic": torch.tensor([[1.0, 0.0, 1.0], [0.0, 1.0, 0.0]]),
               "attention": torch.rand(2, 1, 16, 16, generator=g)}
    targets["objects"][0, 3, 4] = torch.tensor([1.0, 0.2, -0.3, 0.5, 4.5, 1.9, 3.0])
    targets["objects"][1, 10, 12] = torch.tensor([1.0, -0.1, 0.1, -1.0, 4.0, 1.8, 0.0])
    outputs = {"waypoints": torch.randn(2, 10, 2, generator=g),
               "objects": torch.randn(2, 20, 20, 7, generator=g),
               "traffic": torch.randn(2, 3, generator=g),
               "attention": torch.log_softmax(torch.randn(2, 256, generator=g), 1).view(2, 1, 16, 16)}
    return outputs, targets


def _moved(before, after):
    return {k for k in before if not math.isclose(before[k], after[k], rel_tol=1e-6, abs_tol=1e-7)}


def _terms(outputs, targets):
    return {k: float(v) for k, v in m2da_loss(outputs, targets, LossConfig()).items()}


@pytest.mark.parametrize("channel", range(7))
def test_each_object_channel_moves_only_its_own_term(channel):
    outputs, targets = _case()
    before = _terms(outputs, targets)
    outputs["objects"][..., channel] = targets["objects"][..., channel] + 3.0  # every cell, this channel only
    moved = _moved(before, _terms(outputs, targets))
    own = "object_probability" if channel == 0 else f"object_{ATTRIBUTES[channel - 1]}"
    assert moved == {own, "total"}


@pytest.mark.parametrize("key, index, own", [
    ("waypoints", None, {"waypoints"}),
    ("traffic", 0, {"red_light"}), ("traffic", 1, {"stop_sign"}), ("traffic", 2, {"junction"}),
    ("attention", None, {"attention_kld", "attention_cc", "attention_sim"}),
])
def test_other_outputs_move_only_their_terms(key, index, own):
    outputs, targets = _case()
    before = _terms(outputs, targets)
    if key == "attention":
        outputs[key] = torch.log_softmax(outputs[key].flatten(1) * 2, 1).view_as(outputs[key])
    elif index is None:
        outputs[key] = outputs[key] + 0.5
    else:
        outputs[key][:, index] += 0.5
    assert _moved(before, _terms(outputs, targets)) == own | {"total"}


def test_attribute_loss_reads_channels_of_positive_cells_only():
    outputs, targets = _case()
    before = _terms(outputs, targets)
    outputs["objects"][0, 0, 0, 1:] += 5.0  # an empty cell's attributes do not count
    assert _moved(before, _terms(outputs, targets)) == set()


def test_probability_loss_is_balanced():
    target = torch.zeros(1, 20, 20, 7)
    target[0, 0, 0, 0] = 1.0
    pred = torch.zeros(1, 20, 20, 7)
    pred[..., 0] = 2.0  # every cell says "occupied"
    terms = object_map_loss(pred, target)
    pos = math.log1p(math.exp(-2.0))  # BCE of logit 2, label 1
    neg = math.log1p(math.exp(2.0))   # BCE of logit 2, label 0
    assert float(terms["object_probability"]) == pytest.approx(0.5 * (pos + neg), rel=1e-5)


def test_focal_loss_matches_centernet_by_hand():
    target = torch.zeros(1, 20, 20, 7)
    target[0, 5, 5, 0] = 1.0
    pred = torch.zeros(1, 20, 20, 7)  # p = 0.5 everywhere
    pred[0, 5, 6, 0] = 1.0            # a neighbour of the agent's cell
    got = float(object_map_loss(pred, target, "focal")["object_probability"])
    p, q = 0.5, 1 / (1 + math.exp(-1.0))
    pos = -(1 - p) ** 2 * math.log(p)
    near = -(1 - math.exp(-0.5)) ** 4 * q ** 2 * math.log(1 - q)  # one cell away: heat exp(-1/2)
    weights = [(1 - math.exp(-(dr * dr + dc * dc) / 2)) ** 4 if max(abs(dr), abs(dc)) <= 2 else 1.0
               for dr in range(-5, 15) for dc in range(-5, 15) if (dr, dc) not in ((0, 0), (0, 1))]
    far = sum(w * -(p ** 2) * math.log(1 - p) for w in weights)
    assert got == pytest.approx(pos + near + far, rel=1e-5)  # one positive: the sum is not divided


def test_focal_loss_rewards_separation_and_counts_an_empty_map():
    target = torch.zeros(2, 20, 20, 7)
    target[0, 3, 4, 0] = 1.0
    flat, sharp = torch.zeros(2, 20, 20, 7), torch.full((2, 20, 20, 7), -4.0)
    sharp[0, 3, 4, 0] = 4.0
    assert float(object_map_loss(sharp, target, "focal")["object_probability"]) \
        < 0.01 * float(object_map_loss(flat, target, "focal")["object_probability"])
    empty = object_map_loss(torch.zeros(1, 20, 20, 7), torch.zeros(1, 20, 20, 7), "focal")["object_probability"]
    assert float(empty) > 0  # with no agent, every cell still learns "empty"


def test_the_config_picks_the_occupancy_loss():
    outputs, targets = _case()
    terms = {form: float(m2da_loss(outputs, targets, LossConfig(object_probability=form))["object_probability"])
             for form in ("balanced_bce", "focal")}
    assert terms["focal"] == pytest.approx(float(object_map_loss(outputs["objects"], targets["objects"], "focal")
                                                 ["object_probability"]))
    assert terms["focal"] != terms["balanced_bce"]
    with pytest.raises(ConfigError, match="loss.object_probability='dice'"):
        LossConfig(object_probability="dice")


def test_total_uses_the_paper_weights():
    outputs, targets = _case()
    t = _terms(outputs, targets)
    objects = sum(v for k, v in t.items() if k.startswith("object_"))
    traffic = 0.5 * t["red_light"] + 0.1 * t["stop_sign"] + 0.1 * t["junction"]
    da = 0.9 * t["attention_kld"] - 0.1 * t["attention_cc"] - 0.1 * t["attention_sim"]
    assert t["total"] == pytest.approx(0.8 * t["waypoints"] + 1.0 * objects + 0.8 * traffic + da, rel=1e-5)


def test_attention_terms_match_the_metrics():
    outputs, targets = _case(3)
    terms = attention_terms(outputs["attention"][:1], targets["attention"][:1])
    pred = outputs["attention"][0, 0].exp().numpy().astype(np.float64)
    gt = targets["attention"][0, 0].numpy().astype(np.float64)
    assert float(terms["attention_kld"]) == pytest.approx(saliency.kld(pred, gt), rel=1e-4)
    assert float(terms["attention_cc"]) == pytest.approx(saliency.cc(pred, gt), rel=1e-4)
    assert float(terms["attention_sim"]) == pytest.approx(saliency.sim(pred, gt), rel=1e-4)


def test_object_channels_are_named_in_order():
    assert ObjectMapConfig.channels == ("probability", "dx", "dy", "yaw", "length", "width", "speed")


def test_attention_gradients_stay_finite_for_a_flat_target():
    # a flat map has no variance: CC's root must not blow its gradient up (a lite DA run
    # skipped about 5% of its batches for non-finite gradients before this)
    logits = torch.randn(2, 1, 8, 8, requires_grad=True)
    log_prob = torch.log_softmax(logits.flatten(1), 1).view_as(logits)
    target = torch.stack([torch.ones(1, 8, 8), torch.rand(1, 8, 8)])
    terms = attention_terms(log_prob, target)
    (terms["attention_kld"] - terms["attention_cc"] - terms["attention_sim"]).backward()
    assert torch.isfinite(logits.grad).all()
