"""Every ablation variant builds, runs and trains; the names map to the paper's studies."""

import pytest
import torch

from m2da.ablations import INPUT_STUDY, MODULE_STUDY, VARIANTS, variant
from m2da.config import ConfigError, preset
from m2da.model import build
from m2da.train import build_optimizer, example_targets, train_step


@pytest.mark.parametrize("name", sorted(VARIANTS))
def test_each_variant_runs_forward_and_a_training_step(name):
    torch.manual_seed(0)
    model = build(variant(preset("tiny"), name))
    views, lvafusion = VARIANTS[name]
    assert model.views == views and (model.fusion is not None) == lvafusion
    assert (model.attention is not None) == ("front_da" in views)
    inputs = model.example_inputs(2)
    targets = example_targets(model, 2)
    size = model.cfg.attention.input_size
    targets["attention"] = torch.nn.functional.interpolate(targets["attention"], size=tuple(size))
    terms = train_step(model, inputs, targets, build_optimizer(model, model.cfg.optim))
    assert torch.isfinite(torch.tensor(terms["total"]))


def test_the_studies_share_m2da_and_the_default_is_m2da():
    assert INPUT_STUDY[-1] == MODULE_STUDY[-1] == "m2da"
    assert variant(preset("lite"), "m2da") == preset("lite")
    with pytest.raises(ConfigError, match="variant='nope'"):
        variant(preset("lite"), "nope")
