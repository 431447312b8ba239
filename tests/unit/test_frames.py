"""The frame layer: round trips, CRC, tag, replay window, fingerprint, acks, counter wrap, config.

Issue 3, "Frames": the properties run on the d2caf message set with values drawn from its spec
(``valid_values``); the corruption tests flip bits of real frames exhaustively (1 and 2 bits) and
of arbitrary CRC codewords with hypothesis (1 to 3 bits).
"""

from __future__ import annotations

import functools
import itertools
from collections.abc import Callable, Iterable, Iterator, Mapping
from typing import Any

import crcmod.predefined
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st

from d2caf.errors import ConfigError, EncodeError, FrameError
from d2caf.link.frames import (
    BROADCAST,
    Frame,
    FrameCodec,
    FrameConfig,
    FrameHeader,
    ParsedFrame,
    crc_names,
)
from d2caf_codecs.compact import MessageSet, message_set_from_text
from d2caf_codecs.conformance.strategies import valid_values
from d2caf_codecs.sets import d2caf_message_set

SET = d2caf_message_set()
KEY = bytes(range(32))
OTHER_KEY = bytes(range(1, 33))
PLAIN = FrameConfig()
AUTH = FrameConfig(auth_key=KEY)
CRCS = ["crc-16", "crc-ccitt-false", "x-25", "crc-32"]

STATUS: dict[str, Any] = {
    "sender": 3,
    "time_of_day_s": 43212.0,
    "east_m": -1234.0,
    "north_m": 5678.0,
    "depth_m": 42.5,
    "heading_deg": 271.40625,
    "speed_mps": 1.5,
    "energy_pct": 76,
    "current_task": {"task_id": {"creator": 2, "sequence": 517}, "progress_pct": 36.0},
    "capability_bits": 11,
    "squad_size": 4,
}
SYNC = SET["Sync"].example()
TASK = SET["Task"].example()

# A second message set whose first 4 fingerprint bits differ from d2caf's (checked below).
OTHER_SET = message_set_from_text(
    """
set: other
messages:
  - name: Ping
    id: 1
    fields:
      - {name: depth_m, kind: real, min: 0, max: 100, resolution: 0.5}
      - {name: n, kind: uint, max: 5}
""",
    "other.yaml",
)

Messages = list[tuple[str, Mapping[str, Any]]]


def codecs(
    config: FrameConfig = PLAIN, *, first_counter: int = 0, codec_set: MessageSet = SET
) -> tuple[FrameCodec, FrameCodec]:
    """A sender (id 1) and a receiver (id 2) on one link."""
    sender = FrameCodec(codec_set, config, local_id=1, first_counter=first_counter)
    return sender, FrameCodec(SET, config, local_id=2)


def refused(codec: FrameCodec, data: bytes) -> str:
    """The reason ``codec`` refuses ``data`` (fails if it accepts it)."""
    with pytest.raises(FrameError) as info:
        codec.parse(data)
    return info.value.reason


@functools.cache
def crc_of(crc: str) -> tuple[Callable[[bytes], int], int]:
    """crcmod's function for ``crc`` and its size in bytes, computed here, not by the frame layer."""
    size = crcmod.predefined.PredefinedCrc(crc).digest_size
    return crcmod.predefined.mkPredefinedCrcFun(crc), size


def with_crc(payload: bytes, crc: str = "crc-16") -> bytes:
    function, size = crc_of(crc)
    return payload + function(payload).to_bytes(size, "big")


def flip(data: bytes, *positions: int) -> bytes:
    value = int.from_bytes(data, "big")
    for position in positions:
        value ^= 1 << (8 * len(data) - 1 - position)
    return value.to_bytes(len(data), "big")


def fitting_prefix(codec: FrameCodec, messages: Messages, n_acks: int) -> Messages:
    """The longest prefix of ``messages`` that fits one frame (the rest is dropped)."""
    capacity = codec.body_capacity_bits(n_acks)
    for end in range(len(messages), -1, -1):
        if SET.encode_many_bits(messages[:end])[1] <= capacity:
            return messages[:end]
    return []


