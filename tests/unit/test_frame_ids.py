"""Instance ids of every width: frames, the message set of wider ids, and the limits they set.

Issue 18, point 5 (a squad of 100): the frame header's ids are ``FrameConfig.id_bits`` wide
(6 by default, byte for byte the frames they always were); the ``d2caf-wide`` message set
carries 7-bit ids in every id field; an instance, a configuration or a scenario with more ids
than its width carries is refused, naming the key and the limit.
"""

from __future__ import annotations

from collections.abc import Iterator, Mapping
from typing import Any

import pytest
from hypothesis import given
from hypothesis import strategies as st

from d2caf.codec import CodecRegistry
from d2caf.comms import CommunicationsManager, DataStream
from d2caf.config import parse_config
from d2caf.errors import ConfigError, EncodeError, FrameError
from d2caf.link.frame_config import MAX_ID_BITS, MIN_ID_BITS, broadcast_id, crc_names
from d2caf.link.frames import BROADCAST, MAX_SOURCES, FrameCodec, FrameConfig
from d2caf.link.queue import OutgoingQueues, QueuePolicy
from d2caf.transport import IdealMedium, MediumHub
from d2caf.yamlfile import read_yaml
from d2caf_codecs.compact import message_set_from_text
from d2caf_codecs.sets import (
    ID_FIELDS,
    SQUAD_SIZE_FIELDS,
    WIDE_ID_BITS,
    d2caf_message_set,
    d2caf_message_set_of_width,
    d2caf_wide_message_set,
)
from d2caf_specs import spec_path

NARROW = d2caf_message_set()
WIDE = d2caf_wide_message_set()
# a set without ids: frames of any width carry it
PLAIN_SET = message_set_from_text(
    """
set: plain
messages:
  - {name: Ping, id: 1, fields: [{name: value, kind: uint, max: 4095}]}
"""
)
WIDTHS = st.integers(MIN_ID_BITS, MAX_ID_BITS)


def status(sender: int, *, creator: int = 2, squad_size: int = 4) -> dict[str, Any]:
    return {
        "sender": sender,
        "time_of_day_s": 43212.0,
        "east_m": -1234.0,
        "north_m": 5678.0,
        "depth_m": 42.5,
        "heading_deg": 271.40625,
        "speed_mps": 1.5,
        "energy_pct": 76,
        "current_task": {"task_id": {"creator": creator, "sequence": 517}, "progress_pct": 36.0},
        "capability_bits": 11,
        "squad_size": squad_size,
    }


# -- the header at every width --------------------------------------------------------------------


@pytest.mark.parametrize("id_bits", range(MIN_ID_BITS, MAX_ID_BITS + 1))
def test_the_broadcast_id_is_all_ones_of_the_width(id_bits: int) -> None:
    config = FrameConfig(id_bits=id_bits)
    assert config.broadcast == broadcast_id(id_bits) == 2**id_bits - 1
    assert config.max_sources == 2**id_bits
    # two ids in the header, one more per ack
    assert config.header_bits(0) == FrameConfig().header_bits(0) + 2 * (id_bits - 6)
    assert config.header_bits(3) == FrameConfig().header_bits(3) + 5 * (id_bits - 6)
    assert FrameCodec(PLAIN_SET, config, local_id=0).broadcast == config.broadcast


def test_the_default_is_six_bit_ids_broadcast_63() -> None:
    assert FrameConfig().id_bits == 6
    assert BROADCAST == FrameConfig().broadcast == 63
    assert MAX_SOURCES == 64


