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
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

from d2caf.errors import EncodeError, PluginError
from d2caf.plugins import PluginRegistry
from d2caf.plugins import registry as default_plugins

__all__ = [
    "BitSpan",
    "CheckResult",
    "Codec",
    "CodecRegistry",
    "CodecSet",
    "FieldInfo",
    "Message",
    "SpecFormat",
    "Subscriber",
    "load_codec_set",
    "load_spec_file",
    "spec_format",
]

Message = dict[str, Any]
"""A decoded message: snake_case keys with units in their names (``depth_m``)."""


@dataclass(frozen=True)
class FieldInfo:
    """One row of a message's layout, for ``d2caf spec show``."""

    path: str
    kind: str
    domain: str
    min_bits: int
    max_bits: int
    description: str = ""


@dataclass(frozen=True)
class BitSpan:
    """Where one code sits in an encoded example: bit offset, width and its bits as text."""

    path: str
    offset: int
    width: int
    bits: str


@dataclass(frozen=True)
class CheckResult:
    """The outcome of one conformance property on one message."""

    key: str
    prop: str
    passed: bool
    examples: int
    failure: str = ""


class Codec(ABC):
    """Encodes and decodes one message type. ``decode`` raises only ``DecodeError``."""

    key: str
    """Registry key, ``"<set>.<Name>"``."""

    description: str = ""

    def field_info(self) -> list[FieldInfo]:
        """The fields and their sizes (codecs that cannot tell return an empty list)."""
        return []

    def bit_layout(self, value: Mapping[str, Any] | None = None) -> list[BitSpan]:
        """Where each code of ``value`` (default: an example value) lies in the encoded bits."""
        return []

    def example(self) -> Message:
        """A valid example message (every optional present)."""
        raise NotImplementedError(f"{self.key} gives no example")

    def to_json(self, message: Message) -> Any:
        """A JSON-ready form of a decoded message (bytes become hex text)."""
        return message

    def from_json(self, document: Any) -> Message:
        """The message a JSON document describes (the inverse of :meth:`to_json`)."""
        if not isinstance(document, dict):
            raise EncodeError(
                f"{self.key}: a JSON object is required, got {type(document).__name__}"
            )
        return document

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

    def bit_size(self, value: Mapping[str, Any]) -> int:
        """Exact encoded size in bits (codecs that pack bits say less than whole bytes)."""
        return 8 * len(self.encode(value))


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

    @abstractmethod
    def encode_many_bits(
        self, messages: Sequence[tuple[str, Mapping[str, Any]]]
    ) -> tuple[int, int]:
        """Like :meth:`encode_many`, unpadded: ``(bits as an integer, number of bits)``.

        Frames use it to pack messages right after their header, with no padding between.
        """

    @abstractmethod
    def decode_many_bits(self, value: int, nbits: int, pos: int = 0) -> list[tuple[str, Message]]:
        """Decode the messages from bit ``pos`` of an integer buffer of ``nbits`` bits to its end.

        Only fewer than 8 zero bits may follow the last message (padding).
        """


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
        """A registry holding the named message sets (all known sets by default: each set
        name once, the first key's, as ``d2caf-wide`` is the ``d2caf`` set at wider ids)."""
        codec_registry = cls()
        for name in plugins.keys("codecs") if set_names is None else set_names:
            codec_set = load_codec_set(name, plugins)
            if set_names is None and codec_set.name in codec_registry._sets:
                continue
            codec_registry.register_set(codec_set)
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


class SpecFormat(Protocol):
    """A spec file format (plugin group ``spec_formats``): loads files and checks their codecs."""

    suffixes: tuple[str, ...]

    def load(self, path: str | Path) -> CodecSet: ...

    def check(
        self, codec_set: CodecSet, *, max_examples: int, random_frames: int
    ) -> list[CheckResult]: ...


def spec_format(fmt: str = "compact", plugins: PluginRegistry = default_plugins) -> SpecFormat:
    """The spec format plugin registered as ``fmt``."""
    found: SpecFormat = plugins.load("spec_formats", fmt)
    return found


def load_spec_file(
    path: str | Path, fmt: str = "compact", plugins: PluginRegistry = default_plugins
) -> CodecSet:
    """Load a message spec file with the spec format plugin ``fmt``."""
    codec_set = spec_format(fmt, plugins).load(path)
    if not isinstance(codec_set, CodecSet):
        raise PluginError(
            f"spec format {fmt!r} returned {type(codec_set).__name__}, not a CodecSet"
        )
    return codec_set
