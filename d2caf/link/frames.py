"""Frames: what one transmission on a link carries (the guide: docs/link-layer.md, "Frames").

A frame is at most ``frame_bytes`` long (32 at Micro-Modem rate 0). Bits are sent most
significant first; header and messages are contiguous, with no padding between them::

    bit 0       I       2I           2I+F           2I+F+C     2I+2+F+C
    +-------+-------+-------------+--------------+----------+----------------------------+
    | source| dest. | fingerprint | counter, low | ack count| ack count x (source,       |
    |   I   |   I   |      F      |    C bits    |    2     |   counter low): I + C each |
    +-------+-------+-------------+--------------+----------+----------------------------+
    | messages back to back (the message set's own headers tell them apart) | 0-7 zero bits |
    +-----------------------------------------------------------------------+--------------+
    | tag: tag_bits/8 bytes, only with auth_key | CRC over every byte before it, big-endian |
    +-------------------------------------------+-------------------------------------------+

- ``I`` is :attr:`FrameConfig.id_bits`, 6 by default. ``dest.`` all ones (63 at 6 bits,
  :data:`BROADCAST`; :attr:`FrameConfig.broadcast` at any width) is every instance; source ids
  are 0..62 at 6 bits, ``0 .. 2**I - 2`` at ``I``. At any other width than 6 the CRC is
  computed over one byte more, ahead of the frame: ``I``. A receiver of another width would
  read the fields at other places, so it must not read the frame at all: to it the CRC is
  wrong, for every frame of every CRC of crcmod's list (a CRC's step over a byte is one to one,
  so the two registers never meet again), and the frame is refused (``crc``). The 6-bit frames
  stay what they were, byte for byte. Without a CRC only the fingerprint bits tell.
- ``fingerprint``: the first F bits of the message set's SHA-256 fingerprint, so that an instance
  with another message set refuses the frame (reason ``"fingerprint"``) instead of misreading it.
  With F = 4 one foreign set in 16 shares the bits; it is then refused by its tag or its body, or
  misread: use more bits where sets differ between instances.
- ``counter``: the low C bits of the sender's 32-bit frame counter. The receiver reconstructs the
  full counter from what it has seen of the source: the candidate nearest the highest counter
  seen, at most ``2**C / 2`` ahead or ``2**C / 2 - 1`` behind.
- an ack names a frame of another instance by its source and counter low bits; the acked sender
  reconstructs the full counter as the latest of its own frames with those low bits.
- ``tag``: the first ``tag_bits / 8`` bytes of HMAC-SHA256(``auth_key``, header, messages and
  padding bytes + the full counter as 4 bytes big-endian). The full counter is signed but not
  sent, so a frame replayed after the counter wraps does not verify.

Defaults (I = 6, F = 4, C = 8): a 26-bit header, 14 bits more per ack, a 2-byte CRC-16 and, with
authentication, a 4-byte tag: 214 bits of messages per 32-byte frame, 182 with the tag.

Receiving (:meth:`FrameCodec.parse`) checks, in this order: size, CRC, header, fingerprint, the
full counter, the tag, the replay window, then decodes the messages. The replay window of a source
changes only after its tag verified, so a forged frame, whatever counter it claims, never makes a
genuine later frame be refused (pymavlink 2.4.50 moves its timestamp before checking the
signature, so one forged frame with a future timestamp locks out the genuine stream).

Without authentication a counter far behind the window (more than ``replay_window`` back) is taken
as a restart of the sender: duplicate suppression is all an unauthenticated link can do. After
more than ``2**C / 2`` frames of a source are lost in a row, its next frame may read as one
already seen (up to ``replay_window`` frames are then refused as duplicates): choose C so that
``2**C / 2`` frames outlast the longest blackout. With authentication the tag tells: the receiver
tries the next ``resync_epochs`` wraps of the counter before it refuses the tag. A counter far
behind is refused as a replay, so a sender must persist its counter across restarts
(``first_counter``); a receiver with no state for a source accepts the source's frames only while
its counter is below ``(resync_epochs + 1) * 2**C``, unless it resumes the state it saved
(:meth:`FrameCodec.replay_state`, :meth:`FrameCodec.resume`).
"""