def filled(codec: FrameCodec, pool: Messages) -> Messages:
    """Messages of ``pool`` in order, each added if it still fits: a frame filled to the cap."""
    capacity = codec.body_capacity_bits()
    chosen: Messages = []
    for message in pool:
        if SET.encode_many_bits([*chosen, message])[1] <= capacity:
            chosen.append(message)
    return chosen


one_message = st.sampled_from(SET.messages).flatmap(
    lambda message: valid_values(message).map(lambda value: (message.key, value))
)
acks = st.lists(
    st.tuples(st.integers(0, BROADCAST - 1), st.integers(0, 2**32 - 1)), max_size=PLAIN.max_acks
)


# -- round trip -----------------------------------------------------------------------------------


@pytest.mark.parametrize("config", [PLAIN, AUTH], ids=["plain", "auth"])
@given(
    messages=st.lists(one_message, max_size=4),
    acks=acks,
    destination=st.integers(0, BROADCAST),
    first_counter=st.integers(0, 2**32 - 1),
)
def test_messages_that_fit_round_trip(
    config: FrameConfig,
    messages: Messages,
    acks: list[tuple[int, int]],
    destination: int,
    first_counter: int,
) -> None:
    sender, receiver = codecs(config, first_counter=first_counter)
    messages = fitting_prefix(sender, messages, len(acks))
    frame = sender.build(messages, destination=destination, acks=acks)
    assert len(frame.data) <= config.frame_bytes
    assert len(frame.data) == (
        (frame.header_bits + frame.body_bits + frame.padding_bits) // 8
        + config.tag_bytes
        + config.crc_bytes
    )
    if first_counter:  # the receiver heard the frame before (a fresh one finds early wraps only)
        receiver.resume({1: first_counter - 1})
    parsed = receiver.parse(frame.data)
    assert parsed.messages == SET.decode_many(SET.encode_many(messages))
    assert parsed.header == FrameHeader(
        1, destination, first_counter, tuple((s, c % 256) for s, c in acks)
    )
    # decoded messages build the same bytes again (the fixed point, through the frame)
    again = FrameCodec(SET, config, local_id=1, first_counter=first_counter)
    assert again.build(parsed.messages, destination=destination, acks=acks).data == frame.data


def test_one_status_costs_bytes_as_documented() -> None:
    for config, tag in ((PLAIN, 0), (AUTH, 4)):
        sender, receiver = codecs(config)
        frame = sender.build([("Status", STATUS)])
        assert frame.header_bits == 26
        assert frame.body_bits == SET["Status"].bit_size(STATUS)
        assert len(frame.data) == (26 + frame.body_bits + 7) // 8 + tag + 2
        assert sender.body_capacity_bits() == 8 * (32 - tag - 2) - 26
        assert receiver.parse(frame.data).messages == [("d2caf.Status", STATUS)]


def test_messages_that_do_not_fit_are_refused_with_the_sizes() -> None:
    sender, _ = codecs(AUTH)
    with pytest.raises(EncodeError, match=r"need \d+ bits.*room for 182") as info:
        sender.build([("Status", STATUS), ("Status", STATUS)])
    assert "32-byte frame" in str(info.value)
    assert sender.next_counter == 0  # a frame that was not built used no counter
    with pytest.raises(EncodeError, match="max_acks 3"):
        sender.build([], acks=[(2, 1)] * 4)
    with pytest.raises(EncodeError, match="destination"):
        sender.build([], destination=64)
    with pytest.raises(EncodeError, match=r"acks\[0\]: source 63"):
        sender.build([], acks=[(BROADCAST, 1)])


