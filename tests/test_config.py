import json

import pytest

from m2da.config import PRESETS, ConfigError, M2DAConfig, override, preset


@pytest.mark.parametrize("name", PRESETS)
def test_presets_round_trip_through_json(name):
    cfg = preset(name)
    again = M2DAConfig.from_dict(json.loads(json.dumps(cfg.to_dict())))
    assert again == cfg


def test_paper_preset_is_the_paper():
    cfg = preset("paper")
    assert (cfg.backbone.camera, cfg.backbone.lidar) == ("resnet50", "resnet18")
    t = cfg.transformer
    assert (t.d_model, t.heads, t.ffn, t.encoder_layers, t.decoder_layers) == (256, 8, 2048, 6, 6)
    assert (cfg.camera.front_crop, cfg.camera.side_crop) == (224, 128)
    assert cfg.lidar.grid == (256, 256) and cfg.lidar.resolution == 0.125
    assert (cfg.lidar.x_max, cfg.lidar.x_min, cfg.lidar.y_max, cfg.lidar.y_min) == (28, -4, 16, -16)
    assert cfg.heads.waypoints == 10 and cfg.objects.grid == 20
    assert cfg.attention.gru_hidden == 128 and cfg.attention.gru_kernel == 3
    assert cfg.attention.smoothing_kernel == 15 and cfg.attention.weight == 0.5


def test_unknown_field_is_named():
    data = preset("tiny").to_dict()
    data["transformer"]["depth"] = 3
    with pytest.raises(ConfigError, match=r"config\.transformer: unknown field\(s\) \['depth'\]"):
        M2DAConfig.from_dict(data)


def test_wrong_type_is_named():
    data = preset("tiny").to_dict()
    data["transformer"]["heads"] = "eight"
    with pytest.raises(ConfigError, match=r"config\.transformer\.heads='eight': expected an integer"):
        M2DAConfig.from_dict(data)


@pytest.mark.parametrize("section, change, message", [
    ("transformer", {"heads": 3}, "transformer.d_model=32: expected a multiple of heads"),
    ("lidar", {"resolution": 0.3}, "lidar.x span"),
    ("fusion", {"views": ("front", "radar")}, "fusion.views"),
    ("fusion", {"views": ("left", "front")}, "'lidar' and at least one camera view"),
    ("attention", {"weight": 1.5}, "attention.weight=1.5"),
    ("backbone", {"camera": "vgg16"}, "backbone.camera='vgg16'"),
    ("tracker", {"detections": "radar"}, "tracker.detections='radar': expected one of"),
    ("tracker", {"free_fraction": 1.5}, "tracker.free_fraction=1.5: expected in [0, 1]"),
    ("tracker", {"evidence_hits": -1}, "tracker.evidence_hits=-1: expected >= 0"),
    ("tracker", {"velocity_noise": 0.0}, "tracker.velocity_noise=0.0: expected > 0 m/s"),
    ("tracker", {"car_length": -1.0}, "tracker.car_length=-1.0: expected >= 0 metres"),
])
def test_bad_values_are_named(section, change, message):
    with pytest.raises(ConfigError, match=message.replace(".", r"\.").replace("(", r"\(").replace("[", r"\[")):
        preset("tiny").replace(**{section: change})


def test_unknown_preset():
    with pytest.raises(ConfigError, match="preset='huge'"):
        preset("huge")


def test_an_override_sets_one_field_checked_like_a_stored_config():
    cfg = override(preset("lite"), "heads.object_bev=0")
    assert cfg.heads.object_bev == 0 and cfg.heads.traffic_signals == preset("lite").heads.traffic_signals
    assert override(cfg, "camera.signal_size=[96, 256]").camera.signal_size == (96, 256)
    assert override(cfg, "loss.object_probability=balanced_bce").loss.object_probability == "balanced_bce"
    with pytest.raises(ConfigError, match=r"config\.heads\.object_bev='many': expected an integer"):
        override(cfg, "heads.object_bev=many")
    with pytest.raises(ConfigError, match=r"setting 'heads\.depth=3': expected SECTION\.FIELD=VALUE"):
        override(cfg, "heads.depth=3")
    with pytest.raises(ConfigError, match="heads.traffic_signals=4"):
        override(cfg, "heads.traffic_signals=4")
    with pytest.raises(ConfigError, match="heads.waypoint_signals=True: expected False without a signal branch"):
        override(cfg, "heads.traffic_signals=0")
    off = ("heads.traffic_signals=0", "heads.waypoint_signals=false", "heads.signal_only=[]")
    assert override(cfg, *off).heads.traffic_signals == 0
    with pytest.raises(ConfigError, match=r"heads.signal_only=\('red_light',\): expected \(\) without a signal"):
        override(cfg, *off[:2])
    with pytest.raises(ConfigError, match=r"heads.signal_only=\('green',\): expected names among heads.traffic"):
        override(cfg, 'heads.signal_only=["green"]')
    with pytest.raises(ConfigError, match="camera.signal_region"):
        override(cfg, "camera.signal_region=[0.6, 0.2, 0.1, 0.9]")
