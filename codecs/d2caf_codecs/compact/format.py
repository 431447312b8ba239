"""The ``compact`` spec format plugin: loads YAML specs and checks them with the conformance kit."""

from __future__ import annotations

from pathlib import Path

from d2caf.codec import CheckResult, CodecSet
from d2caf.errors import SpecError
from d2caf_codecs.compact.message import MessageSet, load_message_set

__all__ = ["COMPACT_FORMAT", "CompactFormat"]


class CompactFormat:
    suffixes: tuple[str, ...] = (".yaml", ".yml")

    def load(self, path: str | Path) -> MessageSet:
        return load_message_set(path)

    def check(
        self, codec_set: CodecSet, *, max_examples: int = 200, random_frames: int = 10_000
    ) -> list[CheckResult]:
        """Run the codec conformance kit over every message of a compact set."""
        if not isinstance(codec_set, MessageSet):
            raise SpecError(
                f"{codec_set.name}: the compact format checks compact message sets only"
            )
        from d2caf_codecs.conformance import check_message_set

        return check_message_set(codec_set, max_examples=max_examples, random_frames=random_frames)


COMPACT_FORMAT = CompactFormat()
