import pytest
import torch

from m2da.config import preset
from m2da.model import build


@pytest.fixture(autouse=True)
def _threads():
    torch.set_num_threads(2)


@pytest.fixture(scope="session")
def tiny_cfg():
    return preset("tiny")


@pytest.fixture
def tiny_model(tiny_cfg):
    torch.manual_seed(0)
    return build(tiny_cfg)


@pytest.fixture(scope="session")
def tiny_checkpoint(tmp_path_factory):
    """An untrained `tiny` checkpoint file, written once per test session."""
    from m2da import checkpoint

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("ckpt") / "tiny.safetensors"
    return checkpoint.save(path, build(preset("tiny")), {"trained": "false"})
