"""Frames: what one transmission on a link carries (DESIGN.md "Links and the byte budget").

A frame is at most ``frame_bytes`` long (32 at Micro-Modem rate 0). Bits are sent most
significant first; header and messages are contiguous, with no padding between them::

    bit 0       6       12           12+F           12+F+C     14+F+C
    +-------+-------+-------------+--------------+----------+----------------------------+
    | source| dest. | fingerprint | counter, low | ack count| ack count x (source,       |
    |   6   |   6   |      F      |    C bits    |    2     |   counter low): 6 + C each |
    +-------+-------+-------------+--------------+----------+----------------------------+
    | messages back to back (the message set's own headers tell them apart) | 0-7 zero bits |
    +-----------------------------------------------------------------------+--------------+
    | tag: tag_bits/8 bytes, only with auth_key | CRC over every byte before it, big-endian |
    +-------------------------------------------+-------------------------------------------+

- ``dest.`` 63 (:data:`BROADCAST`) is every instance; source ids are 0..62.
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

Defaults (F = 4, C = 8): a 26-bit header, 14 bits more per ack, a 2-byte CRC-16 and, with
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

import functools
import hmac
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Final

import crcmod.predefined

from d2caf.codec import CodecSet, Message
from d2caf.errors import ConfigError, DecodeError, EncodeError, FrameError

__all__ = [
    "BROADCAST",
    "COUNTER_BITS_FULL",
    "MAX_SOURCES",
    "Frame",
    "FrameCodec",
    "FrameConfig",
    "FrameHeader",
    "ParsedFrame",
    "crc_names",
]

BROADCAST: Final = 63
"""Destination id meaning every instance on the link (never a source id)."""

MAX_SOURCES: Final = 64
"""Instance ids are 6 bits: per-source state never holds more entries than this."""

COUNTER_BITS_FULL: Final = 32
"""Width of the full frame counter (what the tag covers); the wire carries its low bits."""

_ID_BITS = 6
_ACK_COUNT_BITS = 2
_MAX_ACKS = (1 << _ACK_COUNT_BITS) - 1
_COUNTER_LIMIT = 1 << COUNTER_BITS_FULL
_FIXED_HEADER_BITS = 2 * _ID_BITS + _ACK_COUNT_BITS


def crc_names() -> list[str]:
    """The CRC names a :class:`FrameConfig` accepts: ``"none"`` and crcmod's predefined names."""
    return list(_crc_names())


@functools.cache
def _crc_names() -> tuple[str, ...]:
    # crcmod lists its table only in a private name; the accepted set is whatever it defines.
    table: list[Mapping[str, Any]] = getattr(crcmod.predefined, "_crc_definitions", [])
    return ("none", *(str(entry["name"]) for entry in table))


# crcmod builds its tables in Python (~0.1 ms): once per CRC name and process.
@functools.cache
def _crc_bytes(name: str) -> int:
    if name == "none":
        return 0
    digest_size: int = crcmod.predefined.PredefinedCrc(name).digest_size
    return digest_size


@functools.cache
def _crc_function(name: str) -> Callable[[bytes], int]:
    function: Callable[[bytes], int] = crcmod.predefined.mkPredefinedCrcFun(name)
    return function


