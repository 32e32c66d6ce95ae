"""m2da.probe tells a model that reads its inputs from one whose decoder ignores them."""

import torch

from m2da.probe import collapsed, input_sensitivity


def _batches(model):
    return [(model.example_inputs(4, seed), {}) for seed in (0, 1)]


def test_an_untrained_model_depends_on_its_frames(tiny_model):
    s = input_sensitivity(tiny_model, _batches(tiny_model))
    assert s["frames"] == 8 and s["episodes"] == 2 and not collapsed(s)
    assert s["encoder_relative_spread"] > 0.05 and s["occupancy_std"] > 0 and s["waypoints_std_m"] > 0


def test_a_decoder_with_a_constant_output_is_called_collapsed(tiny_model):
    with torch.no_grad():
        tiny_model.decoder.layers.layers[-1].norm3.weight.zero_()  # post-norm: the output is the norm's bias
        tiny_model.object_cells.net[-2].weight.zero_()  # and the object map's LiDAR branch reads nothing
        tiny_model.signals.net[-2].weight.zero_()  # nor the traffic head's signal branch (its last group norm)
    s = input_sensitivity(tiny_model, _batches(tiny_model))
    assert collapsed(s) and s["encoder_relative_spread"] > 0.05
    assert s["occupancy_std"] < 1e-6 and s["traffic_std"] < 1e-6
