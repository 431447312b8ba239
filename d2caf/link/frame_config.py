"""How the frames of one link are laid out and protected: :class:`FrameConfig` and its limits.

The layout itself (header fields, messages, tag and CRC) is drawn in :mod:`d2caf.link.frames`,
which builds and parses the frames a configuration describes.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final

import crcmod.predefined

from d2caf.errors import ConfigError

__all__ = [
    "ACK_COUNT_BITS",
    "BROADCAST",
    "COUNTER_BITS_FULL",
    "COUNTER_LIMIT",
    "ID_BITS",
    "MAX_ACKS",
    "MAX_ID_BITS",
    "MAX_SOURCES",
    "MIN_ID_BITS",
    "FrameConfig",
    "broadcast_id",
    "crc_function",
    "crc_names",
    "is_plain_int",
]

ID_BITS: Final = 6
"""The default width of an instance id in a frame header (:attr:`FrameConfig.id_bits`)."""

MIN_ID_BITS: Final = 2
MAX_ID_BITS: Final = 16
"""The widths :attr:`FrameConfig.id_bits` may take."""


def broadcast_id(id_bits: int) -> int:
    """The destination id meaning every instance on a link of ``id_bits``-bit ids: all ones.

    It is never a source id, so instance ids are ``0 .. broadcast_id(id_bits) - 1``."""
    return (1 << id_bits) - 1


BROADCAST: Final = broadcast_id(ID_BITS)
"""Destination id meaning every instance on a link of 6-bit ids, the default (never a source
id); a link of wider ids has :attr:`FrameConfig.broadcast`."""

MAX_SOURCES: Final = BROADCAST + 1
"""Instance ids of the default width are 6 bits: per-source state never holds more entries
than this (:attr:`FrameConfig.max_sources` at other widths)."""

COUNTER_BITS_FULL: Final = 32
"""Width of the full frame counter (what the tag covers); the wire carries its low bits."""

ACK_COUNT_BITS = 2
MAX_ACKS = (1 << ACK_COUNT_BITS) - 1
COUNTER_LIMIT = 1 << COUNTER_BITS_FULL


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
def crc_function(name: str) -> Callable[[bytes], int]:
    """crcmod's function for a predefined CRC name (not ``"none"``)."""
    function: Callable[[bytes], int] = crcmod.predefined.mkPredefinedCrcFun(name)
    return function


def is_plain_int(value: object) -> bool:
    """An ``int`` that is not a ``bool``."""
    return isinstance(value, int) and not isinstance(value, bool)


@dataclass(frozen=True)
class FrameConfig:
    """How the frames of one link are laid out and protected (drawn in :mod:`d2caf.link.frames`).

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

    id_bits: int = ID_BITS
    """Width of the source, destination and acked-source ids in the header (2..16).

    6 (the default) carries instances 0..62, 63 being :attr:`broadcast`; a squad beyond 62
    instances needs wider ids, and a message set whose id fields carry them (``d2caf-wide``
    for 7 bits: see docs/link-layer.md, "Squads beyond 62 instances"). Every instance of a link
    must use the same width: the message set's fingerprint tells the sets apart."""

    def __post_init__(self) -> None:
        # in this order: the first problem found is the one reported
        self._check_integers()
        self._check_counters()
        self._check_protection()
        self._check_fits()

    def _check_integers(self) -> None:
        for name in (
            "frame_bytes",
            "fingerprint_bits",
            "counter_bits",
            "tag_bits",
            "replay_window",
            "max_acks",
            "resync_epochs",
            "id_bits",
        ):
            value = getattr(self, name)
            if not is_plain_int(value):
                raise ConfigError(f"{name}: must be an integer, got {value!r}")

    def _check_counters(self) -> None:
        if not MIN_ID_BITS <= self.id_bits <= MAX_ID_BITS:
            raise ConfigError(f"id_bits: {self.id_bits} is not in {MIN_ID_BITS}..{MAX_ID_BITS}")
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
        if not 0 <= self.max_acks <= MAX_ACKS:
            raise ConfigError(f"max_acks: {self.max_acks} is not in 0..{MAX_ACKS}")
        if not 0 <= self.resync_epochs <= 64:
            raise ConfigError(f"resync_epochs: {self.resync_epochs} is not in 0..64")

    def _check_protection(self) -> None:
        if self.tag_bits % 8 or not 32 <= self.tag_bits <= 256:
            raise ConfigError(
                f"tag_bits: {self.tag_bits} must be whole bytes from 32 to 256 "
                "(32 on acoustic links, at least 64 on IP)"
            )
        if not isinstance(self.crc, str) or self.crc not in _crc_names():
            raise ConfigError(
                f"crc: unknown CRC {self.crc!r}; valid names: {', '.join(crc_names())}"
            )
        if self.auth_key is None:
            return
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

    def _check_fits(self) -> None:
        smallest = (self.header_bits(self.max_acks) + 7) // 8 + self.tag_bytes + self.crc_bytes
        if not is_plain_int(self.frame_bytes) or self.frame_bytes < smallest:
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
        id_bits: int = ID_BITS,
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
            id_bits=id_bits,
        )

    @property
    def broadcast(self) -> int:
        """The destination id meaning every instance: all ones of :attr:`id_bits`."""
        return broadcast_id(self.id_bits)

    @property
    def max_sources(self) -> int:
        """How many source ids the header carries (``0 .. broadcast - 1``, and the broadcast
        id, which a receiver refuses as a source): what per-source state is bounded by."""
        return 1 << self.id_bits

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
        counter, ids = self.counter_bits, self.id_bits
        fixed = 2 * ids + ACK_COUNT_BITS + self.fingerprint_bits + counter
        return fixed + n_acks * (ids + counter)
