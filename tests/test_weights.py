import pytest
import torch
from safetensors.torch import save_file
from torchvision.models import mobilenet_v2, resnet18

from m2da.attention import DAPredictor
from m2da.backbone import ResNetEncoder
from m2da.config import AttentionConfig


def test_resnet_loads_a_local_state_dict(tmp_path):
    torch.manual_seed(1)
    net = resnet18(weights=None)
    path = tmp_path / "resnet18.pth"
    torch.save(net.state_dict(), path)
    enc = ResNetEncoder("resnet18", 3, 32, str(path))
    assert torch.equal(enc.trunk[4][0].conv1.weight, net.layer1[0].conv1.weight)
    lidar = ResNetEncoder("resnet18", 2, 32, str(path))  # first conv averaged over RGB
    assert torch.allclose(lidar.trunk[0].weight[:, 0], net.conv1.weight.mean(1) * 1.5)


def test_mobilenet_weights_fill_every_domain(tmp_path):
    cfg = AttentionConfig(input_size=(64, 64), width_mult=0.25, domains=("sim", "bdda"))
    torch.manual_seed(2)
    net = mobilenet_v2(weights=None, width_mult=0.25)
    with torch.no_grad():
        net.features[9].conv[1][1].running_mean.add_(0.5)  # something a fresh model does not have
    path = tmp_path / "mbv2.safetensors"
    save_file({k: v.contiguous() for k, v in net.state_dict().items()}, str(path))
    da = DAPredictor(cfg, str(path))
    block = da.encoder[1][2]  # features[9]
    assert torch.equal(block.conv[0][0].weight, net.features[9].conv[0][0].weight)
    for domain in cfg.domains:
        assert torch.equal(block.conv[1][1].norms[domain].running_mean, net.features[9].conv[1][1].running_mean)


def test_missing_or_foreign_weights_are_refused(tmp_path):
    with pytest.raises(FileNotFoundError, match="no such file"):
        ResNetEncoder("resnet18", 3, 32, str(tmp_path / "none.pth"))
    path = tmp_path / "other.safetensors"
    save_file({"foo": torch.zeros(3)}, str(path))
    with pytest.raises(ValueError, match="no tensor matches"):
        ResNetEncoder("resnet18", 3, 32, str(path))
