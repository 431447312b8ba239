"""Codecs, codec sets and the codec registry (paper Fig. 3).

A :class:`Codec` turns one message type into bytes and back; it is found by its key
(``"<set>.<Name>"``, e.g. ``"d2caf.Status"``). A :class:`CodecSet` groups the codecs of one
message set that share a header, so that any of its frames can be decoded without knowing its
type first. The :class:`CodecRegistry` holds codecs by key and the subscribers of each key; the
CommunicationsManager calls :meth:`CodecRegistry.find_codec` for each arriving message.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Callable, Iterable, Mapping, Sequence
from typing import Any, Protocol, runtime_checkable

from d2caf.errors import PluginError
from d2caf.plugins import PluginRegistry
from d2caf.plugins import registry as default_plugins

__all__ = ["Codec", "CodecRegistry", "CodecSet", "Message", "Subscriber"]

Message = dict[str, Any]
"""A decoded message: snake_case keys with units in their names (``depth_m``)."""


class Codec(ABC):
    """Encodes and decodes one message type. ``decode`` raises only ``DecodeError``."""

    key: str
    """Registry key, ``"<set>.<Name>"``."""

    @property
    @abstractmethod
    def min_bits(self) -> int:
        """Smallest encoded size in bits, header included."""

    @property
    @abstractmethod
    def max_bits(self) -> int:
        """Largest encoded size in bits, header included."""

    @property
    @abstractmethod
    def fingerprint(self) -> str:
        """Hex SHA-256 of the canonical form of the message's spec."""

    @abstractmethod
    def encode(self, value: Mapping[str, Any]) -> bytes:
        """Encode a message; raises ``EncodeError`` naming the field and value on bad input."""

    @abstractmethod
    def decode(self, data: bytes) -> Message:
        """Decode exactly one message from ``data``; raises only ``DecodeError``."""


class CodecSet(ABC):
    """The codecs of one message set, sharing a header that tells them apart."""

    name: str

    @property
    @abstractmethod
    def codecs(self) -> Mapping[str, Codec]:
        """Codecs by key."""

    @property
    @abstractmethod
    def fingerprint(self) -> str:
        """Hex SHA-256 over the canonical forms of all messages of the set."""

    @abstractmethod
    def decode_any(self, data: bytes) -> tuple[str, Message]:
        """Decode one message of any type of the set: ``(key, message)``."""

    @abstractmethod
    def encode_many(self, messages: Sequence[tuple[str, Mapping[str, Any]]]) -> bytes:
        """Pack several messages back to back in one buffer (contiguous bits)."""

    @abstractmethod
    def decode_many(self, data: bytes) -> list[tuple[str, Message]]:
        """Split a buffer made by :meth:`encode_many` back into its messages."""


@runtime_checkable
class Subscriber(Protocol):
    """Receives decoded messages of the keys it subscribed to."""

    def on_message(self, key: str, message: Message) -> None: ...


SubscriberLike = Subscriber | Callable[[str, Message], None]


class CodecRegistry:
    """Codecs registered by key, and the subscribers of each key."""

    def __init__(self) -> None:
        self._codecs: dict[str, Codec] = {}
        self._sets: dict[str, CodecSet] = {}
        self._subscribers: dict[str, list[SubscriberLike]] = {}

    @classmethod
    def from_plugins(
        cls, set_names: Iterable[str] | None = None, plugins: PluginRegistry = default_plugins
    ) -> CodecRegistry:
        """A registry holding the named message sets (all known sets by default)."""
        codec_registry = cls()
        for name in plugins.keys("codecs") if set_names is None else set_names:
            codec_registry.register_set(load_codec_set(name, plugins))
        return codec_registry

    def register(self, codec: Codec) -> None:
        """Add one codec; a second codec under the same key is refused."""
        if not isinstance(codec, Codec):
            raise PluginError(f"cannot register {codec!r}: not a d2caf.codec.Codec")
        if codec.key in self._codecs and self._codecs[codec.key] is not codec:
            raise PluginError(f"a codec with key {codec.key!r} is registered already")
        self._codecs[codec.key] = codec

    def register_set(self, codec_set: CodecSet) -> None:
        """Add every codec of a set, and the set itself (for ``decode_any``)."""
        if codec_set.name in self._sets and self._sets[codec_set.name] is not codec_set:
            raise PluginError(f"a message set named {codec_set.name!r} is registered already")
        for codec in codec_set.codecs.values():
            self.register(codec)
        self._sets[codec_set.name] = codec_set

    def keys(self) -> list[str]:
        return sorted(self._codecs)

    def sets(self) -> dict[str, CodecSet]:
        return dict(self._sets)

    def find_codec(self, key: str) -> Codec:
        """The codec for ``key``; an unknown key raises ``PluginError`` listing the known keys."""
        try:
            return self._codecs[key]
        except KeyError:
            known = ", ".join(sorted(self._codecs)) or "none"
            raise PluginError(f"no codec for key {key!r}; known keys: {known}") from None

    def find_set(self, name: str) -> CodecSet:
        try:
            return self._sets[name]
        except KeyError:
            known = ", ".join(sorted(self._sets)) or "none"
            raise PluginError(f"no message set {name!r}; known sets: {known}") from None

    def subscribe(self, key: str, subscriber: SubscriberLike) -> None:
        """Deliver every message of ``key`` to ``subscriber`` (the key must have a codec)."""
        self.find_codec(key)
        self._subscribers.setdefault(key, []).append(subscriber)

    def unsubscribe(self, key: str, subscriber: SubscriberLike) -> None:
        subscribers = self._subscribers.get(key, [])
        if subscriber in subscribers:
            subscribers.remove(subscriber)

    def subscribers(self, key: str) -> list[SubscriberLike]:
        return list(self._subscribers.get(key, []))

    def publish(self, key: str, message: Message) -> int:
        """Hand a decoded message to every subscriber of its key; returns how many got it.

        Every subscriber is called even if an earlier one raises; their errors are raised
        together afterwards as an ``ExceptionGroup``.
        """
        errors: list[Exception] = []
        subscribers = self._subscribers.get(key, [])
        for subscriber in subscribers:
            try:
                if isinstance(subscriber, Subscriber):
                    subscriber.on_message(key, message)
                else:
                    subscriber(key, message)
            except Exception as exc:
                errors.append(exc)
        if errors:
            raise ExceptionGroup(f"{len(errors)} subscriber(s) of {key!r} failed", errors)
        return len(subscribers)

    def decode_and_publish(self, key: str, data: bytes) -> Message:
        """Decode ``data`` with the codec of ``key`` and publish the result."""
        message = self.find_codec(key).decode(data)
        self.publish(key, message)
        return message


def load_codec_set(name: str, plugins: PluginRegistry = default_plugins) -> CodecSet:
    """Build the message set registered as ``name`` in the ``codecs`` plugin group."""
    factory = plugins.load("codecs", name)
    codec_set = factory()
    if not isinstance(codec_set, CodecSet):
        raise PluginError(
            f"codecs plugin {name!r} returned {type(codec_set).__name__}, not a CodecSet"
        )
    return codec_set


def load_spec_file(
    path: str, fmt: str = "compact", plugins: PluginRegistry = default_plugins
) -> CodecSet:
    """Load a message spec file with the spec format plugin ``fmt``."""
    loader = plugins.load("spec_formats", fmt)
    codec_set = loader(path)
    if not isinstance(codec_set, CodecSet):
        raise PluginError(
            f"spec format {fmt!r} returned {type(codec_set).__name__}, not a CodecSet"
        )
    return codec_set