from __future__ import annotations

import hmac
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from d2caf.codec import CodecSet, Message
from d2caf.errors import ConfigError, DecodeError, EncodeError, FrameError
from d2caf.link.frame_config import (
    ACK_COUNT_BITS,
    BROADCAST,
    COUNTER_BITS_FULL,
    COUNTER_LIMIT,
    ID_BITS,
    MAX_ACKS,
    MAX_SOURCES,
    FrameConfig,
    broadcast_id,
    crc_function,
    crc_names,
    is_plain_int,
)

__all__ = [
    "BROADCAST",
    "COUNTER_BITS_FULL",
    "MAX_SOURCES",
    "Frame",
    "FrameCodec",
    "FrameConfig",
    "FrameHeader",
    "ParsedFrame",
    "broadcast_id",
    "crc_names",
]


Ack = tuple[int, int]
"""``(source id, counter)`` of an acknowledged frame (on the wire: the counter's low bits)."""


@dataclass(frozen=True)
class FrameHeader:
    """The header of a frame.

    ``counter`` is the full 32-bit frame counter (reconstructed by a receiver); ``acks`` are
    ``(acked source, acked counter's low counter_bits bits)``; ``broadcast`` is the all-ones id
    of the link's id width (:attr:`FrameConfig.broadcast`).
    """

    source: int
    destination: int
    counter: int
    acks: tuple[Ack, ...] = ()
    broadcast: int = BROADCAST

    @property
    def is_broadcast(self) -> bool:
        return self.destination == self.broadcast

    def is_for(self, instance_id: int) -> bool:
        """Whether the frame is addressed to ``instance_id`` (or to everyone)."""
        return self.destination in (self.broadcast, instance_id)


@dataclass(frozen=True)
class Frame:
    """A frame built for sending: its bytes, its header and the messages it packs.

    The sizes say where the bytes go: ``header_bits + body_bits + padding_bits`` whole bytes,
    then ``tag_bytes`` and ``crc_bytes``.
    """

    data: bytes
    header: FrameHeader
    messages: tuple[tuple[str, Mapping[str, Any]], ...]
    header_bits: int
    body_bits: int
    tag_bytes: int
    crc_bytes: int

    @property
    def padding_bits(self) -> int:
        return -(self.header_bits + self.body_bits) % 8

    @property
    def nbytes(self) -> int:
        return len(self.data)


@dataclass(frozen=True)
class ParsedFrame:
    """A frame accepted by :meth:`FrameCodec.parse`: its header and its decoded messages."""

    header: FrameHeader
    messages: list[tuple[str, Message]]


@dataclass(slots=True)
class _ReplayWindow:
    """What a receiver remembers of one source: two integers."""

    highest: int
    seen: int
    """Bit ``i`` set: counter ``highest - i`` was accepted."""