def _is_int(value: object) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class FrameConfig:
    """How the frames of one link are laid out and protected (see the module docstring).

    The defaults suit an acoustic link at Micro-Modem rate 0. ``auth_key`` comes from the
    instance configuration, never from code; it is left out of ``repr``. IP links should use
    :meth:`for_ip` (tags of at least 64 bits).
    """

    frame_bytes: int = 32
    """The link's frame size cap, in bytes; no frame is longer."""
    fingerprint_bits: int = 4
    """Leading bits of the message set's fingerprint carried in every frame (0..32)."""
    counter_bits: int = 8
    """Low bits of the 32-bit frame counter carried on the wire."""
    crc: str = "crc-16"
    """A ``crcmod.predefined`` name (``"crc-16"``, ``"crc-ccitt-false"``, ``"x-25"``, ...) or ``"none"``."""
    auth_key: bytes | None = field(default=None, repr=False)
    """HMAC-SHA256 key (at least 16 bytes); ``None``: frames carry no tag."""
    tag_bits: int = 32
    """Truncated HMAC tag length in bits: whole bytes, at least 32 (64 on IP links)."""
    replay_window: int = 64
    """How many counters behind the highest seen a frame may be and still be accepted once."""
    max_acks: int = 3
    """Most acks one frame carries (0..3: the ack count has 2 bits)."""
    resync_epochs: int = 8
    """With auth: counter wraps ahead tried when the tag does not verify at the nearest counter.

    They let a source come back after losing more than ``2**counter_bits / 2`` frames in a row.
    Every try is one more chance for a forged tag: at most ``(resync_epochs + 1) / 2**tag_bits``
    per forged frame.
    """

    def __post_init__(self) -> None:
        for name in (
            "frame_bytes",
            "fingerprint_bits",
            "counter_bits",
            "tag_bits",
            "replay_window",
            "max_acks",
            "resync_epochs",
        ):
            value = getattr(self, name)
            if not _is_int(value):
                raise ConfigError(f"{name}: must be an integer, got {value!r}")
        if not 0 <= self.fingerprint_bits <= 32:
            raise ConfigError(f"fingerprint_bits: {self.fingerprint_bits} is not in 0..32")
        if not 1 <= self.counter_bits <= COUNTER_BITS_FULL:
            raise ConfigError(f"counter_bits: {self.counter_bits} is not in 1..{COUNTER_BITS_FULL}")
        if self.replay_window < 1:
            raise ConfigError(f"replay_window: {self.replay_window} must be at least 1")
        if 2 * self.replay_window > 1 << self.counter_bits:
            raise ConfigError(
                f"replay_window: {self.replay_window} does not fit counter_bits "
                f"{self.counter_bits}: the window must be at most half the counter's range "
                f"(2**{self.counter_bits} / 2 = {(1 << self.counter_bits) // 2})"
            )
        if not 0 <= self.max_acks <= _MAX_ACKS:
            raise ConfigError(f"max_acks: {self.max_acks} is not in 0..{_MAX_ACKS}")
        if not 0 <= self.resync_epochs <= 64:
            raise ConfigError(f"resync_epochs: {self.resync_epochs} is not in 0..64")
        if self.tag_bits % 8 or not 32 <= self.tag_bits <= 256:
            raise ConfigError(
                f"tag_bits: {self.tag_bits} must be whole bytes from 32 to 256 "
                "(32 on acoustic links, at least 64 on IP)"
            )
        if not isinstance(self.crc, str) or self.crc not in _crc_names():
            raise ConfigError(
                f"crc: unknown CRC {self.crc!r}; valid names: {', '.join(crc_names())}"
            )
        if self.auth_key is not None:
            if not isinstance(self.auth_key, bytes):
                raise ConfigError(
                    f"auth_key: must be bytes, got {type(self.auth_key).__name__} "
                    "(decode it from the configuration's hex or base64 text)"
                )
            if len(self.auth_key) < 16:
                raise ConfigError(
                    f"auth_key: {len(self.auth_key)} bytes is too short; use at least 16 "
                    "random bytes (32 recommended)"
                )
        smallest = (self.header_bits(self.max_acks) + 7) // 8 + self.tag_bytes + self.crc_bytes
        if not _is_int(self.frame_bytes) or self.frame_bytes < smallest:
            raise ConfigError(
                f"frame_bytes: {self.frame_bytes} is too small for a header with max_acks "
                f"{self.max_acks} ({self.header_bits(self.max_acks)} bits), a "
                f"{self.tag_bytes}-byte tag and a {self.crc_bytes}-byte CRC: at least "
                f"{smallest} bytes"
            )

    @classmethod
    def for_ip(
        cls,
        auth_key: bytes | None,
        *,
        frame_bytes: int = 1024,
        tag_bits: int = 128,
        counter_bits: int = 16,
        fingerprint_bits: int = 8,
        crc: str = "crc-32",
        replay_window: int = 1024,
        max_acks: int = 3,
    ) -> FrameConfig:
        """A configuration for IP links: larger frames and counters, tags of at least 64 bits."""
        if tag_bits < 64:
            raise ConfigError(f"tag_bits: {tag_bits} is too short for an IP link (at least 64)")
        return cls(
            frame_bytes=frame_bytes,
            fingerprint_bits=fingerprint_bits,
            counter_bits=counter_bits,
            crc=crc,
            auth_key=auth_key,
            tag_bits=tag_bits,
            replay_window=replay_window,
            max_acks=max_acks,
        )

    @property
    def authenticated(self) -> bool:
        return self.auth_key is not None

    @property
    def tag_bytes(self) -> int:
        """Bytes of tag per frame (0 without ``auth_key``)."""
        return self.tag_bits // 8 if self.auth_key is not None else 0

    @property
    def crc_bytes(self) -> int:
        """Bytes of CRC per frame (0 for ``"none"``)."""
        return _crc_bytes(self.crc)

    def header_bits(self, n_acks: int = 0) -> int:
        """Bits of a frame header carrying ``n_acks`` acks."""
        counter = self.counter_bits
        return _FIXED_HEADER_BITS + self.fingerprint_bits + counter + n_acks * (_ID_BITS + counter)


