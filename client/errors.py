"""Typed errors of the wire contract. Each message names the bad value."""


class WireError(ValueError):
    """Base of every error the wire contract raises."""


class KeyExprError(WireError):
    """A key expression, namespace or vehicle id is not valid."""


class DecodeError(WireError):
    """A payload is malformed, truncated, oversized, or of the wrong schema."""


class ConfigError(WireError):
    """A Zenoh or client setting is wrong; the message names it."""
