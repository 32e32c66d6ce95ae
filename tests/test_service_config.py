"""Service and Zenoh settings: files, flags, and the errors they give."""

import subprocess
import sys

import pytest

from client.errors import ConfigError
from client.session import zenoh_config
from service.cli import parse_config
from service.config import ServiceConfig


def test_file_then_flags(tmp_path):
    path = tmp_path / "service.toml"
    path.write_text('[service]\nnamespace = "fleet"\nthreads = 3\n\n[zenoh]\nmode = "client"\n'
                    'connect = ["tcp/127.0.0.1:7447"]\n')
    cfg = parse_config(["--config", str(path), "--threads", "1", "--service-id", "s1"])
    assert (cfg.namespace, cfg.threads, cfg.service_id) == ("fleet", 1, "s1")
    assert cfg.zenoh.mode == "client" and cfg.zenoh.connect == ["tcp/127.0.0.1:7447"]


def test_the_shipped_service_config_loads():
    cfg = ServiceConfig.from_file("deploy/service.toml")
    assert cfg.zenoh.mode == "client" and cfg.precision == "auto"


@pytest.mark.parametrize("text, match", [
    ("[service]\nthreads = 0\n", "threads=0"),
    ("[service]\nprecision = 'fp8'\n", "precision='fp8'"),
    ("[service]\nnamespace = 'a/b'\n", "namespace='a/b'"),
    ("[service]\ndeadline_ms = -5\n", "deadline_ms=-5"),
    ("[service]\nthreadz = 2\n", r"unknown keys \['threadz'\]"),
    ("[servce]\n", r"unknown sections \['servce'\]"),
    ("[service\n", "service.toml"),
])
def test_bad_service_configs_name_the_value(tmp_path, text, match):
    path = tmp_path / "service.toml"
    path.write_text(text)
    with pytest.raises(ConfigError, match=match):
        ServiceConfig.from_file(path)


def test_missing_config_file():
    with pytest.raises(ConfigError, match="does not exist"):
        ServiceConfig.from_file("/nonexistent/service.toml")


@pytest.mark.parametrize("kwargs, match", [
    ({"mode": "server"}, "mode='server'"),
    ({"listen": ["127.0.0.1:7447"]}, "endpoint '127.0.0.1:7447'"),
    ({"file": "/nonexistent.json5"}, "does not exist"),
])
def test_bad_zenoh_settings(kwargs, match):
    with pytest.raises(ConfigError, match=match):
        zenoh_config(**kwargs)


def test_the_shipped_router_config_loads():
    config = zenoh_config("router", file="deploy/router.json5")
    assert '"router"' in config.get_json("mode")


def test_service_refuses_a_missing_checkpoint_without_init():
    run = subprocess.run([sys.executable, "-m", "service", "--checkpoint", "/nonexistent/x.safetensors"],
                         capture_output=True, text=True, timeout=120)
    assert run.returncode == 2 and "x.safetensors" in run.stderr


def test_sim_without_a_service_says_so():
    run = subprocess.run([sys.executable, "-m", "sim_client.cli", "run", "--suite", "smoke", "--agent", "service",
                          "--wait-service", "0.5", "--listen", "tcp/127.0.0.1:0"], capture_output=True, text=True,
                         timeout=120)
    assert run.returncode == 3 and "no M2DA service answered" in run.stderr