Ack = tuple[int, int]
"""``(source id, counter)`` of an acknowledged frame (on the wire: the counter's low bits)."""


@dataclass(frozen=True)
class FrameHeader:
    """The header of a frame.

    ``counter`` is the full 32-bit frame counter (reconstructed by a receiver); ``acks`` are
    ``(acked source, acked counter's low counter_bits bits)``.
    """

    source: int
    destination: int
    counter: int
    acks: tuple[Ack, ...] = ()

    @property
    def is_broadcast(self) -> bool:
        return self.destination == BROADCAST

    def is_for(self, instance_id: int) -> bool:
        """Whether the frame is addressed to ``instance_id`` (or to everyone)."""
        return self.destination in (BROADCAST, instance_id)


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
    window of every source heard (at most :data:`MAX_SOURCES`).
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
        if not _is_int(local_id) or not 0 <= local_id < BROADCAST:
            raise ConfigError(f"local_id: {local_id!r} is not an instance id (0..{BROADCAST - 1})")
        if not _is_int(first_counter) or not 0 <= first_counter < _COUNTER_LIMIT:
            raise ConfigError(f"first_counter: {first_counter!r} is not in 0..2**32 - 1")
        fingerprint_width = 4 * len(codec_set.fingerprint)
        if config.fingerprint_bits > fingerprint_width:
            raise ConfigError(
                f"fingerprint_bits: {config.fingerprint_bits} is more than the "
                f"{fingerprint_width} bits of {codec_set.name!r}'s fingerprint"
            )
        self._codec_set = codec_set
        self._config = config
        self._local_id = local_id
        self._next_counter = first_counter
        self._fingerprint = int(codec_set.fingerprint, 16) >> (
            fingerprint_width - config.fingerprint_bits
        )
        self._crc: Callable[[bytes], int] | None = (
            None if config.crc == "none" else _crc_function(config.crc)
        )
        self._crc_bytes = config.crc_bytes
        self._tag_bytes = config.tag_bytes
        self._auth_key = config.auth_key or b""  # used only when _tag_bytes is not 0
        self._modulus = 1 << config.counter_bits
        self._header_bits = tuple(config.header_bits(n) for n in range(_MAX_ACKS + 1))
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
            if not _is_int(source) or not 0 <= source < BROADCAST:
                raise ConfigError(f"replay state: {source!r} is not a source id")
            if not _is_int(counter) or not 0 <= counter < _COUNTER_LIMIT:
                raise ConfigError(f"replay state[{source}]: counter {counter!r} is not 32-bit")
            self._windows[source] = _ReplayWindow(counter, full_window)

    # -- sending ------------------------------------------------------------------------------------

    def build(
        self,
        messages: Sequence[tuple[str, Mapping[str, Any]]],
        *,
        destination: int = BROADCAST,
        acks: Sequence[Ack] = (),
    ) -> Frame:
        """The next frame: ``messages`` back to back, the next counter, ``acks`` of others' frames.

        ``acks`` are ``(source, counter)``; only the counter's low bits are sent. Raises
        ``EncodeError`` if a value does not encode or the messages do not fit (with the sizes);
        the counter moves only when a frame is built.
        """
        config = self._config
        if not _is_int(destination) or not 0 <= destination <= BROADCAST:
            raise EncodeError(f"destination: {destination!r} is not in 0..{BROADCAST}")
        n_acks = len(acks)
        if n_acks > config.max_acks:
            raise EncodeError(f"acks: {n_acks} acks, more than max_acks {config.max_acks}")
        mask = self._modulus - 1
        wire_acks: list[Ack] = []
        for index, (source, counter) in enumerate(acks):
            if not _is_int(source) or not 0 <= source < BROADCAST:
                raise EncodeError(f"acks[{index}]: source {source!r} is not in 0..{BROADCAST - 1}")
            if not _is_int(counter) or not 0 <= counter < _COUNTER_LIMIT:
                raise EncodeError(f"acks[{index}]: counter {counter!r} is not in 0..2**32 - 1")
            wire_acks.append((source, counter & mask))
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
        if counter >= _COUNTER_LIMIT:
            raise EncodeError(
                "counter: all 2**32 frame counters are used; change auth_key and restart at 0"
            )

        counter_bits = config.counter_bits
        acc = (self._local_id << _ID_BITS) | destination
        acc = (acc << config.fingerprint_bits) | self._fingerprint
        acc = (acc << counter_bits) | (counter & mask)
        acc = (acc << _ACK_COUNT_BITS) | n_acks
        for source, low in wire_acks:
            acc = (((acc << _ID_BITS) | source) << counter_bits) | low
        nbits = header_bits + body_bits
        padding = -nbits % 8
        data = (((acc << body_bits) | body) << padding).to_bytes((nbits + padding) // 8, "big")
        if self._tag_bytes:
            data += self._tag(data, counter)
        if self._crc is not None:
            data += self._crc(data).to_bytes(self._crc_bytes, "big")

        self._next_counter = counter + 1
        return Frame(
            data=data,
            header=FrameHeader(self._local_id, destination, counter, tuple(wire_acks)),
            messages=tuple(messages),
            header_bits=header_bits,
            body_bits=body_bits,
            tag_bytes=self._tag_bytes,
            crc_bytes=self._crc_bytes,
        )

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
            computed = self._crc(data[:crc_end])
            if sent != computed:
                width = 2 * self._crc_bytes
                raise FrameError(
                    "crc",
                    f"{config.crc} {sent:0{width}x} does not match the {crc_end} bytes before it "
                    f"({computed:0{width}x})",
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
        return ParsedFrame(FrameHeader(source, destination, counter, acks), messages)

    def _read_header(self, value: int, nbits: int) -> tuple[int, int, int, tuple[Ack, ...], int]:
        """``(source, destination, counter low bits, acks, header bits)`` of a frame's bits."""
        config = self._config
        counter_bits, fingerprint_bits = config.counter_bits, config.fingerprint_bits
        fixed = self._header_bits[0]
        top = value >> (nbits - fixed)  # nbits >= fixed: the size was checked
        n_acks = top & _MAX_ACKS
        top >>= _ACK_COUNT_BITS
        low = top & (self._modulus - 1)
        top >>= counter_bits
        fingerprint = top & ((1 << fingerprint_bits) - 1)
        top >>= fingerprint_bits
        destination = top & BROADCAST
        source = top >> _ID_BITS
        if source == BROADCAST:
            raise FrameError("header", f"source id {BROADCAST} is the broadcast address")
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
        ack_bits = _ID_BITS + counter_bits
        for index in range(n_acks):
            ack = (value >> (nbits - fixed - (index + 1) * ack_bits)) & ((1 << ack_bits) - 1)
            acked = ack >> counter_bits
            if acked == BROADCAST:
                raise FrameError("header", f"source {source}: an ack names source {BROADCAST}")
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
        elif counter >= _COUNTER_LIMIT:
            counter -= modulus
        return counter

    def _tag(self, signed: bytes, counter: int) -> bytes:
        digest = hmac.digest(self._auth_key, signed + counter.to_bytes(4, "big"), "sha256")
        return digest[: self._tag_bytes]

    def _verify(self, data: bytes, signed_end: int, source: int, nearest: int) -> int:
        """The full counter under which the tag verifies; the replay state is not touched."""
        signed = data[:signed_end]
        sent = data[signed_end : signed_end + self._tag_bytes]
        tried = range(nearest, _COUNTER_LIMIT, self._modulus)[: self._config.resync_epochs + 1]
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
        if window is None:  # keyed by a 6-bit id: never more than MAX_SOURCES windows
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
