"""The service's settings: a TOML file (see deploy/service.toml), then flags over it."""

from __future__ import annotations

import dataclasses
import os
import socket
import tomllib
from dataclasses import dataclass, field
from pathlib import Path

from client.errors import ConfigError, KeyExprError
from client.keys import check_name
from client.session import ZenohSettings

DEFAULT_CHECKPOINT = "checkpoints/m2da_lite.safetensors"
PRECISIONS = ("auto", "fp32", "bf16")  # auto: bf16 where the CPU (or a GPU) runs it natively


@dataclass
class ServiceConfig:
    """namespace: key prefix; service_id: its liveliness / info name (host-pid by default);
    checkpoint: safetensors file; init_untrained: a preset to create an untrained checkpoint
    from when the file is missing ('' refuses to start without one); device, precision,
    threads: where and how the model runs; deadline_ms: how long after a frame's first part
    the rest may arrive before the frame is answered with a 'stale_input' brake; max_batch:
    most vehicles in one forward; forget_after_s: a vehicle whose frame is stamped this long
    after its last one starts afresh (DA state, tracks, controller)."""

    zenoh: ZenohSettings = field(default_factory=ZenohSettings)
    namespace: str = "m2da"
    service_id: str = ""
    checkpoint: str = DEFAULT_CHECKPOINT
    init_untrained: str = ""
    device: str = "cpu"
    precision: str = "auto"
    threads: int = 2
    deadline_ms: float = 100.0
    max_batch: int = 8
    forget_after_s: float = 2.0

    def __post_init__(self):
        if not self.service_id:
            self.service_id = f"{socket.gethostname().split('.')[0]}-{os.getpid()}"
        try:
            check_name(self.namespace, "namespace")
            check_name(self.service_id, "service_id")
        except KeyExprError as exc:
            raise ConfigError(str(exc)) from None
        if self.precision not in PRECISIONS:
            raise ConfigError(f"precision={self.precision!r}: expected one of {PRECISIONS}")
        for name in ("threads", "max_batch"):
            value = getattr(self, name)
            if not isinstance(value, int) or value < 1:
                raise ConfigError(f"{name}={value!r}: expected an integer >= 1")
        for name in ("deadline_ms", "forget_after_s"):
            value = getattr(self, name)
            if not isinstance(value, (int, float)) or not value > 0:
                raise ConfigError(f"{name}={value!r}: expected a number > 0")

    @classmethod
    def from_file(cls, path: str | Path) -> ServiceConfig:
        """[service] keys as the fields above, [zenoh] mode / listen / connect / file."""
        path = Path(path)
        try:
            data = tomllib.loads(path.read_text())
        except FileNotFoundError:
            raise ConfigError(f"service config {str(path)!r} does not exist") from None
        except tomllib.TOMLDecodeError as exc:
            raise ConfigError(f"service config {str(path)!r}: {exc}") from None
        unknown = sorted(set(data) - {"service", "zenoh"})
        if unknown:
            raise ConfigError(f"service config {str(path)!r}: unknown sections {unknown}")
        service, zenoh = data.get("service", {}), data.get("zenoh", {})
        _check_keys(cls, service, path, "service", skip=("zenoh",))
        _check_keys(ZenohSettings, zenoh, path, "zenoh")
        return cls(zenoh=ZenohSettings(**zenoh), **service)

    def replace(self, **changes) -> ServiceConfig:
        """A copy with the changes that are not None (flags that were given)."""
        return dataclasses.replace(self, **{k: v for k, v in changes.items() if v is not None})


def _check_keys(cls, values: dict, path: Path, section: str, skip: tuple[str, ...] = ()) -> None:
    names = {f.name for f in dataclasses.fields(cls)} - set(skip)
    unknown = sorted(set(values) - names)
    if unknown:
        raise ConfigError(f"service config {str(path)!r} [{section}]: unknown keys {unknown}; "
                          f"expected some of {sorted(names)}")