def test_an_empty_frame_carries_acks_only() -> None:
    sender, receiver = codecs()
    frame = sender.build([], acks=[(2, 7)])
    parsed = receiver.parse(frame.data)
    assert parsed.messages == []
    assert parsed.header.acks == ((2, 7),)


# -- CRC ------------------------------------------------------------------------------------------


@functools.cache
def sample_frames(config: FrameConfig) -> list[Frame]:
    """Real frames of several sizes, up to the 32-byte cap."""
    sender, _ = codecs(config)
    frames = [
        sender.build([("Sync", SYNC)]),
        sender.build([("Status", STATUS)], acks=[(2, 3), (4, 250)]),
        sender.build(fitting_prefix(sender, [("Task", TASK), ("Status", STATUS)] * 2, 0)),
        sender.build(filled(sender, [("Status", STATUS), ("Task", TASK), ("Sync", SYNC)] * 4)),
    ]
    assert max(len(frame.data) for frame in frames) >= 30
    return frames


def outcomes(codec: FrameCodec, frames: Iterable[bytes]) -> set[str]:
    """The refusal reasons of ``frames``, and ``"accepted"`` if one passed."""
    found: set[str] = set()
    for data in frames:
        try:
            codec.parse(data)
        except FrameError as exc:
            found.add(exc.reason)
        else:
            found.add("accepted")
    return found


def flips(data: bytes, count: int) -> Iterator[bytes]:
    """``data`` with every combination of ``count`` bits flipped."""
    value, nbytes = int.from_bytes(data, "big"), len(data)
    for positions in itertools.combinations(range(8 * nbytes), count):
        mask = sum(1 << position for position in positions)
        yield (value ^ mask).to_bytes(nbytes, "big")


@pytest.mark.parametrize("crc", CRCS)
@pytest.mark.parametrize("auth", [False, True], ids=["plain", "auth"])
def test_every_one_and_two_bit_corruption_is_refused_by_the_crc(crc: str, auth: bool) -> None:
    config = FrameConfig(crc=crc, auth_key=KEY if auth else None)
    _, receiver = codecs(config)
    codeword = with_crc(bytes(range(1, 33 - config.crc_bytes)), crc)  # any 32 bytes with a CRC
    frames = [frame.data for frame in sample_frames(config)]
    for data in [*frames, codeword]:
        assert outcomes(receiver, flips(data, 1)) == {"crc"}
        assert outcomes(receiver, flips(data, 2)) == {"crc"}
    assert outcomes(receiver, frames) == {"accepted"}  # the frames themselves are good


@st.composite
def corrupted_codewords(draw: st.DrawFn) -> tuple[str, bytes, bytes]:
    """``(crc, codeword, corrupted)``: any payload with its CRC, up to 32 bytes, 1-3 bits flipped."""
    crc = draw(st.sampled_from(CRCS))
    crc_bytes = crc_of(crc)[1]
    payload = draw(st.binary(min_size=4, max_size=32 - crc_bytes))
    codeword = with_crc(payload, crc)
    positions = draw(
        st.lists(st.integers(0, 8 * len(codeword) - 1), min_size=1, max_size=3, unique=True)
    )
    return crc, codeword, flip(codeword, *positions)


@given(corrupted_codewords())
def test_every_corruption_of_up_to_three_bits_is_refused_by_the_crc(
    case: tuple[str, bytes, bytes],
) -> None:
    crc, _, corrupted = case
    _, receiver = codecs(FrameConfig(crc=crc))
    assert refused(receiver, corrupted) == "crc"


@given(st.data())
def test_three_bit_corruptions_of_real_frames_are_refused_by_the_crc(data: st.DataObject) -> None:
    config = data.draw(st.sampled_from([PLAIN, AUTH]))
    frame = data.draw(st.sampled_from(sample_frames(config)))
    positions = data.draw(
        st.lists(st.integers(0, 8 * len(frame.data) - 1), min_size=3, max_size=3, unique=True)
    )
    _, receiver = codecs(config)
    assert refused(receiver, flip(frame.data, *positions)) == "crc"


