"""CodecRegistry (paper Fig. 3): codecs by key, subscribers by key, sets from plugins."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import pytest

from d2caf.codec import Codec, CodecRegistry, CodecSet, load_codec_set
from d2caf.errors import DecodeError, PluginError
from d2caf.plugins import PluginRegistry
from d2caf_codecs.compact import MessageSet, message_set_from_text

SPEC = """
set: demo
messages:
  - name: Ping
    id: 1
    fields:
      - {name: seq, kind: uint, max: 255}
  - name: Pong
    id: 2
    fields:
      - {name: seq, kind: uint, max: 255}
      - {name: ok, kind: bool}
"""


class EchoCodec(Codec):
    """A hand-made codec: one byte, the value of ``n``."""

    def __init__(self, key: str) -> None:
        self.key = key

    @property
    def min_bits(self) -> int:
        return 8

    @property
    def max_bits(self) -> int:
        return 8

    @property
    def fingerprint(self) -> str:
        return "0" * 64

    def encode(self, value: Mapping[str, Any]) -> bytes:
        return bytes([value["n"]])

    def decode(self, data: bytes) -> dict[str, Any]:
        if len(data) != 1:
            raise DecodeError(f"{self.key}: one byte expected")
        return {"n": data[0]}


@pytest.fixture
def demo() -> MessageSet:
    return message_set_from_text(SPEC, "demo.yaml")


@pytest.fixture
def codecs(demo: MessageSet) -> CodecRegistry:
    codec_registry = CodecRegistry()
    codec_registry.register_set(demo)
    return codec_registry


# -- registration and lookup ------------------------------------------------------------------
def test_register_and_find_codec() -> None:
    codec_registry = CodecRegistry()
    echo = EchoCodec("test.Echo")
    codec_registry.register(echo)
    assert codec_registry.find_codec("test.Echo") is echo
    assert codec_registry.keys() == ["test.Echo"]
    codec_registry.register(echo)  # the same object again is harmless
    assert codec_registry.keys() == ["test.Echo"]


def test_a_second_codec_under_one_key_is_refused() -> None:
    codec_registry = CodecRegistry()
    codec_registry.register(EchoCodec("test.Echo"))
    with pytest.raises(PluginError, match=r"'test\.Echo'"):
        codec_registry.register(EchoCodec("test.Echo"))


def test_only_codecs_can_register() -> None:
    with pytest.raises(PluginError, match=r"not a d2caf\.codec\.Codec"):
        CodecRegistry().register(object())  # type: ignore[arg-type]


def test_unknown_key_lists_the_known_keys(codecs: CodecRegistry) -> None:
    with pytest.raises(PluginError) as caught:
        codecs.find_codec("demo.Pang")
    text = str(caught.value)
    assert "'demo.Pang'" in text
    assert "demo.Ping" in text
    assert "demo.Pong" in text


def test_unknown_key_of_an_empty_registry() -> None:
    with pytest.raises(PluginError, match=r"known keys: none$"):
        CodecRegistry().find_codec("x.Y")


def test_register_set_adds_its_codecs_and_the_set(demo: MessageSet, codecs: CodecRegistry) -> None:
    assert codecs.keys() == ["demo.Ping", "demo.Pong"]
    assert codecs.find_set("demo") is demo
    assert codecs.find_codec("demo.Pong") is demo["Pong"]
    with pytest.raises(PluginError, match=r"no message set 'other'; known sets: demo"):
        codecs.find_set("other")


def test_a_second_set_with_one_name_is_refused(codecs: CodecRegistry) -> None:
    with pytest.raises(PluginError, match="'demo'"):
        codecs.register_set(message_set_from_text(SPEC, "again.yaml"))


# -- subscribers ----------------------------------------------------------------------------------
def test_subscribers_receive_decoded_messages_by_key(
    demo: MessageSet, codecs: CodecRegistry
) -> None:
    pings: list[tuple[str, dict[str, Any]]] = []
    pongs: list[tuple[str, dict[str, Any]]] = []

    class PongListener:
        def on_message(self, key: str, message: dict[str, Any]) -> None:
            pongs.append((key, message))

    codecs.subscribe("demo.Ping", lambda key, message: pings.append((key, message)))
    codecs.subscribe("demo.Pong", PongListener())
    assert codecs.publish("demo.Ping", {"seq": 1}) == 1
    assert codecs.publish("demo.Pong", {"seq": 2, "ok": True}) == 1
    assert pings == [("demo.Ping", {"seq": 1})]
    assert pongs == [("demo.Pong", {"seq": 2, "ok": True})]


def test_publish_without_subscribers_reaches_none(codecs: CodecRegistry) -> None:
    assert codecs.publish("demo.Ping", {"seq": 1}) == 0


def test_subscribing_to_an_unknown_key_is_refused(codecs: CodecRegistry) -> None:
    with pytest.raises(PluginError, match=r"demo\.Ping"):
        codecs.subscribe("demo.Nope", lambda key, message: None)


def test_unsubscribe(codecs: CodecRegistry) -> None:
    got: list[Any] = []

    def subscriber(key: str, message: dict[str, Any]) -> None:
        got.append(message)

    codecs.subscribe("demo.Ping", subscriber)
    assert codecs.subscribers("demo.Ping") == [subscriber]
    codecs.unsubscribe("demo.Ping", subscriber)
    codecs.unsubscribe("demo.Ping", subscriber)  # absent: no error
    assert codecs.publish("demo.Ping", {"seq": 1}) == 0
    assert got == []


def test_a_failing_subscriber_does_not_stop_the_others(codecs: CodecRegistry) -> None:
    calls: list[str] = []

    def first(key: str, message: dict[str, Any]) -> None:
        calls.append("first")
        raise ValueError("first broke")

    def second(key: str, message: dict[str, Any]) -> None:
        calls.append("second")

    def third(key: str, message: dict[str, Any]) -> None:
        calls.append("third")
        raise KeyError("third broke")

    for subscriber in (first, second, third):
        codecs.subscribe("demo.Ping", subscriber)
    with pytest.raises(ExceptionGroup) as caught:
        codecs.publish("demo.Ping", {"seq": 3})
    assert calls == ["first", "second", "third"]
    assert [type(exc) for exc in caught.value.exceptions] == [ValueError, KeyError]
    assert "2 subscriber(s)" in str(caught.value)
    assert "demo.Ping" in str(caught.value)


# -- decode and publish ------------------------------------------------------------------------
def test_decode_and_publish(demo: MessageSet, codecs: CodecRegistry) -> None:
    got: list[tuple[str, dict[str, Any]]] = []
    codecs.subscribe("demo.Pong", lambda key, message: got.append((key, message)))
    data = demo["Pong"].encode({"seq": 200, "ok": False})
    message = codecs.decode_and_publish("demo.Pong", data)
    assert message == {"seq": 200, "ok": False}
    assert got == [("demo.Pong", {"seq": 200, "ok": False})]


def test_decode_and_publish_of_bad_bytes_publishes_nothing(
    demo: MessageSet, codecs: CodecRegistry
) -> None:
    got: list[Any] = []
    codecs.subscribe("demo.Pong", lambda key, message: got.append(message))
    ping = demo["Ping"].encode({"seq": 1})
    with pytest.raises(DecodeError, match="id 1, not 2"):
        codecs.decode_and_publish("demo.Pong", ping)
    assert got == []


def test_decode_and_publish_with_a_hand_made_codec() -> None:
    codec_registry = CodecRegistry()
    codec_registry.register(EchoCodec("test.Echo"))
    got: list[Any] = []
    codec_registry.subscribe("test.Echo", lambda key, message: got.append(message))
    assert codec_registry.decode_and_publish("test.Echo", b"\x07") == {"n": 7}
    assert got == [{"n": 7}]


# -- from plugins -----------------------------------------------------------------------------------
def test_from_plugins_loads_the_d2caf_and_ccl_sets() -> None:
    codec_registry = CodecRegistry.from_plugins(["d2caf", "ccl"])
    assert set(codec_registry.sets()) == {"d2caf", "ccl"}
    keys = codec_registry.keys()
    for key in ("d2caf.Status", "d2caf.Task", "d2caf.TaskUpdate", "d2caf.Sync"):
        assert key in keys
    for key in ("ccl.MDAT_STATE", "ccl.MDAT_COMMAND"):
        assert key in keys
    assert "d2caf.TaskId" not in keys  # a message without an id is not a codec
    assert isinstance(codec_registry.find_set("ccl"), CodecSet)
    assert codec_registry.find_codec("ccl.MDAT_STATE").max_bits == 256


def test_from_plugins_loads_every_known_set_by_default() -> None:
    assert {"d2caf", "ccl"} <= set(CodecRegistry.from_plugins().sets())


def test_from_plugins_uses_the_given_plugin_registry(demo: MessageSet) -> None:
    plugins = PluginRegistry(entry_points=False)
    plugins.register("codecs", "demo", lambda: demo)
    codec_registry = CodecRegistry.from_plugins(["demo"], plugins)
    assert codec_registry.keys() == ["demo.Ping", "demo.Pong"]


def test_from_plugins_with_an_unknown_set_lists_the_known_ones() -> None:
    with pytest.raises(PluginError, match=r"'nmea'.*ccl.*d2caf"):
        CodecRegistry.from_plugins(["nmea"])


def test_a_codecs_plugin_must_return_a_codec_set() -> None:
    plugins = PluginRegistry(entry_points=False)
    plugins.register("codecs", "bogus", lambda: 42)
    with pytest.raises(PluginError, match=r"'bogus' returned int, not a CodecSet"):
        load_codec_set("bogus", plugins)
