"""The ``streams`` section of an instance configuration: each data stream's transport, message
set, frame layer and outgoing queues.

Shape::

    streams:
      acoustic:
        transport: {kind: broker, endpoint: "tcp://127.0.0.1:5570", position: [0, 0, 10]}
        message_set: d2caf
        frame: {frame_bytes: 32, tag_bits: 32, auth_key_hex: "...", crc: crc-16}
        queues: {d2caf.Status: {priority: 1, ttl_s: 120}, d2caf.Task: {priority: 4, ack: true}}
        min_frame_interval_s: 3.2

The transport's parameters are checked with what the transport plugin declares; the frame and
queue settings by :class:`~d2caf.link.frames.FrameConfig` and
:class:`~d2caf.link.queue.QueuePolicy` themselves. The frame's authentication key is given as
hex text (``auth_key_hex``) or the name of an environment variable holding it (``auth_key_env``).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from d2caf.config_plugins import PluginRef, read_plugin_ref
from d2caf.errors import ConfigError, UsageError
from d2caf.link.frames import FrameConfig
from d2caf.link.queue import QueuePolicy
from d2caf.plugins import PluginRegistry
from d2caf.validation import Duration, Node, Text

__all__ = ["StreamConfig", "read_streams"]

_STREAM_KEYS = {"transport", "message_set", "frame", "queues", "min_frame_interval_s"}
_FRAME_KEYS = {
    "frame_bytes",
    "fingerprint_bits",
    "counter_bits",
    "crc",
    "auth_key_hex",
    "auth_key_env",
    "tag_bits",
    "replay_window",
    "max_acks",
    "id_bits",
}
_QUEUE_KEYS = {"priority", "ttl_s", "max_queued", "ack", "resend_after_s", "keep"}


@dataclass(frozen=True)
class StreamConfig:
    name: str
    transport: PluginRef
    message_set: str
    frame: Mapping[str, Any]
    """FrameConfig fields; ``auth_key`` resolved from ``auth_key_hex`` or ``auth_key_env``."""
    queues: Mapping[str, Mapping[str, Any]]
    min_frame_interval_s: float = 0.0


def read_streams(
    node: Node, plugins: PluginRegistry, message_sets: Sequence[str], environ: Mapping[str, str]
) -> tuple[StreamConfig, ...]:
    """Every stream of the ``streams`` section at ``node``, problems reported there."""
    streams = []
    for name, stream_node in node.mapping().entries():
        stream = _stream(name, stream_node, plugins, message_sets, environ)
        if stream is not None:
            streams.append(stream)
    return tuple(streams)


def _stream(
    name: str,
    node: Node,
    plugins: PluginRegistry,
    message_sets: Sequence[str],
    environ: Mapping[str, str],
) -> StreamConfig | None:
    doc = node.mapping(known=_STREAM_KEYS)
    if doc.given and not isinstance(doc.value, Mapping):
        return None  # reported
    if not doc["transport"].present:
        doc["transport"].fail("missing")
    transport = read_plugin_ref(doc["transport"], "transports", plugins)
    message_set = doc["message_set"].read(Text(), default=message_sets[0] if message_sets else "")
    if message_sets and message_set and message_set not in message_sets:
        doc["message_set"].fail(
            f"{message_set!r} is not one of message_sets ({', '.join(message_sets)})"
        )
    frame = _frame(doc["frame"], environ)
    queues: dict[str, Mapping[str, Any]] = {}
    for key, policy_node in doc["queues"].mapping().entries():
        policy = _known(policy_node.mapping(known=_QUEUE_KEYS), _QUEUE_KEYS)
        _check_with(policy_node.with_value(policy), QueuePolicy)
        queues[key] = policy
    interval_s = doc["min_frame_interval_s"].read(Duration(zero=True), default=0.0)
    if transport is None:
        return None
    return StreamConfig(name, transport, message_set, frame, queues, interval_s)


def _frame(node: Node, environ: Mapping[str, str]) -> dict[str, Any]:
    doc = node.mapping(known=_FRAME_KEYS)
    frame = _known(doc, _FRAME_KEYS)
    key_hex, key_env = frame.pop("auth_key_hex", None), frame.pop("auth_key_env", None)
    if key_hex is not None and key_env is not None:
        doc["auth_key_hex"].fail("give auth_key_hex or auth_key_env, not both")
    elif key_env is not None:
        if not isinstance(key_env, str) or key_env not in environ:
            doc["auth_key_env"].fail(f"environment variable {key_env!r} is not set")
        else:
            key = _key(doc["auth_key_env"], environ[key_env], f"${key_env} is not hex text")
            frame.update({"auth_key": key} if key is not None else {})
    elif key_hex is not None:
        key = _key(doc["auth_key_hex"], key_hex, "not hex text (a key: its value is not shown)")
        frame.update({"auth_key": key} if key is not None else {})
    _check_with(doc.with_value(frame), FrameConfig)
    return frame


def _key(node: Node, text: object, problem: str) -> bytes | None:
    """A secret key from hex text; a wrong one is reported without showing it."""
    if isinstance(text, str):
        try:
            return bytes.fromhex(text)
        except ValueError:
            pass
    node.fail(problem)
    return None


def _known(node: Node, keys: set[str]) -> dict[str, Any]:
    """The known keys of the mapping at ``node`` (the others are reported), with their values."""
    if not isinstance(node.value, Mapping):
        return {}
    return {str(key): value for key, value in node.value.items() if key in keys}


def _check_with(node: Node, settings: Callable[..., object]) -> None:
    """Build the link layer's own settings (``FrameConfig``, ``QueuePolicy``) from the mapping
    at ``node``: their errors name the field (``tag_bits: ...``) and become problems there."""
    if isinstance(node.value, Mapping) and not node.quiet:
        with node.collect(ConfigError, UsageError, TypeError):
            settings(**node.value)