# -- tag and replay -------------------------------------------------------------------------------


@given(tag=st.binary(min_size=4, max_size=4))
def test_a_frame_with_a_wrong_tag_is_refused(tag: bytes) -> None:
    sender, receiver = codecs(AUTH)
    frame = sender.build([("Status", STATUS)])
    signed = frame.data[: -AUTH.tag_bytes - AUTH.crc_bytes]
    genuine = frame.data[len(signed) : -AUTH.crc_bytes]
    assume(tag != genuine)
    assert refused(receiver, with_crc(signed + tag)) == "tag"
    assert receiver.parse(frame.data).header.counter == 0  # the genuine frame still passes


def test_a_frame_signed_with_another_key_is_refused() -> None:
    forger, _ = codecs(FrameConfig(auth_key=OTHER_KEY))
    _, receiver = codecs(AUTH)
    reason = refused(receiver, forger.build([("Sync", SYNC)]).data)
    assert reason == "tag"


def test_an_unsigned_frame_is_refused_by_an_authenticating_receiver() -> None:
    sender, _ = codecs(PLAIN)
    _, receiver = codecs(AUTH)
    data = sender.build([("Status", STATUS)]).data
    assert refused(receiver, data) in {"crc", "truncated", "tag"}


@pytest.mark.parametrize("config", [PLAIN, AUTH], ids=["plain", "auth"])
def test_a_replayed_frame_is_refused(config: FrameConfig) -> None:
    sender, receiver = codecs(config)
    frames = [sender.build([("Sync", SYNC)]) for _ in range(10)]
    receiver.parse(frames[9].data)
    assert refused(receiver, frames[9].data) == "replay"
    assert receiver.parse(frames[5].data).header.counter == 5  # late, inside the window: once
    assert refused(receiver, frames[5].data) == "replay"
    for frame in frames[:5] + frames[6:9]:
        receiver.parse(frame.data)
    for frame in frames:
        assert refused(receiver, frame.data) == "replay"


def test_with_auth_a_frame_older_than_the_window_is_a_replay() -> None:
    sender, receiver = codecs(AUTH)
    frames = [sender.build([]) for _ in range(101)]
    receiver.parse(frames[100].data)
    assert refused(receiver, frames[10].data) == "replay"  # 90 behind, window 64
    assert receiver.parse(frames[40].data).header.counter == 40  # 60 behind: inside


def test_without_auth_a_counter_far_behind_is_a_sender_restart() -> None:
    sender, receiver = codecs(PLAIN)
    for _ in range(100):
        receiver.parse(sender.build([]).data)
    restarted, _ = codecs(PLAIN)  # the sender starts again at counter 0
    assert receiver.parse(restarted.build([("Sync", SYNC)]).data).header.counter == 0
    assert receiver.parse(restarted.build([]).data).header.counter == 1


@pytest.mark.parametrize("claim", ["near", "far"])
@given(offset=st.integers(0, 2**32 - 1), genuine_sent=st.integers(0, 5))
def test_a_forged_frame_with_a_future_counter_does_not_lock_out_the_sender(
    claim: str, offset: int, genuine_sent: int
) -> None:
    sender, receiver = codecs(AUTH)
    for _ in range(genuine_sent):
        receiver.parse(sender.build([("Sync", SYNC)]).data)
    # the forger claims the genuine sender's id and any counter from its next one onwards
    counter = sender.next_counter + (offset % 256 if claim == "near" else offset)
    forger = FrameCodec(
        SET, FrameConfig(auth_key=OTHER_KEY), local_id=1, first_counter=min(counter, 2**32 - 1)
    )
    assert refused(receiver, forger.build([("Sync", SYNC)]).data) == "tag"
    for expected in range(genuine_sent, genuine_sent + 3):
        assert receiver.parse(sender.build([("Sync", SYNC)]).data).header.counter == expected


