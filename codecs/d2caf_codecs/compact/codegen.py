"""Per-message compilation of the hot path (placeholder: interpreted)."""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from d2caf_codecs.compact.bitio import BitReader, BitWriter

if TYPE_CHECKING:
    from d2caf_codecs.compact.message import CompactMessage

__all__ = ["Compiled", "SlowPath", "compile_message"]


class SlowPath(Exception):
    """Raised by generated code when a value needs the interpreted path."""


@dataclass
class Compiled:
    encode_bits: Callable[[Mapping[str, Any]], tuple[int, int]]
    decode_at: Callable[[int, int, int], tuple[dict[str, Any], int]]
    source: str


def compile_message(message: CompactMessage) -> Compiled:
    def encode_bits(value: Mapping[str, Any]) -> tuple[int, int]:
        writer = BitWriter()
        message.write(value, writer)
        return writer.acc, writer.nbits

    def decode_at(value: int, nbits: int, pos: int) -> tuple[dict[str, Any], int]:
        reader = BitReader(b"")
        reader.value, reader.nbits, reader.pos = value, nbits, pos
        return message.read_body(reader), reader.pos

    return Compiled(encode_bits, decode_at, "# interpreted")
