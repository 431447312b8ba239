"""The allocator message channel: how an allocator's own messages reach the link and back.

An allocator may speak messages of its own beside the task messages (CBBA's bids): it names them
in :attr:`~d2caf.allocation.base.Allocator.message_keys`, is handed those heard through
:meth:`~d2caf.allocation.base.Allocator.hear`, and says what to send through
:meth:`~d2caf.allocation.base.Allocator.outgoing`, asked after each decision. The caller (the
:class:`~d2caf.app.Application`, the testbed) sends what :func:`collect` returns with the rest,
so that its bytes are counted with everything else, and routes what it hears with
:func:`deliver`. Sans-I/O: time comes in, messages go out.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping
from typing import Any

from d2caf.allocation.base import Allocator, AllocatorMessage
from d2caf.errors import D2cafError, UsageError
from d2caf.link.queue import QueuePolicy

__all__ = ["ALLOCATOR_QUEUE_POLICIES", "collect", "deliver", "outgoing_messages"]

_STATE_LIKE = QueuePolicy(priority=1.0, ttl_s=120.0, max_queued=1)
"""A newer belief replaces one not sent yet: the messages say a state, not a change."""

ALLOCATOR_QUEUE_POLICIES: Mapping[str, QueuePolicy] = {
    "d2caf.CbbaBundle": _STATE_LIKE,
    "d2caf.CbbaWinners": _STATE_LIKE,
}
"""The queue policies of the shipped allocators' messages where a stream's configuration gives
none."""


def deliver(
    allocators: Iterable[Allocator],
    source: int,
    key: str,
    message: Mapping[str, Any],
    now_s: float,
) -> int:
    """Hand a message heard from ``source`` to every allocator that speaks ``key``; how many."""
    handed = 0
    for allocator in allocators:
        if key in allocator.message_keys:
            allocator.hear(source, key, message, now_s)
            handed += 1
    return handed


def collect(allocator: Allocator, now_s: float) -> list[AllocatorMessage]:
    """What ``allocator`` sends now; a message of a key it does not declare is a bug of the
    allocator, refused with its name."""
    out = allocator.outgoing(now_s)
    for outgoing in out:
        if outgoing.key not in allocator.message_keys:
            declared = ", ".join(sorted(allocator.message_keys)) or "none"
            raise UsageError(
                f"allocator {allocator.key!r} sent {outgoing.key!r}, which it does not declare "
                f"in message_keys (declared: {declared})"
            )
    return out


def outgoing_messages(
    allocator: Allocator, now_s: float, errors: list[str]
) -> list[tuple[str, dict[str, Any]]]:
    """:func:`collect` for an instance: ``(key, message)`` pairs to send; an allocator that
    fails does not stop the instance: its error goes into ``errors`` and nothing is sent."""
    try:
        return [(m.key, m.message) for m in collect(allocator, now_s)]
    except D2cafError as exc:
        errors.append(f"allocator {allocator.key!r}: outgoing: {exc}")
        return []