def test_a_forged_frame_does_not_lock_out_where_pymavlink_does() -> None:
    """The scenario of pymavlink 2.4.50: a bad signature with a future timestamp, then genuine."""
    sender, receiver = codecs(AUTH)
    receiver.parse(sender.build([]).data)
    signed = sender.build([]).data  # counter 1, held back
    forged = bytearray(
        FrameCodec(SET, AUTH, local_id=1, first_counter=sender.next_counter + 100).build([]).data
    )
    forged[-3] ^= 0xFF  # break the tag, keep the CRC right
    assert refused(receiver, with_crc(bytes(forged[:-2]))) == "tag"
    assert receiver.parse(signed).header.counter == 1


# -- fingerprint ----------------------------------------------------------------------------------


@pytest.mark.parametrize("config", [PLAIN, AUTH], ids=["plain", "auth"])
def test_a_frame_of_another_message_set_is_refused_by_its_fingerprint(
    config: FrameConfig,
) -> None:
    assert OTHER_SET.fingerprint[0] != SET.fingerprint[0]  # first 4 bits differ
    sender, receiver = codecs(config, codec_set=OTHER_SET)
    frame = sender.build([("Ping", {"depth_m": 12.5, "n": 3})])
    with pytest.raises(FrameError) as info:
        receiver.parse(frame.data)
    assert info.value.reason == "fingerprint"
    ours = f"{int(SET.fingerprint[0], 16):04b}"
    theirs = f"{int(OTHER_SET.fingerprint[0], 16):04b}"
    assert ours in str(info.value)
    assert theirs in str(info.value)
    assert "'d2caf'" in str(info.value)
    assert receiver._windows == {}  # refused before any replay state


# -- arbitrary bytes ------------------------------------------------------------------------------


@pytest.mark.parametrize("config", [PLAIN, AUTH], ids=["plain", "auth"])
@given(data=st.binary(max_size=40))
def test_arbitrary_bytes_only_raise_frame_errors(config: FrameConfig, data: bytes) -> None:
    _, receiver = codecs(config)
    try:
        receiver.parse(data)
    except FrameError as exc:
        assert exc.reason in {"oversize", "truncated", "crc", "header", "fingerprint", "tag"}


@pytest.mark.parametrize("config", [PLAIN, AUTH], ids=["plain", "auth"])
@given(payload=st.binary(min_size=4, max_size=30), repeat=st.booleans())
def test_arbitrary_bodies_behind_a_good_header_and_crc_only_raise_frame_errors(
    config: FrameConfig, payload: bytes, repeat: bool
) -> None:
    """The CRC is right and the fingerprint bits are ours, so the header and body get decoded."""
    _, receiver = codecs(config)
    value = int.from_bytes(payload, "big")
    shift = 8 * len(payload) - 16
    value = (value & ~(0xF << shift)) | (receiver.fingerprint_code << shift)
    data = with_crc(value.to_bytes(len(payload), "big"))
    assume(len(data) <= config.frame_bytes)
    for _ in range(2 if repeat else 1):
        try:
            parsed = receiver.parse(data)
        except FrameError as exc:
            assert exc.reason in {"truncated", "header", "tag", "replay", "body"}
        else:
            assert isinstance(parsed, ParsedFrame)


def test_not_bytes_and_oversize_and_truncated() -> None:
    _, receiver = codecs()
    assert refused(receiver, "text") == "type"  # type: ignore[arg-type]
    assert refused(receiver, bytes(33)) == "oversize"
    assert refused(receiver, bytes(5)) == "truncated"


# -- acks and counters ----------------------------------------------------------------------------


