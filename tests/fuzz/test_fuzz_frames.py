"""Fuzz the frame parser: :meth:`FrameCodec.parse` raises only ``FrameError`` on any bytes.

Random bytes rarely pass the CRC, so most inputs are real frames (random messages, random acks)
that are then damaged and given a correct CRC again: that reaches the header, the fingerprint,
the counter, the tag and the body. One receiver is fed a whole sequence, so its replay windows
see every kind of counter. With authentication, forged frames in between must never make a
genuine frame be refused.
"""

from __future__ import annotations

import pytest
from hypothesis import given
from hypothesis import strategies as st

from d2caf.errors import FrameError
from d2caf.link.frames import BROADCAST, FrameCodec, FrameConfig
from d2caf_codecs.compact import MessageSet
from d2caf_codecs.conformance.fuzzing import budget
from d2caf_codecs.conformance.strategies import valid_values
from d2caf_codecs.sets import d2caf_message_set

SET: MessageSet = d2caf_message_set()
KEY = bytes(range(16, 48))
CONFIGS: dict[str, FrameConfig] = {
    "default": FrameConfig(),
    "auth": FrameConfig(auth_key=KEY),
    "no-crc": FrameConfig(crc="none", counter_bits=4, replay_window=8),
    "ip": FrameConfig.for_ip(KEY),
    "wide": FrameConfig(frame_bytes=64, fingerprint_bits=0, counter_bits=32, crc="crc-32"),
}


def with_crc(config: FrameConfig, body: bytes) -> bytes:
    """``body`` (everything before the CRC) with the CRC of ``config`` appended."""
    sender = FrameCodec(SET, config, local_id=0)
    crc = sender._crc  # the parser's own function: the point is to get past the check
    if crc is None:
        return body
    return body + crc(body).to_bytes(config.crc_bytes, "big")


messages = st.lists(
    st.sampled_from(sorted(SET.codecs)).flatmap(
        lambda name: valid_values(SET[name]).map(lambda value: (name, value))
    ),
    max_size=3,
)


@st.composite
def frames(draw: st.DrawFn, config: FrameConfig) -> bytes:
    """A frame for ``config``: random bytes, or a real frame damaged and re-checksummed."""
    kind = draw(st.sampled_from(["random", "real", "damaged", "resealed"]))
    if kind == "random":
        return draw(st.binary(max_size=config.frame_bytes + 2))
    source = draw(st.integers(0, BROADCAST - 1))
    sender = FrameCodec(SET, config, local_id=source, first_counter=draw(st.integers(0, 2**32 - 1)))
    acks = draw(
        st.lists(
            st.tuples(st.integers(0, BROADCAST - 1), st.integers(0, 2**32 - 1)),
            max_size=config.max_acks,
        )
    )
    body = draw(messages)
    try:
        data = sender.build(body, destination=draw(st.integers(0, BROADCAST)), acks=acks).data
    except Exception:  # too big for the frame: send none of it
        data = sender.build([], acks=acks).data
    if kind == "real":
        return data
    raw = bytearray(data)
    for _ in range(draw(st.integers(1, 4))):
        if not raw:
            break
        at = draw(st.integers(0, len(raw) - 1))
        raw[at] ^= 1 << draw(st.integers(0, 7))
    cut = draw(st.integers(0, 3))
    raw = raw[: len(raw) - cut] + draw(st.binary(max_size=3))
    if kind == "damaged":
        return bytes(raw)
    signed = bytes(raw[: max(0, len(raw) - config.crc_bytes)])
    return with_crc(config, signed)


def parse_only_frame_error(receiver: FrameCodec, data: bytes) -> bool:
    """Whether ``data`` was accepted; fails the test on anything but ``FrameError``."""
    try:
        receiver.parse(data)
    except FrameError:
        return False
    except Exception as exc:  # the property: nothing else escapes the parser
        raise AssertionError(
            f"parse({data.hex()}) raised {type(exc).__name__}: {exc}, not FrameError"
        ) from exc
    return True


@pytest.mark.parametrize("name", sorted(CONFIGS))
@budget(120)
@given(data=st.data())
def test_parse_raises_only_frame_error(name: str, data: st.DataObject) -> None:
    config = CONFIGS[name]
    receiver = FrameCodec(SET, config, local_id=62)
    for raw in data.draw(st.lists(frames(config), min_size=1, max_size=8), label="frames"):
        parse_only_frame_error(receiver, raw)


def test_parse_refuses_what_is_not_bytes() -> None:
    receiver = FrameCodec(SET, local_id=1)
    odd: list[object] = [None, "frame", 3, [1, 2]]
    for value in odd:
        with pytest.raises(FrameError) as info:
            receiver.parse(value)  # type: ignore[arg-type]
        assert info.value.reason == "type"


@budget(100)
@given(
    forged=st.lists(st.binary(min_size=1, max_size=30), max_size=6),
    positions=st.lists(st.integers(0, 5), max_size=6),
)
def test_forged_frames_never_lock_out_a_genuine_source(
    forged: list[bytes], positions: list[int]
) -> None:
    config = CONFIGS["auth"]
    sender = FrameCodec(SET, config, local_id=5)
    genuine = [sender.build([]).data for _ in range(6)]
    receiver = FrameCodec(SET, config, local_id=9)
    # source 5 in the first six bits, a correct CRC: only the tag can tell them from genuine
    queued: dict[int, list[bytes]] = {}
    for index, raw in zip(positions, forged, strict=False):
        queued.setdefault(index, []).append(with_crc(config, bytes([5 << 2]) + raw))
    for index, frame in enumerate(genuine):
        for fake in queued.get(index, []):
            assert not parse_only_frame_error(receiver, fake), "a forged frame was accepted"
        assert parse_only_frame_error(receiver, frame), f"genuine frame {index} refused"