def test_six_bit_frames_are_the_layout_they_always_were() -> None:
    # source 6 | destination 6 | fingerprint 4 | counter 8 | ack count 2 | acks | body | pad | CRC
    sender = FrameCodec(NARROW, FrameConfig(id_bits=6), local_id=5, first_counter=300)
    frame = sender.build([("d2caf.Status", status(5))], destination=9, acks=[(7, 1000)])
    body, body_bits = NARROW.encode_many_bits([("d2caf.Status", status(5))])
    header = (5 << 6) | 9
    header = (header << 4) | int(NARROW.fingerprint[0], 16)
    header = (header << 8) | (300 % 256)
    header = (header << 2) | 1
    header = (((header << 6) | 7) << 8) | (1000 % 256)
    nbits = 26 + 14 + body_bits
    padding = -nbits % 8
    packed = (((header << body_bits) | body) << padding).to_bytes((nbits + padding) // 8, "big")
    assert frame.data[:-2] == packed
    assert (
        frame.data
        == FrameCodec(NARROW, local_id=5, first_counter=300)
        .build([("d2caf.Status", status(5))], destination=9, acks=[(7, 1000)])
        .data
    )


@st.composite
def frames_of_a_width(draw: st.DrawFn) -> tuple[FrameConfig, int, int, list[tuple[int, int]]]:
    id_bits = draw(WIDTHS)
    config = FrameConfig(id_bits=id_bits, counter_bits=8, max_acks=3, frame_bytes=64)
    broadcast = config.broadcast
    source = draw(st.integers(0, broadcast - 1))
    destination = draw(st.integers(0, broadcast))
    acks = draw(
        st.lists(st.tuples(st.integers(0, broadcast - 1), st.integers(0, 2**32 - 1)), max_size=3)
    )
    return config, source, destination, acks


@given(frames_of_a_width(), st.lists(st.integers(0, 4095), max_size=4))
def test_frames_round_trip_at_every_id_width(
    case: tuple[FrameConfig, int, int, list[tuple[int, int]]], values: list[int]
) -> None:
    config, source, destination, acks = case
    messages = [("plain.Ping", {"value": value}) for value in values]
    frame = FrameCodec(PLAIN_SET, config, local_id=source).build(
        messages, destination=destination, acks=acks
    )
    receiver = FrameCodec(PLAIN_SET, config, local_id=0 if source else 1)
    parsed = receiver.parse(frame.data)
    assert parsed.header == frame.header
    assert parsed.header.source == source and parsed.header.destination == destination
    assert parsed.header.acks == tuple((s, c % 256) for s, c in acks)
    assert parsed.header.is_broadcast == (destination == config.broadcast)
    assert [value for _, value in parsed.messages] == [{"value": v} for v in values]


@given(
    st.integers(MIN_ID_BITS, MAX_ID_BITS),
    st.integers(MIN_ID_BITS, MAX_ID_BITS),
    st.sampled_from([name for name in crc_names() if name != "none"]),
    st.lists(st.integers(0, 4095), max_size=4),
    st.integers(0, 2**32 - 1),
)
def test_a_frame_of_another_id_width_fails_the_crc_every_time(
    sent_bits: int, read_bits: int, crc: str, values: list[int], counter: int
) -> None:
    if sent_bits == read_bits:
        read_bits = MIN_ID_BITS if sent_bits != MIN_ID_BITS else MAX_ID_BITS
    sent_config = FrameConfig(id_bits=sent_bits, crc=crc, frame_bytes=64)
    read_config = FrameConfig(id_bits=read_bits, crc=crc, frame_bytes=64)
    sender = FrameCodec(PLAIN_SET, sent_config, local_id=1, first_counter=counter)
    frame = sender.build([("plain.Ping", {"value": v}) for v in values])
    with pytest.raises(FrameError) as refused:
        FrameCodec(PLAIN_SET, read_config, local_id=0).parse(frame.data)
    smallest = (read_config.header_bits() + 7) // 8 + read_config.crc_bytes
    if len(frame.data) < smallest:  # shorter than any frame of the receiver's width
        assert refused.value.reason == "truncated"
    else:
        assert refused.value.reason == "crc"
        assert f"another id width than {read_bits}" in str(refused.value)


def test_a_wide_id_frame_is_refused_by_a_six_bit_receiver_and_back() -> None:
    wide = FrameCodec(WIDE, FrameConfig(id_bits=7), local_id=100)
    narrow = FrameCodec(NARROW, FrameConfig(), local_id=3)
    from_wide = wide.build([("d2caf.Status", status(100, creator=100, squad_size=101))])
    from_narrow = narrow.build([("d2caf.Status", status(3))])
    for receiver, data in (
        (FrameCodec(NARROW, local_id=4), from_wide.data),
        (FrameCodec(WIDE, FrameConfig(id_bits=7), local_id=4), from_narrow.data),
    ):
        with pytest.raises(FrameError) as refused:
            receiver.parse(data)
        assert refused.value.reason == "crc"
    # and without a CRC, the fingerprint bits of the two sets differ
    assert NARROW.fingerprint != WIDE.fingerprint


def test_a_receiver_of_its_own_width_hears_wide_ids() -> None:
    sender = FrameCodec(WIDE, FrameConfig(id_bits=7), local_id=126)
    frame = sender.build(
        [("d2caf.Status", status(126, creator=126, squad_size=128))], acks=[(100, 5)]
    )
    parsed = FrameCodec(WIDE, FrameConfig(id_bits=7), local_id=63).parse(frame.data)
    assert parsed.header.source == 126 and parsed.header.destination == 127
    assert parsed.header.is_broadcast and parsed.header.is_for(63)
    assert parsed.header.acks == ((100, 5),)
    value = parsed.messages[0][1]
    assert value["sender"] == 126 and value["squad_size"] == 128
    assert value["current_task"]["task_id"]["creator"] == 126


@pytest.mark.parametrize("id_bits", [6, 7, 8])
def test_ids_beyond_the_width_are_refused(id_bits: int) -> None:
    config = FrameConfig(id_bits=id_bits)
    broadcast = config.broadcast
    with pytest.raises(
        ConfigError,
        match=rf"local_id: {broadcast} is not an instance id \(0\.\.{broadcast - 1} with id_bits {id_bits}\)",
    ):
        FrameCodec(PLAIN_SET, config, local_id=broadcast)
    codec = FrameCodec(PLAIN_SET, config, local_id=broadcast - 1)
    with pytest.raises(
        EncodeError, match=rf"destination: {broadcast + 1} is not in 0\.\.{broadcast}"
    ):
        codec.build([], destination=broadcast + 1)
    with pytest.raises(EncodeError, match=rf"acks\[0\]: source {broadcast} is not in"):
        codec.build([], acks=[(broadcast, 1)])
    with pytest.raises(ConfigError, match="is not a source id"):
        codec.resume({broadcast: 1})


def test_replay_state_is_bounded_by_the_width() -> None:
    config = FrameConfig(id_bits=7)
    receiver = FrameCodec(PLAIN_SET, config, local_id=0)
    for source in range(1, config.broadcast):
        receiver.parse(FrameCodec(PLAIN_SET, config, local_id=source).build([]).data)
    assert len(receiver.replay_state()) == config.broadcast - 1 < config.max_sources


@pytest.mark.parametrize("id_bits", [1, 17, 0, "7", True, 6.0])
def test_an_id_width_out_of_range_is_refused(id_bits: Any) -> None:
    with pytest.raises(ConfigError, match=r"^id_bits: "):
        FrameConfig(id_bits=id_bits)


def test_frames_and_message_set_of_different_widths_are_refused() -> None:
    with pytest.raises(
        ConfigError,
        match=r"id_bits: the frames carry 6-bit ids, message set 'd2caf' carries 7-bit ones",
    ):
        FrameCodec(WIDE, FrameConfig(), local_id=1)
    with pytest.raises(
        ConfigError, match=r"the frames carry 7-bit ids, message set 'd2caf' carries 6-bit ones"
    ):
        FrameCodec(NARROW, FrameConfig(id_bits=7), local_id=1)


# -- the message set of wider ids -----------------------------------------------------------------


def _uint_fields(
    fields: list[Mapping[str, Any]], path: tuple[str, ...]
) -> Iterator[tuple[tuple[str, ...], Mapping[str, Any]]]:
    """Every uint field below ``fields``, with its path of names."""
    for field in fields:
        where = (*path, field["name"])
        if field.get("kind") == "uint":
            yield where, field
        inner = field.get("items", field)  # an array's items, or an inline message's fields
        yield from _uint_fields(inner.get("fields", []), where)


def test_every_id_field_of_the_spec_is_widened() -> None:
    # a field that carries an id is a uint of max 63 (the 6-bit all ones): all of them are
    # listed, so a new one (in a merge) cannot stay 6 bits wide in d2caf-wide unnoticed
    document = read_yaml(spec_path("d2caf.yaml"), ConfigError)
    found = {
        (message["name"], *where)
        for message in document["messages"]
        for where, field in _uint_fields(message.get("fields", []), ())
        if field.get("max") == 63
    }
    assert found == set(ID_FIELDS)
    sizes = {
        (message["name"], *where)
        for message in document["messages"]
        for where, field in _uint_fields(message.get("fields", []), ())
        if where[-1] == "squad_size"
    }
    assert sizes == set(SQUAD_SIZE_FIELDS)


def test_the_wide_set_is_the_same_messages_with_seven_bit_ids() -> None:
    assert WIDE.name == NARROW.name == "d2caf"
    assert WIDE.id_bits == WIDE_ID_BITS == 7 and NARROW.id_bits == 6
    assert sorted(WIDE.codecs) == sorted(NARROW.codecs)
    assert WIDE.fingerprint != NARROW.fingerprint
    assert d2caf_message_set_of_width(6) is NARROW and d2caf_message_set_of_width(7) is WIDE
    wide = status(126, creator=126, squad_size=128)
    assert WIDE["Status"].decode(WIDE["Status"].encode(wide))["sender"] == 126
    assert WIDE["Status"].bit_size(wide) == NARROW["Status"].bit_size(status(62)) + 3
    with pytest.raises(EncodeError, match="sender"):
        NARROW["Status"].encode(status(64))
    with pytest.raises(EncodeError, match="squad_size"):
        NARROW["Status"].encode(status(3, squad_size=65))
    with pytest.raises(EncodeError, match="sender"):
        WIDE["Status"].encode(status(128))


@pytest.mark.parametrize(
    ("key", "value", "path"),
    [
        (
            "d2caf.TaskUpdate",
            {
                "task_id": {"creator": 120, "sequence": 3},
                "state": "done",
                "vehicle": 121,
                "progress_pct": 100.0,
                "epoch": 0,
            },
            ("vehicle",),
        ),
        (
            "d2caf.Sync",
            {"sender": 122, "capability_bits": 1, "squad_size": 101, "synchronising": True},
            ("sender",),
        ),
        ("d2caf.Reservation", None, ("vehicle",)),
        ("d2caf.CbbaWinners", None, ("winners", 0, "winner")),
    ],
)
def test_every_id_field_carries_seven_bit_ids(key: str, value: Any, path: tuple[Any, ...]) -> None:
    codec = WIDE.codecs[key]
    if value is None:
        value = codec.example()  # type: ignore[attr-defined]
    target = value
    for step in path[:-1]:
        target = target[step]
    target[path[-1]] = 126
    decoded = codec.decode(codec.encode(value))
    for step in path:
        decoded = decoded[step]
    assert decoded == 126
    with pytest.raises(EncodeError):
        NARROW.codecs[key].encode(value)


def test_the_id_width_of_the_wide_set_is_checked() -> None:
    from d2caf.errors import SpecError

    with pytest.raises(SpecError, match=r"id_bits: 5 is not in 6\.\.16"):
        d2caf_message_set_of_width(5)
    assert (
        d2caf_message_set_of_width(8)["Status"].decode(
            d2caf_message_set_of_width(8)["Status"].encode(status(254, squad_size=256))
        )["sender"]
        == 254
    )


# -- configuration --------------------------------------------------------------------------------


def _config(instance_id: int, *, id_bits: int | None, message_set: str = "d2caf") -> dict[str, Any]:
    frame: dict[str, Any] = {"frame_bytes": 64}
    if id_bits is not None:
        frame["id_bits"] = id_bits
    return {
        "instance": {"id": instance_id, "name": "big"},
        "message_sets": [message_set],
        "task_dictionary": "mcm",
        "streams": {
            "acoustic": {
                "transport": {"kind": "broker", "endpoint": "tcp://127.0.0.1:5570"},
                "message_set": message_set,
                "frame": frame,
            }
        },
        "agents": [
            {
                "name": "auv",
                "vehicle_id": instance_id,
                "adapter": {"kind": "can", "interface": "virtual"},
            }
        ],
    }


def test_a_configuration_with_an_id_beyond_its_frames_is_refused_naming_the_limit() -> None:
    with pytest.raises(ConfigError) as refused:
        parse_config(_config(100, id_bits=None), "big.yaml")
    lines = str(refused.value).splitlines()
    assert (
        "big.yaml: instance.id: expected an instance id in 0..62, got 100 "
        "(streams.acoustic.frame.id_bits is 6: 63 is broadcast)"
    ) in lines
    assert any(
        line.startswith("big.yaml: agents[0].vehicle_id: expected a vehicle id in 0..62, got 100")
        for line in lines
    )
    config = parse_config(_config(100, id_bits=7, message_set="d2caf-wide"), "big.yaml")
    assert config.id == 100 and config.streams[0].frame["id_bits"] == 7
    with pytest.raises(
        ConfigError, match=r"instance\.id: expected an instance id in 0\.\.126, got 127"
    ):
        parse_config(_config(127, id_bits=7, message_set="d2caf-wide"), "big.yaml")


def _manager(
    node: int, hub: MediumHub, config: FrameConfig, heard: list[tuple[int, int]]
) -> CommunicationsManager:
    registry = CodecRegistry()
    manager = CommunicationsManager(registry, node)
    frames = FrameCodec(WIDE, config, local_id=node)
    queues = OutgoingQueues({"d2caf.Status": QueuePolicy(priority=1.0, ttl_s=60.0)})
    manager.add_stream(DataStream("acoustic", hub.transport(node), frames, queues))
    registry.subscribe("d2caf.Status", lambda key, message: heard.append((node, message["sender"])))
    return manager


def test_a_stream_of_seven_bit_ids_broadcasts_to_127_and_is_heard() -> None:
    hub = MediumHub(IdealMedium(), frame_bytes=64)
    heard: list[tuple[int, int]] = []
    config = FrameConfig(id_bits=7, frame_bytes=64)
    managers = {node: _manager(node, hub, config, heard) for node in (63, 100, 126)}
    managers[100].send("d2caf.Status", status(100, creator=100, squad_size=3), now_s=0.0)
    for step in range(5):
        for manager in managers.values():
            manager.step(float(step))
    # node 63 is an instance like any other at 7 bits: the broadcast is 127
    assert sorted(heard) == [(63, 100), (126, 100)]
