"""Zenoh session configuration from a file and/or endpoints, checked before Zenoh sees it."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import zenoh

from .errors import ConfigError

MODES = ("peer", "client", "router")
_ENDPOINT = re.compile(r"(tcp|udp|tls|quic|unixsock-stream|ws)/\S+")


def zenoh_config(mode: str = "peer", listen: list[str] | tuple = (), connect: list[str] | tuple = (),
                 file: str | Path | None = None, multicast: bool = False) -> zenoh.Config:
    """A Zenoh config: `file` (JSON5) if given, then mode, endpoints and multicast scouting on top.
    Endpoints look like 'tcp/127.0.0.1:7447'."""
    if mode not in MODES:
        raise ConfigError(f"zenoh mode={mode!r}: expected one of {MODES}")
    for endpoint in (*listen, *connect):
        if not isinstance(endpoint, str) or not _ENDPOINT.fullmatch(endpoint):
            raise ConfigError(f"zenoh endpoint {endpoint!r}: expected '<protocol>/<address>', e.g. "
                              "'tcp/127.0.0.1:7447'")
    if file is not None:
        if not Path(file).is_file():
            raise ConfigError(f"zenoh config file {str(file)!r} does not exist")
        try:
            config = zenoh.Config.from_file(str(file))
        except Exception as exc:  # zenoh raises its own ZError
            raise ConfigError(f"zenoh config file {str(file)!r}: {exc}") from None
    else:
        config = zenoh.Config()
    config.insert_json5("mode", json.dumps(mode))
    if listen:
        config.insert_json5("listen/endpoints", json.dumps(list(listen)))
    if connect:
        config.insert_json5("connect/endpoints", json.dumps(list(connect)))
    if file is None:
        config.insert_json5("scouting/multicast/enabled", json.dumps(multicast))
    return config


def open_session(config: zenoh.Config) -> zenoh.Session:
    """zenoh.open with the error turned into a ConfigError that says which endpoint failed."""
    try:
        return zenoh.open(config)
    except Exception as exc:
        raise ConfigError(f"could not open a Zenoh session: {exc}") from None


@dataclass
class ZenohSettings:
    """How a process joins Zenoh: mode (peer, client, router), endpoints to listen on and to
    connect to, and an optional JSON5 config file they are applied over."""

    mode: str = "peer"
    listen: list[str] = field(default_factory=list)
    connect: list[str] = field(default_factory=list)
    file: str | None = None

    def config(self) -> zenoh.Config:
        return zenoh_config(self.mode, self.listen, self.connect, self.file)

    @staticmethod
    def add_arguments(parser, mode: str = "peer") -> None:
        group = parser.add_argument_group("zenoh")
        group.add_argument("--mode", choices=MODES, default=None, help=f"zenoh mode (default {mode})")
        group.add_argument("--listen", action="append", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
        group.add_argument("--connect", action="append", metavar="ENDPOINT", help="e.g. tcp/127.0.0.1:7447")
        group.add_argument("--zenoh-config", metavar="FILE.json5", help="a zenoh config file")

    @classmethod
    def from_args(cls, args, base: ZenohSettings | None = None, mode: str = "peer") -> ZenohSettings:
        """Flags over `base` (e.g. from a config file)."""
        base = base or cls(mode=mode)
        return cls(args.mode or base.mode, args.listen or base.listen, args.connect or base.connect,
                   args.zenoh_config or base.file)
