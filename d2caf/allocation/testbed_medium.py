"""The testbed's medium: broadcast with a fixed delay, per-receiver loss and a blackout (seeded),
and the count of the link-layer frames and bytes the messages sent would take."""

from __future__ import annotations

import heapq
import random
from typing import Any

from d2caf.link.frame_config import FrameConfig
from d2caf.tasks import TASK_UPDATE_KEY

__all__ = ["MESSAGE_BITS", "TestbedMedium"]

_MESSAGE_BYTES = {"d2caf.Status": 16, "d2caf.Task": 14, TASK_UPDATE_KEY: 6}
MESSAGE_BITS = {"d2caf.Status": 124, "d2caf.Task": 129, TASK_UPDATE_KEY: 48}
"""The largest size in bits of each message of the shipped ``d2caf`` set (its ``max_bits``): what
the frame count packs (the core does not import the codecs, so they are stated here)."""


class TestbedMedium:
    """Broadcast with a fixed delay, per-receiver loss and an optional blackout (seeded)."""

    def __init__(
        self,
        rng: random.Random,
        loss: float,
        delay_s: float,
        blackout: tuple[float, float] | None,
        frame: FrameConfig | None = None,
    ):
        self.rng, self.loss, self.delay_s, self.blackout = rng, loss, delay_s, blackout
        self.queue: list[tuple[float, int, int, int, str, dict[str, Any]]] = []
        self.sent = self.lost = self.bytes = 0
        self._order = 0
        self.frame = frame if frame is not None else FrameConfig()
        # per (time, source): the message bits of each frame being filled
        self._frames: dict[tuple[float, int], list[int]] = {}

    @property
    def capacity_bits(self) -> int:
        """The message bits one frame carries (header, tag and CRC taken off)."""
        frame = self.frame
        capacity = 8 * (frame.frame_bytes - frame.crc_bytes - frame.tag_bytes)
        return capacity - frame.header_bits(0)

    def _pack(self, now_s: float, source: int, key: str, bits: int | None = None) -> None:
        capacity = self.capacity_bits
        if bits is None:
            bits = MESSAGE_BITS.get(key, 8 * _MESSAGE_BYTES.get(key, 8))
        frames = self._frames.setdefault((now_s, source), [])
        if frames and frames[-1] + bits <= capacity:
            frames[-1] += bits
        else:
            frames.append(bits)

    def frame_totals(self) -> tuple[int, int]:
        """(frames sent, their bytes: header + messages rounded up to bytes + tag + CRC)."""
        frame = self.frame
        header, trailer = frame.header_bits(0), frame.crc_bytes + frame.tag_bytes
        sizes = [
            (header + bits + 7) // 8 + trailer
            for frames in self._frames.values()
            for bits in frames
        ]
        return len(sizes), sum(sizes)

    def broadcast(
        self,
        now_s: float,
        source: int,
        key: str,
        message: dict[str, Any],
        receivers: list[int],
        bits: int | None = None,
    ) -> None:
        """``bits``: the message's size when the sender knows it (an allocator's messages)."""
        self.sent += 1
        self.bytes += _MESSAGE_BYTES.get(key, 8) if bits is None else (bits + 7) // 8
        self._pack(now_s, source, key, bits)
        dark = self.blackout is not None and self.blackout[0] <= now_s < self.blackout[1]
        for receiver in receivers:
            if receiver == source:
                continue
            if dark or self.rng.random() < self.loss:
                self.lost += 1
                continue
            self._order += 1
            heapq.heappush(
                self.queue, (now_s + self.delay_s, self._order, source, receiver, key, message)
            )

    def due(self, now_s: float) -> list[tuple[int, int, str, dict[str, Any]]]:
        out = []
        while self.queue and self.queue[0][0] <= now_s:
            _, _, source, receiver, key, message = heapq.heappop(self.queue)
            out.append((source, receiver, key, message))
        return out