class FrameCodec:
    """Builds this instance's frames and parses everyone's, sans-I/O (see the module docstring).

    One object per link: it owns the outgoing frame counter (starting at ``first_counter``;
    persist :attr:`next_counter` across restarts when frames are authenticated) and the replay
    window of every source heard (at most :attr:`FrameConfig.max_sources`, :data:`MAX_SOURCES`
    at the default 6-bit ids).

    A message set may say which id width its id fields carry (an ``id_bits`` attribute, as the
    shipped ``d2caf`` and ``d2caf-wide`` sets do): a frame configuration of another width is
    refused here, since ids the header carries could not be said in the messages.
    """

    def __init__(
        self,
        codec_set: CodecSet,
        config: FrameConfig | None = None,
        *,
        local_id: int,
        first_counter: int = 0,
    ) -> None:
        config = FrameConfig() if config is None else config
        broadcast = config.broadcast
        if not is_plain_int(local_id) or not 0 <= local_id < broadcast:
            raise ConfigError(
                f"local_id: {local_id!r} is not an instance id (0..{broadcast - 1} with "
                f"id_bits {config.id_bits})"
            )
        set_id_bits = getattr(codec_set, "id_bits", None)
        if set_id_bits is not None and set_id_bits != config.id_bits:
            raise ConfigError(
                f"id_bits: the frames carry {config.id_bits}-bit ids, message set "
                f"{codec_set.name!r} carries {set_id_bits}-bit ones; use the same width "
                "(the d2caf-wide set for 7 bits)"
            )
        if not is_plain_int(first_counter) or not 0 <= first_counter < COUNTER_LIMIT:
            raise ConfigError(f"first_counter: {first_counter!r} is not in 0..2**32 - 1")
        fingerprint_width = 4 * len(codec_set.fingerprint)
        if config.fingerprint_bits > fingerprint_width:
            raise ConfigError(
                f"fingerprint_bits: {config.fingerprint_bits} is more than the "
                f"{fingerprint_width} bits of {codec_set.name!r}'s fingerprint"
            )
        self._codec_set = codec_set
        self._config = config
        self._broadcast = broadcast
        self._id_bits = config.id_bits
        self._local_id = local_id
        self._next_counter = first_counter
        self._fingerprint = int(codec_set.fingerprint, 16) >> (
            fingerprint_width - config.fingerprint_bits
        )
        self._crc: Callable[[bytes], int] | None = (
            None if config.crc == "none" else crc_function(config.crc)
        )
        self._crc_bytes = config.crc_bytes
        # ids of another width than the default's: the CRC starts from the width, so that a
        # receiver of another width finds the CRC wrong, every frame (docs/link-layer.md)
        self._crc_prefix = b"" if config.id_bits == ID_BITS else bytes([config.id_bits])
        self._tag_bytes = config.tag_bytes
        self._auth_key = config.auth_key or b""  # used only when _tag_bytes is not 0
        self._modulus = 1 << config.counter_bits
        self._header_bits = tuple(config.header_bits(n) for n in range(MAX_ACKS + 1))
        self._room_bits = 8 * (config.frame_bytes - self._tag_bytes - self._crc_bytes)
        self._smallest = (self._header_bits[0] + 7) // 8 + self._tag_bytes + self._crc_bytes
        self._windows: dict[int, _ReplayWindow] = {}

    # -- what the frame builder asks ---------------------------------------------------------------

    @property
    def codec_set(self) -> CodecSet:
        return self._codec_set

    @property
    def config(self) -> FrameConfig:
        return self._config

    @property
    def local_id(self) -> int:
        return self._local_id

    @property
    def broadcast(self) -> int:
        """The destination id meaning every instance on this link (:attr:`FrameConfig.broadcast`)."""
        return self._broadcast

    @property
    def next_counter(self) -> int:
        """The full counter the next built frame gets."""
        return self._next_counter

    @property
    def fingerprint_code(self) -> int:
        """The fingerprint bits this instance puts in its frames and expects in others'."""
        return self._fingerprint

    def header_bits(self, n_acks: int = 0) -> int:
        """Bits of this link's frame header with ``n_acks`` acks."""
        return self._config.header_bits(n_acks)

    def body_capacity_bits(self, n_acks: int = 0) -> int:
        """Bits left for messages in a frame with ``n_acks`` acks, so that it fits ``frame_bytes``."""
        return self._room_bits - self._config.header_bits(n_acks)

    def replay_state(self) -> dict[int, int]:
        """The highest counter accepted from each source heard (what to persist across restarts)."""
        return {source: window.highest for source, window in self._windows.items()}

    def resume(self, highest: Mapping[int, int]) -> None:
        """Start from persisted :meth:`replay_state`: frames up to those counters are replays.

        With authentication a receiver that lost its state finds a source only in the first
        ``resync_epochs + 1`` wraps of its counter; resuming finds it anywhere.
        """
        full_window = (1 << self._config.replay_window) - 1  # unknown: refuse all of the window
        for source, counter in highest.items():
            if not is_plain_int(source) or not 0 <= source < self._broadcast:
                raise ConfigError(f"replay state: {source!r} is not a source id")
            if not is_plain_int(counter) or not 0 <= counter < COUNTER_LIMIT:
                raise ConfigError(f"replay state[{source}]: counter {counter!r} is not 32-bit")
            self._windows[source] = _ReplayWindow(counter, full_window)

    # -- sending ------------------------------------------------------------------------------------

    def build(
        self,
        messages: Sequence[tuple[str, Mapping[str, Any]]],
        *,
        destination: int | None = None,
        acks: Sequence[Ack] = (),
    ) -> Frame:
        """The next frame: ``messages`` back to back, the next counter, ``acks`` of others' frames.

        ``destination`` ``None`` is every instance (:attr:`broadcast`). ``acks`` are ``(source, counter)``; only the counter's low bits are sent. Raises
        ``EncodeError`` if a value does not encode or the messages do not fit (with the sizes);
        the counter moves only when a frame is built.
        """
        config = self._config
        if destination is None:
            destination = self._broadcast
        if not is_plain_int(destination) or not 0 <= destination <= self._broadcast:
            raise EncodeError(f"destination: {destination!r} is not in 0..{self._broadcast}")
        wire_acks = self._wire_acks(acks)
        n_acks = len(wire_acks)
        body, body_bits = self._codec_set.encode_many_bits(messages)
        header_bits = self._header_bits[n_acks]
        capacity = self._room_bits - header_bits
        if body_bits > capacity:
            raise EncodeError(
                f"messages: {len(messages)} message(s) need {body_bits} bits; a "
                f"{config.frame_bytes}-byte frame has room for {capacity} after its "
                f"{config.header_bits(n_acks)}-bit header ({n_acks} ack(s)), "
                f"{self._tag_bytes}-byte tag and {self._crc_bytes}-byte CRC"
            )
        counter = self._next_counter
        if counter >= COUNTER_LIMIT:
            raise EncodeError(
                "counter: all 2**32 frame counters are used; change auth_key and restart at 0"
            )

        header = self._header_value(destination, counter, wire_acks)
        nbits = header_bits + body_bits
        padding = -nbits % 8
        data = (((header << body_bits) | body) << padding).to_bytes((nbits + padding) // 8, "big")
        if self._tag_bytes:
            data += self._tag(data, counter)
        if self._crc is not None:
            data += self._crc(self._crc_prefix + data).to_bytes(self._crc_bytes, "big")

        self._next_counter = counter + 1
        return Frame(
            data=data,
            header=FrameHeader(
                self._local_id, destination, counter, tuple(wire_acks), self._broadcast
            ),
            messages=tuple(messages),
            header_bits=header_bits,
            body_bits=body_bits,
            tag_bytes=self._tag_bytes,
            crc_bytes=self._crc_bytes,
        )

    def _wire_acks(self, acks: Sequence[Ack]) -> list[Ack]:
        """``(source, counter low bits)`` of the acks a frame carries, once they are checked."""
        if len(acks) > self._config.max_acks:
            raise EncodeError(f"acks: {len(acks)} acks, more than max_acks {self._config.max_acks}")
        mask = self._modulus - 1
        wire_acks: list[Ack] = []
        for index, (source, counter) in enumerate(acks):
            if not is_plain_int(source) or not 0 <= source < self._broadcast:
                raise EncodeError(
                    f"acks[{index}]: source {source!r} is not in 0..{self._broadcast - 1}"
                )
            if not is_plain_int(counter) or not 0 <= counter < COUNTER_LIMIT:
                raise EncodeError(f"acks[{index}]: counter {counter!r} is not in 0..2**32 - 1")
            wire_acks.append((source, counter & mask))
        return wire_acks

    def _header_value(self, destination: int, counter: int, wire_acks: Sequence[Ack]) -> int:
        """The header's bits, as an integer of ``header_bits(len(wire_acks))`` bits."""
        counter_bits = self._config.counter_bits
        value = (self._local_id << self._id_bits) | destination
        value = (value << self._config.fingerprint_bits) | self._fingerprint
        value = (value << counter_bits) | (counter & (self._modulus - 1))
        value = (value << ACK_COUNT_BITS) | len(wire_acks)
        for source, low in wire_acks:
            value = (((value << self._id_bits) | source) << counter_bits) | low
        return value

    def acked_counters(self, parsed: ParsedFrame) -> list[int]:
        """Full counters of this instance's frames that ``parsed`` acknowledges.

        Each is the latest counter this instance has used with the acked low bits: an ack is
        taken to name one of our last ``2**counter_bits`` frames.
        """
        last = self._next_counter - 1
        found: list[int] = []
        for source, low in parsed.header.acks:
            if source != self._local_id:
                continue
            counter = last - ((last - low) % self._modulus)
            if counter >= 0:
                found.append(counter)
        return found

    # -- receiving ----------------------------------------------------------------------------------

    def parse(self, data: bytes) -> ParsedFrame:
        """Check and decode a received frame; raises only ``FrameError`` (see its ``reason``).

        Reasons: ``type``, ``oversize``, ``truncated``, ``crc``, ``header``, ``fingerprint``,
        ``tag``, ``replay``, ``body``. The source's replay window changes only once the frame's
        tag verified (or, without auth, its CRC, header and fingerprint were good).
        """
        if not isinstance(data, bytes | bytearray | memoryview):
            raise FrameError("type", f"a frame is bytes, got {type(data).__name__}")
        data = bytes(data)
        config = self._config
        size = len(data)
        if size > config.frame_bytes:
            raise FrameError(
                "oversize", f"{size} bytes, more than the link's frame_bytes {config.frame_bytes}"
            )
        if size < self._smallest:
            raise FrameError("truncated", f"{size} bytes; a frame has at least {self._smallest}")

        signed_end = size - self._tag_bytes - self._crc_bytes
        if self._crc is not None:
            crc_end = size - self._crc_bytes
            sent = int.from_bytes(data[crc_end:], "big")
            computed = self._crc(self._crc_prefix + data[:crc_end])
            if sent != computed:
                width = 2 * self._crc_bytes
                raise FrameError(
                    "crc",
                    f"{config.crc} {sent:0{width}x} does not match the {crc_end} bytes before it "
                    f"({computed:0{width}x}; a frame of another protocol, or of another "
                    f"id width than {config.id_bits})",
                )

        nbits = 8 * signed_end
        value = int.from_bytes(data[:signed_end], "big")
        source, destination, low, acks, header_bits = self._read_header(value, nbits)

        window = self._windows.get(source)
        # nothing heard from the source yet: start from its first wrap
        nearest = low if window is None else self._nearest(window.highest, low)
        counter = self._verify(data, signed_end, source, nearest) if self._tag_bytes else nearest
        self._accept(source, counter)

        try:
            messages = self._codec_set.decode_many_bits(value, nbits, header_bits)
        except DecodeError as exc:
            raise FrameError("body", f"source {source} counter {counter}: {exc}") from exc
        header = FrameHeader(source, destination, counter, acks, self._broadcast)
        return ParsedFrame(header, messages)

    def _read_header(self, value: int, nbits: int) -> tuple[int, int, int, tuple[Ack, ...], int]:
        """``(source, destination, counter low bits, acks, header bits)`` of a frame's bits."""
        config = self._config
        counter_bits, fingerprint_bits = config.counter_bits, config.fingerprint_bits
        fixed = self._header_bits[0]
        top = value >> (nbits - fixed)  # nbits >= fixed: the size was checked
        n_acks = top & MAX_ACKS
        top >>= ACK_COUNT_BITS
        low = top & (self._modulus - 1)
        top >>= counter_bits
        fingerprint = top & ((1 << fingerprint_bits) - 1)
        top >>= fingerprint_bits
        broadcast = self._broadcast
        destination = top & broadcast
        source = top >> self._id_bits
        if source == broadcast:
            raise FrameError("header", f"source id {broadcast} is the broadcast address")
        if n_acks > config.max_acks:
            raise FrameError(
                "header", f"source {source}: {n_acks} acks, more than max_acks {config.max_acks}"
            )
        header_bits = self._header_bits[n_acks]
        if header_bits > nbits:
            raise FrameError(
                "truncated",
                f"source {source}: a header with {n_acks} acks needs {header_bits} bits, "
                f"the frame has {nbits} before its tag and CRC",
            )
        acks: list[Ack] = []
        ack_bits = self._id_bits + counter_bits
        for index in range(n_acks):
            ack = (value >> (nbits - fixed - (index + 1) * ack_bits)) & ((1 << ack_bits) - 1)
            acked = ack >> counter_bits
            if acked == broadcast:
                raise FrameError("header", f"source {source}: an ack names source {broadcast}")
            acks.append((acked, ack & (self._modulus - 1)))
        if fingerprint != self._fingerprint:
            width = config.fingerprint_bits
            raise FrameError(
                "fingerprint",
                f"source {source} sent fingerprint bits {fingerprint:0{width}b}, message set "
                f"{self._codec_set.name!r} has {self._fingerprint:0{width}b}: the frame is of "
                "another message set (or another frame configuration)",
            )
        return source, destination, low, tuple(acks), header_bits

    def _nearest(self, highest: int, low: int) -> int:
        """The full counter with these low bits nearest ``highest`` (ties go ahead)."""
        modulus = self._modulus
        ahead = (low - highest) % modulus
        if ahead > modulus // 2:
            ahead -= modulus
        counter = highest + ahead
        if counter < 0:
            counter += modulus
        elif counter >= COUNTER_LIMIT:
            counter -= modulus
        return counter

    def _tag(self, signed: bytes, counter: int) -> bytes:
        digest = hmac.digest(self._auth_key, signed + counter.to_bytes(4, "big"), "sha256")
        return digest[: self._tag_bytes]

    def _verify(self, data: bytes, signed_end: int, source: int, nearest: int) -> int:
        """The full counter under which the tag verifies; the replay state is not touched."""
        signed = data[:signed_end]
        sent = data[signed_end : signed_end + self._tag_bytes]
        tried = range(nearest, COUNTER_LIMIT, self._modulus)[: self._config.resync_epochs + 1]
        for counter in tried:
            if hmac.compare_digest(self._tag(signed, counter), sent):
                return counter
        raise FrameError(
            "tag",
            f"source {source}: the tag does not verify for any full counter tried "
            f"({tried[0]}..{tried[-1]} step {self._modulus}): forged, or another key",
        )

    def _accept(self, source: int, counter: int) -> None:
        """Record ``counter`` in the source's replay window, or refuse it as a replay."""
        window = self._windows.get(source)
        if window is None:  # keyed by an id_bits id: never more than max_sources windows
            self._windows[source] = _ReplayWindow(counter, 1)
            return
        size = self._config.replay_window
        highest = window.highest
        if counter > highest:
            shift = counter - highest
            window.seen = ((window.seen << shift) | 1) & ((1 << size) - 1) if shift < size else 1
            window.highest = counter
        elif counter > highest - size:
            bit = 1 << (highest - counter)
            if window.seen & bit:
                raise FrameError(
                    "replay", f"source {source} counter {counter} was received already"
                )
            window.seen |= bit
        elif self._tag_bytes:
            raise FrameError(
                "replay",
                f"source {source} counter {counter} is older than the replay window "
                f"(highest {highest}, window {size})",
            )
        else:
            # unauthenticated: a counter far behind is the sender starting again
            window.highest, window.seen = counter, 1
