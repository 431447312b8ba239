"""The one exception hierarchy of d2caf.

Every error d2caf raises on purpose is a :class:`D2cafError`. Errors from driver libraries
(pymavlink, python-can, pyzmq, ...) are wrapped at the boundary with the cause chained.

::

    D2cafError
    ├── ConfigError        a configuration file or value is wrong (names its key path)
    ├── UsageError         an API was called with an argument it cannot take (also a ValueError)
    ├── PluginError        a plugin key is unknown, or a plugin is malformed
    ├── SpecError          a message spec is invalid or cannot fit its size (names file and field)
    ├── CodecError
    │   ├── EncodeError    a value cannot be encoded (names the field and the value)
    │   └── DecodeError    bytes cannot be decoded; the only error a decoder raises
    │       └── FrameError a frame is refused (its ``reason``: crc, fingerprint, tag, replay, ...)
    ├── StoreError         the world model's store failed while in use (disk full, I/O error)
    ├── AdapterError       a vehicle adapter failed
    └── TransportError     a transport or link failed
"""

from __future__ import annotations

__all__ = [
    "AdapterError",
    "CodecError",
    "ConfigError",
    "D2cafError",
    "DecodeError",
    "EncodeError",
    "FrameError",
    "PluginError",
    "SpecError",
    "StoreError",
    "TransportError",
    "UsageError",
]


class D2cafError(Exception):
    """Root of every error d2caf raises on purpose."""


class ConfigError(D2cafError):
    """A configuration value is wrong; the message starts with its key path."""


class UsageError(D2cafError, ValueError):
    """A function was called with an argument it cannot take (a programming error)."""


class PluginError(D2cafError):
    """A plugin key is unknown, or a registered plugin does not have the required shape."""


class SpecError(D2cafError):
    """A message spec is invalid; the message names the file, the field and the reason."""


class CodecError(D2cafError):
    """Base of encode and decode errors."""


class EncodeError(CodecError):
    """A value cannot be encoded; the message names the field path and the offending value."""


class DecodeError(CodecError):
    """Bytes cannot be decoded. A decoder raises this and nothing else."""


class FrameError(DecodeError):
    """A frame is refused. ``reason`` is a short machine-readable word for statistics."""

    def __init__(self, reason: str, message: str) -> None:
        super().__init__(f"{reason}: {message}")
        self.reason = reason


class StoreError(D2cafError):
    """The world model's store failed while in use; the message names the file."""


class AdapterError(D2cafError):
    """A vehicle adapter failed (driver errors are chained as the cause)."""


class TransportError(D2cafError):
    """A transport or link failed (socket errors are chained as the cause)."""