@given(
    wraps=st.integers(1, 2**24 - 1),
    before=st.integers(1, 20),
    after=st.integers(0, 20),
    picks=st.lists(st.integers(0, 39), min_size=1, max_size=3),
)
def test_acks_round_trip_and_name_our_counters_across_the_wrap(
    wraps: int, before: int, after: int, picks: list[int]
) -> None:
    first = wraps * 256 - before  # the sender's counter wraps its low 8 bits mid-test
    sender, receiver = codecs(PLAIN, first_counter=first)
    sent = [sender.build([("Sync", SYNC)]) for _ in range(before + after)]
    heard = [receiver.parse(frame.data) for frame in sent]
    chosen = [heard[pick % len(heard)].header for pick in picks]
    reply = receiver.build(
        [], destination=1, acks=[(header.source, header.counter) for header in chosen]
    )
    parsed = sender.parse(reply.data)
    assert parsed.header.acks == tuple((1, header.counter % 256) for header in chosen)
    assert sender.acked_counters(parsed) == [
        sent[pick % len(sent)].header.counter for pick in picks
    ]


def test_acks_of_other_sources_are_not_ours() -> None:
    sender, receiver = codecs()
    sender.build([])
    parsed = sender.parse(receiver.build([], acks=[(5, 0), (1, 0)]).data)
    assert sender.acked_counters(parsed) == [0]
    assert FrameCodec(SET, local_id=9).acked_counters(parsed) == []  # sent nothing yet


@pytest.mark.parametrize("config", [PLAIN, AUTH], ids=["plain", "auth"])
def test_the_counter_wraps_its_wire_bits_over_1000_frames(config: FrameConfig) -> None:
    sender, receiver = codecs(config)
    for expected in range(1000):
        frame = sender.build([("Sync", SYNC)])
        assert receiver.parse(frame.data).header.counter == expected


@pytest.mark.parametrize("config", [PLAIN, AUTH], ids=["plain", "auth"])
def test_losses_shorter_than_half_the_counter_range_keep_the_count(config: FrameConfig) -> None:
    sender, receiver = codecs(config)
    lost = [0, 1, 127, 3, 100, 126, 5]  # the next frame is at most 2**8 / 2 ahead
    expected = 0
    for gap in lost * 5:
        for _ in range(gap):
            sender.build([])
        expected += gap
        assert receiver.parse(sender.build([]).data).header.counter == expected
        expected += 1


def test_with_auth_a_long_blackout_resynchronises_through_the_tag() -> None:
    sender, receiver = codecs(AUTH)
    receiver.parse(sender.build([]).data)
    for _ in range(1000):  # ~4 wraps of the 8 wire bits lost
        sender.build([])
    assert receiver.parse(sender.build([]).data).header.counter == 1001
    assert receiver.parse(sender.build([]).data).header.counter == 1002
    for _ in range(AUTH.resync_epochs * 256 + 256):  # beyond the epochs tried
        sender.build([])
    assert refused(receiver, sender.build([]).data) == "tag"


def test_the_full_counter_is_exhausted_at_2_to_the_32() -> None:
    sender, receiver = codecs(PLAIN, first_counter=2**32 - 1)
    receiver.parse(sender.build([]).data)
    with pytest.raises(EncodeError, match="counter"):
        sender.build([])


def test_state_is_one_window_per_source() -> None:
    _, receiver = codecs()
    for source in range(BROADCAST):
        sender = FrameCodec(SET, PLAIN, local_id=source)
        receiver.parse(sender.build([]).data)
    assert len(receiver._windows) == BROADCAST


# -- configuration --------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("kwargs", "field"),
    [
        ({"tag_bits": 36}, "tag_bits"),
        ({"tag_bits": 24}, "tag_bits"),
        ({"frame_bytes": 8}, "frame_bytes"),
        ({"frame_bytes": 14, "auth_key": KEY}, "frame_bytes"),
        ({"crc": "crc-17"}, "crc"),
        ({"counter_bits": 0}, "counter_bits"),
        ({"counter_bits": 6}, "replay_window"),
        ({"replay_window": 0}, "replay_window"),
        ({"fingerprint_bits": 33}, "fingerprint_bits"),
        ({"max_acks": 4}, "max_acks"),
        ({"auth_key": b"short"}, "auth_key"),
        ({"auth_key": "0" * 32}, "auth_key"),
        ({"frame_bytes": 32.0}, "frame_bytes"),
        ({"resync_epochs": -1}, "resync_epochs"),
    ],
)
def test_config_errors_name_the_field(kwargs: dict[str, Any], field: str) -> None:
    with pytest.raises(ConfigError) as info:
        FrameConfig(**kwargs)
    assert str(info.value).startswith(f"{field}:")


