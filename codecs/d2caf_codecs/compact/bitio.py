"""Integer bit writer and reader used by the interpreted (reference) field model.

Bits are packed most significant first, contiguously; the last byte is padded with zeros.
"""

from __future__ import annotations

from d2caf.errors import DecodeError

__all__ = ["BitReader", "BitWriter", "TraceWriter", "as_bytes"]


def as_bytes(data: object, what: str = "") -> bytes:
    """``data`` as bytes (bytearray and memoryview accepted); anything else is a ``DecodeError``."""
    if isinstance(data, bytes | bytearray | memoryview):
        return bytes(data)
    prefix = f"{what}: " if what else ""
    raise DecodeError(f"{prefix}{type(data).__name__} is not bytes")


class BitWriter:
    """Accumulates codes into one integer."""

    __slots__ = ("acc", "nbits")

    def __init__(self) -> None:
        self.acc = 0
        self.nbits = 0

    def write(self, code: int, width: int) -> None:
        self.acc = (self.acc << width) | code
        self.nbits += width

    def label(self, path: str) -> None:
        """Name the field the next codes belong to (only tracing writers keep it)."""

    def to_bytes(self) -> bytes:
        pad = -self.nbits % 8
        return (self.acc << pad).to_bytes((self.nbits + pad) // 8, "big")


class TraceWriter(BitWriter):
    """A writer that also records each (path, code, width) it is given, for layouts and tests."""

    __slots__ = ("path", "trace")

    def __init__(self) -> None:
        super().__init__()
        self.trace: list[tuple[str, int, int]] = []
        self.path = ""

    def write(self, code: int, width: int) -> None:
        super().write(code, width)
        self.trace.append((self.path, code, width))

    def label(self, path: str) -> None:
        self.path = path


class BitReader:
    """Reads codes from a byte string, most significant bit first."""

    __slots__ = ("nbits", "pos", "value")

    def __init__(self, data: bytes, start_bit: int = 0) -> None:
        self.value = int.from_bytes(data, "big")
        self.nbits = len(data) * 8
        self.pos = start_bit

    @property
    def remaining(self) -> int:
        return self.nbits - self.pos

    def read(self, width: int) -> int:
        end = self.pos + width
        if end > self.nbits:
            raise DecodeError(
                f"truncated: needs {width} bit(s) at bit {self.pos}, {self.nbits - self.pos} left"
            )
        self.pos = end
        return (self.value >> (self.nbits - end)) & ((1 << width) - 1)

    def peek_rest(self) -> int:
        """The unread bits as an integer (for padding checks)."""
        return self.value & ((1 << (self.nbits - self.pos)) - 1)