def test_unknown_crc_lists_the_valid_names() -> None:
    with pytest.raises(ConfigError) as info:
        FrameConfig(crc="crc-17")
    for name in ("none", "crc-16", "crc-ccitt-false", "x-25", "crc-32"):
        assert name in crc_names()
        assert name in str(info.value)


def test_codec_arguments_are_checked() -> None:
    with pytest.raises(ConfigError, match=r"^local_id:"):
        FrameCodec(SET, local_id=BROADCAST)
    with pytest.raises(ConfigError, match=r"^first_counter:"):
        FrameCodec(SET, local_id=1, first_counter=2**32)


def test_ip_links_get_long_tags() -> None:
    config = FrameConfig.for_ip(KEY)
    assert config.tag_bits >= 64
    with pytest.raises(ConfigError, match=r"^tag_bits:"):
        FrameConfig.for_ip(KEY, tag_bits=32)
    sender, receiver = codecs(config)
    frame = sender.build([("Status", STATUS)] * 8)
    assert receiver.parse(frame.data).messages == [("d2caf.Status", STATUS)] * 8


def test_the_key_is_not_in_the_repr() -> None:
    assert KEY.hex() not in repr(AUTH)
    assert repr(KEY) not in repr(AUTH)


def test_no_crc_with_auth_still_refuses_corruption_by_the_tag() -> None:
    config = FrameConfig(crc="none", auth_key=KEY)
    sender, receiver = codecs(config)
    frame = sender.build([("Status", STATUS)])
    assert frame.crc_bytes == 0
    assert refused(receiver, flip(frame.data, 40)) in {"tag", "fingerprint", "header"}
    assert receiver.parse(frame.data).messages == [("d2caf.Status", STATUS)]


def test_resumed_replay_state_refuses_old_frames_and_finds_any_counter() -> None:
    sender, receiver = codecs(AUTH, first_counter=10**6)
    frames = [sender.build([]) for _ in range(3)]
    # beyond the counter wraps a receiver without state tries: refused
    assert refused(receiver, frames[0].data) == "tag"
    receiver.resume({1: 10**6 - 1})  # it heard the sender before its own restart
    receiver.parse(frames[0].data)
    restarted = FrameCodec(SET, AUTH, local_id=2)
    restarted.resume(receiver.replay_state())
    assert refused(restarted, frames[0].data) == "replay"
    assert restarted.parse(frames[2].data).header.counter == 10**6 + 2
    with pytest.raises(ConfigError, match="replay state"):
        restarted.resume({BROADCAST: 1})


def test_without_auth_a_loss_of_more_than_half_the_range_costs_at_most_a_window() -> None:
    """The documented limit: the next frame reads as 10 behind, so 10 frames pass as duplicates."""
    sender, receiver = codecs(PLAIN)
    for _ in range(20):
        receiver.parse(sender.build([]).data)
    for _ in range(256 - 10):  # lost: the next frame, 266, has the low bits of 10
        sender.build([])
    outcomes: list[int] = []
    reasons: list[str] = []
    for _ in range(12):
        try:
            outcomes.append(receiver.parse(sender.build([]).data).header.counter % 256)
        except FrameError as exc:
            reasons.append(exc.reason)
    assert reasons == ["replay"] * 10
    assert outcomes == [20, 21]  # counting resumes on the right low bits
